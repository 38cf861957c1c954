#include "geometry/visibility.h"

#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>

#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace xvc {
namespace {

std::atomic<uint64_t> g_rays_cast{0};

#if defined(__AVX2__)
// For each 8-bit lane mask, the indices of its set lanes first, in order: with
// _mm256_permutevar8x32 this packs the selected lanes of a vector to its front (AVX2 has no
// compress instruction).
struct CompressTable {
  alignas(32) std::array<std::array<int32_t, 8>, 256> lanes;
  CompressTable() {
    for (int mask = 0; mask < 256; ++mask) {
      int out = 0;
      for (int k = 0; k < 8; ++k)
        if (mask & (1 << k)) lanes[mask][out++] = k;
      for (; out < 8; ++out) lanes[mask][out] = 0;
    }
  }
};
const CompressTable kCompressTable;
#endif

// The rays of one frame, staged by field in the order they are cast, so that a packet is filled
// by copying 16 consecutive entries of each field.
struct RayStaging {
  static constexpr size_t kCapacity = VertexChunks::kChunkSize + 16 + 8;
  alignas(64) float dir_x[kCapacity], dir_y[kCapacity], dir_z[kCapacity], t_end[kCapacity];
  alignas(64) uint32_t vertex[kCapacity];
  size_t count = 0;
};

// Appends the entries i < n with kind[i] == 1 to the staging, in order.
void StageSelected(const int32_t* kind, const float* dir_x, const float* dir_y, const float* dir_z,
                   const float* t_end, const uint32_t* vertex, size_t n, RayStaging* staging) {
  size_t count = staging->count;
  size_t i = 0;
#if defined(__AVX2__)
  const __m256i one = _mm256_set1_epi32(1);
  for (; i + 8 <= n; i += 8) {
    const __m256i selected =
        _mm256_cmpeq_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(kind + i)), one);
    const int mask = _mm256_movemask_ps(_mm256_castsi256_ps(selected));
    if (mask == 0) continue;
    const __m256i order =
        _mm256_load_si256(reinterpret_cast<const __m256i*>(kCompressTable.lanes[mask].data()));
    _mm256_storeu_ps(staging->dir_x + count,
                     _mm256_permutevar8x32_ps(_mm256_loadu_ps(dir_x + i), order));
    _mm256_storeu_ps(staging->dir_y + count,
                     _mm256_permutevar8x32_ps(_mm256_loadu_ps(dir_y + i), order));
    _mm256_storeu_ps(staging->dir_z + count,
                     _mm256_permutevar8x32_ps(_mm256_loadu_ps(dir_z + i), order));
    _mm256_storeu_ps(staging->t_end + count,
                     _mm256_permutevar8x32_ps(_mm256_loadu_ps(t_end + i), order));
    _mm256_storeu_si256(
        reinterpret_cast<__m256i*>(staging->vertex + count),
        _mm256_permutevar8x32_epi32(
            _mm256_loadu_si256(reinterpret_cast<const __m256i*>(vertex + i)), order));
    count += __builtin_popcount(static_cast<unsigned>(mask));
  }
