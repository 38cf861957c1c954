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

// reconstruction/observations.txt: for each 3D point (its row index in points3d.txt), the
// keypoints that observe it, as (image path relative to sensors/records_data/, keypoint index).
struct KaptureObservations {
  struct View {
    std::string image_path;
    int64_t keypoint_id = 0;
  };
  struct Track {
    int64_t point3d_id = 0;
    std::string keypoints_type;  // e.g. "SIFT": the folder under reconstruction/keypoints/
    std::vector<View> views;
  };
  std::vector<Track> tracks;  // file order
};

// Reads `root`/reconstruction/observations.txt; an empty result when the file is absent. Throws
// DataError naming the file and line for an odd field count or a non-integer id.
KaptureObservations ReadKaptureObservations(const std::string& root);

// The keypoint positions (pixels, the first two columns) of one image from
// `root`/reconstruction/keypoints/<type>/<image_path>.kpt, whose dtype and columns are given by
// keypoints.txt beside it. Nothing when the keypoint files are absent; DataError for a file whose
// size does not match its declared layout or a dtype other than float32/float64.
std::optional<std::vector<Eigen::Vector2d>> ReadKaptureKeypoints(const std::string& root,
                                                                 const std::string& type,
                                                                 const std::string& image_path);

// Splits one kapture line on commas and strips each field (exposed for tests).
std::vector<std::string> SplitKaptureLine(const std::string& line);

}  // namespace xvc
