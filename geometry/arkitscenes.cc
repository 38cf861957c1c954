#include "geometry/arkitscenes.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"

namespace xvc {
namespace fs = std::filesystem;

TrajRow ParseTrajLine(const std::string& line, const std::string& path, int line_number) {
  const std::vector<std::string> tokens = SplitTokens(line);
  if (tokens.size() != 7) {
    throw DataError(path, LineLocation(line_number),
                    "expected 7 columns (timestamp, axis-angle x3, translation x3), found " +
                        std::to_string(tokens.size()));
  }
  double values[7];
  for (int k = 0; k < 7; ++k) {
    if (!ParseDouble(tokens[k], &values[k]))
      throw DataError(path, LineLocation(line_number),
                      "column " + std::to_string(k + 1) + " '" + tokens[k] + "' is not a number");
    if (!std::isfinite(values[k]))
      throw DataError(path, LineLocation(line_number),
                      "column " + std::to_string(k + 1) + " is " + tokens[k] + " (not finite)");
  }
  const Eigen::Vector3d axis_angle(values[1], values[2], values[3]);
  if (axis_angle.norm() > 2 * M_PI + 1e-9) {
    throw DataError(path, LineLocation(line_number),
                    "not a rotation: axis-angle norm " + std::to_string(axis_angle.norm()) +
                        " rad exceeds 2*pi");
  }
  TrajRow row;
  row.timestamp_s = values[0];
  row.cam_from_world =
      RigidFromAxisAngle(axis_angle, Eigen::Vector3d(values[4], values[5], values[6]));
  return row;
}

std::vector<TrajRow> ReadTraj(const std::string& path) {
  const std::vector<std::string> lines = ReadLines(path);
  std::vector<TrajRow> rows;
  rows.reserve(lines.size());
  for (size_t i = 0; i < lines.size(); ++i) {
    if (SplitTokens(lines[i]).empty()) continue;
    rows.push_back(ParseTrajLine(lines[i], path, static_cast<int>(i + 1)));
  }
  if (rows.empty()) throw DataError(path, "", "trajectory file has no poses");
  // Not std::stable_sort: its temporary buffer ignores the over-alignment of Eigen types under AVX.
  // Equal timestamps are rejected below, so stability does not matter.
  std::sort(rows.begin(), rows.end(),
            [](const TrajRow& a, const TrajRow& b) { return a.timestamp_s < b.timestamp_s; });
  for (size_t i = 1; i < rows.size(); ++i) {
    if (rows[i].timestamp_s == rows[i - 1].timestamp_s)
      throw DataError(path, "",
                      "timestamp " + std::to_string(rows[i].timestamp_s) + " appears twice");
  }
  return rows;
}

std::string FormatTrajRow(const TrajRow& row) {
  const Eigen::Vector3d aa = AxisAngleFromRotation(row.cam_from_world.rotation);
  const Eigen::Vector3d& t = row.cam_from_world.translation;
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer), "%.8f %.17g %.17g %.17g %.9g %.9g %.9g", row.timestamp_s,
                aa.x(), aa.y(), aa.z(), t.x(), t.y(), t.z());
  return buffer;
}

PinholeCamera ReadPincam(const std::string& path) {
  const std::string text = ReadFileToString(path);
  const std::vector<std::string> tokens = SplitTokens(text, " \t\r\n");
  if (tokens.size() != 6) {
    throw DataError(
        path, LineLocation(1),
        "expected 6 numbers (width height fx fy cx cy), found " + std::to_string(tokens.size()));
  }
  double v[6];
  for (int k = 0; k < 6; ++k) {
    if (!ParseDouble(tokens[k], &v[k]) || !std::isfinite(v[k]))
      throw DataError(
          path, LineLocation(1),
          "value " + std::to_string(k + 1) + " '" + tokens[k] + "' is not a finite number");
  }
  PinholeCamera camera;
  camera.width = static_cast<int>(std::lround(v[0]));
  camera.height = static_cast<int>(std::lround(v[1]));
  camera.fx = v[2];
  camera.fy = v[3];
  camera.cx = v[4];
  camera.cy = v[5];
  if (camera.width <= 0 || camera.height <= 0 || std::abs(v[0] - camera.width) > 1e-6 ||
      std::abs(v[1] - camera.height) > 1e-6)
    throw DataError(path, LineLocation(1), "width and height must be positive integers");
  if (!(camera.fx > 0 && camera.fy > 0))
    throw DataError(path, LineLocation(1), "focal lengths must be positive");
  return camera;
}

std::string FormatPincam(const PinholeCamera& camera) {
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer), "%d %d %.6f %.6f %.6f %.6f\n", camera.width, camera.height,
                camera.fx, camera.fy, camera.cx, camera.cy);
  return buffer;
}

