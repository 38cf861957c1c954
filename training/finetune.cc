#include "training/finetune.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <future>
#include <mutex>
#include <numeric>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>
#include <sstream>
#include <thread>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "training/benchmarks/formats.h"
#include "training/run_files.h"
#include "training/torch_runtime.h"

namespace xvc::croco {
namespace fs = std::filesystem;
namespace {

// splitmix64 of (seed, step, k, kind): the seed of one draw.
uint64_t DrawSeed(uint64_t seed, int64_t step, int64_t k, uint64_t kind) {
  uint64_t x = seed ^ (static_cast<uint64_t>(step) * 0x9E3779B97F4A7C15ull) ^
               (static_cast<uint64_t>(k) * 0xBF58476D1CE4E5B9ull) ^ (kind * 0x94D049BB133111EBull);
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

double Uniform(std::mt19937_64* rng, double lo, double hi) {
  return std::uniform_real_distribution<double>(lo, hi)(*rng);
}
bool Chance(std::mt19937_64* rng, double p) { return p > 0 && Uniform(rng, 0.0, 1.0) < p; }

struct Jitter {
  double brightness = 1, contrast = 1, saturation = 1, hue = 0;
  std::array<int, 4> order = {0, 1, 2, 3};
};

Jitter DrawJitter(std::mt19937_64* rng) {
  Jitter j;
  j.brightness = Uniform(rng, 0.6, 1.4);
  j.contrast = Uniform(rng, 0.6, 1.4);
  j.saturation = Uniform(rng, 0.6, 1.4);
  j.hue = Uniform(rng, -0.1, 0.1);
  std::shuffle(j.order.begin(), j.order.end(), *rng);
  return j;
}

// torchvision's ColorJitter operations on an 8-bit BGR image, in the drawn order, each clamped.
cv::Mat ApplyJitter(const cv::Mat& bgr, const Jitter& j) {
  cv::Mat image;
  bgr.convertTo(image, CV_32FC3, 1.0 / 255.0);
  auto grey = [](const cv::Mat& x) {
    cv::Mat g;
    cv::cvtColor(x, g, cv::COLOR_BGR2GRAY);
    return g;
  };
  for (int op : j.order) {
    if (op == 0) {
      image *= j.brightness;
    } else if (op == 1) {
      const double mean = cv::mean(grey(image))[0];
      image = (image - cv::Scalar::all(mean)) * j.contrast + cv::Scalar::all(mean);
    } else if (op == 2) {
      cv::Mat g3;
      cv::cvtColor(grey(image), g3, cv::COLOR_GRAY2BGR);
      image = (image - g3) * j.saturation + g3;
    } else {
      cv::Mat hsv;
      cv::cvtColor(image, hsv, cv::COLOR_BGR2HSV);  // float: H in [0, 360)
      std::vector<cv::Mat> channels;
      cv::split(hsv, channels);
      channels[0] += j.hue * 360.0;
      for (int r = 0; r < channels[0].rows; ++r) {
        float* h = channels[0].ptr<float>(r);
        for (int c = 0; c < channels[0].cols; ++c) h[c] = std::fmod(h[c] + 720.0f, 360.0f);
      }
      cv::merge(channels, hsv);
      cv::cvtColor(hsv, image, cv::COLOR_HSV2BGR);
    }
    cv::min(cv::max(image, 0.0), 1.0, image);
  }
  cv::Mat out;
  image.convertTo(out, CV_8UC3, 255.0);
  return out;
}

// Nearest-neighbour resize of ground truth (inf stays inf), values scaled per channel.
cv::Mat ResizeTruth(const cv::Mat& truth, cv::Size size, double scale_x, double scale_y) {
  cv::Mat out;
  cv::resize(truth, out, size, 0, 0, cv::INTER_NEAREST);
  const int channels = out.channels();
  for (int r = 0; r < out.rows; ++r) {
    float* row = out.ptr<float>(r);
    for (int c = 0; c < out.cols; ++c) {
      row[c * channels] *= static_cast<float>(scale_x);
      if (channels == 2) row[c * channels + 1] *= static_cast<float>(scale_y);
    }
  }
  return out;
}

std::string FingerprintOf(const std::vector<std::vector<benchmarks::BenchmarkPair>>& datasets) {
  std::string text;
  for (const auto& pairs : datasets)
    for (const auto& pair : pairs)
      text += pair.image1 + "|" + pair.image2 + "|" + pair.ground_truth + "\n";
  return HashHex(text).substr(0, 16);
}

struct Batch {
  torch::Tensor img1, img2, truth;
};

}  // namespace

FinetuneDataset ParseFinetuneDataset(const std::string& text) {
  FinetuneDataset dataset;
  const size_t first = text.find(':');
  if (first == std::string::npos || first == 0)
    throw std::invalid_argument("--data '" + text + "': expected benchmark:root[:weight]");
  dataset.benchmark = text.substr(0, first);
  std::string rest = text.substr(first + 1);
  const size_t second = rest.rfind(':');
  if (second != std::string::npos) {
    double weight = 0;
    if (!ParseDouble(rest.substr(second + 1), &weight) || !(weight > 0) || !std::isfinite(weight))
      throw std::invalid_argument("--data '" + text + "': the weight must be a positive number");
    dataset.weight = weight;
    rest = rest.substr(0, second);
  }
  if (rest.empty()) throw std::invalid_argument("--data '" + text + "': no folder");
  dataset.root = rest;
  return dataset;
}

AugmentOptions AugmentOptions::ForTask(Task task) {
  AugmentOptions options;
  if (task == Task::kFlow) {
    options.horizontal_flip_prob = 0.5;
    options.right_jitter_prob = 0;
    options.max_log2_scale = 0.5;
  }
  return options;
}

FinetuneSample AugmentAndCrop(const cv::Mat& image1, const cv::Mat& image2, const cv::Mat& truth,
                              Task task, int tile_height, int tile_width,
                              const AugmentOptions& options, uint64_t seed) {
  XVC_CHECK(image1.size() == image2.size() && image1.size() == truth.size(), "a pair of one size");
  std::mt19937_64 rng(seed);
  FinetuneSample sample{image1, image2, truth};
  if (options.enabled && Chance(&rng, options.colour_prob)) {
    const Jitter first = DrawJitter(&rng);
    const Jitter second = Chance(&rng, options.asymmetric_prob) ? DrawJitter(&rng) : first;
    sample.image1 = ApplyJitter(sample.image1, first);
    sample.image2 = ApplyJitter(sample.image2, second);
  }
  // Scale and stretch; never below what the tile needs (+8 px, as naver/croco's augmentor).
  const int width = image1.cols, height = image1.rows;
  double scale = 1.0, stretch = 1.0;
  if (options.enabled && Chance(&rng, options.scale_prob))
    scale = std::pow(2.0, Uniform(&rng, options.min_log2_scale, options.max_log2_scale));
  if (options.enabled && Chance(&rng, options.stretch_prob))
    stretch = std::pow(2.0, Uniform(&rng, -options.max_log2_stretch, options.max_log2_stretch));
  double scale_x = scale * stretch, scale_y = scale;
  scale_x = std::max(scale_x, (tile_width + 8.0) / width);
  scale_y = std::max(scale_y, (tile_height + 8.0) / height);
  if (std::abs(scale_x - 1.0) > 1e-9 || std::abs(scale_y - 1.0) > 1e-9) {
    const cv::Size size(std::max(tile_width, static_cast<int>(std::lround(width * scale_x))),
                        std::max(tile_height, static_cast<int>(std::lround(height * scale_y))));
    cv::resize(sample.image1, sample.image1, size, 0, 0, cv::INTER_LINEAR);
    cv::resize(sample.image2, sample.image2, size, 0, 0, cv::INTER_LINEAR);
    sample.truth = ResizeTruth(sample.truth, size, static_cast<double>(size.width) / width,
                               static_cast<double>(size.height) / height);
  }
  // Flips write new buffers: the sample may still share the caller's (const) images.
  auto flip_sample = [&sample](int axis) {
    cv::Mat image1_flipped, image2_flipped, truth_flipped;
    cv::flip(sample.image1, image1_flipped, axis);
    cv::flip(sample.image2, image2_flipped, axis);
    cv::flip(sample.truth, truth_flipped, axis);
    sample = {image1_flipped, image2_flipped, truth_flipped};
  };
  if (task == Task::kStereo && options.enabled && Chance(&rng, options.vertical_flip_prob))
    flip_sample(0);
  if (task == Task::kFlow && options.enabled) {
    // A flipped pair is a pair of the flipped scene: the flow flips with it and its component
    // along the flip changes sign (unknown stays non-finite).
    if (Chance(&rng, options.horizontal_flip_prob)) {
      flip_sample(1);
      sample.truth.forEach<cv::Vec2f>([](cv::Vec2f& uv, const int*) { uv[0] = -uv[0]; });
    }
    if (Chance(&rng, options.vertical_flip_prob)) {
      flip_sample(0);
      sample.truth.forEach<cv::Vec2f>([](cv::Vec2f& uv, const int*) { uv[1] = -uv[1]; });
    }
  }
  if (task == Task::kStereo && options.enabled && Chance(&rng, options.right_jitter_prob)) {
    // An imperfect rectification: image 2 turned by up to 0.1 degree and moved by up to 2 px in y.
    const cv::Point2f centre(static_cast<float>(Uniform(&rng, 0, sample.image2.cols)),
                             static_cast<float>(Uniform(&rng, 0, sample.image2.rows)));
    cv::Mat warp = cv::getRotationMatrix2D(centre, Uniform(&rng, -0.1, 0.1), 1.0);
    warp.at<double>(1, 2) += Uniform(&rng, -2.0, 2.0);
    cv::warpAffine(sample.image2, sample.image2, warp, sample.image2.size(), cv::INTER_LINEAR,
                   cv::BORDER_REPLICATE);
  }
  const int x = std::uniform_int_distribution<int>(0, sample.image1.cols - tile_width)(rng);
  const int y = std::uniform_int_distribution<int>(0, sample.image1.rows - tile_height)(rng);
  const cv::Rect window(x, y, tile_width, tile_height);
  sample.image1 = sample.image1(window).clone();
  sample.image2 = sample.image2(window).clone();
  sample.truth = sample.truth(window).clone();
  return sample;
}

FinetuneOptions FinetuneOptions::ForTask(Task task, const std::string& preset) {
  FinetuneOptions options;
  options.model = DownstreamConfig::ForTask(task, preset);
  options.batch_size = task == Task::kStereo ? 6 : 8;
  options.lr = task == Task::kStereo ? 3e-5 : 2e-5;
  options.epochs = task == Task::kStereo ? 32 : 240;
  options.epoch_pairs = task == Task::kStereo ? 0 : 30000;
  options.augment = AugmentOptions::ForTask(task);
  return options;
}

std::string FinetuneOptions::Check() const {
  std::ostringstream problems;
  if (const std::string model_problem = model.Check(); !model_problem.empty())
    problems << model_problem << "; ";
  if (run_dir.empty()) problems << "a run folder is needed; ";
  if (datasets.empty()) problems << "at least one dataset (--data benchmark:root[:weight]); ";
  if (batch_size < 1) problems << "batch size must be >= 1; ";
  if (!(lr > 0) || !(min_lr >= 0) || min_lr > lr) problems << "need 0 <= min_lr <= lr, lr > 0; ";
  if (!(weight_decay >= 0)) problems << "weight decay must be >= 0; ";
  if (!(epochs > 0) && steps <= 0) problems << "epochs or steps must be positive; ";
  if (steps < 0 || epoch_pairs < 0) problems << "steps and epoch pairs must be >= 0; ";
  if (!(warmup_epochs >= 0)) problems << "warm-up epochs must be >= 0; ";
  if (checkpoint_every < 1 || keep_checkpoints < 1 || log_every < 1)
    problems << "checkpoint_every, keep_checkpoints and log_every must be >= 1; ";
  if (threads < 0) problems << "threads must be >= 0; ";
  if (distributed.world_size > 1 && batch_size % distributed.world_size != 0)
    problems << "the batch size must be a multiple of the ranks (" << distributed.world_size
             << "); ";
  return JoinedProblems(problems);
}

double FinetuneLearningRate(const FinetuneOptions& options, int64_t step, int64_t warmup_steps,
                            int64_t total_steps) {
  if (step <= warmup_steps && warmup_steps > 0)
    return options.lr * static_cast<double>(step) / static_cast<double>(warmup_steps);
  const double progress = static_cast<double>(step - warmup_steps) /
                          static_cast<double>(std::max<int64_t>(1, total_steps - warmup_steps));
  return options.min_lr + (options.lr - options.min_lr) * 0.5 * (1.0 + std::cos(M_PI * progress));
}

nlohmann::json DescribeModel(const DownstreamConfig& config) {
  return {{"format", "xvc downstream model 1"},       {"task", benchmarks::TaskName(config.task)},
          {"preset", config.backbone.preset},         {"loss", DownstreamLossName(config.loss)},
          {"head_features", config.head.feature_dim}, {"head_layers", config.head.layer_dims},
          {"head_last", config.head.last_dim},        {"tile_height", config.tile_height},
          {"tile_width", config.tile_width}};
}

DownstreamConfig ModelFromDescription(const nlohmann::json& d, const std::string& path) {
  try {
    const std::string task = d.at("task").get<std::string>();
    if (task != "stereo" && task != "flow") throw std::runtime_error("task '" + task + "'");
    DownstreamConfig config = DownstreamConfig::ForTask(
        task == "stereo" ? Task::kStereo : Task::kFlow, d.at("preset").get<std::string>());
    config.loss = ParseDownstreamLoss(d.at("loss").get<std::string>());
    config.head.feature_dim = d.at("head_features").get<int>();
    config.head.layer_dims = d.at("head_layers").get<std::array<int, 4>>();
    config.head.last_dim = d.value("head_last", 32);
    config.tile_height = d.at("tile_height").get<int>();
    config.tile_width = d.at("tile_width").get<int>();
    config.backbone.img_size = std::max(config.tile_height, config.tile_width);
    if (const std::string problem = config.Check(); !problem.empty())
      throw std::runtime_error(problem);
    return config;
  } catch (const std::exception& error) {
    throw DataError(path, "",
                    std::string("not a model description xvc-finetune wrote: ") + error.what());
  }
}

FinetuneSummary Finetune(const FinetuneOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument("fine-tuning options: " + problem);
  const std::unique_ptr<ProcessGroup> group = StartRunProcess(options.distributed, options.threads);
  const int rank = group ? group->rank() : 0, world = group ? group->size() : 1;
  const bool lead = rank == 0;
  UseCachingCpuAllocator(options.caching_allocator);
  const Task task = options.model.task;
  const fs::path run_dir = fs::absolute(options.run_dir);
  fs::create_directories(run_dir);

  // The mix: every dataset's pairs with ground truth, and the probability of drawing from it.
  std::vector<std::vector<benchmarks::BenchmarkPair>> datasets;
  std::vector<double> weights;
  int64_t total_pairs = 0;
  std::exception_ptr data_error;
  try {
    for (const FinetuneDataset& dataset : options.datasets) {
      std::vector<benchmarks::BenchmarkPair> pairs;
      for (auto& pair :
           benchmarks::ListBenchmark(dataset.benchmark, task, dataset.root, dataset.pass))
        if (!pair.ground_truth.empty()) pairs.push_back(pair);
      if (pairs.empty())
        throw DataError(dataset.root, "",
                        "no " + dataset.benchmark + " pair with ground truth to train on");
      weights.push_back(dataset.weight > 0 ? dataset.weight : static_cast<double>(pairs.size()));
      total_pairs += static_cast<int64_t>(pairs.size());
      SPDLOG_INFO("{} ({}): {} pairs, weight {:.4g}", dataset.benchmark, dataset.root, pairs.size(),
                  weights.back());
      datasets.push_back(std::move(pairs));
    }
  } catch (...) {
    if (!group) throw;
    data_error = std::current_exception();
  }
  // Every rank must read the same pairs (and fail together when one cannot).
  if (group) {
    const bool same = group->AllEqual(data_error ? 0 : Fnv1a64(FingerprintOf(datasets)) | 1);
    if (data_error) std::rethrow_exception(data_error);
    if (!same)
      throw std::runtime_error(
          "rank " + std::to_string(rank) +
          ": the ranks do not all read the same pairs (another --data, or "
          "files that differ between hosts); every rank must see the same data");
  }
  const double weight_sum = std::accumulate(weights.begin(), weights.end(), 0.0);
  const int64_t epoch_pairs = options.epoch_pairs > 0 ? options.epoch_pairs : total_pairs;
  FinetuneSummary summary;
  summary.pairs = total_pairs;
  summary.steps_per_epoch = (epoch_pairs + options.batch_size - 1) / options.batch_size;
  summary.total_steps =
      options.steps > 0 ? options.steps
                        : static_cast<int64_t>(std::ceil(options.epochs * summary.steps_per_epoch));
  const int64_t warmup_steps = std::min<int64_t>(
      summary.total_steps, std::llround(options.warmup_epochs * summary.steps_per_epoch));

  torch::manual_seed(options.seed);
  CrocoDownstream model(options.model);
  model->train();
  const std::unique_ptr<torch::optim::AdamW> adamw =
      MakeAdamW(*model, options.beta1, options.beta2, options.weight_decay);
  torch::optim::AdamW& optimizer = *adamw;

  // The run's record: a run started on other data or another model is not resumed.
  const nlohmann::json record = {{"model", DescribeModel(options.model)},
                                 {"data_fingerprint", FingerprintOf(datasets)},
                                 {"pairs", total_pairs},
                                 {"seed", options.seed},
                                 {"batch_size", options.batch_size}};
  const fs::path record_path = run_dir / "run.json";
  if (group) {
    // The settings that decide what the ranks compute must agree.
    const std::vector<std::string> all = group->AllGather("finetune-settings", record.dump());
    for (size_t r = 1; r < all.size(); ++r)
      if (all[r] != all[0])
        throw std::runtime_error("the ranks' fine-tuning settings differ: rank 0 has " + all[0] +
                                 ", rank " + std::to_string(r) + " " + all[r]);
  }
  // Rank 0 prepares the run folder and picks the checkpoint; the others load the same one.
  int64_t done_steps = 0;
  std::exception_ptr setup_error;
  if (lead) {
    try {
      RemoveStaleCheckpointTemporaries(run_dir);
      if (!Checkpoints(run_dir).empty() && fs::exists(record_path)) {
        const nlohmann::json previous =
            nlohmann::json::parse(ReadFileToString(record_path.string()));
        if (previous != record) {
          throw std::runtime_error(run_dir.string() + " holds a run of " + previous.dump() +
                                   "; this one is " + record.dump() +
                                   ": not resuming it. Use another --run-dir");
        }
      }
      WriteFileAtomically(record_path.string(), record.dump(2) + "\n");
      done_steps = ResumeFromNewestCheckpoint(run_dir, *model, optimizer);
      if (done_steps == 0 && !options.init_weights.empty()) {
        const LoadedWeights loaded = LoadDownstreamWeights(model, options.init_weights);
        SPDLOG_INFO("initial weights from {} ({}, {} tensors)", options.init_weights, loaded.kind,
                    loaded.tensors);
      }
    } catch (...) {
      if (!group) throw;
      setup_error = std::current_exception();
      done_steps = -1;
    }
  }
  const std::vector<torch::Tensor> parameters = model->parameters();
  if (group)
    done_steps = StartRanksTogether(*group, done_steps, setup_error, run_dir, *model, optimizer);

  // Loss CSV: the rows the checkpoint covers are kept.
  const std::string csv_path = (run_dir / "losses.csv").string();
  std::vector<std::pair<int64_t, double>> curve;
  std::string kept = "step,loss,lr,grad_norm,pairs_per_second\n";
  if (fs::exists(csv_path)) {
    const auto lines = ReadLines(csv_path);
    for (size_t k = 1; k < lines.size(); ++k) {
      const auto comma = lines[k].find(',');
      if (comma == std::string::npos) continue;
      const int64_t step = std::stoll(lines[k].substr(0, comma));
      if (step > done_steps) continue;
      kept += lines[k] + "\n";
      curve.emplace_back(step, std::stod(lines[k].substr(comma + 1)));
    }
  }
  std::ofstream csv;
  if (lead) {
    WriteFileAtomically(csv_path, kept);
    csv.open(csv_path, std::ios::app);
  }

  // Sample k of step s: a dataset by weight, a pair, the augmentation; a pair that fails to read
  // is named once and another one drawn.
  std::mutex failed_mutex;
  std::set<std::string> failed;
  auto load_batch = [&](int64_t step) {
    std::vector<torch::Tensor> first, second, truth;
    const int local = options.batch_size / world;
    for (int k = rank * local; k < (rank + 1) * local; ++k) {
      for (int attempt = 0;; ++attempt) {
        std::mt19937_64 rng(DrawSeed(options.seed, step, k, 1 + attempt));
        double pick = Uniform(&rng, 0.0, weight_sum);
        size_t d = 0;
        while (d + 1 < weights.size() && pick >= weights[d]) pick -= weights[d++];
        const auto& pair =
            datasets[d][std::uniform_int_distribution<size_t>(0, datasets[d].size() - 1)(rng)];
        try {
          const cv::Mat image1 = benchmarks::ReadImage(pair.image1);
          const cv::Mat image2 = benchmarks::ReadImage(pair.image2);
          if (image2.size() != image1.size())
            throw DataError(pair.image2, "", "size differs from " + pair.image1);
          const benchmarks::GroundTruth gt = benchmarks::LoadGroundTruth(pair, image1.size());
          const FinetuneSample sample =
              AugmentAndCrop(image1, image2, gt.values, task, options.model.tile_height,
                             options.model.tile_width, options.augment, rng());
          first.push_back(NormalizedImageTensor(sample.image1));
          second.push_back(NormalizedImageTensor(sample.image2));
          torch::Tensor t =
              torch::from_blob(sample.truth.data,
                               {sample.truth.rows, sample.truth.cols, sample.truth.channels()},
                               torch::kFloat32)
                  .permute({2, 0, 1})
                  .clone();
          truth.push_back(t.unsqueeze(0));
          break;
        } catch (const DataError& error) {
          std::lock_guard<std::mutex> lock(failed_mutex);
          if (failed.insert(pair.name).second)
            SPDLOG_ERROR("skipping {}: {}", pair.name, error.what());
          if (attempt > 100 || failed.size() >= static_cast<size_t>(total_pairs))
            throw std::runtime_error(
                "no readable pair left to train on (last: " + std::string(error.what()) + ")");
        }
      }
    }
    return Batch{torch::cat(first, 0), torch::cat(second, 0), torch::cat(truth, 0)};
  };

  SPDLOG_INFO(
      "fine-tuning {} {} on {} pairs: {} steps ({} per epoch of {} pairs, {} warm-up) x {} pairs "
      "of "
      "{}x{}, lr {:.3g}, run {}",
      options.model.backbone.preset, benchmarks::TaskName(task), total_pairs, summary.total_steps,
      summary.steps_per_epoch, epoch_pairs, warmup_steps, options.batch_size,
      options.model.tile_height, options.model.tile_width, options.lr, run_dir.string());
  summary.first_step = done_steps + 1;
  const auto start = std::chrono::steady_clock::now();
  auto window_start = start;
  int64_t window_pairs = 0;
  std::future<Batch> next;
  if (done_steps < summary.total_steps)
    next = std::async(std::launch::async, load_batch, done_steps + 1);
  for (int64_t step = done_steps + 1; step <= summary.total_steps; ++step) {
    const double lr = FinetuneLearningRate(options, step, warmup_steps, summary.total_steps);
    for (auto& group : optimizer.param_groups())
      static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
    Batch batch = next.get();
    if (step < summary.total_steps) next = std::async(std::launch::async, load_batch, step + 1);
    const torch::Tensor output = model->forward(batch.img1, batch.img2);
    const torch::Tensor loss = DownstreamLossValue(options.model, output, batch.truth);
    double loss_value = loss.item<double>();
    loss.backward();
    if (group) {
      // Each rank's loss is the mean over its pixels; the gradients are averaged over the ranks
      // (as DistributedDataParallel does), and so is the logged loss.
      torch::Tensor extra = torch::tensor({loss_value}, torch::kFloat64);
      group->AverageGradients(parameters, &extra);
      loss_value = extra[0].item<double>() / world;
    }
    if (!std::isfinite(loss_value)) {
      const auto saved = Checkpoints(run_dir);
      throw std::runtime_error(
          "non-finite loss at step " + std::to_string(step) + " (lr " + std::to_string(lr) +
          "); the newest checkpoint is " +
          (saved.empty() ? std::string("none") : saved.back().second.string()));
    }
    const double grad_norm = torch::nn::utils::clip_grad_norm_(parameters, 1e30, 2.0);
    optimizer.step();
    optimizer.zero_grad();
    if (step == summary.first_step) summary.first_loss = loss_value;
    summary.last_loss = loss_value;
    summary.last_step = step;
    curve.emplace_back(step, loss_value);
    window_pairs += options.batch_size;
    const auto now = std::chrono::steady_clock::now();
    const double window = std::chrono::duration<double>(now - window_start).count();
    char row[200];
    std::snprintf(row, sizeof(row), "%lld,%.9g,%.6g,%.6g,%.4g\n", static_cast<long long>(step),
                  loss_value, lr, grad_norm, window > 0 ? window_pairs / window : 0.0);
    if (lead) {
      csv << row;
      csv.flush();
    }
    if (step % options.log_every == 0 || step == summary.total_steps) {
      const double elapsed = std::chrono::duration<double>(now - start).count();
      if (lead)
        SPDLOG_INFO(
            "step {}/{}: loss {:.4f}, lr {:.3g}, grad norm {:.3g}, {:.2f} pairs/s, ETA {:.0f} s",
            step, summary.total_steps, loss_value, lr, grad_norm,
            window > 0 ? window_pairs / window : 0.0,
            elapsed / (step - done_steps) * (summary.total_steps - step));
      window_start = now;
      window_pairs = 0;
    }
    if (step % options.checkpoint_every == 0 || step == summary.total_steps) {
      if (group) group->CheckReplicasIdentical(parameters, "after step " + std::to_string(step));
      if (lead)
        SaveCheckpoint(run_dir, step, step * options.batch_size, *model, optimizer,
                       options.keep_checkpoints);
    }
  }
  if (done_steps >= summary.total_steps) {
    SPDLOG_INFO("run already complete at step {}", done_steps);
    summary.first_step = summary.last_step = done_steps;
    if (!curve.empty()) summary.first_loss = curve.front().second;
    if (!curve.empty()) summary.last_loss = curve.back().second;
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const int64_t run_steps = std::max<int64_t>(0, summary.last_step - done_steps);
  summary.pairs_per_second =
      summary.seconds > 0 ? run_steps * options.batch_size / summary.seconds : 0;
  summary.export_path = (run_dir / ("croco-" + benchmarks::TaskName(task) + "-" +
                                    options.model.backbone.preset + "-state_dict.pt"))
                            .string();
  if (!lead) {
    group->Barrier();  // rank 0 writes the export
    return summary;
  }
  SaveDownstreamStateDict(model, summary.export_path);
  WriteFileAtomically(summary.export_path + ".json", DescribeModel(options.model).dump(2) + "\n");
  WriteLossCurve(
      curve, (run_dir / "loss.png").string(),
      DownstreamLossName(options.model.loss) + " loss (" + benchmarks::TaskName(task) + ")");
  if (group)
    group->Barrier();  // the others wait for the export: a launcher seeing all end finds it
  return summary;
}

}  // namespace xvc::croco
