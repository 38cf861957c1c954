#include "stages/exports/pair_exports.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <unordered_map>

#include "geometry/camera_models.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/exports/npz.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

template <typename T>
void Append(std::vector<uint8_t>* out, T value) {
  const size_t at = out->size();
  out->resize(at + sizeof(T));
  std::memcpy(out->data() + at, &value, sizeof(T));
}

std::string FileName(const std::string& path) { return fs::path(path).filename().string(); }

// One scene's images and pairs, with image indices local to the scene.
struct ScenePairs {
  SceneRecord scene;
  std::vector<ImageRecord> images;
  std::unordered_map<int64_t, int32_t> index_of;  // image_id -> index into images
  std::vector<PairRecord> pairs;                  // by score, best first
};

// The scene-local index of one of a pair's images; a pair naming an image of another scene (a
// damaged or hand-edited catalogue) is an error that says so.
int32_t ImageIndex(const ScenePairs& s, const PairRecord& pair, int64_t image_id,
                   const std::string& catalogue) {
  const auto it = s.index_of.find(image_id);
  if (it == s.index_of.end())
    throw DataError(catalogue, "pair " + std::to_string(pair.pair_id),
                    "names image " + std::to_string(image_id) +
                        ", which is not an image of scene " + s.scene.Unit() +
                        " (a damaged catalogue?)");
  return it->second;
}

std::vector<ScenePairs> LoadScenes(Catalogue* catalogue, const DatasetRecord& dataset,
                                   ExportSummary* summary) {
  std::vector<ScenePairs> scenes;
  for (const SceneRecord& scene : catalogue->Scenes(dataset.name)) {
    if (scene.status != "ok") {
      summary->skipped.push_back(scene.name + ": failed at " + scene.failed_stage);
      continue;
    }
    // Scene names become folders under --out (ARKitScenes layout): never outside it.
    if (dataset.kind == "arkitscenes" && !StaysUnderBase(scene.name)) {
      summary->skipped.push_back(scene.name +
                                 ": the scene name is not a folder below --out; not exported");
      continue;
    }
    ScenePairs s;
    s.scene = scene;
    s.images = catalogue->Images(scene.scene_id);
    for (size_t i = 0; i < s.images.size(); ++i)
      s.index_of[s.images[i].image_id] = static_cast<int32_t>(i);
    s.pairs = catalogue->Pairs(scene.scene_id);
    std::stable_sort(s.pairs.begin(), s.pairs.end(),
                     [](const PairRecord& a, const PairRecord& b) { return a.score > b.score; });
    scenes.push_back(std::move(s));
  }
  return scenes;
}

}  // namespace

DatasetRecord ExportedDataset(Catalogue* catalogue, const std::string& name) {
  const std::vector<DatasetRecord> all = catalogue->Datasets();
  if (name.empty()) {
    if (all.size() == 1) return all[0];
    std::string names;
    for (const DatasetRecord& d : all) names += (names.empty() ? "" : ", ") + d.name;
    throw std::invalid_argument("the catalogue has " + std::to_string(all.size()) + " datasets (" +
                                names + "); name one with --dataset");
  }
  for (const DatasetRecord& d : all)
    if (d.name == name) return d;
  throw std::invalid_argument("no dataset '" + name + "' in " + catalogue->path());
}

std::string Dust3rExportOptions::Check() const {
  std::ostringstream problem;
  if (out.empty()) problem << "out (the folder to write) is required; ";
  if (!split.empty() && split != "Training" && split != "Test")
    problem << "split must be Training or Test, got '" << split << "'; ";
  return JoinedProblems(problem);
}

std::string PairGraphExportOptions::Check() const {
  std::ostringstream problem;
  if (out.empty()) problem << "out (the .npz to write) is required; ";
  if (views != 0 && views < 2)
    problem << "views must be 0 (no tuples) or >= 2, got " << views << "; ";
  if (!(tuple_min_iou >= 0 && tuple_min_iou <= 1))
    problem << "tuple_min_iou must be in [0, 1], got " << tuple_min_iou << "; ";
  return JoinedProblems(problem);
}

