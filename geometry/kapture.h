#pragma once
// kapture datasets (NAVER LABS; IndoorVL is distributed in it), datasets.md §4.
//
// Text files are comma-separated with whitespace around fields stripped; ids may contain spaces and
// '/';
// `#` lines are comments; sensors.txt must start with "# kapture format: 1.0" or "1.1" (other files
// are checked too when they carry the header). Timestamps are int64 (NAVER uses 16-digit
// microseconds). Trajectories are world -> device (a sensor or a rig), rigs.txt gives
// sensor_from_rig; a camera's pose at a timestamp is its own trajectory row, or the rig's row
// composed with the rig's sensor_from_rig (nested rigs up to depth 10). Empty pose fields are legal
// and mean "unknown": such a pose is absent. Quaternions are normalised (q and -q are the same
// rotation); a norm of 0 is an error.

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "geometry/camera_models.h"
#include "geometry/pose.h"

namespace xvc {

struct KaptureSensor {
  std::string id, name, type;              // type: camera, depth, gnss, lidar, wifi, ...
  std::vector<std::string> params;         // raw parameter fields
  std::optional<CameraIntrinsics> camera;  // for camera and depth sensors
};

struct KaptureImageRecord {
  int64_t timestamp = 0;
  std::string device_id;
  std::string image_path;  // relative to sensors/records_data/
};

struct KaptureDataset {
  std::string root;  // the folder holding sensors/ (and reconstruction/)
  std::map<std::string, KaptureSensor> sensors;
  std::map<std::string, std::map<std::string, Rigid3d>>
      rigs;  // rig id -> sensor id -> sensor_from_rig
  std::map<std::pair<int64_t, std::string>, Rigid3d>
      trajectories;                        // (timestamp, device) -> device_from_world
  std::vector<KaptureImageRecord> images;  // records_camera.txt, in file order
  std::vector<Eigen::Vector3d> points3d;   // reconstruction/points3d.txt, when present

  // cam_from_world of a sensor at a timestamp: its own trajectory row, or through the rig(s)
  // holding it.
  std::optional<Rigid3d> SensorFromWorld(int64_t timestamp, const std::string& sensor_id) const;
};

// Reads sensors.txt (required), rigs.txt, trajectories.txt, records_camera.txt and
// reconstruction/points3d.txt (optional). Throws DataError naming the file and line: a wrong or
// missing version header, a wrong column count, a non-number, a quaternion of norm 0, a rig id that
// is also a sensor id, an unknown camera model.
KaptureDataset ReadKapture(const std::string& root);

// Splits one kapture line on commas and strips each field (exposed for tests).
std::vector<std::string> SplitKaptureLine(const std::string& line);

}  // namespace xvc
