#include "geometry/visibility.h"

#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <memory>

namespace xvc {
namespace {

std::atomic<uint64_t> g_rays_cast{0};

}  // namespace

std::string MeshVisibilityOptions::Check() const {
  if (!(tolerance_abs_m >= 0))
    return "tolerance_abs_m must be >= 0, got " + std::to_string(tolerance_abs_m);
  if (!(tolerance_rel >= 0 && tolerance_rel < 0.5))
    return "tolerance_rel must be in [0, 0.5), got " + std::to_string(tolerance_rel);
  if (!(min_depth_m >= 0)) return "min_depth_m must be >= 0, got " + std::to_string(min_depth_m);
  if (!(max_depth_m >= 0))
    return "max_depth_m must be >= 0 (0 = no limit), got " + std::to_string(max_depth_m);
  if (max_depth_m > 0 && max_depth_m <= min_depth_m)
    return "max_depth_m must exceed min_depth_m, got " + std::to_string(max_depth_m);
  if (!(border_px >= 0)) return "border_px must be >= 0, got " + std::to_string(border_px);
  if (num_threads < 0) return "num_threads must be >= 0, got " + std::to_string(num_threads);
  return "";
}

VertexChunks::VertexChunks(const std::vector<Eigen::Vector3f>& vertices_in_world) {
  Eigen::AlignedBox3f bounds;
  for (const auto& v : vertices_in_world) bounds.extend(v);
  const Eigen::Vector3f extent = bounds.sizes().cwiseMax(1e-6f);
  // Morton (Z-order) codes of 10-bit quantised coordinates: nearby vertices get nearby positions.
  auto spread = [](uint32_t x) {
    x &= 0x3FF;
    x = (x | (x << 16)) & 0x30000FF;
    x = (x | (x << 8)) & 0x300F00F;
    x = (x | (x << 4)) & 0x30C30C3;
    x = (x | (x << 2)) & 0x9249249;
    return x;
  };
  std::vector<std::pair<uint32_t, uint32_t>> coded(vertices_in_world.size());
  for (size_t i = 0; i < vertices_in_world.size(); ++i) {
    const Eigen::Vector3f q =
        ((vertices_in_world[i] - bounds.min()).cwiseQuotient(extent) * 1023.0f);
    coded[i] = {spread(static_cast<uint32_t>(q.x())) | (spread(static_cast<uint32_t>(q.y())) << 1) |
                    (spread(static_cast<uint32_t>(q.z())) << 2),
                static_cast<uint32_t>(i)};
  }
  tbb::parallel_sort(coded.begin(), coded.end());
  order.resize(coded.size());
  x.resize(coded.size());
  y.resize(coded.size());
  z.resize(coded.size());
  for (size_t i = 0; i < coded.size(); ++i) {
    order[i] = coded[i].second;
    const Eigen::Vector3f& p = vertices_in_world[coded[i].second];
    x[i] = p.x();
    y[i] = p.y();
    z[i] = p.z();
  }
  for (size_t begin = 0; begin < order.size(); begin += kChunkSize) {
    Eigen::AlignedBox3f box;
    for (size_t i = begin; i < std::min(order.size(), begin + kChunkSize); ++i)
      box.extend(Point(i));
    boxes.push_back(box);
  }
}

std::vector<uint32_t> VisibleVertices(const EmbreeScene& scene, const VertexChunks& chunks,
                                      const FrameView& view, const MeshVisibilityOptions& options) {
  const Eigen::Matrix3f rotation = view.cam_from_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f translation = view.cam_from_world.translation.cast<float>();
  const Eigen::Vector3f center = CameraCenterInWorld(view.cam_from_world).cast<float>();
  const PinholeCamera& camera = view.camera;
  const float fx = camera.fx, fy = camera.fy, cx = camera.cx, cy = camera.cy;
  const float u_min = options.border_px, v_min = options.border_px;
  const float u_max = camera.width - options.border_px, v_max = camera.height - options.border_px;
  const float min_depth = std::max(options.min_depth_m, 1e-6);
  const float max_depth =
      options.max_depth_m > 0 ? options.max_depth_m : std::numeric_limits<float>::infinity();
  const float tol_abs = options.tolerance_abs_m, tol_rel = options.tolerance_rel;

  // Visible vertices are marked in a per-thread bitmap over the original indices and read back in
  // order, which costs far less than sorting the Morton-ordered hits (measured: the sort was a
  // third of the stage's time).
  thread_local std::vector<uint64_t> bits;
  if (bits.size() != (chunks.size() + 63) / 64) bits.assign((chunks.size() + 63) / 64, 0);
  size_t first_word = bits.size(), last_word = 0;
  size_t num_visible = 0;
  auto mark = [&](uint32_t index) {
    const size_t word = index >> 6;
    bits[word] |= uint64_t(1) << (index & 63);
    first_word = std::min(first_word, word);
    last_word = std::max(last_word, word);
    ++num_visible;
  };
  alignas(64) RTCRay16 packet;
  alignas(64) int valid[16];
  uint32_t lane_vertex[16];
  int lanes = 0;
  uint64_t rays = 0;

  auto flush = [&]() {
    // Unused lanes get a well-formed ray too: Debian's Embree checks every lane of a packet
    // (its AVX2 kernels assert ray.valid()), whatever the valid mask says.
    for (int k = lanes; k < 16; ++k) {
      valid[k] = 0;
      SetRayLane(&packet, k, center, Eigen::Vector3f::UnitZ(), 0.0f);
    }
    scene.Occluded16(valid, &packet);
    for (int k = 0; k < lanes; ++k) {
      if (packet.tfar[k] >= 0) mark(lane_vertex[k]);
    }
    rays += lanes;
    lanes = 0;
  };

  // A chunk is skipped when all eight corners of its box lie outside one frustum plane. In the
  // camera frame the planes are z > min_depth, z < max_depth, fx x + (cx - u) z >= 0 for u = u_min
  // (and <= 0 for u_max), same in y.
  auto outside = [&](const Eigen::AlignedBox3f& box) {
    int out[6] = {0, 0, 0, 0, 0, 0};
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3f p =
          rotation * box.corner(static_cast<Eigen::AlignedBox3f::CornerType>(c)) + translation;
      out[0] += p.z() <= min_depth;
      out[1] += p.z() > max_depth;
      out[2] += fx * p.x() + (cx - u_min) * p.z() < 0;
      out[3] += fx * p.x() + (cx - u_max) * p.z() >= 0;
      out[4] += fy * p.y() + (cy - v_min) * p.z() < 0;
      out[5] += fy * p.y() + (cy - v_max) * p.z() >= 0;
    }
    for (int k = 0; k < 6; ++k)
      if (out[k] == 8) return true;
    return false;
  };

