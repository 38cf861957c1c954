#pragma once
// xvc-crops: crop generation per selected pair (grid of crops in image 1, the matching crop in
// image 2 from mesh depth, SfM tracks or verified matches), and its evaluation on candidate pairs.

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "cropping/content.h"
#include "cropping/correspondence.h"
#include "cropping/crops.h"
#include "cropping/tracks.h"
#include "stages/catalogue/catalogue.h"
#include "stages/framework/stage.h"

namespace xvc {

class EmbreeScene;

// ---- xvc-crops ----
struct CropsStageOptions {
  // Where correspondences come from:
  // - geometry: mesh depth reprojection (arkitscenes, so also rendered scenes);
  // - tracks: the SfM model's observations (colmap, megadepth, kapture);
  // - matching: SIFT matching, verified by a fundamental matrix and densified under local checks;
  // - tracks+matching: both, the tracks also guiding the densification.
  // auto: geometry where a mesh exists, tracks+matching where the scene's model has observations,
  // matching otherwise (streetview, kapture without observations).
  std::string source = "auto";
  // Share of the SfM 3D points held out of the fit (a fixed hash of the point id) to score the
  // crops (crops.track_precision). Used only when tracks are a fit source; otherwise every
  // observation scores.
  double holdout_share = 0.25;
  CropOptions crop;
  DepthCorrespondenceOptions depth;
  ImageMatchingOptions matching;
  // Compute each crop's ground-truth share (crops.true_share) where the scene has a mesh and
  // pinhole cameras, on every `ground_truth_stride`-th pixel.
  bool ground_truth = true;
  int ground_truth_stride = 2;
  // Checks a fitted crop must pass before it is kept (cropping/tracks.h, cropping/content.h): the
  // SfM model's fit tracks (where tracks are a fit source), and the content of crop 1 (where the
  // images are decoded, i.e. the matching sources).
  TrackVetoOptions track_veto;
  ContentOptions content;

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunCrops(const CropsStageOptions& options, const CommonStageOptions& common);

// The source `auto` resolves to for a dataset kind (`has_mesh`: the scene has a mesh;
// `has_tracks`: its model has observations).
std::string ResolveCropSource(const std::string& requested, const std::string& dataset_kind,
                              bool has_mesh, bool has_tracks);

// Everything one pair's crop generation produced, with where its time went.
// What the vetoes measured on a kept crop (for calibration and benchmarks; not catalogued).
struct CropDiagnostics {
  std::optional<ContentMeasure> content;  // crop 1's content; none where images are not decoded
  CropTrackScore fit_tracks;     // over the fit tracks (empty without tracks as a fit source)
  CropTrackScore fit_projected;  // their points projected into image 2 (projected veto on)
};

struct PairCropOutcome {
  CropPairRecord record;
  std::vector<CropRecord> crops;
  std::vector<CropDiagnostics> diagnostics;  // one per crop
  std::map<std::string, int> vetoed;         // candidates vetoed, by reason
  std::string detail;  // the counts behind the outcome (correspondences, candidates by fate)
  double decode_s = 0, match_s = 0, fit_s = 0, score_s = 0;
};

// The crops of one pair (the stage's per-pair work, exposed for evaluation and benchmarks).
// `observations1/2` are the images' SfM observations (normalised; null or empty without a model);
// `mesh` the scene mesh for geometry and ground truth (may be null); `points_world` the model's 3D
// points (may be null) for the projected judge (crops.projected_precision). Unreadable images and
// images whose size disagrees with the catalogue give a skipped record with the reason; other
// problems throw.
PairCropOutcome CutPairCrops(
    const CropsStageOptions& options, const std::string& source, const std::string& dataset_root,
    const ImageRecord& image1, const ImageRecord& image2,
    const std::vector<Observation>* observations1, const std::vector<Observation>* observations2,
    const EmbreeScene* mesh,
    const std::unordered_map<int64_t, Eigen::Vector3d>* points_world = nullptr);

// Crop generation over every candidate pair of a scene scoring at least `min_score` (selected or
// not), without writing the catalogue: the evaluation the crop stage's figures come from.
struct SceneCropEvaluation {
  std::string source;
  int pairs = 0, pairs_with_crops = 0, crops = 0;
  std::vector<double> precisions;         // track precision of every crop that has one
  std::vector<double> projected;          // projected precision of every crop that has one
  std::vector<double> covisible;          // co-visible share of every crop that has one
  std::vector<double> true_shares;        // ground truth of every crop that has one
  std::map<std::string, int> skips;       // skipped pairs by reason
  std::vector<PairCropOutcome> outcomes;  // per pair, in pair order
  double decode_s = 0, match_s = 0, fit_s = 0, score_s = 0, wall_s = 0;
};
// Pairs run in parallel on TBB's threads (limit them with tbb::global_control).
SceneCropEvaluation EvaluateSceneCrops(Catalogue* catalogue, const SceneRecord& scene,
                                       const CropsStageOptions& options, double min_score);

}  // namespace xvc
