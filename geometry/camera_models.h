#pragma once
// COLMAP's camera models (src/colmap/sensor/models.h; datasets.md §2.2): names, ids, parameter
// counts, and the projection of a point in the camera frame to pixels including distortion.
// Parameters are in COLMAP's order. Pixel convention: the upper-left image corner is (0, 0).

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace xvc {

struct CameraModelInfo {
  int id;
  const char* name;
  int num_params;
};

// Every model COLMAP 3.8 defines (ids 0..10). Nothing for unknown names or ids.
const CameraModelInfo* FindCameraModel(const std::string& name);
const CameraModelInfo* FindCameraModel(int id);
const std::vector<CameraModelInfo>& AllCameraModels();

struct CameraIntrinsics {
  std::string model = "PINHOLE";
  int width = 0, height = 0;
  std::vector<double> params;

  // Empty when the parameter count matches the model and focal lengths are positive, else the
  // problem.
  std::string Check() const;
  // Pixel of a point in the camera frame (OpenCV axes), with distortion; nothing behind the camera
  // or beyond MaxNormalizedRadius() (where the distortion folds points back into the image).
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& point_in_cam) const;
  // The same with the radius bound computed once by the caller (loops over many points).
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& point_in_cam,
                                         double max_normalized_radius) const;
  // The largest radius sqrt(x^2 + y^2) of normalised coordinates up to which the distorted radius
  // keeps growing (infinity for a pinhole, or when it grows up to 89.95 degrees off-axis): beyond
  // it a polynomial distortion folds points back (SIMPLE_RADIAL k = -0.1 stops at 61 degrees).
  // Found by stepping the off-axis angle by 0.025 degrees along three directions.
  double MaxNormalizedRadius() const;
  // Adds the model's distortion to normalised coordinates (x/z, y/z).
  Eigen::Vector2d Distort(const Eigen::Vector2d& normalized) const;
  // The focal lengths and principal point (fx, fy, cx, cy) whatever the model.
  Eigen::Vector4d PinholePart() const;
};

}  // namespace xvc
