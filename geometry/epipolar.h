#pragma once
// Epipolar geometry of two posed cameras.

#include <Eigen/Core>

#include "geometry/pose.h"

namespace xvc {

// The fundamental matrix F of two posed pinhole cameras (fx, fy, cx, cy each, pixels with the
// upper-left image corner at (0, 0)): x2^T F x1 = 0 for homogeneous pixels x1, x2 of one point;
// F = K2^-T [t]x R K1^-1 with (R, t) = cam2_from_cam1. Lens distortion is not modelled (a
// distorted camera's pinhole part gives lines off by its distortion); zero when the camera
// centres coincide.
Eigen::Matrix3d FundamentalFromPoses(const Eigen::Vector4d& pinhole1,
                                     const Rigid3d& cam1_from_world,
                                     const Eigen::Vector4d& pinhole2,
                                     const Rigid3d& cam2_from_world);

// Distance in pixels of x2 from the epipolar line F x1 (infinity where the line is undefined).
double EpipolarDistancePx(const Eigen::Matrix3d& fundamental, const Eigen::Vector2d& pixel1,
                          const Eigen::Vector2d& pixel2);

}  // namespace xvc