#endif
  // Without AVX2, and for the tail: every entry is written, the count advances for selected ones.
  for (; i < n; ++i) {
    staging->dir_x[count] = dir_x[i];
    staging->dir_y[count] = dir_y[i];
    staging->dir_z[count] = dir_z[i];
    staging->t_end[count] = t_end[i];
    staging->vertex[count] = vertex[i];
    count += kind[i] == 1;
  }
  staging->count = count;
}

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
  // Code in the high 32 bits, index in the low ones: one integer comparison sorts by code, then
  // index.
  std::vector<uint64_t> coded(vertices_in_world.size());
  for (size_t i = 0; i < vertices_in_world.size(); ++i) {
    const Eigen::Vector3f q =
        ((vertices_in_world[i] - bounds.min()).cwiseQuotient(extent) * 1023.0f);
    const uint32_t code = spread(static_cast<uint32_t>(q.x())) |
                          (spread(static_cast<uint32_t>(q.y())) << 1) |
                          (spread(static_cast<uint32_t>(q.z())) << 2);
    coded[i] = (static_cast<uint64_t>(code) << 32) | i;
  }
  tbb::parallel_sort(coded.begin(), coded.end());
  order.resize(coded.size());
  x.resize(coded.size());
  y.resize(coded.size());
  z.resize(coded.size());
  for (size_t i = 0; i < coded.size(); ++i) {
    order[i] = static_cast<uint32_t>(coded[i]);
    const Eigen::Vector3f& p = vertices_in_world[order[i]];
    x[i] = p.x();
    y[i] = p.y();
    z[i] = p.z();
  }
  for (size_t begin = 0; begin < order.size(); begin += kChunkSize) {
    Eigen::AlignedBox3f box;
    for (size_t i = begin; i < std::min(order.size(), begin + kChunkSize); ++i)
      box.extend(Point(i));
    const Eigen::Vector3f center = box.center(), half = 0.5f * box.sizes();
    center_x.push_back(center.x());
    center_y.push_back(center.y());
    center_z.push_back(center.z());
    half_x.push_back(half.x());
    half_y.push_back(half.y());
    half_z.push_back(half.z());
  }
}

