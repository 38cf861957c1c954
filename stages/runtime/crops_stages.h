#pragma once
// The crop stages: xvc-crops (crop generation per selected pair), xvc-extract (256x256 JPEGs in
// naver/croco's layout, plus a consistency check), xvc-export and xvc-import-crops (naver/croco's
// crops_release.txt).

#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cropping/correspondence.h"
#include "cropping/crops.h"
#include "cropping/tracks.h"
#include "stages/runtime/catalogue.h"
#include "stages/runtime/stage.h"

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

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunCrops(const CropsStageOptions& options, const CommonStageOptions& common);

// The source `auto` resolves to for a dataset kind (`has_mesh`: the scene has a mesh;
// `has_tracks`: its model has observations).
std::string ResolveCropSource(const std::string& requested, const std::string& dataset_kind,
                              bool has_mesh, bool has_tracks);

// Everything one pair's crop generation produced, with where its time went.
struct PairCropOutcome {
  CropPairRecord record;
  std::vector<CropRecord> crops;
  std::string detail;  // the counts behind the outcome (correspondences, candidates by fate)
  double decode_s = 0, match_s = 0, fit_s = 0, score_s = 0;
};

// The crops of one pair (the stage's per-pair work, exposed for evaluation and benchmarks).
// `observations1/2` are the images' SfM observations (normalised; null or empty without a model);
// `mesh` the scene mesh for geometry and ground truth (may be null). Unreadable images and images
// whose size disagrees with the catalogue give a skipped record with the reason; other problems
// throw.
PairCropOutcome CutPairCrops(const CropsStageOptions& options, const std::string& source,
                             const std::string& dataset_root, const ImageRecord& image1,
                             const ImageRecord& image2,
                             const std::vector<Observation>* observations1,
                             const std::vector<Observation>* observations2,
                             const EmbreeScene* mesh);

// Crop generation over every candidate pair of a scene scoring at least `min_score` (selected or
// not), without writing the catalogue: the evaluation the crop stage's figures come from.
struct SceneCropEvaluation {
  std::string source;
  int pairs = 0, pairs_with_crops = 0, crops = 0;
  std::vector<double> precisions;         // track precision of every crop that has one
  std::vector<double> covisible;          // co-visible share of every crop that has one
  std::vector<double> true_shares;        // ground truth of every crop that has one
  std::map<std::string, int> skips;       // skipped pairs by reason
  std::vector<PairCropOutcome> outcomes;  // per pair, in pair order
  double decode_s = 0, match_s = 0, fit_s = 0, score_s = 0, wall_s = 0;
};
// Pairs run in parallel on TBB's threads (limit them with tbb::global_control).
SceneCropEvaluation EvaluateSceneCrops(Catalogue* catalogue, const SceneRecord& scene,
                                       const CropsStageOptions& options, double min_score);

// ---- xvc-extract ----
struct ExtractOptions {
  std::string out;        // the output folder (CroCo's <Name>_crops); listing.txt goes here
  int size = 256;         // output side in pixels
  int jpeg_quality = 95;  // libjpeg quality
  // Decode a JPEG at 1/2, 1/4 or 1/8 size (libjpeg's scaled inverse DCT) when every crop cut from
  // it still shrinks from there (ReducedDecodeScale); false: always at full size.
  bool reduced_decode = true;
  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunExtract(const ExtractOptions& options, const CommonStageOptions& common);

// Writes this catalogue's part of <out>/listing.txt (its extracted crops under `out`, sorted by
// pair path) to <out>/.xvc-listings/, then listing.txt as the sorted union of every catalogue's
// part whose two files exist, under a file lock: shards and separate catalogues extracting into
// one folder each add their crops. Returns the number of lines of listing.txt.
int WriteListing(Catalogue* catalogue, const std::string& out, const std::string& dataset);

struct ExtractionCheck {
  int crops_extracted = 0;           // crops whose files the catalogue records under `out`
  std::vector<std::string> missing;  // recorded in the catalogue, absent on disk
  // Written by xvc for this catalogue (recorded in written_files) and named by no crop any more.
  std::vector<std::string> orphaned;
  // Neither named by a crop nor recorded as written: never removed, only reported.
  std::vector<std::string> foreign;
  std::vector<std::string> listing_problems;  // listing.txt lines that disagree with the files
  bool ok() const { return missing.empty() && orphaned.empty() && listing_problems.empty(); }
};
// Compares the catalogue with the files under `out`; with `prune`, removes the orphans (and
// nothing else: xvc removes only the files it recorded as written).
ExtractionCheck CheckExtraction(Catalogue* catalogue, const std::string& out, bool prune);

// ---- xvc-export / xvc-import-crops ----
// Writes the crops of the selected pairs of `dataset` (all datasets when there is only one) as
// naver/croco's crops_release.txt. Returns the number of crop lines.
int ExportCropsRelease(Catalogue* catalogue, const std::string& dataset, const std::string& path);

struct ImportCropsOptions {
  std::string crops;    // the crops_release.txt
  std::string dataset;  // the dataset name to create (kind crops-release)
  std::string root;     // the dataset root the image paths are relative to
  // A pair belongs to the scene named by the first `scene_depth` folders of its first image's
  // path ("0000/images/x.jpg" -> "0000" at depth 1); 0 puts every pair in one scene "all".
  int scene_depth = 1;
  std::string Check() const;
};
struct ImportSummary {
  int scenes = 0, pairs = 0, crops = 0, images = 0, images_missing = 0;
  int headers_flipped = 0;  // headers naming a pair in the other order than its first header
};
// One transaction per scene; rerunning replaces the scenes it names.
ImportSummary ImportCropsRelease(Catalogue* catalogue, const ImportCropsOptions& options);

}  // namespace xvc
