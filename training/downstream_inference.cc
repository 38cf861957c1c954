#include "training/downstream_inference.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>
#include <sstream>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "training/benchmarks/formats.h"
#include "training/benchmarks/layouts.h"
#include "training/benchmarks/metrics.h"

namespace xvc::croco {
namespace F = torch::nn::functional;
namespace fs = std::filesystem;
namespace {

torch::Tensor Bicubic(const torch::Tensor& x, int64_t height, int64_t width) {
  return F::interpolate(x, F::InterpolateFuncOptions()
                               .size(std::vector<int64_t>{height, width})
                               .mode(torch::kBicubic)
                               .align_corners(false));
}

// 1 x c x H x W (or 1 x H x W) float tensor -> H x W x c cv::Mat.
cv::Mat ToMat(const torch::Tensor& tensor) {
  torch::Tensor t = tensor.dim() == 3 ? tensor.unsqueeze(1) : tensor;
  t = t[0].permute({1, 2, 0}).contiguous().to(torch::kFloat32).cpu();
  const int channels = static_cast<int>(t.size(2));
  return cv::Mat(static_cast<int>(t.size(0)), static_cast<int>(t.size(1)),
                 CV_MAKETYPE(CV_32F, channels), t.data_ptr<float>())
      .clone();
}

std::string Seconds(double seconds) {
  std::ostringstream text;
  text.precision(3);
  text << seconds << " s";
  return text.str();
}

}  // namespace

std::string TilingOptions::Check() const {
  std::ostringstream problems;
  if (tile_height < 32 || tile_width < 32 || tile_height % 32 || tile_width % 32)
    problems << "tile sides must be positive multiples of 32; ";
  if (!(overlap >= 0.0 && overlap < 1.0)) problems << "overlap must be in [0, 1); ";
  if (batch < 1) problems << "batch must be >= 1; ";
  return JoinedProblems(problems);
}

std::vector<int64_t> TileOffsets(int64_t total, int64_t window, double overlap) {
  XVC_CHECK(total >= window && window > 0 && overlap >= 0 && overlap < 1, "a window that fits");
  const int64_t count = 1 + static_cast<int64_t>(std::ceil(static_cast<double>(total - window) /
                                                           ((1.0 - overlap) * window)));
  std::vector<int64_t> offsets(count);
  // numpy's linspace(0, total - window, count) (k * step, the last exactly the end), rounded
  // half to even as numpy's round.
  const double step = count > 1 ? static_cast<double>(total - window) / (count - 1) : 0.0;
  for (int64_t k = 0; k < count; ++k) {
    offsets[k] = k == count - 1 && count > 1 ? total - window
                                             : static_cast<int64_t>(std::nearbyint(k * step));
  }
  return offsets;
}

TiledPrediction MergeTiles(const DownstreamConfig& config, const std::vector<TileOutput>& tiles,
                           int64_t height, int64_t width) {
  XVC_CHECK(!tiles.empty(), "at least one tile");
  const int64_t c = config.PredictionChannels();
  const bool has_scale = config.loss != DownstreamLoss::kL1;
  const auto options = tiles[0].output.options();
  torch::Tensor sum_prediction = torch::zeros({1, c, height, width}, options);
  torch::Tensor sum_weight = torch::full({1, height, width}, 1e-16, options);
  torch::Tensor sum_scale = torch::zeros({1, height, width}, options);
  for (const TileOutput& tile : tiles) {
    const int64_t th = tile.output.size(2), tw = tile.output.size(3);
    XVC_CHECK(tile.y >= 0 && tile.x >= 0 && tile.y + th <= height && tile.x + tw <= width,
              "a tile inside the image");
    const torch::Tensor prediction = tile.output.slice(1, 0, c);
    const torch::Tensor raw =
        has_scale ? tile.output.select(1, c) : torch::zeros({1, th, tw}, options);
    const torch::Tensor weight = TileWeights(config, raw);  // 1 x th x tw
    using torch::indexing::Slice;
    sum_prediction.index({Slice(), Slice(), Slice(tile.y, tile.y + th),
                          Slice(tile.x, tile.x + tw)}) += prediction * weight.unsqueeze(1);
    sum_weight.index({Slice(), Slice(tile.y, tile.y + th), Slice(tile.x, tile.x + tw)}) += weight;
    sum_scale.index({Slice(), Slice(tile.y, tile.y + th), Slice(tile.x, tile.x + tw)}) +=
        raw * weight;
  }
  TiledPrediction merged;
  merged.prediction = sum_prediction / sum_weight.unsqueeze(1);
  if (has_scale) merged.scale = sum_scale / sum_weight;
  merged.tiles = static_cast<int>(tiles.size());
  return merged;
}

TiledPrediction TiledInference(CrocoDownstream& model, const torch::Tensor& img1_in,
                               const torch::Tensor& img2_in, const TilingOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument("tiling: " + problem);
  XVC_CHECK(img1_in.dim() == 4 && img1_in.size(0) == 1 && img1_in.sizes() == img2_in.sizes(),
            "one pair of images of one size");
  torch::NoGradGuard no_grad;
  model->eval();
  const int64_t height = img1_in.size(2), width = img1_in.size(3);
  const int64_t th = options.tile_height, tw = options.tile_width;
  torch::Tensor img1 = img1_in, img2 = img2_in;
  int64_t work_height = height, work_width = width;
  const bool rescale = height < th || width < tw;
  if (rescale) {
    const double factor =
        std::max(static_cast<double>(tw) / width, static_cast<double>(th) / height);
    work_height = std::max(th, static_cast<int64_t>(std::nearbyint(height * factor)));
    work_width = std::max(tw, static_cast<int64_t>(std::nearbyint(width * factor)));
    img1 = Bicubic(img1, work_height, work_width);
    img2 = Bicubic(img2, work_height, work_width);
  }
  std::vector<TileOutput> tiles;
  for (int64_t y : TileOffsets(work_height, th, options.overlap))
    for (int64_t x : TileOffsets(work_width, tw, options.overlap)) tiles.push_back({y, x, {}});
  using torch::indexing::Slice;
  for (size_t start = 0; start < tiles.size(); start += options.batch) {
    const size_t end = std::min(tiles.size(), start + options.batch);
    std::vector<torch::Tensor> first, second;
    for (size_t k = start; k < end; ++k) {
      const auto window = std::vector<torch::indexing::TensorIndex>{
          Slice(), Slice(), Slice(tiles[k].y, tiles[k].y + th), Slice(tiles[k].x, tiles[k].x + tw)};
      first.push_back(img1.index(window));
      second.push_back(img2.index(window));
    }
    const torch::Tensor output = model->forward(torch::cat(first, 0), torch::cat(second, 0));
    for (size_t k = start; k < end; ++k)
      tiles[k].output =
          output.slice(0, static_cast<int64_t>(k - start), static_cast<int64_t>(k - start + 1));
  }
  TiledPrediction merged = MergeTiles(model->config, tiles, work_height, work_width);
  if (rescale) {
    torch::Tensor prediction = Bicubic(merged.prediction, height, width);
    prediction.select(1, 0).mul_(static_cast<double>(width) / work_width);
    if (prediction.size(1) == 2)
      prediction.select(1, 1).mul_(static_cast<double>(height) / work_height);
    merged.prediction = prediction;
    if (merged.scale.defined())
      merged.scale = Bicubic(merged.scale.unsqueeze(1), height, width).squeeze(1);
  }
  return merged;
}

std::string EvaluateOptions::Check() const {
  std::ostringstream problems;
  if (root.empty()) problems << "a benchmark folder (root) is needed; ";
  if (out_dir.empty()) problems << "an output folder is needed; ";
  if (max_pairs < 0) problems << "max_pairs must be >= 0; ";
  if (const std::string tiling_problem = tiling.Check(); !tiling_problem.empty())
    problems << tiling_problem << "; ";
  return JoinedProblems(problems);
}

EvaluateSummary EvaluateBenchmark(CrocoDownstream& model, const EvaluateOptions& options,
                                  const nlohmann::json& model_identity,
                                  const std::function<void(const std::string&)>& progress) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument("evaluation options: " + problem);
  const Task task = model->config.task;
  // Absolute paths in metrics.json: the report and a rerun from another folder find the files.
  const std::string root = fs::absolute(options.root).lexically_normal().string();
  std::vector<benchmarks::BenchmarkPair> pairs =
      benchmarks::ListBenchmark(options.benchmark, task, root, options.pass);
  if (options.max_pairs > 0 && static_cast<int>(pairs.size()) > options.max_pairs)
    pairs.resize(options.max_pairs);
  const fs::path out(options.out_dir);
  fs::create_directories(out);
  const std::string metrics_path = (out / "metrics.json").string();

