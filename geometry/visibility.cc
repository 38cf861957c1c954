#include "geometry/visibility.h"

#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <atomic>
#include <cmath>
#include <limits>
#include <memory>

namespace xvc {
namespace {

std::atomic<uint64_t> g_rays_cast{0};

}  // namespace

std::string MeshVisibilityOptions::Check() const {
  if (!(tolerance_abs_m >= 0)) return "tolerance_abs_m must be >= 0, got " + std::to_string(tolerance_abs_m);
  if (!(tolerance_rel >= 0 && tolerance_rel < 0.5))
    return "tolerance_rel must be in [0, 0.5), got " + std::to_string(tolerance_rel);
  if (!(min_depth_m >= 0)) return "min_depth_m must be >= 0, got " + std::to_string(min_depth_m);
  if (!(max_depth_m >= 0)) return "max_depth_m must be >= 0 (0 = no limit), got " + std::to_string(max_depth_m);
  if (max_depth_m > 0 && max_depth_m <= min_depth_m)
    return "max_depth_m must exceed min_depth_m, got " + std::to_string(max_depth_m);
  if (!(border_px >= 0)) return "border_px must be >= 0, got " + std::to_string(border_px);
  if (num_threads < 0) return "num_threads must be >= 0, got " + std::to_string(num_threads);
  return "";
}

std::vector<uint32_t> VisibleVertices(const EmbreeScene& scene,
                                      const std::vector<Eigen::Vector3f>& vertices_in_world,
                                      const FrameView& view, const MeshVisibilityOptions& options) {
  const Eigen::Matrix3f rotation = view.cam_from_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f translation = view.cam_from_world.translation.cast<float>();
  const Eigen::Vector3f center = CameraCenterInWorld(view.cam_from_world).cast<float>();
  const PinholeCamera& camera = view.camera;
  const float fx = camera.fx, fy = camera.fy, cx = camera.cx, cy = camera.cy;
  const float u_min = options.border_px, v_min = options.border_px;
  const float u_max = camera.width - options.border_px, v_max = camera.height - options.border_px;
  const float min_depth = std::max(options.min_depth_m, 1e-6);
  const float max_depth = options.max_depth_m > 0 ? options.max_depth_m : std::numeric_limits<float>::infinity();
  const float tol_abs = options.tolerance_abs_m, tol_rel = options.tolerance_rel;

  std::vector<uint32_t> visible;
  alignas(64) RTCRay16 packet;
  alignas(64) int valid[16];
  uint32_t lane_vertex[16];
  int lanes = 0;
  uint64_t rays = 0;

  auto flush = [&]() {
    for (int k = lanes; k < 16; ++k) valid[k] = 0;
    scene.Occluded16(valid, &packet);
    for (int k = 0; k < lanes; ++k) {
      if (packet.tfar[k] >= 0) visible.push_back(lane_vertex[k]);
    }
    rays += lanes;
    lanes = 0;
  };

  const size_t n = vertices_in_world.size();
  for (size_t index = 0; index < n; ++index) {
    const Eigen::Vector3f& p_world = vertices_in_world[index];
    const Eigen::Vector3f p_cam = rotation * p_world + translation;
    if (!(p_cam.z() > min_depth) || p_cam.z() > max_depth) continue;
    const float inv_z = 1.0f / p_cam.z();
    const float u = fx * p_cam.x() * inv_z + cx;
    const float v = fy * p_cam.y() * inv_z + cy;
    if (!(u >= u_min && u < u_max && v >= v_min && v < v_max)) continue;
    const Eigen::Vector3f direction = p_world - center;
    const float distance = direction.norm();
    const float tolerance = std::max(tol_abs, tol_rel * distance);
    if (distance <= tolerance) {  // nothing can lie between: visible
      if (lanes > 0) flush();
      visible.push_back(static_cast<uint32_t>(index));
      continue;
    }
    packet.org_x[lanes] = center.x();
    packet.org_y[lanes] = center.y();
    packet.org_z[lanes] = center.z();
    packet.dir_x[lanes] = direction.x();
    packet.dir_y[lanes] = direction.y();
    packet.dir_z[lanes] = direction.z();
    packet.tnear[lanes] = 0.0f;
    packet.tfar[lanes] = 1.0f - tolerance / distance;  // direction is unnormalised: t = 1 at the vertex
    packet.time[lanes] = 0.0f;
    packet.mask[lanes] = 0xFFFFFFFFu;
    packet.id[lanes] = lanes;
    packet.flags[lanes] = 0;
    valid[lanes] = -1;
    lane_vertex[lanes] = static_cast<uint32_t>(index);
    if (++lanes == 16) flush();
  }
  if (lanes > 0) flush();
  g_rays_cast.fetch_add(rays, std::memory_order_relaxed);
  // Lanes are flushed in index order and the direct pushes flush first, so `visible` is sorted.
  return visible;
}

std::vector<std::vector<uint32_t>> VisibleVerticesPerFrame(
    const EmbreeScene& scene, const std::vector<Eigen::Vector3f>& vertices_in_world,
    const std::vector<FrameView>& views, const MeshVisibilityOptions& options,
    const std::function<void()>& on_frame_done) {
  std::vector<std::vector<uint32_t>> result(views.size());
  const int threads = options.num_threads > 0 ? options.num_threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(threads);
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<size_t>(0, views.size(), 1), [&](const tbb::blocked_range<size_t>& r) {
      for (size_t i = r.begin(); i != r.end(); ++i) {
        result[i] = VisibleVertices(scene, vertices_in_world, views[i], options);
        if (on_frame_done) on_frame_done();
      }
    });
  });
  ThrowIfEmbreeError("VisibleVerticesPerFrame");
  return result;
}

uint64_t VisibilityRaysCast() { return g_rays_cast.load(); }

}  // namespace xvc
