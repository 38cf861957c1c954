#pragma once
// The SfM observations of a catalogued scene, per catalogue image: what the crop stage uses as
// correspondences (tracks) and as held-out truth for its crops.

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

}  // namespace xvc
