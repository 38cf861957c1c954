#include "geometry/colmap.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <iomanip>
#include <sstream>
#include <utility>
#include <vector>

#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

Rigid3d PoseFromValues(const double* q, const double* t, const std::string& path,
                       const std::string& location) {
  for (int k = 0; k < 4; ++k)
    if (!std::isfinite(q[k])) throw DataError(path, location, "quaternion is not finite");
  for (int k = 0; k < 3; ++k)
    if (!std::isfinite(t[k])) throw DataError(path, location, "translation is not finite");
  const double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  if (norm < 1e-9) throw DataError(path, location, "quaternion has norm 0");
  return Rigid3d(Eigen::Quaterniond(q[0], q[1], q[2], q[3]), Eigen::Vector3d(t[0], t[1], t[2]));
}

CameraIntrinsics MakeIntrinsics(const std::string& model, int64_t width, int64_t height,
                                std::vector<double> params, const std::string& path,
                                const std::string& location) {
  CameraIntrinsics intrinsics;
  intrinsics.model = model;
  intrinsics.width = static_cast<int>(width);
  intrinsics.height = static_cast<int>(height);
  intrinsics.params = std::move(params);
  if (width <= 0 || height <= 0 || width > 1000000 || height > 1000000)
    throw DataError(
        path, location,
        "implausible image size " + std::to_string(width) + "x" + std::to_string(height));
  if (const std::string problem = intrinsics.Check(); !problem.empty())
    throw DataError(path, location, problem);
  return intrinsics;
}

// ---- text ----

struct TextLines {
  std::string path;
  std::vector<std::string> lines;
  size_t next = 0;
  // The next line that is neither empty nor a comment; false at the end.
  bool NextData(std::string* line, int* number) {
    while (next < lines.size()) {
      const std::string& l = lines[next++];
      const size_t first = l.find_first_not_of(" \t");
      if (first == std::string::npos || l[first] == '#') continue;
      *line = l;
      *number = static_cast<int>(next);
      return true;
    }
    return false;
  }
};

double ParseNumber(const std::string& token, const std::string& path, int line, const char* what) {
  double value = 0;
  if (!ParseDouble(token, &value))
    throw DataError(path, LineLocation(line),
                    std::string(what) + " '" + token + "' is not a number");
  return value;
}

int64_t ToInt(const std::string& token, const std::string& path, int line, const char* what) {
  char* end = nullptr;
  const long long value = std::strtoll(token.c_str(), &end, 10);
  if (token.empty() || *end != '\0')
    throw DataError(path, LineLocation(line),
                    std::string(what) + " '" + token + "' is not an integer");
  return value;
}

// ---- binary ----

// Inserts `value` under `id`, hinting the end (COLMAP's files are usually in id order, which makes
// this constant time); false when the id is already there.
template <typename Map, typename Value>
bool InsertById(Map* map, typename Map::key_type id, Value&& value) {
  const size_t before = map->size();
  map->emplace_hint(map->end(), id, std::forward<Value>(value));
  return map->size() != before;
}