std::string ArkitFrameStem(const std::string& video_id, double timestamp_s) {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "_%.3f", timestamp_s);
  return video_id + buffer;
}

std::optional<double> ParseArkitFrameTimestamp(const std::string& file_name,
                                               const std::string& video_id) {
  const std::string prefix = video_id + "_";
  if (file_name.rfind(prefix, 0) != 0) return std::nullopt;
  const size_t dot = file_name.rfind('.');
  if (dot == std::string::npos || dot <= prefix.size()) return std::nullopt;
  double value = 0;
  if (!ParseDouble(file_name.substr(prefix.size(), dot - prefix.size()), &value) ||
      !std::isfinite(value))
    return std::nullopt;
  return value;
}

std::optional<Rigid3d> InterpolateTraj(const std::vector<TrajRow>& rows, double timestamp_s,
                                       double max_gap_s, double max_extrapolation_s) {
  if (rows.empty()) return std::nullopt;
  const auto after =
      std::lower_bound(rows.begin(), rows.end(), timestamp_s,
                       [](const TrajRow& row, double t) { return row.timestamp_s < t; });
  if (after == rows.begin()) {
    if (rows.front().timestamp_s - timestamp_s <= max_extrapolation_s)
      return rows.front().cam_from_world;
    return std::nullopt;
  }
  if (after == rows.end()) {
    if (timestamp_s - rows.back().timestamp_s <= max_extrapolation_s)
      return rows.back().cam_from_world;
    return std::nullopt;
  }
  const TrajRow& b = *after;
  const TrajRow& a = *(after - 1);
  if (b.timestamp_s - a.timestamp_s > max_gap_s) return std::nullopt;
  const double alpha = (timestamp_s - a.timestamp_s) / (b.timestamp_s - a.timestamp_s);
  return InterpolatePose(a.cam_from_world, b.cam_from_world, alpha);
}

std::string ToString(FrameSubsampling value) {
  switch (value) {
    case FrameSubsampling::kNone:
      return "none";
    case FrameSubsampling::kStride:
      return "stride";
    case FrameSubsampling::kMotion:
      return "motion";
  }
  return "?";
}

std::optional<FrameSubsampling> FrameSubsamplingFromString(const std::string& text) {
  if (text == "none") return FrameSubsampling::kNone;
  if (text == "stride") return FrameSubsampling::kStride;
  if (text == "motion") return FrameSubsampling::kMotion;
  return std::nullopt;
}

std::string ArkitScenesOptions::Check() const {
  static const char* kAssets[] = {"vga_wide", "lowres_wide", "ultrawide", "wide"};
  if (std::find(std::begin(kAssets), std::end(kAssets), frames_asset) == std::end(kAssets))
    return "frames_asset must be vga_wide, lowres_wide, ultrawide or wide, got '" + frames_asset +
           "'";
  if (stride < 1) return "stride must be >= 1, got " + std::to_string(stride);
  if (!(min_translation_m >= 0))
    return "min_translation_m must be >= 0, got " + std::to_string(min_translation_m);
  if (!(min_rotation_deg >= 0))
    return "min_rotation_deg must be >= 0, got " + std::to_string(min_rotation_deg);
  if (!(max_pose_gap_s > 0))
    return "max_pose_gap_s must be > 0, got " + std::to_string(max_pose_gap_s);
  if (!(max_extrapolation_s >= 0))
    return "max_extrapolation_s must be >= 0, got " + std::to_string(max_extrapolation_s);
  return "";
}

DeviceOrientation ArkitDeviceOrientation(const Rigid3d& cam_from_world) {
  const Eigen::Vector3d sky_in_cam = cam_from_world.rotation * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d directions[4] = {{0, -1, 0}, {-1, 0, 0}, {0, 1, 0}, {1, 0, 0}};
  int best = 0;
  for (int k = 1; k < 4; ++k)
    if (directions[k].dot(sky_in_cam) > directions[best].dot(sky_in_cam)) best = k;
  return static_cast<DeviceOrientation>(best);
}

std::vector<size_t> SubsampleFrames(const std::vector<Rigid3d>& cam_from_world,
                                    const ArkitScenesOptions& options) {
  std::vector<size_t> kept;
  if (cam_from_world.empty()) return kept;
  kept.push_back(0);
  for (size_t i = 1; i < cam_from_world.size(); ++i) {
    switch (options.subsampling) {
      case FrameSubsampling::kNone:
        kept.push_back(i);
        break;
      case FrameSubsampling::kStride:
        if (i % options.stride == 0) kept.push_back(i);
        break;
      case FrameSubsampling::kMotion: {
        const Rigid3d& last = cam_from_world[kept.back()];
        const double moved =
            (CameraCenterInWorld(last) - CameraCenterInWorld(cam_from_world[i])).norm();
        const double turned =
            last.rotation.angularDistance(cam_from_world[i].rotation) * 180.0 / M_PI;
        if (moved >= options.min_translation_m || turned >= options.min_rotation_deg)
          kept.push_back(i);
        break;
      }
    }
  }
  return kept;
}

