#include "geometry/epipolar.h"

#include <cmath>
#include <limits>

namespace xvc {

Eigen::Matrix3d FundamentalFromPoses(const Eigen::Vector4d& pinhole1,
                                     const Rigid3d& cam1_from_world,
                                     const Eigen::Vector4d& pinhole2,
                                     const Rigid3d& cam2_from_world) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Vector3d& t = cam2_from_cam1.translation;
  Eigen::Matrix3d cross;
  cross << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  const Eigen::Matrix3d essential = cross * cam2_from_cam1.RotationMatrix();
  auto inverse_k = [](const Eigen::Vector4d& k) {
    Eigen::Matrix3d m;
    m << 1 / k[0], 0, -k[2] / k[0], 0, 1 / k[1], -k[3] / k[1], 0, 0, 1;
    return m;
  };
  return inverse_k(pinhole2).transpose() * essential * inverse_k(pinhole1);
}

double EpipolarDistancePx(const Eigen::Matrix3d& fundamental, const Eigen::Vector2d& pixel1,
                          const Eigen::Vector2d& pixel2) {
  const Eigen::Vector3d line = fundamental * pixel1.homogeneous();
  const double norm = std::hypot(line.x(), line.y());
  if (!(norm > 0)) return std::numeric_limits<double>::infinity();
  return std::abs(line.dot(pixel2.homogeneous())) / norm;
}

}  // namespace xvc