class BinaryReader {
 public:
  explicit BinaryReader(const std::string& path) : path_(path), data_(ReadFileToString(path)) {}
  template <typename T>
  T Read(const char* what) {
    Need(sizeof(T), what);
    T value;
    std::memcpy(&value, data_.data() + offset_, sizeof(T));
    offset_ += sizeof(T);
    return value;
  }
  std::string ReadString(const char* what) {
    const size_t end = data_.find('\0', offset_);
    if (end == std::string::npos)
      throw DataError(path_, ByteLocation(offset_),
                      std::string("truncated while reading ") + what + " (no NUL)");
    std::string s = data_.substr(offset_, end - offset_);
    offset_ = end + 1;
    return s;
  }
  void Need(size_t bytes, const char* what) const {
    if (offset_ + bytes > data_.size()) {
      throw DataError(path_, ByteLocation(offset_),
                      std::string("truncated while reading ") + what + ": needs " +
                          std::to_string(bytes) + " bytes, file has " +
                          std::to_string(data_.size() - offset_) + " left");
    }
  }
  // A count of items of at least `min_item_bytes` each must fit in what is left of the file.
  void CheckCount(uint64_t count, size_t min_item_bytes, const char* what) const {
    if (count > (data_.size() - offset_) / std::max<size_t>(1, min_item_bytes)) {
      throw DataError(path_, ByteLocation(offset_ - 8),
                      std::string("count of ") + what + " (" + std::to_string(count) +
                          ") disagrees with the file size (" + std::to_string(data_.size()) +
                          " bytes)");
    }
  }
  void ExpectEnd() const {
    if (offset_ != data_.size())
      throw DataError(path_, ByteLocation(offset_),
                      std::to_string(data_.size() - offset_) + " unexpected trailing bytes");
  }
  size_t offset() const { return offset_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::string data_;
  size_t offset_ = 0;
};

template <typename T>
void Append(std::string* out, const T& value) {
  out->append(reinterpret_cast<const char*>(&value), sizeof(T));
}

}  // namespace

ColmapModel ReadColmapText(const std::string& dir) {
  ColmapModel model;
  {
    TextLines t{(fs::path(dir) / "cameras.txt").string(),
                ReadLines((fs::path(dir) / "cameras.txt").string())};
    std::string line;
    int number = 0;
    while (t.NextData(&line, &number)) {
      const auto tokens = SplitTokens(line);
      if (tokens.size() < 4)
        throw DataError(t.path, LineLocation(number),
                        "expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...");
      const CameraModelInfo* info = FindCameraModel(tokens[1]);
      if (!info)
        throw DataError(t.path, LineLocation(number), "unknown camera model '" + tokens[1] + "'");
      std::vector<double> params;
      for (size_t k = 4; k < tokens.size(); ++k)
        params.push_back(ParseNumber(tokens[k], t.path, number, "parameter"));
      ColmapCamera camera;
      camera.camera_id = static_cast<uint32_t>(ToInt(tokens[0], t.path, number, "camera id"));
      camera.intrinsics = MakeIntrinsics(tokens[1], ToInt(tokens[2], t.path, number, "width"),
                                         ToInt(tokens[3], t.path, number, "height"), params, t.path,
                                         LineLocation(number));
      if (!InsertById(&model.cameras, camera.camera_id, std::move(camera)))
        throw DataError(t.path, LineLocation(number), "camera id " + tokens[0] + " appears twice");
    }
  }
  {
    TextLines t{(fs::path(dir) / "images.txt").string(),
                ReadLines((fs::path(dir) / "images.txt").string())};
    std::string line;
    int number = 0;
    while (t.NextData(&line, &number)) {
      const auto tokens = SplitTokens(line);
      if (tokens.size() != 10)
        throw DataError(
            t.path, LineLocation(number),
            "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (10 fields), found " +
                std::to_string(tokens.size()));
      ColmapImage image;
      image.image_id = static_cast<uint32_t>(ToInt(tokens[0], t.path, number, "image id"));
      double q[4], tr[3];
      for (int k = 0; k < 4; ++k) q[k] = ParseNumber(tokens[1 + k], t.path, number, "quaternion");
      for (int k = 0; k < 3; ++k) tr[k] = ParseNumber(tokens[5 + k], t.path, number, "translation");
      image.cam_from_world = PoseFromValues(q, tr, t.path, LineLocation(number));
      image.camera_id = static_cast<uint32_t>(ToInt(tokens[8], t.path, number, "camera id"));
      image.name = tokens[9];
      // The points line follows immediately and may be empty (COLMAP reads it without skipping).
      const int points_line = number + 1;
      const std::string points = t.next < t.lines.size() ? t.lines[t.next++] : std::string();
      const auto values = SplitTokens(points);
      if (values.size() % 3 != 0)
        throw DataError(t.path, LineLocation(points_line),
                        "POINTS2D must be (X, Y, POINT3D_ID) triples, found " +
                            std::to_string(values.size()) + " values");
      for (size_t k = 0; k < values.size(); k += 3) {
        image.points2d.emplace_back(ParseNumber(values[k], t.path, points_line, "x"),
                                    ParseNumber(values[k + 1], t.path, points_line, "y"));
        image.point3d_ids.push_back(ToInt(values[k + 2], t.path, points_line, "point3D id"));
      }
      if (!InsertById(&model.images, image.image_id, std::move(image)))
        throw DataError(t.path, LineLocation(number), "image id " + tokens[0] + " appears twice");
    }
  }
  {
    const std::string path = (fs::path(dir) / "points3D.txt").string();
    TextLines t{path, ReadLines(path)};
    std::string line;
    int number = 0;
    while (t.NextData(&line, &number)) {
      const auto tokens = SplitTokens(line);
      if (tokens.size() < 8 || (tokens.size() - 8) % 2 != 0)
        throw DataError(path, LineLocation(number),
                        "expected POINT3D_ID X Y Z R G B ERROR TRACK[] (image, point2d pairs)");
      ColmapPoint3D point;
      point.point3d_id = static_cast<uint64_t>(ToInt(tokens[0], path, number, "point3D id"));
      for (int k = 0; k < 3; ++k)
        point.xyz[k] = ParseNumber(tokens[1 + k], path, number, "coordinate");
      if (!point.xyz.allFinite())
        throw DataError(path, LineLocation(number), "point is not finite");
      for (int k = 0; k < 3; ++k)
        point.rgb[k] = static_cast<uint8_t>(ToInt(tokens[4 + k], path, number, "colour"));
      point.error = ParseNumber(tokens[7], path, number, "error");
      for (size_t k = 8; k < tokens.size(); k += 2) {
        point.track.emplace_back(
            static_cast<uint32_t>(ToInt(tokens[k], path, number, "image id")),
            static_cast<uint32_t>(ToInt(tokens[k + 1], path, number, "point2D index")));
      }
      if (!InsertById(&model.points, point.point3d_id, std::move(point)))
        throw DataError(path, LineLocation(number), "point3D id " + tokens[0] + " appears twice");
    }
  }
  ValidateColmapModel(model, dir);
  return model;
}

