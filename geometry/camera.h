#pragma once
// Pinhole intrinsics (ARKitScenes' .pincam; COLMAP's PINHOLE).
//
// Pixel convention (COLMAP's): the upper-left image corner is (0, 0), so the centre of the
// upper-left pixel is (0.5, 0.5), and a point in the camera frame projects to u = fx * x / z + cx,
// v = fy * y / z + cy.

#include <Eigen/Core>
#include <optional>

namespace xvc {

struct PinholeCamera {
  int width = 0;                          // pixels
  int height = 0;                         // pixels
  double fx = 0, fy = 0, cx = 0, cy = 0;  // pixels

  // Projects a point in the camera frame. Returns nothing behind the camera (z <= min_depth).
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& point_in_cam,
                                         double min_depth = 1e-6) const {
    if (!(point_in_cam.z() > min_depth)) return std::nullopt;
    return Eigen::Vector2d(fx * point_in_cam.x() / point_in_cam.z() + cx,
                           fy * point_in_cam.y() / point_in_cam.z() + cy);
  }
  // True when the pixel position lies inside the image, with `border_px` pixels kept free at each
  // edge.
  bool Contains(const Eigen::Vector2d& pixel, double border_px = 0) const {
    return pixel.x() >= border_px && pixel.y() >= border_px && pixel.x() < width - border_px &&
           pixel.y() < height - border_px;
  }
  // The ray direction (not normalised, z = 1) in the camera frame through a pixel position.
  Eigen::Vector3d RayInCam(const Eigen::Vector2d& pixel) const {
    return Eigen::Vector3d((pixel.x() - cx) / fx, (pixel.y() - cy) / fy, 1.0);
  }
};

}  // namespace xvc
