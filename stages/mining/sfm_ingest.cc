#include "stages/mining/sfm_ingest.h"

#include <algorithm>
#include <filesystem>
#include <regex>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "geometry/kapture.h"
#include "geometry/streetview.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

// "2026-12-22T11:57:20.123Z", as NowIso8601 writes it.
bool IsIsoTimestamp(const std::string& text) {
  static const std::regex kIso(R"(\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d{1,9})?Z)");
  return std::regex_match(text, kIso);
}

void CheckImageFile(const fs::path& file, int width, int height, bool check) {
  if (!fs::exists(file)) throw DataError(file.string(), "", "image file is missing");
  if (!check) return;
  const ImageHeader header = CheckImage(file.string());
  if (header.width != width || header.height != height)
    throw DataError(file.string(), "",
                    "image is " + std::to_string(header.width) + "x" +
                        std::to_string(header.height) + " but its camera says " +
                        std::to_string(width) + "x" + std::to_string(height));
}

// An image record of a posed camera; checks the file when asked.
ImageRecord PosedImage(const fs::path& root, const std::string& path,
                       const CameraIntrinsics& camera, const Rigid3d& cam_from_world,
                       const std::string& session, bool check) {
  if (!StaysUnderBase(path))
    throw DataError(
        (root / path).lexically_normal().string(), "",
        "image path '" + path + "' of the model leaves the dataset root (absolute or with '..')");
  CheckImageFile(root / path, camera.width, camera.height, check);
  ImageRecord image;
  image.path = path;
  image.width = camera.width;
  image.height = camera.height;
  image.camera_model = camera.model;
  image.params = camera.params;
  image.cam_from_world = cam_from_world;
  image.session = session;
  return image;
}

}  // namespace

std::string SfmIngestOptions::Check() const {
  if (!(session_gap_s > 0))
    return "session_gap_s must be > 0, got " + std::to_string(session_gap_s);
  if (!(streetview_fov_deg > 1 && streetview_fov_deg < 179))
    return "streetview_fov_deg must be in (1, 179), got " + std::to_string(streetview_fov_deg);
  return "";
}

namespace {

bool HasMetadataFiles(const fs::path& dir) {
  if (!fs::is_directory(dir)) return false;
  for (const auto& entry : fs::directory_iterator(dir))
    if (entry.path().extension() == ".txt") return true;
  return false;
}

// A 3D Street View dataset folder: every <4 x 7 digits>.txt with its .jpg. Positions in ENU metres
// around the mean camera position; targets (ENU point, normal facing the camera) go to the scene
// info for the pseudo point cloud.
IngestedScene ReadStreetViewUnit(const fs::path& dir, const std::string& relative,
                                 const SfmIngestOptions& options) {
  std::vector<std::pair<std::string, StreetViewRecord>> records;
  int unrecognised = 0;
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(dir))
    if (entry.path().extension() == ".txt") files.push_back(entry.path());
  std::sort(files.begin(), files.end());
  for (const fs::path& file : files) {
    StreetViewName name;
    if (!ParseStreetViewName(file.stem().string(), &name)) {
      ++unrecognised;
      continue;
    }
    records.emplace_back(file.stem().string(), ReadStreetViewMetadata(file.string()));
  }
  if (records.empty())
    throw DataError(dir.string(), "", "no Street View metadata (<7 digits>_x4.txt) in the folder");
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& [stem, r] : records) mean += r.camera_lla;
  mean /= static_cast<double>(records.size());
  const EnuFrame frame(mean);
  IngestedScene scene;
  nlohmann::json targets = nlohmann::json::object();
  const double half_fov = options.streetview_fov_deg * M_PI / 360.0;
  for (const auto& [stem, r] : records) {
    const fs::path image_path = dir / (stem + ".jpg");
    int width = 640, height = 640;
    if (options.check_images) {
      const ImageHeader header = CheckJpeg(image_path.string());
      width = header.width;
      height = header.height;
    } else if (!fs::exists(image_path)) {
      throw DataError(image_path.string(), "", "image missing beside its metadata");
    }
    const Eigen::Vector3d camera = frame.FromGeodetic(r.camera_lla);
    ImageRecord image;
    image.path = relative + "/" + stem + ".jpg";
    image.width = width;
    image.height = height;
    image.camera_model = "PINHOLE";
    const double f = 0.5 * width / std::tan(half_fov);
    image.params = {f, f, 0.5 * width, 0.5 * height};
    image.cam_from_world = StreetViewCamFromWorld(camera, r.heading_deg, r.pitch_deg, r.roll_deg);
    image.session = "view " + std::to_string(r.view_id);
    scene.images.push_back(image);
    const std::string key = std::to_string(r.target_id);
    if (!targets.contains(key)) {
      const Eigen::Vector3d target = frame.FromGeodetic(r.target_lla);
      Eigen::Vector3d normal = r.target_normal.normalized();
      if (normal.dot(camera - target) < 0) normal = -normal;  // face the camera
      targets[key] = {target.x(), target.y(), target.z(), normal.x(), normal.y(), normal.z()};
    }
  }
  scene.info = {{"images", scene.images.size()},
                {"targets", targets},
                {"enu_origin_lla", {mean.x(), mean.y(), mean.z()}},
                {"fov_deg", options.streetview_fov_deg},
                {"unrecognised_names", unrecognised}};
  return scene;
}

}  // namespace