  nlohmann::json tiling = {{"tile_height", options.tiling.tile_height},
                           {"tile_width", options.tiling.tile_width},
                           {"overlap", options.tiling.overlap}};
  // Predictions a previous run of the same model and tiling wrote (a killed run resumes).
  std::map<std::string, nlohmann::json> reusable;
  if (fs::exists(metrics_path)) {
    try {
      const nlohmann::json previous = nlohmann::json::parse(ReadFileToString(metrics_path));
      if (previous.value("model", nlohmann::json()) == model_identity &&
          previous.value("tiling", nlohmann::json()) == tiling && previous.contains("pairs")) {
        for (const nlohmann::json& entry : previous["pairs"])
          if (entry.value("status", "") == "ok" || entry.value("status", "") == "no ground truth")
            reusable[entry.value("name", "")] = entry;
      }
    } catch (const std::exception& error) {
      spdlog::warn("{}: not reused ({})", metrics_path, error.what());
    }
  }

  EvaluateSummary summary;
  summary.pairs = static_cast<int>(pairs.size());
  benchmarks::StereoMetrics stereo_overall;
  benchmarks::FlowMetrics flow_overall;
  nlohmann::json entries = nlohmann::json::array();
  auto write = [&] {
    nlohmann::json document;
    document["benchmark"] = options.benchmark;
    document["task"] = benchmarks::TaskName(task);
    document["root"] = root;
    if (options.benchmark == "sceneflow" || options.benchmark == "sintel")
      document["pass"] = options.pass;
    document["model"] = model_identity;
    document["tiling"] = tiling;
    document["counts"] = {{"pairs", summary.pairs},
                          {"evaluated", summary.evaluated},
                          {"reused", summary.reused},
                          {"failed", summary.failed},
                          {"without_ground_truth", summary.without_ground_truth}};
    document["overall"] = task == Task::kStereo ? stereo_overall.Json() : flow_overall.Json();
    document["pairs"] = entries;
    summary.metrics = document;
    WriteFileAtomically(metrics_path, document.dump(1) + "\n");
  };

