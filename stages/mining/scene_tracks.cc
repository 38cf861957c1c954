#include "stages/mining/scene_tracks.h"

#include <filesystem>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/kapture.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

// Catalogue images by every '/'-separated suffix of their path ("a/b/c.jpg", "b/c.jpg", "c.jpg"),
// so a model's image name (relative to its image folder) finds its image. A suffix that two
// images share maps to none.
std::unordered_map<std::string, int64_t> ImagesBySuffix(const std::vector<ImageRecord>& images) {
  std::unordered_map<std::string, int64_t> by_suffix;
  for (const ImageRecord& image : images) {
    const std::string& path = image.path;
    for (size_t start = 0; start != std::string::npos;) {
      const std::string suffix = path.substr(start);
      auto [it, inserted] = by_suffix.emplace(suffix, image.image_id);
      if (!inserted && it->second != image.image_id) it->second = -1;
      const size_t slash = path.find('/', start);
      start = slash == std::string::npos ? std::string::npos : slash + 1;
    }
  }
  return by_suffix;
}

int64_t FindImage(const std::unordered_map<std::string, int64_t>& by_suffix,
                  const std::string& name) {
  const auto it = by_suffix.find(name);
  return it == by_suffix.end() ? -1 : it->second;
}

}  // namespace

bool KindHasTracks(const std::string& dataset_kind) {
  return dataset_kind == "colmap" || dataset_kind == "megadepth" || dataset_kind == "kapture";
}

SceneTracks LoadSceneTracks(const DatasetRecord& dataset, const SceneRecord& scene,
                            const std::vector<ImageRecord>& images) {
  SceneTracks tracks;
  if (!KindHasTracks(dataset.kind) || scene.geometry_path.empty()) return tracks;
  const std::string path = (fs::path(dataset.root) / scene.geometry_path).string();
  const auto by_suffix = ImagesBySuffix(images);
  std::unordered_map<int64_t, const ImageRecord*> image_of;
  for (const ImageRecord& image : images) image_of[image.image_id] = &image;

  if (dataset.kind == "kapture") {
    const KaptureDataset kapture = ReadKapture(path);
    const KaptureObservations observations = ReadKaptureObservations(path);
    if (observations.tracks.empty()) return tracks;
    // Keypoint files per (type, image), read once; absent files fall back to projection.
    std::map<std::pair<std::string, std::string>, std::optional<std::vector<Eigen::Vector2d>>>
        keypoints;
    bool any_projected = false, any_observed = false;
    std::unordered_map<int64_t, double> max_radius_of;  // image id -> MaxNormalizedRadius()
    for (const auto& track : observations.tracks) {
      if (track.point3d_id >= static_cast<int64_t>(kapture.points3d.size()))
        throw DataError(path + "/reconstruction/observations.txt", "",
                        "point3d_id " + std::to_string(track.point3d_id) +
                            " is not a row of points3d.txt (" +
                            std::to_string(kapture.points3d.size()) + " rows)");
      ++tracks.num_points;
      tracks.points_world[track.point3d_id] = kapture.points3d[track.point3d_id];
      for (const auto& view : track.views) {
        const int64_t image_id = FindImage(by_suffix, view.image_path);
        if (image_id < 0) continue;
        const auto key = std::make_pair(track.keypoints_type, view.image_path);
        auto it = keypoints.find(key);
        if (it == keypoints.end())
          it = keypoints
                   .emplace(key, ReadKaptureKeypoints(path, track.keypoints_type, view.image_path))
                   .first;
        Eigen::Vector2d pixel;
        if (it->second) {
          if (view.keypoint_id >= static_cast<int64_t>(it->second->size()))
            throw DataError(path + "/reconstruction/observations.txt", "",
                            "feature_id " + std::to_string(view.keypoint_id) + " of " +
                                view.image_path + " is beyond its " +
                                std::to_string(it->second->size()) + " keypoints");
          pixel = (*it->second)[view.keypoint_id];
          any_observed = true;
        } else {
          const ImageRecord& image = *image_of.at(image_id);
          auto radius = max_radius_of.find(image_id);
          if (radius == max_radius_of.end())
            radius =
                max_radius_of.emplace(image_id, image.Intrinsics().MaxNormalizedRadius()).first;
          const auto projected = image.Intrinsics().Project(
              image.cam_from_world * kapture.points3d[track.point3d_id], radius->second);
          if (!projected || projected->x() < 0 || projected->y() < 0 ||
              projected->x() >= image.width || projected->y() >= image.height)
            continue;
          pixel = *projected;
          any_projected = true;
        }
        tracks.observations[image_id].push_back({pixel.cast<float>(), track.point3d_id});
        ++tracks.num_observations;
      }
    }
    tracks.positions =
        any_projected ? (any_observed ? "observations+projected" : "projected") : "observations";
  } else {
    const ColmapModel model = ReadColmapModel(path);
    tracks.num_points = static_cast<int64_t>(model.points.size());
    for (const auto& [id, point] : model.points)
      tracks.points_world[static_cast<int64_t>(id)] = point.xyz;
    for (const auto& [id, colmap_image] : model.images) {
      const int64_t image_id = FindImage(by_suffix, colmap_image.name);
      if (image_id < 0) continue;
      std::vector<Observation>& out = tracks.observations[image_id];
      for (size_t k = 0; k < colmap_image.points2d.size(); ++k) {
        if (colmap_image.point3d_ids[k] < 0) continue;
        out.push_back({colmap_image.points2d[k].cast<float>(), colmap_image.point3d_ids[k]});
        ++tracks.num_observations;
      }
    }
    tracks.positions = "observations";
  }
  for (auto& [image_id, observations] : tracks.observations) NormaliseObservations(&observations);
  for (const ImageRecord& image : images)
    if (!tracks.observations.count(image.image_id)) ++tracks.images_without_observations;
  return tracks;
}

std::vector<Correspondence> ProjectIntoImage(
    const std::vector<Observation>& evaluation1,
    const std::unordered_map<int64_t, Eigen::Vector3d>& points_world, const ImageRecord& image2) {
  std::vector<Correspondence> projected;
  const CameraIntrinsics intrinsics = image2.Intrinsics();
  const double max_radius = intrinsics.MaxNormalizedRadius();
  for (const Observation& o : evaluation1) {
    const auto point = points_world.find(o.point_id);
    if (point == points_world.end()) continue;
    const auto pixel2 = intrinsics.Project(image2.cam_from_world * point->second, max_radius);
    if (!pixel2 || !(pixel2->x() >= 0 && pixel2->y() >= 0 && pixel2->x() < image2.width &&
                     pixel2->y() < image2.height))
      continue;
    projected.push_back({o.pixel, pixel2->cast<float>(), MatchKind::kTrack});
  }
  return projected;
}

}  // namespace xvc
