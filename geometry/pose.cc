#include "geometry/pose.h"

#include <algorithm>
#include <cmath>

namespace xvc {

Rigid3d RigidFromAxisAngle(const Eigen::Vector3d& axis_angle_rad,
                           const Eigen::Vector3d& translation) {
  const double angle = axis_angle_rad.norm();
  if (angle < 1e-15) return Rigid3d(Eigen::Quaterniond::Identity(), translation);
  return Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(angle, axis_angle_rad / angle)), translation);
}

Eigen::Vector3d AxisAngleFromRotation(const Eigen::Quaterniond& rotation) {
  Eigen::AngleAxisd aa(rotation.normalized());
  double angle = aa.angle();
  Eigen::Vector3d axis = aa.axis();
  if (angle > M_PI) {
    angle = 2 * M_PI - angle;
    axis = -axis;
  }
  return axis * angle;
}

Rigid3d InterpolatePose(const Rigid3d& cam_from_world_a, const Rigid3d& cam_from_world_b,
                        double alpha) {
  const Eigen::Quaterniond rotation =
      cam_from_world_a.rotation.slerp(alpha, cam_from_world_b.rotation);
  const Eigen::Vector3d center = (1 - alpha) * CameraCenterInWorld(cam_from_world_a) +
                                 alpha * CameraCenterInWorld(cam_from_world_b);
  return Rigid3d(rotation, -(rotation * center));
}

Rigid3d LookAt(const Eigen::Vector3d& center_in_world, const Eigen::Vector3d& target_in_world,
               const Eigen::Vector3d& up_in_world) {
  const Eigen::Vector3d z = (target_in_world - center_in_world).normalized();
  Eigen::Vector3d x = z.cross(up_in_world);  // camera x right, y = z × x down
  if (x.norm() < 1e-9) x = z.unitOrthogonal();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d world_from_cam_rotation;
  world_from_cam_rotation << x, y, z;
  const Eigen::Quaterniond cam_from_world_rotation(world_from_cam_rotation.transpose());
  return Rigid3d(cam_from_world_rotation, -(cam_from_world_rotation * center_in_world));
}

double ViewingAngleDeg(const Rigid3d& cam1_from_world, const Rigid3d& cam2_from_world) {
  const double c = std::clamp(
      OpticalAxisInWorld(cam1_from_world).dot(OpticalAxisInWorld(cam2_from_world)), -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

}  // namespace xvc
