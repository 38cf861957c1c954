#include "geometry/model_check.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace xvc {

namespace {

// Distances between the camera centres of at most 400 images, evenly spaced in id order.
std::vector<double> CameraSpacings(const ColmapModel& model) {
  std::vector<Eigen::Vector3d> centres_world;
  const size_t stride = (model.images.size() + 399) / 400;
  size_t index = 0;
  for (const auto& [id, image] : model.images)
    if (index++ % stride == 0) centres_world.push_back(CameraCenterInWorld(image.cam_from_world));
  std::vector<double> spacings;
  for (size_t i = 0; i < centres_world.size(); ++i)
    for (size_t j = i + 1; j < centres_world.size(); ++j)
      spacings.push_back((centres_world[i] - centres_world[j]).norm());
  return spacings;
}

}  // namespace

double PointDepthShareOfCameraExtent(const ColmapModel& model) {
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  if (model.images.size() < 2 || model.points.empty()) return kNaN;
  const std::vector<double> spacings = CameraSpacings(model);
  if (spacings.empty()) return kNaN;
  const double extent = *std::max_element(spacings.begin(), spacings.end());
  if (!(extent > 0)) return kNaN;
  std::vector<double> depths;
  for (const auto& [id, point] : model.points) {
    for (const auto& [image_id, point2d_index] : point.track) {
      const auto image = model.images.find(image_id);
      if (image == model.images.end()) continue;
      depths.push_back(std::abs((image->second.cam_from_world * point.xyz).z()));
      break;
    }
  }
  if (depths.empty()) return kNaN;
  const size_t middle = depths.size() / 2;
  std::nth_element(depths.begin(), depths.begin() + middle, depths.end());
  return depths[middle] / extent;
}

double CollapsedPointShare(const ColmapModel& model, double max_depth_share) {
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  if (model.images.size() < 2 || model.points.empty()) return kNaN;
  std::vector<double> spacings = CameraSpacings(model);
  if (spacings.empty()) return kNaN;
  const size_t middle = spacings.size() / 2;
  std::nth_element(spacings.begin(), spacings.begin() + middle, spacings.end());
  const double spacing = spacings[middle];
  if (!(spacing > 0)) return kNaN;

  const double max_depth = max_depth_share * spacing;
  size_t collapsed = 0;
  for (const auto& [id, point] : model.points) {
    for (const auto& [image_id, point2d_index] : point.track) {
      const auto image = model.images.find(image_id);
      if (image == model.images.end()) continue;
      if ((image->second.cam_from_world * point.xyz).z() < max_depth) {
        ++collapsed;
        break;
      }
    }
  }
  return static_cast<double>(collapsed) / static_cast<double>(model.points.size());
}

}  // namespace xvc
