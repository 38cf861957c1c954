#pragma once
// COLMAP sparse models, text and binary (datasets.md §2.2, §2.3; MegaDepth ships text models in
// MegaDepth_v1_SfM/<scene>/sparse/manhattan/<k>/).
//
// Poses are cam_from_world (x_cam = R x_world + t, Hamilton quaternion w first). Readers throw
// DataError with the file and the line (text) or byte offset (binary): a truncated file, counts
// that disagree with the file size, an unknown camera model or a parameter count that does not
// match it, a quaternion of norm 0 or a non-finite value, an image whose camera is missing, an
// observation of a 3D point id the model does not have.

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "geometry/camera_models.h"
#include "geometry/pose.h"

namespace xvc {

struct ColmapCamera {
  uint32_t camera_id = 0;
  CameraIntrinsics intrinsics;
};

struct ColmapImage {
  uint32_t image_id = 0;
  Rigid3d cam_from_world;
  uint32_t camera_id = 0;
  std::string name;                       // path relative to the image folder
  std::vector<Eigen::Vector2d> points2d;  // pixels
  std::vector<int64_t> point3d_ids;       // -1 = none
};

struct ColmapPoint3D {
  uint64_t point3d_id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  Eigen::Matrix<uint8_t, 3, 1> rgb = Eigen::Matrix<uint8_t, 3, 1>::Zero();
  double error = 0;
  std::vector<std::pair<uint32_t, uint32_t>> track;  // (image id, point2d index)
};

struct ColmapModel {
  std::map<uint32_t, ColmapCamera> cameras;
  std::map<uint32_t, ColmapImage> images;
  std::map<uint64_t, ColmapPoint3D> points;
};

// Reads `dir`/{cameras,images,points3D}.bin when cameras.bin exists, else the .txt files.
ColmapModel ReadColmapModel(const std::string& dir);
// Whether `dir` holds a model (cameras.bin or cameras.txt).
bool HasColmapModel(const std::string& dir);
// The names of the sub-folders of `dir` that hold a model (COLMAP's sub-models 0, 1, ...), in
// numeric order when they are numbers; none when `dir` is not a folder.
std::vector<std::string> ColmapModelSubfolders(const std::string& dir);
ColmapModel ReadColmapText(const std::string& dir);
ColmapModel ReadColmapBinary(const std::string& dir);
// Writers (atomic files); text uses COLMAP's headers and precision.
void WriteColmapText(const std::string& dir, const ColmapModel& model);
void WriteColmapBinary(const std::string& dir, const ColmapModel& model);

// Largest accepted magnitude of a scene coordinate (points, camera translations), in the model's
// units: beyond it a value is taken for corruption (1e39 does not even fit a float, which the
// visibility indexes use).
inline constexpr double kMaxSceneCoordinate = 1e7;

// Checks cross-references (cameras of images, 3D point ids of observations) and coordinate
// magnitudes (kMaxSceneCoordinate); throws DataError naming `dir`.
void ValidateColmapModel(const ColmapModel& model, const std::string& dir);

}  // namespace xvc