std::vector<SfmUnit> ExpandSfmScene(const DatasetManifest& manifest, const std::string& folder) {
  const fs::path root(manifest.root);
  std::vector<SfmUnit> units;
  if (manifest.kind == "streetview") {
    // One dataset folder (a tar); some extractions nest it twice (0088/0088/).
    std::string path = folder;
    if (!HasMetadataFiles(root / folder) &&
        HasMetadataFiles(root / folder / fs::path(folder).filename()))
      path = folder + "/" + fs::path(folder).filename().string();
    units.push_back({folder, path, path, path, {}});
    return units;
  }
  if (manifest.kind == "kapture") {
    const auto group = manifest.scene_groups.find(folder);
    if (group != manifest.scene_groups.end()) {
      const std::string& first = group->second.front();
      SfmUnit unit{folder, first, first, first + "/sensors/records_data", group->second};
      units.push_back(unit);
      return units;
    }
    units.push_back({folder,
                     folder,
                     fs::exists(root / folder / "sensors" / "sensors.txt") ? folder : "",
                     folder + "/sensors/records_data",
                     {}});
    return units;
  }
  const std::string images = folder + "/images";
  if (manifest.kind == "megadepth") {
    for (const std::string& k :
         ColmapModelSubfolders((root / folder / "sparse" / "manhattan").string()))
      units.push_back({folder + "/" + k, folder, folder + "/sparse/manhattan/" + k, images, {}});
  } else if (HasColmapModel((root / folder / "sparse").string())) {
    units.push_back({folder, folder, folder + "/sparse", images, {}});
  } else if (HasColmapModel((root / folder / "reconstruction").string())) {
    // kapture_export_colmap's layout (and kapture's samples): <scene>/{images/, reconstruction/}.
    units.push_back({folder, folder, folder + "/reconstruction", images, {}});
  } else {
    for (const std::string& k : ColmapModelSubfolders((root / folder / "sparse").string()))
      units.push_back({folder + "/" + k, folder, folder + "/sparse/" + k, images, {}});
  }
  if (units.empty()) units.push_back({folder, folder, "", images, {}});
  return units;
}