ColmapModel ReadColmapBinary(const std::string& dir) {
  ColmapModel model;
  {
    BinaryReader in((fs::path(dir) / "cameras.bin").string());
    const uint64_t count = in.Read<uint64_t>("the camera count");
    in.CheckCount(count, 24, "cameras");
    for (uint64_t c = 0; c < count; ++c) {
      const size_t at = in.offset();
      ColmapCamera camera;
      camera.camera_id = in.Read<uint32_t>("a camera id");
      const int32_t model_id = in.Read<int32_t>("a camera model id");
      const CameraModelInfo* info = FindCameraModel(model_id);
      if (!info)
        throw DataError(in.path(), ByteLocation(at + 4),
                        "unknown camera model id " + std::to_string(model_id));
      const uint64_t width = in.Read<uint64_t>("a width"), height = in.Read<uint64_t>("a height");
      std::vector<double> params(info->num_params);
      for (double& p : params) p = in.Read<double>("camera parameters");
      camera.intrinsics =
          MakeIntrinsics(info->name, static_cast<int64_t>(width), static_cast<int64_t>(height),
                         params, in.path(), ByteLocation(at));
      if (!InsertById(&model.cameras, camera.camera_id, std::move(camera)))
        throw DataError(in.path(), ByteLocation(at),
                        "camera id " + std::to_string(camera.camera_id) + " appears twice");
    }
    in.ExpectEnd();
  }
  {
    BinaryReader in((fs::path(dir) / "images.bin").string());
    const uint64_t count = in.Read<uint64_t>("the image count");
    in.CheckCount(count, 64 + 1 + 8, "images");
    for (uint64_t i = 0; i < count; ++i) {
      const size_t at = in.offset();
      ColmapImage image;
      image.image_id = in.Read<uint32_t>("an image id");
      double q[4], t[3];
      for (double& v : q) v = in.Read<double>("a quaternion");
      for (double& v : t) v = in.Read<double>("a translation");
      image.cam_from_world = PoseFromValues(q, t, in.path(), ByteLocation(at));
      image.camera_id = in.Read<uint32_t>("a camera id");
      image.name = in.ReadString("an image name");
      const uint64_t num_points = in.Read<uint64_t>("a POINTS2D count");
      in.CheckCount(num_points, 24, "POINTS2D");
      image.points2d.reserve(num_points);
      image.point3d_ids.reserve(num_points);
      for (uint64_t k = 0; k < num_points; ++k) {
        const double x = in.Read<double>("a point2D x"), y = in.Read<double>("a point2D y");
        image.points2d.emplace_back(x, y);
        const uint64_t id = in.Read<uint64_t>("a point3D id");
        image.point3d_ids.push_back(id == UINT64_MAX ? -1 : static_cast<int64_t>(id));
      }
      if (!InsertById(&model.images, image.image_id, std::move(image)))
        throw DataError(in.path(), ByteLocation(at),
                        "image id " + std::to_string(image.image_id) + " appears twice");
    }
    in.ExpectEnd();
  }
  {
    BinaryReader in((fs::path(dir) / "points3D.bin").string());
    const uint64_t count = in.Read<uint64_t>("the point count");
    in.CheckCount(count, 43 + 8, "points3D");
    for (uint64_t p = 0; p < count; ++p) {
      const size_t at = in.offset();
      ColmapPoint3D point;
      point.point3d_id = in.Read<uint64_t>("a point3D id");
      for (int k = 0; k < 3; ++k) point.xyz[k] = in.Read<double>("a coordinate");
      if (!point.xyz.allFinite())
        throw DataError(in.path(), ByteLocation(at), "point is not finite");
      for (int k = 0; k < 3; ++k) point.rgb[k] = in.Read<uint8_t>("a colour");
      point.error = in.Read<double>("an error");
      const uint64_t length = in.Read<uint64_t>("a track length");
      in.CheckCount(length, 8, "track elements");
      point.track.reserve(length);
      for (uint64_t k = 0; k < length; ++k) {
        const uint32_t image_id = in.Read<uint32_t>("a track image id");
        point.track.emplace_back(image_id, in.Read<uint32_t>("a track point2D index"));
      }
      if (!InsertById(&model.points, point.point3d_id, std::move(point)))
        throw DataError(in.path(), ByteLocation(at),
                        "point3D id " + std::to_string(point.point3d_id) + " appears twice");
    }
    in.ExpectEnd();
  }
  ValidateColmapModel(model, dir);
  return model;
}

