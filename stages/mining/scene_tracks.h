#pragma once
// The SfM observations of a catalogued scene, per catalogue image: what the crop stage uses as
// correspondences (tracks) and as held-out truth for its crops.

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include "cropping/tracks.h"
#include "stages/catalogue/catalogue.h"

namespace xvc {

struct SceneTracks {
  // image_id -> its observations, normalised (sorted by 3D point id, unique).
  std::unordered_map<int64_t, std::vector<Observation>> observations;
  // How the 2D positions were obtained: "observations" (the model's own 2D points) or "projected"
  // (kapture without keypoint files: the 3D point projected with the image's pose and camera).
  std::string positions;
  // 3D point id -> its position in the model's world frame (every point some image observes).
  std::unordered_map<int64_t, Eigen::Vector3d> points_world;
  int64_t num_points = 0, num_observations = 0;
  int images_without_observations = 0;  // catalogue images the model has no observation for
};

// True when the dataset kind can carry SfM observations (colmap, megadepth, kapture).
bool KindHasTracks(const std::string& dataset_kind);

// Reads the scene's model (COLMAP text/binary at the scene's geometry path, or the kapture root
// there) and maps its images to the catalogue `images` by file path (the model's image name is a
// suffix of the catalogue path). Empty when the kind has no model or the model has no
// observations; DataError naming the file for a malformed model.
SceneTracks LoadSceneTracks(const DatasetRecord& dataset, const SceneRecord& scene,
                            const std::vector<ImageRecord>& images);

// The model's geometry as a second judge of a crop pair, denser than the co-visible tracks: each
// evaluation observation of image 1 (with its 3D point in `points_world`) becomes a
// correspondence to the point's projection into image 2 (image 2's pose and camera in the
// catalogue), kept where that projection lands inside image 2, whether or not image 2 observes the
// point. Scored with ScoreCropWithTracks, precision is then the share of crop 1's points in view of
// image 2 that project inside crop 2 (occluded points included: the projection does not know
// them). Observations of points missing from `points_world` are skipped.
std::vector<Correspondence> ProjectIntoImage(
    const std::vector<Observation>& evaluation1,
    const std::unordered_map<int64_t, Eigen::Vector3d>& points_world, const ImageRecord& image2);

}  // namespace xvc
