#include "stages/runtime/sfm_ingest.h"

#include <algorithm>
#include <filesystem>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/image_check.h"
#include "geometry/kapture.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

bool HasColmapModel(const fs::path& dir) {
  return fs::exists(dir / "cameras.bin") || fs::exists(dir / "cameras.txt");
}

// Sub-folders holding a model, in numeric order when their names are numbers.
std::vector<std::string> ModelSubfolders(const fs::path& dir) {
  std::vector<std::string> names;
  if (!fs::is_directory(dir)) return names;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_directory() && HasColmapModel(e.path())) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end(), [](const std::string& a, const std::string& b) {
    return a.size() != b.size() ? a.size() < b.size() : a < b;
  });
  return names;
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
  return "";
}

std::vector<SfmUnit> ExpandSfmScene(const DatasetManifest& manifest, const std::string& folder) {
  const fs::path root(manifest.root);
  std::vector<SfmUnit> units;
  if (manifest.kind == "kapture") {
    units.push_back({folder, folder,
                     fs::exists(root / folder / "sensors" / "sensors.txt") ? folder : "",
                     folder + "/sensors/records_data"});
    return units;
  }
  const std::string images = folder + "/images";
  if (manifest.kind == "megadepth") {
    for (const std::string& k : ModelSubfolders(root / folder / "sparse" / "manhattan"))
      units.push_back({folder + "/" + k, folder, folder + "/sparse/manhattan/" + k, images});
  } else if (HasColmapModel(root / folder / "sparse")) {
    units.push_back({folder, folder, folder + "/sparse", images});
  } else {
    for (const std::string& k : ModelSubfolders(root / folder / "sparse"))
      units.push_back({folder + "/" + k, folder, folder + "/sparse/" + k, images});
  }
  if (units.empty()) units.push_back({folder, folder, "", images});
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
                              : manifest.kind == "kapture" ? "sensors/sensors.txt"
                                                           : "sparse/ or sparse/<k>/";
    throw DataError((root / unit.scene_path).string(), "",
                    "no " + manifest.kind + " model (" + where + ")");
  }
  if (manifest.kind == "kapture") {
    const KaptureDataset kapture = ReadKapture((root / unit.model_path).string());
    std::vector<KaptureImageRecord> records = kapture.images;
    std::stable_sort(records.begin(), records.end(),
                     [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
    int64_t max_timestamp = 0;
    for (const auto& r : records) max_timestamp = std::max(max_timestamp, r.timestamp);
    const double seconds_per_tick = max_timestamp > 1e14 ? 1e-6 : max_timestamp > 1e11 ? 1e-3 : 1.0;
    int session = 0, without_pose = 0, not_cameras = 0;
    for (size_t k = 0; k < records.size(); ++k) {
      const KaptureImageRecord& record = records[k];
      if (k > 0 &&
          (record.timestamp - records[k - 1].timestamp) * seconds_per_tick > options.session_gap_s)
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
          PosedImage(root, unit.images_path + "/" + record.image_path, *sensor->second.camera,
                     *pose, unit.scene + "#" + std::to_string(session), options.check_images);
      image.timestamp_s = record.timestamp * seconds_per_tick;
      scene.images.push_back(image);
    }
    scene.info = {
        {"records", records.size()},           {"without_pose", without_pose},
        {"not_a_camera", not_cameras},         {"sessions", records.empty() ? 0 : session + 1},
        {"points3d", kapture.points3d.size()}, {"images", scene.images.size()}};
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
  }
  if (scene.images.empty())
    throw DataError((root / unit.model_path).string(), "", "no posed image in the model");
  return scene;
}

}  // namespace xvc