bool HasColmapModel(const std::string& dir) {
  return fs::exists(fs::path(dir) / "cameras.bin") || fs::exists(fs::path(dir) / "cameras.txt");
}

std::vector<std::string> ColmapModelSubfolders(const std::string& dir) {
  std::vector<std::string> names;
  if (!fs::is_directory(dir)) return names;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_directory() && HasColmapModel(e.path().string()))
      names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end(), [](const std::string& a, const std::string& b) {
    return a.size() != b.size() ? a.size() < b.size() : a < b;
  });
  return names;
}

ColmapModel ReadColmapModel(const std::string& dir) {
  if (!fs::is_directory(dir)) throw DataError(dir, "", "COLMAP model folder does not exist");
  if (fs::exists(fs::path(dir) / "cameras.bin")) return ReadColmapBinary(dir);
  if (fs::exists(fs::path(dir) / "cameras.txt")) return ReadColmapText(dir);
  throw DataError(dir, "", "no COLMAP model here (neither cameras.bin nor cameras.txt)");
}

void ValidateColmapModel(const ColmapModel& model, const std::string& dir) {
  // The message is built only for an offending value (a string per point is a large model's cost).
  auto check_magnitude = [&](const Eigen::Vector3d& v, const auto& what) {
    for (int k = 0; k < 3; ++k) {
      if (!(std::abs(v[k]) <= kMaxSceneCoordinate)) {
        std::ostringstream text;
        text << what() << ": coordinate " << v[k] << " is beyond +-" << kMaxSceneCoordinate
             << " (a corrupt value? scene coordinates of that size break the spatial indexes)";
        throw DataError(dir, "", text.str());
      }
    }
  };
  for (const auto& entry : model.points)
    check_magnitude(entry.second.xyz, [&] { return "point3D " + std::to_string(entry.first); });
  for (const auto& entry : model.images)
    check_magnitude(entry.second.cam_from_world.translation, [&] {
      return "image " + std::to_string(entry.first) + " (" + entry.second.name + ") translation";
    });
  // Every observed point must exist: one map lookup per observation is most of a large model's
  // read time, so the ids go into a bitmap (ids up to 64x the count, the usual case) or a sorted
  // vector.
  uint64_t max_id = 0;
  for (const auto& entry : model.points) max_id = std::max(max_id, entry.first);
  const bool use_bitmap = max_id / 64 <= model.points.size() + 1024;
  std::vector<uint64_t> bitmap(use_bitmap ? max_id / 64 + 1 : 0, 0), sorted_ids;
  if (use_bitmap) {
    for (const auto& entry : model.points)
      bitmap[entry.first >> 6] |= uint64_t{1} << (entry.first & 63);
  } else {
    sorted_ids.reserve(model.points.size());
    for (const auto& entry : model.points) sorted_ids.push_back(entry.first);  // map order: sorted
  }
  auto has_point = [&](uint64_t id) {
    if (use_bitmap) return id <= max_id && ((bitmap[id >> 6] >> (id & 63)) & 1) != 0;
    return std::binary_search(sorted_ids.begin(), sorted_ids.end(), id);
  };
  for (const auto& [id, image] : model.images) {
    if (!model.cameras.count(image.camera_id))
      throw DataError(dir, "",
                      "image " + std::to_string(id) + " (" + image.name + ") uses camera " +
                          std::to_string(image.camera_id) + ", which the model does not have");
    for (int64_t point : image.point3d_ids) {
      if (point >= 0 && !has_point(static_cast<uint64_t>(point)))
        throw DataError(dir, "",
                        "image " + std::to_string(id) + " (" + image.name + ") observes point3D " +
                            std::to_string(point) + ", which the model does not have");
    }
  }
}

