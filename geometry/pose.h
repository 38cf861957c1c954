#pragma once
// Rigid transforms with their frames in their names (COLMAP's rigid3.h convention).
//
// A Rigid3d named `b_from_a` maps a point expressed in frame a into frame b: p_b = R * p_a + t.
// Every dataset xvc reads stores world->camera poses (`cam_from_world`): ARKitScenes' traj,
// COLMAP's images.txt and kapture's trajectories.txt. Cameras use the OpenCV axes: x right, y down,
// z forward.

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace xvc {

struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();  // unit quaternion
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Rigid3d() = default;
  Rigid3d(const Eigen::Quaterniond& rotation_in, const Eigen::Vector3d& translation_in)
      : rotation(rotation_in.normalized()), translation(translation_in) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& point) const {
    return rotation * point + translation;
  }
  // (c_from_b * b_from_a) = c_from_a.
  Rigid3d operator*(const Rigid3d& b_from_a) const {
    return Rigid3d(rotation * b_from_a.rotation, rotation * b_from_a.translation + translation);
  }
  Rigid3d Inverse() const {
    const Eigen::Quaterniond inv = rotation.conjugate();
    return Rigid3d(inv, -(inv * translation));
  }
  Eigen::Matrix3d RotationMatrix() const { return rotation.toRotationMatrix(); }
};

// Builds a pose from a Rodrigues (axis-angle) vector in radians and a translation, the ARKitScenes
// traj form.
Rigid3d RigidFromAxisAngle(const Eigen::Vector3d& axis_angle_rad,
                           const Eigen::Vector3d& translation);

// The Rodrigues vector of a rotation (norm in [0, pi]).
Eigen::Vector3d AxisAngleFromRotation(const Eigen::Quaterniond& rotation);

// The camera centre in world coordinates: -R^T t.
inline Eigen::Vector3d CameraCenterInWorld(const Rigid3d& cam_from_world) {
  return cam_from_world.Inverse().translation;
}

// The optical axis (camera +z) in world coordinates, unit length.
inline Eigen::Vector3d OpticalAxisInWorld(const Rigid3d& cam_from_world) {
  return cam_from_world.rotation.conjugate() * Eigen::Vector3d::UnitZ();
}

// Interpolates between two poses: spherical for the rotation (shortest arc), linear for the camera
// centre. `alpha` = 0 gives `a`, 1 gives `b`.
Rigid3d InterpolatePose(const Rigid3d& cam_from_world_a, const Rigid3d& cam_from_world_b,
                        double alpha);

// A camera at `center_in_world` looking at `target_in_world`, with image "up" (-y) as close as
// possible to `up_in_world`.
Rigid3d LookAt(const Eigen::Vector3d& center_in_world, const Eigen::Vector3d& target_in_world,
               const Eigen::Vector3d& up_in_world);

// Angle in degrees between the optical axes of two cameras (the viewpoint angle of CroCo v2
// Sec. 3.1).
double ViewingAngleDeg(const Rigid3d& cam1_from_world, const Rigid3d& cam2_from_world);

}  // namespace xvc