std::string SkyDirection(const std::vector<Rigid3d>& cam_from_world) {
  // The mean of the devices' up (-y) and right (+x) axes in the world, compared with world up
  // (+z): the axis nearer the horizon says whether the device was held sideways.
  Eigen::Vector3d up = Eigen::Vector3d::Zero(), right = Eigen::Vector3d::Zero();
  for (const Rigid3d& pose : cam_from_world) {
    const Eigen::Matrix3d world_from_cam = pose.RotationMatrix().transpose();
    up += -world_from_cam.col(1);
    right += world_from_cam.col(0);
  }
  if (!cam_from_world.empty()) {
    up /= static_cast<double>(cam_from_world.size());
    right /= static_cast<double>(cam_from_world.size());
  } else {
    up = -Eigen::Vector3d::UnitY();
    right = Eigen::Vector3d::UnitX();
  }
  auto angle_to_up_deg = [](const Eigen::Vector3d& v) {
    return std::acos(std::clamp(v.z(), -1.0, 1.0)) * 180.0 / M_PI;
  };
  const double up_angle = angle_to_up_deg(up), right_angle = angle_to_up_deg(right);
  if (std::abs(up_angle - 90) < std::abs(right_angle - 90))
    return right_angle > 90 ? "LEFT" : "RIGHT";
  return up_angle > 90 ? "DOWN" : "UP";
}