void WriteColmapText(const std::string& dir, const ColmapModel& model) {
  fs::create_directories(dir);
  std::ostringstream cameras, images, points;
  cameras << std::setprecision(17) << "# Camera list with one line of data per camera:\n"
          << "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: "
          << model.cameras.size() << "\n";
  for (const auto& [id, camera] : model.cameras) {
    cameras << id << " " << camera.intrinsics.model << " " << camera.intrinsics.width << " "
            << camera.intrinsics.height;
    for (double p : camera.intrinsics.params) cameras << " " << p;
    cameras << "\n";
  }
  images << std::setprecision(17) << "# Image list with two lines of data per image:\n"
         << "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, "
            "POINT3D_ID)\n"
         << "# Number of images: " << model.images.size() << "\n";
  for (const auto& [id, image] : model.images) {
    const auto& q = image.cam_from_world.rotation;
    const auto& t = image.cam_from_world.translation;
    images << id << " " << q.w() << " " << q.x() << " " << q.y() << " " << q.z() << " " << t.x()
           << " " << t.y() << " " << t.z() << " " << image.camera_id << " " << image.name << "\n";
    for (size_t k = 0; k < image.points2d.size(); ++k) {
      images << (k ? " " : "") << image.points2d[k].x() << " " << image.points2d[k].y() << " "
             << image.point3d_ids[k];
    }
    images << "\n";
  }
  points << std::setprecision(17) << "# 3D point list with one line of data per point:\n"
         << "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
         << "# Number of points: " << model.points.size() << "\n";
  for (const auto& [id, point] : model.points) {
    points << id << " " << point.xyz.x() << " " << point.xyz.y() << " " << point.xyz.z() << " "
           << int(point.rgb[0]) << " " << int(point.rgb[1]) << " " << int(point.rgb[2]) << " "
           << point.error;
    for (const auto& [image, index] : point.track) points << " " << image << " " << index;
    points << "\n";
  }
  WriteFileAtomically((fs::path(dir) / "cameras.txt").string(), cameras.str());
  WriteFileAtomically((fs::path(dir) / "images.txt").string(), images.str());
  WriteFileAtomically((fs::path(dir) / "points3D.txt").string(), points.str());
}