  for (size_t index = 0; index < pairs.size(); ++index) {
    const benchmarks::BenchmarkPair& pair = pairs[index];
    const auto start = std::chrono::steady_clock::now();
    nlohmann::json entry = {{"name", pair.name},
                            {"image1", pair.image1},
                            {"image2", pair.image2},
                            {"ground_truth", pair.ground_truth},
                            {"ground_truth_format", pair.ground_truth_format}};
    const std::string stem = (out / pair.name).string();
    const std::string prediction_path = stem + (task == Task::kStereo ? ".pfm" : ".flo");
    const std::string scale_path = stem + "_scale.pfm";
    try {
      const cv::Mat image1 = benchmarks::ReadImage(pair.image1);
      const cv::Mat image2 = benchmarks::ReadImage(pair.image2);
      if (image1.size() != image2.size()) {
        throw DataError(pair.image2, "",
                        "size " + std::to_string(image2.cols) + " x " +
                            std::to_string(image2.rows) + " differs from the first image's " +
                            std::to_string(image1.cols) + " x " + std::to_string(image1.rows));
      }
      const benchmarks::GroundTruth truth = benchmarks::LoadGroundTruth(pair, image1.size());
      cv::Mat prediction;
      const auto reuse = reusable.find(pair.name);
      if (reuse != reusable.end() && fs::exists(prediction_path)) {
        prediction = task == Task::kStereo ? benchmarks::ReadPfm(prediction_path)
                                           : benchmarks::ReadFlo(prediction_path);
        entry["tiles"] = reuse->second.value("tiles", 0);
        entry["seconds"] = reuse->second.value("seconds", 0.0);
        ++summary.reused;
      } else {
        const TiledPrediction tiled = TiledInference(model, NormalizedImageTensor(image1),
                                                     NormalizedImageTensor(image2), options.tiling);
        prediction = ToMat(tiled.prediction);
        fs::create_directories(fs::path(prediction_path).parent_path());
        if (task == Task::kStereo) {
          benchmarks::WritePfm(prediction_path, prediction);
        } else {
          benchmarks::WriteFlo(prediction_path, prediction);
        }
        if (tiled.scale.defined()) benchmarks::WritePfm(scale_path, ToMat(tiled.scale));
        entry["tiles"] = tiled.tiles;
        entry["seconds"] =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      }
      entry["prediction"] = fs::path(prediction_path).lexically_relative(out).generic_string();
      if (fs::exists(scale_path))
        entry["scale"] = fs::path(scale_path).lexically_relative(out).generic_string();
      if (truth.values.empty()) {
        entry["status"] = "no ground truth";
        ++summary.without_ground_truth;
      } else if (task == Task::kStereo) {
        const benchmarks::StereoMetrics metrics =
            benchmarks::EvaluateStereo(prediction, truth.values, truth.nonoccluded);
        stereo_overall += metrics;
        entry["metrics"] = metrics.Json();
        entry["status"] = "ok";
      } else {
        const benchmarks::FlowMetrics metrics =
            benchmarks::EvaluateFlow(prediction, truth.values, truth.nonoccluded);
        flow_overall += metrics;
        entry["metrics"] = metrics.Json();
        entry["status"] = "ok";
      }
      ++summary.evaluated;
    } catch (const DataError& error) {
      entry["status"] = "failed";
      entry["error"] = error.what();
      ++summary.failed;
      spdlog::error("{}: {}", pair.name, error.what());
    }
    entries.push_back(entry);
    write();
    if (progress) {
      std::string line;
      line.push_back('[');
      line.append(std::to_string(index + 1))
          .append("/")
          .append(std::to_string(pairs.size()))
          .append("] ");
      line.append(pair.name).append(": ").append(entry.value("status", ""));
      if (entry.contains("metrics")) {
        const nlohmann::json& all = entry["metrics"]["all"];
        const char* key = task == Task::kStereo ? "avgerr" : "EPE";
        if (all[key].is_number())
          line += ", " + std::string(key) + " " + std::to_string(all[key].get<double>());
      }
      if (entry.contains("seconds")) line += " (" + Seconds(entry["seconds"].get<double>()) + ")";
      progress(line);
    }
  }
  write();
  return summary;
}

}  // namespace xvc::croco
