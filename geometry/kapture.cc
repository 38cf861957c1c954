#include "geometry/kapture.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <regex>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

std::string Strip(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  const size_t b = s.find_last_not_of(" \t\r");
  return s.substr(a, b - a + 1);
}

// Calls `row(fields, line_number)` for every data line; checks the version header when present
// (required for sensors.txt).
template <typename RowFunction>
void ForEachRow(const std::string& path, bool header_required, RowFunction row) {
  const std::vector<std::string> lines = ReadLines(path);
  static const std::regex kVersion(R"(#\s*kapture format\s*:\s*(\d+\.\d+).*)");
  bool have_header = false;
  for (size_t i = 0; i < lines.size(); ++i) {
    const std::string line = Strip(lines[i]);
    std::smatch match;
    if (std::regex_match(line, match, kVersion)) {
      const std::string version = match[1];
      if (version != "1.0" && version != "1.1")
        throw DataError(
            path, LineLocation(i + 1),
            "unsupported kapture format version " + version + " (1.0 and 1.1 are read)");
      have_header = true;
      continue;
    }
    if (line.empty() || line[0] == '#') continue;
    if (header_required && !have_header)
      throw DataError(path, LineLocation(1), "missing the '# kapture format: 1.x' header line");
    row(SplitKaptureLine(lines[i]), static_cast<int>(i + 1));
  }
  if (header_required && !have_header)
    throw DataError(path, LineLocation(1), "missing the '# kapture format: 1.x' header line");
}

double Number(const std::string& field, const std::string& path, int line, const char* what) {
  double value = 0;
  if (!ParseDouble(field, &value) || !std::isfinite(value))
    throw DataError(path, LineLocation(line),
                    std::string(what) + " '" + field + "' is not a finite number");
  return value;
}

int64_t Timestamp(const std::string& field, const std::string& path, int line) {
  char* end = nullptr;
  const long long value = std::strtoll(field.c_str(), &end, 10);
  if (field.empty() || *end != '\0')
    throw DataError(path, LineLocation(line), "timestamp '" + field + "' is not an integer");
  return value;
}

// Seven pose fields starting at `first`; nothing when all are empty (unknown pose).
std::optional<Rigid3d> Pose(const std::vector<std::string>& f, size_t first,
                            const std::string& path, int line) {
  bool any = false, all = true;
  for (size_t k = first; k < first + 7; ++k) {
    any |= !f[k].empty();
    all &= !f[k].empty();
  }
  if (!any) return std::nullopt;
  if (!all) return std::nullopt;  // a rotation or a translation alone: the full pose is unknown
  double v[7];
  for (int k = 0; k < 7; ++k) v[k] = Number(f[first + k], path, line, "pose value");
  const double norm = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]);
  if (norm < 1e-9) throw DataError(path, LineLocation(line), "quaternion has norm 0");
  return Rigid3d(Eigen::Quaterniond(v[0], v[1], v[2], v[3]), Eigen::Vector3d(v[4], v[5], v[6]));
}

}  // namespace