void WriteColmapBinary(const std::string& dir, const ColmapModel& model) {
  fs::create_directories(dir);
  std::string cameras, images, points;
  Append<uint64_t>(&cameras, model.cameras.size());
  for (const auto& [id, camera] : model.cameras) {
    Append<uint32_t>(&cameras, id);
    Append<int32_t>(&cameras, FindCameraModel(camera.intrinsics.model)->id);
    Append<uint64_t>(&cameras, camera.intrinsics.width);
    Append<uint64_t>(&cameras, camera.intrinsics.height);
    for (double p : camera.intrinsics.params) Append<double>(&cameras, p);
  }
  // Sized up front: a large model's strings would otherwise be copied as they grow.
  size_t images_bytes = 8, points_bytes = 8;
  for (const auto& [id, image] : model.images)
    images_bytes += 4 + 56 + 4 + image.name.size() + 1 + 8 + 24 * image.points2d.size();
  for (const auto& [id, point] : model.points) points_bytes += 43 + 8 + 8 * point.track.size();
  images.reserve(images_bytes);
  points.reserve(points_bytes);
  Append<uint64_t>(&images, model.images.size());
  for (const auto& [id, image] : model.images) {
    Append<uint32_t>(&images, id);
    const auto& q = image.cam_from_world.rotation;
    const auto& t = image.cam_from_world.translation;
    for (double v : {q.w(), q.x(), q.y(), q.z(), t.x(), t.y(), t.z()}) Append<double>(&images, v);
    Append<uint32_t>(&images, image.camera_id);
    images.append(image.name);
    images.push_back('\0');
    Append<uint64_t>(&images, image.points2d.size());
    for (size_t k = 0; k < image.points2d.size(); ++k) {
      Append<double>(&images, image.points2d[k].x());
      Append<double>(&images, image.points2d[k].y());
      Append<uint64_t>(&images, image.point3d_ids[k] < 0
                                    ? UINT64_MAX
                                    : static_cast<uint64_t>(image.point3d_ids[k]));
    }
  }
  Append<uint64_t>(&points, model.points.size());
  for (const auto& [id, point] : model.points) {
    Append<uint64_t>(&points, id);
    for (int k = 0; k < 3; ++k) Append<double>(&points, point.xyz[k]);
    for (int k = 0; k < 3; ++k) Append<uint8_t>(&points, point.rgb[k]);
    Append<double>(&points, point.error);
    Append<uint64_t>(&points, point.track.size());
    for (const auto& [image, index] : point.track) {
      Append<uint32_t>(&points, image);
      Append<uint32_t>(&points, index);
    }
  }
  WriteFileAtomically((fs::path(dir) / "cameras.bin").string(), cameras);
  WriteFileAtomically((fs::path(dir) / "images.bin").string(), images);
  WriteFileAtomically((fs::path(dir) / "points3D.bin").string(), points);
}

}  // namespace xvc