ExportSummary ExportDust3rPairs(Catalogue* catalogue, const Dust3rExportOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  const DatasetRecord dataset = ExportedDataset(catalogue, options.dataset);
  ExportSummary summary;
  const std::vector<ScenePairs> scenes = LoadScenes(catalogue, dataset, &summary);
  auto exported = [&](const PairRecord& p) { return options.all_candidates || p.selected; };

  if (dataset.kind == "arkitscenes") {
    std::string split = options.split;
    if (split.empty()) {
      const std::string last = fs::path(dataset.root).lexically_normal().filename().string();
      if (last == "Training")
        split = "Training";
      else if (last == "Validation" || last == "Test")
        split = "Test";
      else
        throw std::invalid_argument("dataset " + dataset.name + ": its root (" + dataset.root +
                                    ") is not an ARKitScenes split folder; name the split with "
                                    "--split Training or --split Test");
    }
    const fs::path split_dir = fs::path(options.out) / split;
    nlohmann::json scene_list = nlohmann::json::array();
    for (const ScenePairs& s : scenes) {
      std::vector<std::string> selection;
      std::map<int32_t, int64_t> position;  // scene image index -> index into selection
      std::vector<double> rows;
      for (const PairRecord& p : s.pairs) {
        if (!exported(p)) continue;
        for (const int64_t id : {p.image1_id, p.image2_id}) {
          const int32_t i = ImageIndex(s, p, id, catalogue->path());
          if (position.emplace(i, static_cast<int64_t>(selection.size())).second)
            selection.push_back(FileName(s.images[i].path));
        }
        rows.insert(
            rows.end(),
            {static_cast<double>(position[ImageIndex(s, p, p.image1_id, catalogue->path())]),
             static_cast<double>(position[ImageIndex(s, p, p.image2_id, catalogue->path())]),
             p.score});
      }
      if (rows.empty()) {
        summary.skipped.push_back(s.scene.name + ": no pairs to export");
        continue;
      }
      std::vector<Rigid3d> poses;
      for (const ImageRecord& image : s.images) poses.push_back(image.cam_from_world);
      NpzWriter npz;
      npz.AddStrings("selection", selection);
      npz.AddFloat64("pairs", rows, {static_cast<int64_t>(rows.size() / 3), 3});
      npz.AddStrings("sky_direction_scene", {SkyDirection(poses)});
      npz.Write((split_dir / s.scene.name / "selected_pairs.npz").string());
      scene_list.push_back(s.scene.name);
      ++summary.scenes;
      summary.images += static_cast<int>(selection.size());
      summary.pairs += static_cast<int>(rows.size() / 3);
    }
    fs::create_directories(split_dir);
    const std::string list_path = (split_dir / "scene_list.json").string();
    std::ofstream(list_path + ".partial") << scene_list.dump() << "\n";
    fs::rename(list_path + ".partial", list_path);
    return summary;
  }
  if (dataset.kind == "megadepth") {
    std::vector<std::string> scene_names, image_names;
    std::vector<uint8_t> records;
    for (const ScenePairs& s : scenes) {
      // xvc names a MegaDepth sub-model <scene>/<k>; DUSt3R writes "<scene> <k>".
      const size_t slash = s.scene.name.rfind('/');
      if (slash == std::string::npos) {
        summary.skipped.push_back(s.scene.name +
                                  ": not a MegaDepth sub-model (<scene>/sparse/manhattan/<k>)");
        continue;
      }
      const int64_t scene_index = static_cast<int64_t>(scene_names.size());
      std::map<int32_t, int64_t> position;
      int pairs = 0;
      for (const PairRecord& p : s.pairs) {
        if (!exported(p)) continue;
        int64_t ids[2];
        int k = 0;
        for (const int64_t id : {p.image1_id, p.image2_id}) {
          const int32_t i = ImageIndex(s, p, id, catalogue->path());
          auto [it, added] = position.emplace(i, static_cast<int64_t>(image_names.size()));
          if (added) image_names.push_back(FileName(s.images[i].path));
          ids[k++] = it->second;
        }
        Append(&records, scene_index);
        Append(&records, ids[0]);
        Append(&records, ids[1]);
        Append(&records, p.score);
        ++pairs;
      }
      if (pairs == 0) {
        summary.skipped.push_back(s.scene.name + ": no pairs to export");
        continue;
      }
      scene_names.push_back(s.scene.name.substr(0, slash) + " " + s.scene.name.substr(slash + 1));
      ++summary.scenes;
      summary.images += static_cast<int>(position.size());
      summary.pairs += pairs;
    }
    // DUSt3R's preprocess_megadepth.py reads, under its --megadepth_dir, each image from
    // <scene>/dense<k>/imgs/ and its depth map from <scene>/dense<k>/depths/<stem>.h5
    // (MegaDepth_v1's dense reconstructions), the cameras from
    // <scene>/sparse/manhattan/<k>/{cameras,images}.txt. Said here when the dataset's root lacks
    // any of it (xvc-sfm makes no depth maps), so that the user does not learn it from a traceback.
    std::vector<std::string> lacking;
    for (const std::string& name : scene_names) {
      const std::string scene = name.substr(0, name.find(' ')), k = name.substr(name.find(' ') + 1);
      const fs::path folder = fs::path(dataset.root) / scene;
      std::string missing;
      for (const fs::path& needed :
           {fs::path("dense" + k) / "imgs", fs::path("dense" + k) / "depths",
            fs::path("sparse/manhattan") / k / "cameras.txt",
            fs::path("sparse/manhattan") / k / "images.txt"}) {
        std::error_code error;
        if (!fs::exists(folder / needed, error))
          missing.append((missing.empty() ? "" : ", ") + needed.string());
      }
      if (!missing.empty()) lacking.push_back(scene + "/" + k + " (" + missing + ")");
    }
    if (!lacking.empty()) {
      std::string shown;
      for (size_t i = 0; i < std::min<size_t>(lacking.size(), 3); ++i)
        shown.append((i == 0 ? "" : "; ") + lacking[i]);
      if (lacking.size() > 3) shown.append("; and " + std::to_string(lacking.size() - 3) + " more");
      SPDLOG_WARN(
          "DUSt3R's preprocess_megadepth.py reads each image, its depth map and the cameras under "
          "its --megadepth_dir; {} of {} exported scenes lack some of it under {}: {}. Give DUSt3R "
          "a folder that holds MegaDepth_v1's dense<k> folders beside the SfM models; photos of "
          "your own (xvc-sfm) have no depth maps: export the pair graph (--format pair-graph) "
          "instead, or add COLMAP's dense reconstruction",
          lacking.size(), scene_names.size(), dataset.root, shown);
    }
    NpzWriter npz;
    npz.AddStrings("scenes", scene_names);
    npz.AddStrings("images", image_names);
    npz.AddRecords("pairs",
                   {{"scene_id", "<i8"}, {"im1_id", "<i8"}, {"im2_id", "<i8"}, {"score", "<f8"}},
                   summary.pairs, std::move(records));
    npz.Write((fs::path(options.out) / "megadepth_pairs.npz").string());
    return summary;
  }
  throw std::invalid_argument("dataset " + dataset.name + " is of kind " + dataset.kind +
                              ": DUSt3R has pair loaders for ARKitScenes and MegaDepth only; "
                              "export the pair graph instead (--format pair-graph)");
}

