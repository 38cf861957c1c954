#pragma once
// Tiled inference of CroCo-Stereo / CroCo-Flow (paper appendix; naver/croco's tiled_pred) and the
// evaluation of a model over a benchmark folder.
//
// An image pair is cut into overlapping windows of the training tile size, the same window in
// both images; per axis 1 + ceil((L - w) / ((1 - overlap) w)) windows at offsets
// round(linspace(0, L - w, n)). Each tile's prediction is weighted per pixel by its scale channel
// (TileWeights) and the merged prediction is sum(w pred) / (sum(w) + 1e-16). An image smaller than
// a tile is first upscaled (bicubic) by max(tile_w / W, tile_h / H) and the merged prediction is
// resized back, disparity / u scaled by the width ratio and v by the height ratio. (naver/croco's
// code computes max(tile_w / W, tile_h / W), which can shrink an image that is too short but wide
// enough and then fail; xvc divides the height ratio by the height.)

#include <torch/torch.h>

#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "training/croco_downstream.h"

namespace xvc::croco {

struct TilingOptions {
  int tile_height = 352, tile_width = 704;  // the model's training tile by default
  double overlap = 0.7;                     // 0.7 validation, 0.9 naver/croco's test commands
  int batch = 1;                            // tiles per forward
  std::string Check() const;
};

// The windows' start offsets along an axis of `total` pixels (total >= window).
std::vector<int64_t> TileOffsets(int64_t total, int64_t window, double overlap);

struct TileOutput {
  int64_t y = 0, x = 0;  // the window's top-left corner in the (possibly upscaled) image
  torch::Tensor output;  // 1 x OutputChannels() x tile_h x tile_w, the network's raw output
};

struct TiledPrediction {
  torch::Tensor prediction;  // 1 x PredictionChannels() x H x W (disparity px, or flow u, v px)
  torch::Tensor scale;       // 1 x H x W, the merged raw scale channel (undefined for L1 models)
  int tiles = 0;
};

// Merges per-tile outputs over an H x W image.
TiledPrediction MergeTiles(const DownstreamConfig& config, const std::vector<TileOutput>& tiles,
                           int64_t height, int64_t width);

// Tiled prediction for one pair: img1, img2 1 x 3 x H x W (NormalizedImageTensor), any size.
TiledPrediction TiledInference(CrocoDownstream& model, const torch::Tensor& img1,
                               const torch::Tensor& img2, const TilingOptions& options);

struct EvaluateOptions {
  std::string benchmark;  // benchmarks::BenchmarkNames()
  std::string root;       // the benchmark's folder
  std::string pass = "final";
  std::string out_dir;  // predictions and metrics.json
  TilingOptions tiling;
  int max_pairs = 0;  // 0: all
  std::string Check() const;
};

struct EvaluateSummary {
  int pairs = 0, evaluated = 0, reused = 0, failed = 0, without_ground_truth = 0;
  nlohmann::json metrics;  // what metrics.json holds
};

// Runs the model over every pair of the benchmark: writes <out>/<name>.pfm (disparity) or
// <name>.flo (flow), <name>_scale.pfm (the merged scale channel) and <out>/metrics.json (per pair
// and overall, rewritten after each pair). A pair whose files fail to read is recorded as failed
// with the reason and the others go on. `model_identity` (weights, preset, tiling) is recorded;
// a rerun with the same identity reuses the predictions already written (their metrics are
// recomputed from the files), so a killed evaluation resumes where it stopped.
EvaluateSummary EvaluateBenchmark(
    CrocoDownstream& model, const EvaluateOptions& options, const nlohmann::json& model_identity,
    const std::function<void(const std::string&)>& progress = nullptr);

}  // namespace xvc::croco
