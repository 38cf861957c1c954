#include "geometry/ball_visibility.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>

#include "geometry/embree_scene.h"

namespace xvc {

std::string BallVisibilityOptions::Check() const {
  if (!(radius_m >= 0))
    return "radius_m must be >= 0 (0 = relative), got " + std::to_string(radius_m);
  if (radius_m == 0 && !(radius_nn > 0))
    return "radius_nn must be > 0 when radius_m is 0, got " + std::to_string(radius_nn);
  if (!(margin_radii >= 0)) return "margin_radii must be >= 0, got " + std::to_string(margin_radii);
  if (!(min_depth >= 0)) return "min_depth must be >= 0, got " + std::to_string(min_depth);
  if (!(border_px >= 0)) return "border_px must be >= 0, got " + std::to_string(border_px);
  if (num_threads < 0) return "num_threads must be >= 0, got " + std::to_string(num_threads);
  if (!(max_distance >= 0))
    return "max_distance must be >= 0 (0 = no limit), got " + std::to_string(max_distance);
  return "";
}

double MedianNearestNeighbourDistance(const std::vector<Eigen::Vector3f>& points) {
  if (points.size() < 2) return 0.0;
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->reserve(points.size());
  for (const auto& p : points) cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  pcl::KdTreeFLANN<pcl::PointXYZ> tree;
  tree.setInputCloud(cloud);
  std::vector<float> distances(points.size());
  tbb::parallel_for(size_t(0), points.size(), [&](size_t i) {
    std::vector<int> indices(2);
    std::vector<float> squared(2);
    // The nearest neighbour of a point in its own cloud is itself: take the second.
    tree.nearestKSearch(cloud->points[i], 2, indices, squared);
    distances[i] = squared.size() > 1 ? std::sqrt(squared[1]) : 0.0f;
  });
  std::nth_element(distances.begin(), distances.begin() + distances.size() / 2, distances.end());
  return distances[distances.size() / 2];
}

double BallRadius(const std::vector<Eigen::Vector3f>& points,
                  const BallVisibilityOptions& options) {
  return options.radius_m > 0 ? options.radius_m
                              : options.radius_nn * MedianNearestNeighbourDistance(points);
}

BallScene::BallScene(const std::vector<Eigen::Vector3f>& points, double radius) : radius_(radius) {
  RTCDevice device = EmbreeDevice();
  scene_ = rtcNewScene(device);
  rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_ROBUST);
  RTCGeometry geometry = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_SPHERE_POINT);
  auto* buffer = static_cast<float*>(rtcSetNewGeometryBuffer(
      geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT4, 4 * sizeof(float), points.size()));
  ThrowIfEmbreeError("BallScene buffer");
  for (size_t i = 0; i < points.size(); ++i) {
    buffer[4 * i + 0] = points[i].x();
    buffer[4 * i + 1] = points[i].y();
    buffer[4 * i + 2] = points[i].z();
    buffer[4 * i + 3] = static_cast<float>(radius);
  }
  rtcCommitGeometry(geometry);
  rtcAttachGeometry(scene_, geometry);
  rtcReleaseGeometry(geometry);
  rtcCommitScene(scene_);
  ThrowIfEmbreeError("BallScene commit");
}

BallScene::~BallScene() {
  if (scene_) rtcReleaseScene(scene_);
}

std::vector<std::vector<uint32_t>> VisiblePointsPerView(const BallScene& balls,
                                                        const std::vector<Eigen::Vector3f>& points,
                                                        const std::vector<CameraView>& views,
                                                        const BallVisibilityOptions& options,
                                                        const std::function<void()>& on_view_done) {
  std::vector<std::vector<uint32_t>> result(views.size());
  const float radius = static_cast<float>(balls.radius());
  pcl::KdTreeFLANN<pcl::PointXYZ> tree(/*sorted=*/false);
  if (options.max_distance > 0 && !points.empty()) {
    pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
    cloud->reserve(points.size());
    for (const auto& p : points) cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
    tree.setInputCloud(cloud);
  }
  const int threads =
      options.num_threads > 0 ? options.num_threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(threads);
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<size_t>(0, views.size(), 1), [&](const tbb::blocked_range<size_t>& r) {
          for (size_t v = r.begin(); v != r.end(); ++v) {
            const CameraView& view = views[v];
            const Eigen::Matrix3d rotation = view.cam_from_world.RotationMatrix();
            const Eigen::Vector3d translation = view.cam_from_world.translation;
            const Eigen::Vector3f center = CameraCenterInWorld(view.cam_from_world).cast<float>();
            const double border = options.border_px;
            const double max_radius = view.camera.MaxNormalizedRadius();
            std::vector<uint32_t>& visible = result[v];
            alignas(64) RTCRay16 packet;
            alignas(64) int valid[16];
            uint32_t lane_point[16];
            int lanes = 0;
            auto flush = [&] {
              // Unused lanes get a well-formed ray too: Debian's Embree checks every lane of a
              // packet (its AVX2 kernels assert ray.valid()), whatever the valid mask says.
              for (int k = lanes; k < 16; ++k) {
                valid[k] = 0;
                SetRayLane(&packet, k, center, Eigen::Vector3f::UnitZ(), 0.0f);
              }
              RTCIntersectContext context;
              rtcInitIntersectContext(&context);
              rtcOccluded16(valid, balls.handle(), &context, &packet);
              for (int k = 0; k < lanes; ++k)
                if (packet.tfar[k] >= 0) visible.push_back(lane_point[k]);
              lanes = 0;
            };
            std::vector<int> nearby;
            if (options.max_distance > 0 && !points.empty()) {
              std::vector<float> squared;
              tree.radiusSearch(pcl::PointXYZ(center.x(), center.y(), center.z()),
                                options.max_distance, nearby, squared);
              std::sort(nearby.begin(), nearby.end());
            }
            const size_t count = options.max_distance > 0 ? nearby.size() : points.size();
            for (size_t k = 0; k < count; ++k) {
              const uint32_t i = options.max_distance > 0 ? static_cast<uint32_t>(nearby[k])
                                                          : static_cast<uint32_t>(k);
              const Eigen::Vector3d p_cam = rotation * points[i].cast<double>() + translation;
              if (!(p_cam.z() > options.min_depth)) continue;
              const auto pixel = view.camera.Project(p_cam, max_radius);
              if (!pixel || pixel->x() < border || pixel->y() < border ||
                  pixel->x() >= view.camera.width - border ||
                  pixel->y() >= view.camera.height - border)
                continue;
              const Eigen::Vector3f direction = points[i] - center;
              const float distance = direction.norm();
              // The segment ends where the ray enters the point's own ball (a hair before, for
              // robustness).
              const float stop =
                  distance - radius * (1.001f + static_cast<float>(options.margin_radii));
              if (stop <= 0) {  // the camera is inside the point's ball
                visible.push_back(i);
                continue;
              }
              SetRayLane(&packet, lanes, center, direction, stop / distance);
              valid[lanes] = -1;
              lane_point[lanes] = i;
              if (++lanes == 16) flush();
            }
            if (lanes > 0) flush();
            std::sort(visible.begin(), visible.end());
            if (on_view_done) on_view_done();
          }
        });
  });
  ThrowIfEmbreeError("VisiblePointsPerView");
  return result;
}

}  // namespace xvc
