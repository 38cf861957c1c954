#pragma once
// xvc-sfm: Debian's `colmap` (feature extraction, matching, mapping, all on the CPU) on a folder of
// photos, written in the MegaDepth layout `<root>/<scene>/{images/, sparse/manhattan/<k>/}` so that
// a `megadepth` manifest mines pairs from any photo collection.
//
// Each COLMAP step logs to `<root>/<scene>/.xvc-sfm/<step>.log` and leaves a marker with the
// configuration when it completes; a rerun skips completed steps with the same configuration and
// redoes an interrupted one from its start (its partial output is removed first).
//
// COLMAP's matcher and mapper are not reproducible from run to run (their RANSAC draws are seeded
// per thread), and on a few wide-baseline photos a run can end with a model of three photos of ten,
// or with one collapsed onto a camera centre. The mapper step therefore checks what COLMAP wrote
// and, when it is poor, runs the mapper again with another seed (mapper_attempts).

#include <nlohmann/json.hpp>
#include <set>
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
  // COLMAP's mapper runs at most this many times (attempt k with --random_seed k) until the largest
  // usable sub-model registers at least `good_model_share` of the photos. Each later attempt keeps
  // only models larger than the best so far, so COLMAP discards a small model and starts again
  // from another initial pair instead of keeping it; the best attempt's models are kept. Collapsed
  // sub-models (geometry/model_check.h) are rejected from every attempt.
  int mapper_attempts = 3;
  double good_model_share = 0.5;
  // COLMAP's Mapper.init_num_trials on the later attempts of a round. Its default, 200, lets a
  // search for a larger model than the data hold try every initial pair, five times over as COLMAP
  // relaxes its initialisation thresholds (10 gave 50 initialisations, 1.7 min, on 14 frames here);
  // 2 still took the failed runs' databases above to 10 of 10 photos.
  int retry_init_trials = 3;
  // When no attempt of a round gives a usable model, the matcher runs again (its geometric
  // verification draws anew: on ten web photos, some runs' matches lead every seed to a collapsed
  // model) and the mapper attempts follow: at most this many rounds.
  int matching_rounds = 2;
  int threads = 0;  // 0 = all cores
  // Seconds between the progress lines of a COLMAP step (time so far, how far its log says it is).
  double progress_seconds = 30;
  std::string colmap;  // the program; empty = the one found at configure time
  // COLMAP options passed through, "STEP:--Name=value" with STEP feature_extractor, matcher or
  // mapper (e.g. "mapper:--Mapper.init_min_tri_angle=4"); given after xvc's own, so they win.
  std::vector<std::string> colmap_options;
  std::string Check() const;
  // The effective configuration, as the catalogue's stage-runs table records it (ingest copies it
  // from <scene>/.xvc-sfm/summary.json).
  nlohmann::json ToJson() const;
};

struct SfmStageSummary {
  int images = 0;                    // photos copied into the scene
  int images_skipped = 0;            // unreadable photos left out (logged with the reason)
  int images_removed = 0;            // photos of an earlier run no longer in the folder, removed
  bool target_share_missed = false;  // the best model registers under good_model_share
  int models = 0;                    // sub-models COLMAP wrote
  int registered = 0;                // images registered in the largest sub-model
  size_t points = 0;                 // 3D points in the largest sub-model
  int mapper_attempts = 0;           // mapper runs this time (0 when the mapper step was skipped)
  int matching_rounds = 0;           // matching rounds the mapper step used (0 when it was skipped)
  int models_rejected = 0;           // collapsed sub-models removed, over all attempts
  int models_thin = 0;  // sub-models with too few points per image removed, over all attempts
  std::set<std::string> registered_names;  // photos registered in any kept sub-model
  std::vector<std::string> unregistered;   // photos given to COLMAP that no kept sub-model holds
  std::vector<std::string> steps_run, steps_skipped;
  double seconds = 0;
};

// Throws DataError / std::runtime_error naming the folder, the step and the tail of its log.
SfmStageSummary RunSfm(const SfmStageOptions& options);

// What each COLMAP step's marker (.xvc-sfm/<step>.done) holds: a hash chained over the photo
// listing and each step's arguments (`extras[k]`: settings of step k that are not COLMAP
// arguments), so that a change redoes that step and the ones after it. `current`: without the
// thread counts (any argument named *.num_threads and its value), which change no result, so a
// finished step is not redone for another --threads; `legacy`: with them, as markers were written
// before (still accepted, and rewritten as `current`).
struct ColmapStepMarkers {
  std::vector<std::string> current, legacy;
};
ColmapStepMarkers ComputeColmapStepMarkers(const std::string& listing,
                                           const std::vector<std::vector<std::string>>& arguments,
                                           const std::vector<std::string>& extras);

}  // namespace xvc