  // Per chunk: projection, frustum and depth tests, ray direction and end for every slot at once
  // (plain loops over the coordinate arrays, which the compiler vectorises), then the survivors
  // go into packets.
  constexpr size_t kChunk = VertexChunks::kChunkSize;
  alignas(64) float dir_x[kChunk], dir_y[kChunk], dir_z[kChunk], t_end[kChunk];
  alignas(64) int32_t kind[kChunk];  // 0 outside, 1 cast a ray, 2 visible without one
  const float r00 = rotation(0, 0), r01 = rotation(0, 1), r02 = rotation(0, 2);
  const float r10 = rotation(1, 0), r11 = rotation(1, 1), r12 = rotation(1, 2);
  const float r20 = rotation(2, 0), r21 = rotation(2, 1), r22 = rotation(2, 2);
  const float t0 = translation.x(), t1 = translation.y(), t2 = translation.z();
  const float c0 = center.x(), c1 = center.y(), c2 = center.z();
  for (size_t chunk = 0; chunk < chunks.boxes.size(); ++chunk) {
    if (outside(chunks.boxes[chunk])) continue;
    const size_t begin = chunk * kChunk;
    const size_t n = std::min(chunks.size(), begin + kChunk) - begin;
    const float* __restrict xs = chunks.x.data() + begin;
    const float* __restrict ys = chunks.y.data() + begin;
    const float* __restrict zs = chunks.z.data() + begin;
    for (size_t i = 0; i < n; ++i) {
      const float px = xs[i], py = ys[i], pz = zs[i];
      const float cam_x = r00 * px + r01 * py + r02 * pz + t0;
      const float cam_y = r10 * px + r11 * py + r12 * pz + t1;
      const float cam_z = r20 * px + r21 * py + r22 * pz + t2;
      const float inv_z = 1.0f / cam_z;
      const float u = fx * cam_x * inv_z + cx;
      const float v = fy * cam_y * inv_z + cy;
      // Bitwise, not short-circuit, so that the loop has no branches to keep it scalar.
      const int32_t inside = static_cast<int32_t>(cam_z > min_depth) & (cam_z <= max_depth) &
                             (u >= u_min) & (u < u_max) & (v >= v_min) & (v < v_max);
      const float dx = px - c0, dy = py - c1, dz = pz - c2;
      const float distance = std::sqrt(dx * dx + dy * dy + dz * dz);
      const float tolerance = std::max(tol_abs, tol_rel * distance);
      dir_x[i] = dx;
      dir_y[i] = dy;
      dir_z[i] = dz;
      // The direction is unnormalised: t = 1 at the vertex; the ray stops short by the tolerance.
      t_end[i] = 1.0f - tolerance / distance;
      // Nothing can lie between the camera and a vertex within the tolerance of it.
      kind[i] = inside * (1 + static_cast<int32_t>(distance <= tolerance));
    }
    // Survivors listed without branches, then copied into packet lanes.
    alignas(64) uint32_t cast[kChunk];
    size_t num_cast = 0;
    for (size_t i = 0; i < n; ++i) {
      cast[num_cast] = static_cast<uint32_t>(i);
      num_cast += kind[i] == 1;
      if (kind[i] == 2) mark(chunks.order[begin + i]);
    }
    for (size_t j = 0; j < num_cast; ++j) {
      const uint32_t i = cast[j];
      SetRayLane(&packet, lanes, center, Eigen::Vector3f(dir_x[i], dir_y[i], dir_z[i]), t_end[i]);
      valid[lanes] = -1;
      lane_vertex[lanes] = chunks.order[begin + i];
      if (++lanes == 16) flush();
    }
  }
  if (lanes > 0) flush();
  g_rays_cast.fetch_add(rays, std::memory_order_relaxed);
  std::vector<uint32_t> visible;
  visible.reserve(num_visible);
  for (size_t word = first_word; word <= last_word && word < bits.size(); ++word) {
    uint64_t w = bits[word];
    while (w != 0) {
      visible.push_back(static_cast<uint32_t>(word * 64 + __builtin_ctzll(w)));
      w &= w - 1;
    }
    bits[word] = 0;
  }
  return visible;
}