IngestedScene ReadSfmUnit(const DatasetManifest& manifest, const SfmUnit& unit,
                          const SfmIngestOptions& options) {
  const fs::path root(manifest.root);
  if (!fs::is_directory(root / unit.scene_path))
    throw DataError((root / unit.scene_path).string(), "", "scene folder does not exist");
  IngestedScene scene;
  if (unit.model_path.empty()) {
    const std::string where = manifest.kind == "megadepth" ? "sparse/manhattan/<k>/"
                              : manifest.kind == "kapture"
                                  ? "sensors/sensors.txt"
                                  : "sparse/, sparse/<k>/ or reconstruction/";
    throw DataError((root / unit.scene_path).string(), "",
                    "no " + manifest.kind + " model (" + where + ")");
  }
  if (manifest.kind == "streetview")
    return ReadStreetViewUnit(root / unit.scene_path, unit.scene_path, options);
  if (manifest.kind == "kapture") {
    // One root, or every root of a scene group (each its own sessions, named after the root).
    const bool grouped = !unit.kapture_roots.empty();
    const std::vector<std::string> roots =
        grouped ? unit.kapture_roots : std::vector<std::string>{unit.model_path};
    size_t num_records = 0, num_points = 0;
    int sessions = 0, without_pose = 0, not_cameras = 0;
    nlohmann::json per_root = nlohmann::json::array();
    for (const std::string& kapture_root : roots) {
      if (!fs::exists(root / kapture_root / "sensors" / "sensors.txt"))
        throw DataError((root / kapture_root).string(), "",
                        "not a kapture root (sensors/sensors.txt is missing)");
      const KaptureDataset kapture = ReadKapture((root / kapture_root).string());
      const std::string images_path =
          grouped ? kapture_root + "/sensors/records_data" : unit.images_path;
      const std::string session_prefix = grouped ? kapture_root : unit.scene;
      std::vector<KaptureImageRecord> records = kapture.images;
      std::stable_sort(records.begin(), records.end(),
                       [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
      int64_t max_timestamp = 0;
      for (const auto& r : records) max_timestamp = std::max(max_timestamp, r.timestamp);
      const double seconds_per_tick = max_timestamp > 1e14   ? 1e-6
                                      : max_timestamp > 1e11 ? 1e-3
                                                             : 1.0;
      int session = 0;
      const size_t images_before = scene.images.size();
      for (size_t k = 0; k < records.size(); ++k) {
        const KaptureImageRecord& record = records[k];
        if (k > 0 && (record.timestamp - records[k - 1].timestamp) * seconds_per_tick >
                         options.session_gap_s)
          ++session;
        const auto sensor = kapture.sensors.find(record.device_id);
        if (sensor == kapture.sensors.end() || !sensor->second.camera) {
          ++not_cameras;
          continue;
        }
        const auto pose = kapture.SensorFromWorld(record.timestamp, record.device_id);
        if (!pose) {
          ++without_pose;
          continue;
        }
        ImageRecord image =
            PosedImage(root, images_path + "/" + record.image_path, *sensor->second.camera, *pose,
                       session_prefix + "#" + std::to_string(session), options.check_images);
        image.timestamp_s = record.timestamp * seconds_per_tick;
        scene.images.push_back(image);
      }
      num_records += records.size();
      num_points += kapture.points3d.size();
      sessions += records.empty() ? 0 : session + 1;
      per_root.push_back({{"root", kapture_root},
                          {"records", records.size()},
                          {"images", scene.images.size() - images_before},
                          {"sessions", records.empty() ? 0 : session + 1}});
    }
    scene.info = {{"records", num_records},      {"without_pose", without_pose},
                  {"not_a_camera", not_cameras}, {"sessions", sessions},
                  {"points3d", num_points},      {"images", scene.images.size()}};
    if (grouped) scene.info["kapture_roots"] = per_root;
  } else {
    const ColmapModel model = ReadColmapModel((root / unit.model_path).string());
    for (const auto& [id, colmap_image] : model.images) {
      scene.images.push_back(PosedImage(root, unit.images_path + "/" + colmap_image.name,
                                        model.cameras.at(colmap_image.camera_id).intrinsics,
                                        colmap_image.cam_from_world, unit.scene,
                                        options.check_images));
    }
    scene.info = {{"images", scene.images.size()},
                  {"cameras", model.cameras.size()},
                  {"points3d", model.points.size()}};
    // xvc-sfm's account of the photos it gave COLMAP, for the report's funnel. Read as untrusted:
    // anything but a count and a list of names is ignored.
    const fs::path sfm_summary = root / unit.scene_path / ".xvc-sfm" / "summary.json";
    if (fs::is_regular_file(sfm_summary) && fs::file_size(sfm_summary) < (16u << 20)) {
      const nlohmann::json s =
          nlohmann::json::parse(ReadFileToString(sfm_summary.string()), nullptr, false);
      if (s.is_object() && s.contains("photos") && s["photos"].is_number_unsigned() &&
          s.contains("unregistered") && s["unregistered"].is_array()) {
        nlohmann::json names = nlohmann::json::array();
        for (const auto& name : s["unregistered"])
          if (name.is_string()) names.push_back(name);
        scene.info["sfm"] = {{"photos", s["photos"]}, {"unregistered", names}};
        // The run: its times must be ISO 8601 strings and its configuration an object.
        auto time = [](const nlohmann::json& run, const char* key) {
          const nlohmann::json value = run.value(key, nlohmann::json());
          return value.is_string() && value.get<std::string>().size() <= 40 &&
                         IsIsoTimestamp(value.get<std::string>())
                     ? value.get<std::string>()
                     : std::string();
        };
        if (s.contains("run") && s["run"].is_object() && s["run"].contains("config") &&
            s["run"]["config"].is_object()) {
          const nlohmann::json& run = s["run"];
          const std::string started = time(run, "started"), finished = time(run, "finished");
          if (!started.empty() && !finished.empty()) {
            scene.sfm_run = {{"config", run["config"]},
                             {"started", started},
                             {"finished", finished},
                             {"photos", s["photos"]},
                             {"unregistered", names.size()}};
            for (const char* key : {"models", "registered", "points"})
              if (run.contains(key) && run[key].is_number_unsigned()) scene.sfm_run[key] = run[key];
            if (run.contains("steps") && run["steps"].is_object())
              scene.sfm_run["config"]["step_times"] = run["steps"];
          }
        }
      }
    }
  }
  if (scene.images.empty())
    throw DataError((root / unit.model_path).string(), "", "no posed image in the model");
  return scene;
}

}  // namespace xvc