ArkitScene ReadArkitScene(const std::string& scene_dir, const std::string& video_id,
                          const ArkitScenesOptions& options) {
  ArkitScene scene;
  scene.video_id = video_id;
  const fs::path dir(scene_dir);
  if (!fs::is_directory(dir)) throw DataError(scene_dir, "", "scene folder does not exist");
  const fs::path traj_path = dir / "lowres_wide.traj";
  if (!fs::exists(traj_path))
    throw DataError(traj_path.string(), "", "no trajectory (lowres_wide.traj is missing)");
  scene.mesh_path = video_id + "_3dod_mesh.ply";
  if (!fs::exists(dir / scene.mesh_path))
    throw DataError((dir / scene.mesh_path).string(), "", "no mesh (the 3dod mesh PLY is missing)");
  const std::vector<TrajRow> traj = ReadTraj(traj_path.string());

  const fs::path frames_dir = dir / options.frames_asset;
  if (!fs::is_directory(frames_dir))
    throw DataError(frames_dir.string(), "",
                    "frame folder '" + options.frames_asset + "' is missing");
  std::vector<std::pair<double, std::string>> listed;
  for (const auto& entry : fs::directory_iterator(frames_dir)) {
    const std::string name = entry.path().filename().string();
    if (entry.path().extension() != ".png") continue;
    const auto timestamp = ParseArkitFrameTimestamp(name, video_id);
    if (!timestamp)
      throw DataError(entry.path().string(), "", "frame name is not <video_id>_<timestamp>.png");
    listed.emplace_back(*timestamp, name);
  }
  std::sort(listed.begin(), listed.end());
  scene.frames_listed = static_cast<int>(listed.size());

  std::vector<std::pair<double, std::string>> posed_frames;
  std::vector<Rigid3d> poses;
  for (const auto& [timestamp, name] : listed) {
    const auto pose =
        InterpolateTraj(traj, timestamp, options.max_pose_gap_s, options.max_extrapolation_s);
    if (!pose) {
      ++scene.frames_without_pose;
      continue;
    }
    posed_frames.emplace_back(timestamp, name);
    poses.push_back(*pose);
  }
  const std::vector<size_t> kept = SubsampleFrames(poses, options);
  scene.frames_subsampled_away = static_cast<int>(posed_frames.size() - kept.size());

  const fs::path intrinsics_dir = dir / (options.frames_asset + "_intrinsics");
  for (size_t index : kept) {
    const auto& [timestamp, name] = posed_frames[index];
    // The .pincam name may differ from the frame's by one millisecond (ARKitScenes' own loader
    // tries all three).
    std::optional<fs::path> pincam;
    for (double delta : {0.0, -0.001, 0.001}) {
      const fs::path candidate =
          intrinsics_dir / (ArkitFrameStem(video_id, timestamp + delta) + ".pincam");
      if (fs::exists(candidate)) {
        pincam = candidate;
        break;
      }
    }
    if (!pincam) {
      ++scene.frames_without_intrinsics;
      continue;
    }
    ArkitFrame frame;
    frame.camera = ReadPincam(pincam->string());
    frame.timestamp_s = timestamp;
    frame.image_path = options.frames_asset + "/" + name;
    frame.cam_from_world = poses[index];
    if (options.check_images) {
      const std::string image_file = (dir / frame.image_path).string();
      const ImageHeader header = CheckPng(image_file);
      if (header.width != frame.camera.width || header.height != frame.camera.height) {
        throw DataError(image_file, "",
                        "image is " + std::to_string(header.width) + "x" +
                            std::to_string(header.height) + " but its .pincam says " +
                            std::to_string(frame.camera.width) + "x" +
                            std::to_string(frame.camera.height));
      }
    }
    scene.frames.push_back(frame);
  }
  if (scene.frames.empty()) {
    throw DataError(scene_dir, "",
                    "no usable frame (" + std::to_string(scene.frames_listed) + " listed, " +
                        std::to_string(scene.frames_without_pose) + " without pose, " +
                        std::to_string(scene.frames_without_intrinsics) + " without intrinsics)");
  }
  return scene;
}

}  // namespace xvc