std::vector<uint32_t> VisibleVertices(const EmbreeScene& scene,
                                      const std::vector<Eigen::Vector3f>& vertices_in_world,
                                      const FrameView& view, const MeshVisibilityOptions& options) {
  return VisibleVertices(scene, VertexChunks(vertices_in_world), view, options);
}

std::vector<std::vector<uint32_t>> VisibleVerticesPerFrame(
    const EmbreeScene& scene, const std::vector<Eigen::Vector3f>& vertices_in_world,
    const std::vector<FrameView>& views, const MeshVisibilityOptions& options,
    const std::function<void()>& on_frame_done) {
  std::vector<std::vector<uint32_t>> result(views.size());
  const int threads =
      options.num_threads > 0 ? options.num_threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(threads);
  arena.execute([&] {
    const VertexChunks chunks(vertices_in_world);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, views.size(), 1),
                      [&](const tbb::blocked_range<size_t>& r) {
                        for (size_t i = r.begin(); i != r.end(); ++i) {
                          result[i] = VisibleVertices(scene, chunks, views[i], options);
                          if (on_frame_done) on_frame_done();
                        }
                      });
  });
  ThrowIfEmbreeError("VisibleVerticesPerFrame");
  return result;
}

uint64_t VisibilityRaysCast() { return g_rays_cast.load(); }

}  // namespace xvc
