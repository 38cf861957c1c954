#pragma once
// The library functions behind the stage binaries (stages/<verb>.cc are thin mains over these).
// Each takes its options struct (defaults in the class, Check() naming the field and the rule) and
// the common options, and returns the stage's summary; tests call them in-process.

#include <string>
#include <vector>

#include "geometry/arkitscenes.h"
#include "geometry/ball_visibility.h"
#include "geometry/frustum.h"
#include "geometry/streetview.h"
#include "geometry/visibility.h"
#include "pairing/overlap.h"
#include "pairing/select.h"
#include "stages/framework/stage.h"
#include "stages/mining/sfm_ingest.h"

namespace xvc {

// ---- xvc-ingest: dataset manifests -> datasets, scenes, images ----
struct IngestOptions {
  std::vector<std::string> manifests;  // data-manifests/*.yaml
  ArkitScenesOptions arkitscenes;
  SfmIngestOptions sfm;  // colmap, megadepth, kapture

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunIngest(const IngestOptions& options, const CommonStageOptions& common);

// ---- xvc-visibility: per-image visible point sets ----
struct VisibilityStageOptions {
  // auto picks the paper's model for the dataset kind: arkitscenes -> mesh; colmap, megadepth ->
  // balls; kapture (IndoorVL) -> frustum; streetview -> pseudo (balls on a grid per target).
  std::string model = "auto";  // auto | mesh | balls | frustum | pseudo
  MeshVisibilityOptions mesh;
  BallVisibilityOptions balls;
  FrustumOptions frustum;
  struct Pseudo {
    PseudoCloudOptions cloud;      // 7 x 11 balls on a 10 x 6 m grid per target
    double ball_radius_m = 0.5;    // half the grid spacing: neighbouring balls touch
    double max_distance_m = 60.0;  // points farther from a camera are not considered (kd-tree)
  } pseudo;

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunVisibility(const VisibilityStageOptions& options, const CommonStageOptions& common);

// ---- xvc-overlap: candidate pairs with IoU, angle and score ----
struct OverlapStageOptions {
  OverlapOptions overlap;
  // Score factor for two images of the same capture session (paper: 0.8 for IndoorVL); < 0 = auto:
  // 0.8 for kapture datasets, 1 for the others. The stored IoU stays the true one (suppression).
  double same_session_factor = -1.0;

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunOverlap(const OverlapStageOptions& options, const CommonStageOptions& common);

// ---- xvc-select: greedy diverse selection ----
struct SelectStageOptions {
  SelectionOptions selection;
  // Where the scene has an SfM model with observations (COLMAP, MegaDepth, kapture): a candidate
  // whose two images share fewer SfM tracks than this is never selected (it still suppresses its
  // images' neighbours through its IoU). 0 = the paper's rule, the overlap model's IoU alone. Ball
  // IoU overstates the overlap of sparse web-photo models: on the bundled Sacre-Coeur photos the
  // selected pairs had ball IoU 0.60 and 0.49 but shared 51 and 12 tracks.
  int min_shared_tracks = 0;
  // greedy: the paper's rule (above). random: the pre-training ablation's control, per scene as
  // many pairs as the greedy rule selects there, drawn at random among the eligible candidates
  // (any overlap; SelectRandomPairs), seeded by `random_seed` and the scene's name.
  std::string strategy = "greedy";
  uint64_t random_seed = 0;
  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunSelect(const SelectStageOptions& options, const CommonStageOptions& common);

}  // namespace xvc
