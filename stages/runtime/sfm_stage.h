#pragma once
// xvc-sfm: Debian's `colmap` (feature extraction, matching, mapping, all on the CPU) on a folder of
// photos, written in the MegaDepth layout `<root>/<scene>/{images/, sparse/manhattan/<k>/}` so that
// a `megadepth` manifest mines pairs from any photo collection.
//
// Each COLMAP step logs to `<root>/<scene>/.xvc-sfm/<step>.log` and leaves a marker with the
// configuration when it completes; a rerun skips completed steps with the same configuration and
// redoes an interrupted one from its start (its partial output is removed first).

#include <string>
#include <vector>

namespace xvc {

struct SfmStageOptions {
  std::string images;                          // folder of photos (jpg, jpeg, png)
  std::string root;                            // dataset root to write (MegaDepth layout)
  std::string scene;                           // scene folder name under the root
  std::string matcher = "exhaustive";          // exhaustive | sequential (video-like collections)
  std::string camera_model = "SIMPLE_RADIAL";  // COLMAP camera model for the photos
  bool single_camera = false;                  // one camera for all photos (same device and zoom)
  int max_image_size = 1600;                   // SIFT on images downscaled to this side
  int min_model_size = 3;  // COLMAP keeps sub-models with at least this many images (its own
                           // default, 10, drops every model of a small collection)
  int threads = 0;         // 0 = all cores
  std::string colmap;      // the program; empty = the one found at configure time
  // COLMAP options passed through, "STEP:--Name=value" with STEP feature_extractor, matcher or
  // mapper (e.g. "mapper:--Mapper.init_min_tri_angle=4"); given after xvc's own, so they win.
  std::vector<std::string> colmap_options;
  std::string Check() const;
};

struct SfmStageSummary {
  int images = 0;          // photos copied into the scene
  int images_skipped = 0;  // unreadable photos left out (logged with the reason)
  int models = 0;          // sub-models COLMAP wrote
  int registered = 0;      // images registered in the largest sub-model
  size_t points = 0;       // 3D points in the largest sub-model
  std::vector<std::string> steps_run, steps_skipped;
  double seconds = 0;
};

// Throws DataError / std::runtime_error naming the folder, the step and the tail of its log.
SfmStageSummary RunSfm(const SfmStageOptions& options);

}  // namespace xvc