ExportSummary ExportPairGraph(Catalogue* catalogue, const PairGraphExportOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  const DatasetRecord dataset = ExportedDataset(catalogue, options.dataset);
  ExportSummary summary;
  const std::vector<ScenePairs> scenes = LoadScenes(catalogue, dataset, &summary);
  std::vector<std::string> scene_names, image_paths, camera_models;
  std::vector<int64_t> image_scene, image_size, tuples;
  std::vector<double> intrinsics, cam_from_world, tuple_min_score, tuple_min_iou;
  std::vector<uint8_t> records;
  for (const ScenePairs& s : scenes) {
    const auto scene_index = static_cast<int64_t>(scene_names.size());
    const auto offset = static_cast<int64_t>(image_paths.size());
    scene_names.push_back(s.scene.name);
    for (const ImageRecord& image : s.images) {
      image_paths.push_back(image.path);
      camera_models.push_back(image.camera_model);
      image_scene.push_back(scene_index);
      image_size.insert(image_size.end(), {image.width, image.height});
      // fx fy cx cy; NaN for images without a calibration (imported crops: UNKNOWN).
      const Eigen::Vector4d k = image.camera_model == "UNKNOWN"
                                    ? Eigen::Vector4d::Constant(std::nan(""))
                                    : image.Intrinsics().PinholePart();
      intrinsics.insert(intrinsics.end(), {k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1});
      const Eigen::Matrix3d r = image.cam_from_world.RotationMatrix();
      const Eigen::Vector3d& t = image.cam_from_world.translation;
      for (int row = 0; row < 3; ++row)
        cam_from_world.insert(cam_from_world.end(), {r(row, 0), r(row, 1), r(row, 2), t[row]});
      cam_from_world.insert(cam_from_world.end(), {0, 0, 0, 1});
    }
    std::vector<CovisibilityEdge> edges;
    std::vector<std::pair<int32_t, int32_t>> seeds;
    for (const PairRecord& p : s.pairs) {
      const int32_t a = ImageIndex(s, p, p.image1_id, catalogue->path()),
                    b = ImageIndex(s, p, p.image2_id, catalogue->path());
      Append(&records, offset + a);
      Append(&records, offset + b);
      Append(&records, p.iou);
      Append(&records, p.angle_deg);
      Append(&records, p.score);
      Append(&records, static_cast<uint8_t>(p.selected ? 1 : 0));
      edges.push_back({a, b, p.iou, p.score});
      if (p.selected || options.tuple_seeds_all) seeds.emplace_back(a, b);
      ++summary.pairs;
    }
    if (options.views > 0) {
      ViewTupleOptions tuple_options;
      tuple_options.views = options.views;
      tuple_options.min_iou = options.tuple_min_iou;
      for (const ViewTuple& t :
           GrowViewTuples(static_cast<int>(s.images.size()), edges, seeds, tuple_options)) {
        for (const int32_t i : t.images) tuples.push_back(offset + i);
        tuple_min_score.push_back(t.min_score);
        tuple_min_iou.push_back(t.min_iou);
        ++summary.tuples;
      }
    }
    ++summary.scenes;
    summary.images += static_cast<int>(s.images.size());
  }
  const auto n = static_cast<int64_t>(image_paths.size());
  NpzWriter npz;
  npz.AddStrings("dataset", {dataset.name}, /*scalar=*/true);
  npz.AddStrings("kind", {dataset.kind}, /*scalar=*/true);
  npz.AddStrings("root", {dataset.root}, /*scalar=*/true);
  npz.AddStrings("scenes", scene_names);
  npz.AddStrings("images", image_paths);
  npz.AddInt64("image_scene", image_scene, {n});
  npz.AddInt64("image_size", image_size, {n, 2});
  npz.AddStrings("camera_models", camera_models);
  npz.AddFloat64("intrinsics", intrinsics, {n, 3, 3});
  npz.AddFloat64("cam_from_world", cam_from_world, {n, 4, 4});
  npz.AddRecords("pairs",
                 {{"im1", "<i8"},
                  {"im2", "<i8"},
                  {"iou", "<f8"},
                  {"angle_deg", "<f8"},
                  {"score", "<f8"},
                  {"selected", "|b1"}},
                 summary.pairs, std::move(records));
  if (options.views > 0) {
    npz.AddInt64("tuples", tuples, {summary.tuples, options.views});
    npz.AddFloat64("tuple_min_score", tuple_min_score, {summary.tuples});
    npz.AddFloat64("tuple_min_iou", tuple_min_iou, {summary.tuples});
  }
  npz.Write(options.out);
  return summary;
}

}  // namespace xvc