void MarkChunksInFrustum(const VertexChunks& chunks, const FrameView& view,
                         const MeshVisibilityOptions& options, std::vector<uint8_t>* keep) {
  const Eigen::Matrix3f rotation = view.cam_from_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f translation = view.cam_from_world.translation.cast<float>();
  const PinholeCamera& camera = view.camera;
  const float fx = camera.fx, fy = camera.fy, cx = camera.cx, cy = camera.cy;
  const float u_min = options.border_px, v_min = options.border_px;
  const float u_max = camera.width - options.border_px, v_max = camera.height - options.border_px;
  const float min_depth = std::max(options.min_depth_m, 1e-6);
  // In the camera frame the planes are z > min_depth, z < max_depth, fx x + (cx - u) z >= 0 for
  // u = u_min (and <= 0 for u_max), same in y. A plane a . p_cam + b is a . R p_world + (a . t + b)
  // in the world, and over a box its largest value is the value at the centre plus
  // |R^T a| . half extent. A chunk is dropped when that largest value is negative for one plane.
  // The test runs for all chunks at once (a loop over the centre and extent arrays that the
  // compiler vectorises), with a margin that keeps rounding from dropping a chunk on the boundary:
  // culling only saves work, the per-vertex test decides.
  struct Plane {
    float nx, ny, nz, d;
  };
  auto plane = [&](const Eigen::Vector3f& a_cam, float b) {
    const Eigen::Vector3f n = rotation.transpose() * a_cam;
    return Plane{n.x(), n.y(), n.z(), a_cam.dot(translation) + b};
  };
  // Each plane is oriented so that inside means >= 0; the far plane only with a depth limit.
  const Plane planes[6] = {
      plane({0, 0, 1}, -min_depth),      plane({fx, 0, cx - u_min}, 0),
      plane({-fx, 0, -(cx - u_max)}, 0), plane({0, fy, cy - v_min}, 0),
      plane({0, -fy, -(cy - v_max)}, 0), plane({0, 0, -1}, static_cast<float>(options.max_depth_m)),
  };
  const int num_planes = options.max_depth_m > 0 ? 6 : 5;
  const size_t num_chunks = chunks.num_chunks();
  keep->assign(num_chunks, 1);
  const float* __restrict bx = chunks.center_x.data();
  const float* __restrict by = chunks.center_y.data();
  const float* __restrict bz = chunks.center_z.data();
  const float* __restrict hx = chunks.half_x.data();
  const float* __restrict hy = chunks.half_y.data();
  const float* __restrict hz = chunks.half_z.data();
  uint8_t* __restrict kept = keep->data();
  for (int p = 0; p < num_planes; ++p) {
    const Plane& pl = planes[p];
    const float ax = std::abs(pl.nx), ay = std::abs(pl.ny), az = std::abs(pl.nz);
    for (size_t c = 0; c < num_chunks; ++c) {
      const float at_center = pl.nx * bx[c] + pl.ny * by[c] + pl.nz * bz[c] + pl.d;
      const float reach = ax * hx[c] + ay * hy[c] + az * hz[c];
      const float margin = 1e-4f * (std::abs(at_center) + reach) + 1e-6f;
      kept[c] &= static_cast<uint8_t>(at_center + reach + margin >= 0);
    }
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
  // The fields every ray of the frame shares (origin, tnear, time, mask, id, flags) are written
  // once; rtcOccluded16 writes only tfar back, so each ray then fills just its direction and end.
  // Lanes left over from the previous packet stay well-formed rays, which matters: Debian's Embree
  // checks every lane of a packet (its AVX2 kernels assert ray.valid()), whatever the valid mask.
  alignas(64) RTCRay16 packet;
  alignas(64) int valid[16];
  for (int k = 0; k < 16; ++k) {
    SetRayLane(&packet, k, center, Eigen::Vector3f::UnitZ(), 0.0f);
    valid[k] = 0;
  }
  thread_local RayStaging staging;
  staging.count = 0;
  uint64_t rays = 0;

  // Casts `lanes` staged rays (at most 16) from `offset` on as one packet and marks the unoccluded.
  auto cast_packet = [&](size_t lanes, size_t offset) {
    std::memcpy(packet.dir_x, staging.dir_x + offset, lanes * sizeof(float));
    std::memcpy(packet.dir_y, staging.dir_y + offset, lanes * sizeof(float));
    std::memcpy(packet.dir_z, staging.dir_z + offset, lanes * sizeof(float));
    std::memcpy(packet.tfar, staging.t_end + offset, lanes * sizeof(float));
    for (size_t k = 0; k < 16; ++k) valid[k] = k < lanes ? -1 : 0;
    scene.Occluded16(valid, &packet);
    for (size_t k = 0; k < lanes; ++k) {
      if (packet.tfar[k] >= 0) mark(staging.vertex[offset + k]);
    }
    rays += lanes;
  };

  thread_local std::vector<uint8_t> keep;
  MarkChunksInFrustum(chunks, view, options, &keep);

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
  for (size_t chunk = 0; chunk < chunks.num_chunks(); ++chunk) {
    if (!keep[chunk]) continue;
    const size_t begin = chunk * kChunk;
    const size_t n = std::min(chunks.size(), begin + kChunk) - begin;
    const float* __restrict xs = chunks.x.data() + begin;
    const float* __restrict ys = chunks.y.data() + begin;
    const float* __restrict zs = chunks.z.data() + begin;
    int32_t any_near = 0;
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
      const int32_t near = static_cast<int32_t>(distance <= tolerance);
      kind[i] = inside * (1 + near);
      any_near |= inside & near;
    }
    if (any_near) {
      for (size_t i = 0; i < n; ++i) {
        if (kind[i] == 2) mark(chunks.order[begin + i]);
      }
    }
    // Survivors staged in order (no branches), then cast 16 at a time; fewer than 16 wait for the
    // next chunk.
    StageSelected(kind, dir_x, dir_y, dir_z, t_end, chunks.order.data() + begin, n, &staging);
    size_t offset = 0;
    for (; offset + 16 <= staging.count; offset += 16) cast_packet(16, offset);
    const size_t left = staging.count - offset;
    if (offset > 0 && left > 0) {
      std::memmove(staging.dir_x, staging.dir_x + offset, left * sizeof(float));
      std::memmove(staging.dir_y, staging.dir_y + offset, left * sizeof(float));
      std::memmove(staging.dir_z, staging.dir_z + offset, left * sizeof(float));
      std::memmove(staging.t_end, staging.t_end + offset, left * sizeof(float));
      std::memmove(staging.vertex, staging.vertex + offset, left * sizeof(uint32_t));
    }
    staging.count = left;
  }
  if (staging.count > 0) cast_packet(staging.count, 0);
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
