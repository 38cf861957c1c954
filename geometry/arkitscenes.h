#pragma once
// ARKitScenes raw layout (shared/reference/datasets.md §1): one folder per video,
//   <video_id>/lowres_wide.traj                 world->camera poses, "ts rx ry rz tx ty tz"
//   (axis-angle, m) <video_id>/<video_id>_3dod_mesh.ply         the scene mesh, same world frame as
//   the traj (Z up) <video_id>/<asset>/<video_id>_<ts>.png      frames, ts in seconds with 3
//   decimals <video_id>/<asset>_intrinsics/<video_id>_<ts>.pincam   "w h fx fy cx cy"; name may
//   differ by +-0.001 s
// with <asset> one of vga_wide (640x480), lowres_wide (256x192), ultrawide, wide.

#include <optional>
#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/pose.h"

namespace xvc {

struct TrajRow {
  double timestamp_s = 0;
  Rigid3d cam_from_world;
};

// Parses a lowres_wide.traj file; rows come back sorted by time. Throws DataError naming the file
// and line for a wrong column count, a non-number, a NaN or infinite value, an axis-angle norm
// above 2*pi (not a rotation vector as cv2.Rodrigues writes them), or a repeated timestamp.
std::vector<TrajRow> ReadTraj(const std::string& path);
// One traj line as ARKitScenes writes it.
std::string FormatTrajRow(const TrajRow& row);
TrajRow ParseTrajLine(const std::string& line, const std::string& path, int line_number);

// Parses a .pincam file: exactly six numbers "width height fx fy cx cy". Throws DataError.
PinholeCamera ReadPincam(const std::string& path);
std::string FormatPincam(const PinholeCamera& camera);

// "<video_id>_<ts with 3 decimals>" (without extension).
std::string ArkitFrameStem(const std::string& video_id, double timestamp_s);
// The timestamp of a frame file name "<video_id>_<ts>.png"; nothing when the name does not match.
std::optional<double> ParseArkitFrameTimestamp(const std::string& file_name,
                                               const std::string& video_id);

// The pose at `timestamp_s`, interpolated between the bracketing rows (slerp / linear on the
// centre, as dust3r does). Nothing when the time lies outside the trajectory by more than
// `max_extrapolation_s`, or when the bracketing rows are more than `max_gap_s` apart (tracking
// lost).
std::optional<Rigid3d> InterpolateTraj(const std::vector<TrajRow>& rows, double timestamp_s,
                                       double max_gap_s, double max_extrapolation_s);

enum class FrameSubsampling { kNone, kStride, kMotion };
std::string ToString(FrameSubsampling value);
std::optional<FrameSubsampling> FrameSubsamplingFromString(const std::string& text);

struct ArkitScenesOptions {
  std::string frames_asset = "vga_wide";  // vga_wide | lowres_wide | ultrawide | wide
  // Real videos have thousands of frames; CroCo v2 used ~270 per scene (450k frames / 1,667
  // scenes). The default keeps a frame once the camera has moved 10 cm or turned 10 degrees since
  // the last kept frame.
  FrameSubsampling subsampling = FrameSubsampling::kMotion;
  int stride = 10;                  // kStride: every stride-th frame with a pose
  double min_translation_m = 0.10;  // kMotion thresholds
  double min_rotation_deg = 10.0;
  double max_pose_gap_s = 0.25;  // bracketing traj rows farther apart than this: frame has no pose
  double max_extrapolation_s = 0.02;  // frames this far outside the traj still get the end pose
  bool check_images = true;           // verify every kept frame's PNG structure and size

  std::string Check() const;
};

struct ArkitFrame {
  std::string image_path;  // relative to the scene folder, e.g. "vga_wide/41000001_3000.100.png"
  double timestamp_s = 0;
  PinholeCamera camera;
  Rigid3d cam_from_world;
};

struct ArkitScene {
  std::string video_id;
  std::string mesh_path;  // relative to the scene folder
  std::vector<ArkitFrame> frames;
  int frames_listed = 0;        // PNG files found
  int frames_without_pose = 0;  // outside the traj or in a tracking gap
  int frames_without_intrinsics = 0;
  int frames_subsampled_away = 0;
};

// Reads one video folder. Throws DataError (file, line, problem) when the traj or mesh is missing,
// the traj or a kept frame's .pincam or PNG is malformed, or no frame remains.
ArkitScene ReadArkitScene(const std::string& scene_dir, const std::string& video_id,
                          const ArkitScenesOptions& options);

// How the device was held, from the pose (ARKitScenes' rectify_im.py `decide_pose`): the world's +z
// (sky) expressed in the camera frame is compared with the image's up (-y), left (-x), down (+y)
// and right (+x). 0 upright, 1 left (rotate the image 90 degrees clockwise to make it upright), 2
// upside down (180), 3 right (90 counter-clockwise).
enum class DeviceOrientation { kUpright = 0, kLeft = 1, kUpsideDown = 2, kRight = 3 };
DeviceOrientation ArkitDeviceOrientation(const Rigid3d& cam_from_world);

// Keeps the indices of poses per `options` (kNone: all; kStride; kMotion), always the first.
std::vector<size_t> SubsampleFrames(const std::vector<Rigid3d>& cam_from_world,
                                    const ArkitScenesOptions& options);

}  // namespace xvc