std::vector<std::string> SplitKaptureLine(const std::string& line) {
  std::vector<std::string> fields;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    fields.push_back(
        Strip(line.substr(start, comma == std::string::npos ? std::string::npos : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return fields;
}

std::optional<Rigid3d> KaptureDataset::SensorFromWorld(int64_t timestamp,
                                                       const std::string& sensor_id) const {
  // Breadth of at most 10 levels of rigs: sensor <- rig <- rig ...
  struct Step {
    std::string device;
    Rigid3d sensor_from_device;
  };
  std::vector<Step> frontier = {{sensor_id, Rigid3d()}};
  for (int depth = 0; depth <= 10 && !frontier.empty(); ++depth) {
    std::vector<Step> next;
    for (const Step& step : frontier) {
      const auto it = trajectories.find({timestamp, step.device});
      if (it != trajectories.end()) return step.sensor_from_device * it->second;
      for (const auto& [rig, members] : rigs) {
        const auto member = members.find(step.device);
        if (member != members.end())
          next.push_back({rig, step.sensor_from_device * member->second});
      }
    }
    frontier = std::move(next);
  }
  return std::nullopt;
}

KaptureDataset ReadKapture(const std::string& root) {
  KaptureDataset dataset;
  dataset.root = root;
  const fs::path sensors_dir = fs::path(root) / "sensors";
  const std::string sensors_path = (sensors_dir / "sensors.txt").string();
  if (!fs::exists(sensors_path))
    throw DataError(sensors_path, "", "not a kapture dataset (sensors/sensors.txt is missing)");
  ForEachRow(sensors_path, true, [&](const std::vector<std::string>& f, int line) {
    if (f.size() < 3)
      throw DataError(sensors_path, LineLocation(line),
                      "expected sensor_id, name, sensor_type, [params], found " +
                          std::to_string(f.size()) + " fields");
    KaptureSensor sensor{f[0], f[1], f[2], std::vector<std::string>(f.begin() + 3, f.end()),
                         std::nullopt};
    if (sensor.id.empty()) throw DataError(sensors_path, LineLocation(line), "empty sensor id");
    if (sensor.type == "camera" || sensor.type == "depth") {
      if (f.size() < 6)
        throw DataError(sensors_path, LineLocation(line),
                        "a camera needs MODEL, width, height and parameters");
      CameraIntrinsics camera;
      camera.model = f[3];
      // Sizes are whole pixel counts a decoder can hold (a cast of 1e20 to int is undefined).
      for (int k : {4, 5}) {
        const double size = Number(f[k], sensors_path, line, k == 4 ? "width" : "height");
        if (!(size >= 1 && size <= 1e6 && size == std::floor(size)))
          throw DataError(sensors_path, LineLocation(line),
                          std::string(k == 4 ? "width" : "height") + " '" + f[k] +
                              "' is not a whole number of pixels in [1, 1000000]");
        (k == 4 ? camera.width : camera.height) = static_cast<int>(size);
      }
      for (size_t k = 6; k < f.size(); ++k)
        camera.params.push_back(Number(f[k], sensors_path, line, "camera parameter"));
      if (camera.model != "UNKNOWN_CAMERA") {
        if (const std::string problem = camera.Check(); !problem.empty())
          throw DataError(sensors_path, LineLocation(line),
                          "sensor '" + sensor.id + "': " + problem);
        sensor.camera = camera;
      }
    }
    if (!dataset.sensors.emplace(sensor.id, sensor).second)
      throw DataError(sensors_path, LineLocation(line),
                      "sensor id '" + sensor.id + "' appears twice");
  });
  const std::string rigs_path = (sensors_dir / "rigs.txt").string();
  if (fs::exists(rigs_path)) {
    ForEachRow(rigs_path, false, [&](const std::vector<std::string>& f, int line) {
      if (f.size() != 9)
        throw DataError(
            rigs_path, LineLocation(line),
            "expected 9 fields (rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz), found " +
                std::to_string(f.size()));
      if (dataset.sensors.count(f[0]))
        throw DataError(rigs_path, LineLocation(line), "rig id '" + f[0] + "' is also a sensor id");
      const auto pose = Pose(f, 2, rigs_path, line);
      if (pose) dataset.rigs[f[0]][f[1]] = *pose;
    });
    // A rig that contains itself through its members would make every pose lookup loop.
    std::map<std::string, int> state;  // 0 unseen, 1 on the path, 2 done
    std::vector<std::string> path;
    std::function<void(const std::string&)> visit = [&](const std::string& rig) {
      state[rig] = 1;
      path.push_back(rig);
      for (const auto& [member, pose] : dataset.rigs.at(rig)) {
        if (!dataset.rigs.count(member)) continue;
        if (state[member] == 1) {
          std::string cycle;
          for (auto it = std::find(path.begin(), path.end(), member); it != path.end(); ++it)
            cycle += *it + " -> ";
          throw DataError(rigs_path, "", "rigs contain each other: " + cycle + member);
        }
        if (state[member] == 0) visit(member);
      }
      path.pop_back();
      state[rig] = 2;
    };
    for (const auto& [rig, members] : dataset.rigs)
      if (state[rig] == 0) visit(rig);
  }
  const std::string trajectories_path = (sensors_dir / "trajectories.txt").string();
  if (fs::exists(trajectories_path)) {
    ForEachRow(trajectories_path, false, [&](const std::vector<std::string>& f, int line) {
      if (f.size() != 9)
        throw DataError(
            trajectories_path, LineLocation(line),
            "expected 9 fields (timestamp, device_id, qw, qx, qy, qz, tx, ty, tz), found " +
                std::to_string(f.size()));
      const auto pose = Pose(f, 2, trajectories_path, line);
      if (pose) dataset.trajectories[{Timestamp(f[0], trajectories_path, line), f[1]}] = *pose;
    });
  }
  const std::string records_path = (sensors_dir / "records_camera.txt").string();
  if (fs::exists(records_path)) {
    ForEachRow(records_path, false, [&](const std::vector<std::string>& f, int line) {
      if (f.size() != 3)
        throw DataError(records_path, LineLocation(line),
                        "expected 3 fields (timestamp, device_id, image_path), found " +
                            std::to_string(f.size()));
      dataset.images.push_back({Timestamp(f[0], records_path, line), f[1], f[2]});
    });
  }
  const std::string points_path = (fs::path(root) / "reconstruction" / "points3d.txt").string();
  if (fs::exists(points_path)) {
    ForEachRow(points_path, false, [&](const std::vector<std::string>& f, int line) {
      if (f.size() != 3 && f.size() != 6)
        throw DataError(
            points_path, LineLocation(line),
            "expected X, Y, Z[, R, G, B], found " + std::to_string(f.size()) + " fields");
      const Eigen::Vector3d point(Number(f[0], points_path, line, "X"),
                                  Number(f[1], points_path, line, "Y"),
                                  Number(f[2], points_path, line, "Z"));
      if (!(point.cwiseAbs().maxCoeff() <= kMaxSceneCoordinate))
        throw DataError(points_path, LineLocation(line),
                        "a coordinate is beyond +-1e7 (a corrupt value?)");
      dataset.points3d.push_back(point);
    });
  }
  return dataset;
}

KaptureObservations ReadKaptureObservations(const std::string& root) {
  KaptureObservations result;
  const std::string path = (fs::path(root) / "reconstruction" / "observations.txt").string();
  if (!fs::exists(path)) return result;
  auto integer = [&](const std::string& field, int line, const char* what) {
    char* end = nullptr;
    const long long value = std::strtoll(field.c_str(), &end, 10);
    if (field.empty() || *end != '\0' || value < 0)
      throw DataError(path, LineLocation(line),
                      std::string(what) + " '" + field + "' is not a non-negative integer");
    return static_cast<int64_t>(value);
  };
  ForEachRow(path, false, [&](const std::vector<std::string>& f, int line) {
    if (f.size() < 2 || f.size() % 2 != 0)
      throw DataError(path, LineLocation(line),
                      "expected point3d_id, keypoints_type, then (image_path, feature_id) pairs; "
                      "found " +
                          std::to_string(f.size()) + " fields");
    KaptureObservations::Track track;
    track.point3d_id = integer(f[0], line, "point3d_id");
    track.keypoints_type = f[1];
    for (size_t k = 2; k + 1 < f.size(); k += 2)
      track.views.push_back({f[k], integer(f[k + 1], line, "feature_id")});
    result.tracks.push_back(std::move(track));
  });
  return result;
}

std::optional<std::vector<Eigen::Vector2d>> ReadKaptureKeypoints(const std::string& root,
                                                                 const std::string& type,
                                                                 const std::string& image_path) {
  const fs::path folder = fs::path(root) / "reconstruction" / "keypoints" / type;
  const fs::path file = folder / (image_path + ".kpt");
  const std::string layout_path = (folder / "keypoints.txt").string();
  if (!fs::exists(layout_path) || !fs::is_regular_file(file)) return std::nullopt;
  std::string dtype;
  int64_t columns = 0;
  ForEachRow(layout_path, false, [&](const std::vector<std::string>& f, int line) {
    if (f.size() != 3)
      throw DataError(layout_path, LineLocation(line),
                      "expected name, dtype, dsize; found " + std::to_string(f.size()) + " fields");
    dtype = f[1];
    columns = std::strtoll(f[2].c_str(), nullptr, 10);
  });
  size_t element = 0;
  if (dtype == "float" || dtype == "float32" || dtype == "<f4") element = 4;
  if (dtype == "double" || dtype == "float64" || dtype == "<f8") element = 8;
  if (element == 0)
    throw DataError(layout_path, "", "keypoint dtype '" + dtype + "' is not float32 or float64");
  if (columns < 2 || columns > 4096)
    throw DataError(layout_path, "", "keypoint dsize must be in [2, 4096]");
  RequireRegularFile(file.string());
  const uintmax_t bytes = fs::file_size(file);
  const uintmax_t row = element * static_cast<uintmax_t>(columns);
  if (bytes % row != 0)
    throw DataError(file.string(), "",
                    std::to_string(bytes) + " bytes is not a whole number of " +
                        std::to_string(columns) + "-column " + dtype + " keypoints");
  std::ifstream in(file, std::ios::binary);
  std::vector<char> data(bytes);
  if (!in.read(data.data(), static_cast<std::streamsize>(bytes)))
    throw DataError(file.string(), "", "cannot read the keypoint file");
  std::vector<Eigen::Vector2d> keypoints(bytes / row);
  for (size_t k = 0; k < keypoints.size(); ++k) {
    const char* p = data.data() + k * row;
    if (element == 4) {
      float xy[2];
      std::memcpy(xy, p, sizeof(xy));
      keypoints[k] = Eigen::Vector2d(xy[0], xy[1]);
    } else {
      double xy[2];
      std::memcpy(xy, p, sizeof(xy));
      keypoints[k] = Eigen::Vector2d(xy[0], xy[1]);
    }
    if (!keypoints[k].allFinite())
      throw DataError(file.string(), "keypoint " + std::to_string(k), "non-finite position");
  }
  return keypoints;
}

}  // namespace xvc
