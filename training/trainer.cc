#include "training/trainer.h"

#include <signal.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <thread>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "training/run_files.h"
#include "training/torch_runtime.h"

namespace xvc::croco {
namespace fs = std::filesystem;

namespace {

constexpr int kTrainSize = 224;
const float kMean[3] = {0.485f, 0.456f, 0.406f}, kStd[3] = {0.229f, 0.224f, 0.225f};

// A 64-bit seed for draw `k` of kind `kind` at step `step` (splitmix64 of the three).
uint64_t SeedFor(uint64_t seed, int64_t step, int64_t k, uint64_t kind) {
  uint64_t z = seed * 0x9E3779B97F4A7C15ull ^ (static_cast<uint64_t>(step) << 20) ^
               static_cast<uint64_t>(k) ^ (kind << 56);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// Colour jitter as torchvision's ColorJitter (brightness, contrast, saturation; no hue), in a
// random order, each factor uniform in [1 - j, 1 + j], clamped to [0, 1] after each step.
void ColourJitter(cv::Mat* rgb, double jitter, std::mt19937_64* rng) {
  std::uniform_real_distribution<double> factor(1 - jitter, 1 + jitter);
  int order[3] = {0, 1, 2};
  std::shuffle(order, order + 3, *rng);
  for (int op : order) {
    const double f = factor(*rng);
    cv::Mat grey;
    if (op == 0) {
      *rgb *= f;
    } else {
      cv::cvtColor(*rgb, grey, cv::COLOR_RGB2GRAY);
      if (op == 1) {
        const double mean = cv::mean(grey)[0];
        *rgb = (*rgb - cv::Scalar::all(mean)) * f + cv::Scalar::all(mean);
      } else {
        cv::Mat grey3;
        cv::cvtColor(grey, grey3, cv::COLOR_GRAY2RGB);
        cv::addWeighted(*rgb, f, grey3, 1 - f, 0, *rgb);
      }
    }
    cv::min(*rgb, 1.0, *rgb);
    cv::max(*rgb, 0.0, *rgb);
  }
}

// Decodes, crops 224 (random or centre), jitters, normalises: 3 x 224 x 224.
torch::Tensor LoadImage(const std::string& path, const DataOptions& options, std::mt19937_64* rng) {
  RequireRegularFile(path);
  const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  if (bgr.empty()) throw std::runtime_error(path + ": cannot decode the image");
  if (bgr.cols < kTrainSize || bgr.rows < kTrainSize)
    throw std::runtime_error(path + ": image is " + std::to_string(bgr.cols) + "x" +
                             std::to_string(bgr.rows) + ", smaller than the 224x224 training crop");
  int x = (bgr.cols - kTrainSize) / 2, y = (bgr.rows - kTrainSize) / 2;
  if (options.augment) {
    x = std::uniform_int_distribution<int>(0, bgr.cols - kTrainSize)(*rng);
    y = std::uniform_int_distribution<int>(0, bgr.rows - kTrainSize)(*rng);
  }
  cv::Mat rgb;
  cv::cvtColor(bgr(cv::Rect(x, y, kTrainSize, kTrainSize)), rgb, cv::COLOR_BGR2RGB);
  rgb.convertTo(rgb, CV_32FC3, 1.0 / 255);
  if (options.augment && options.jitter > 0) ColourJitter(&rgb, options.jitter, rng);
  torch::Tensor t = torch::from_blob(rgb.data, {kTrainSize, kTrainSize, 3}, torch::kFloat32)
                        .permute({2, 0, 1})
                        .clone();
  for (int c = 0; c < 3; ++c) t[c].sub_(kMean[c]).div_(kStd[c]);
  return t;
}

struct Batch {
  torch::Tensor img1, img2, mask;
  int failed = 0;  // samples replaced because a file was unreadable
};

// Batches by index (micro-batch m of the run), decoded by worker threads up to `prefetch` ahead.
// Each holds samples [first_sample, first_sample + local_batch) of the global micro-batch: one
// rank's slice in a data-parallel run, all of it in a single process.
class Loader {
 public:
  Loader(const std::vector<PairSample>& pairs, const TrainOptions& options, int64_t first_micro,
         int64_t mask_count, int first_sample, int local_batch)
      : mask_count_(mask_count),
        first_sample_(first_sample),
        local_batch_(local_batch),
        pairs_(pairs),
        options_(options),
        next_job_(first_micro),
        next_get_(first_micro) {
    // Sampling distribution: a dataset's share follows its weight, uniform inside it.
    std::map<std::string, int64_t> per_dataset;
    for (const PairSample& p : pairs_) ++per_dataset[p.dataset];
    double total = 0;
    for (const PairSample& p : pairs_) {
      const auto it = options.data.weights.find(p.dataset);
      const double w =
          (it == options.data.weights.end() ? 1.0 : it->second) / per_dataset[p.dataset];
      total += w;
      cumulative_.push_back(total);
    }
    TuneMallocForImageBuffers();  // the workers' image buffers stay mapped (torch_runtime.h)
    for (int k = 0; k < std::max(1, options.workers); ++k)
      threads_.emplace_back([this] { Work(); });
  }
  ~Loader() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    for (auto& t : threads_) t.join();
  }
  // Blocks until micro-batch `m` is ready (m must follow the previous call's).
  Batch Get() {
    std::unique_lock<std::mutex> lock(mutex_);
    const int64_t m = next_get_++;
    wake_.notify_all();
    ready_.wait(lock, [&] { return done_.count(m) > 0 || error_; });
    if (error_) std::rethrow_exception(error_);
    Batch batch = std::move(done_[m]);
    done_.erase(m);
    return batch;
  }

 private:
  void Work() {
    while (true) {
      int64_t m;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || next_job_ < next_get_ + options_.prefetch; });
        if (stop_) return;
        m = next_job_++;
      }
      try {
        Batch batch = Make(m);
        std::lock_guard<std::mutex> lock(mutex_);
        done_[m] = std::move(batch);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mutex_);
        error_ = std::current_exception();
      }
      ready_.notify_all();
    }
  }

  Batch Make(int64_t m) const {
    std::vector<torch::Tensor> first, second, masks;
    Batch batch;
    const int64_t n = (kTrainSize / 16) * (kTrainSize / 16);
    for (int k = first_sample_; k < first_sample_ + local_batch_; ++k) {
      std::mt19937_64 rng(SeedFor(options_.seed, m, k, 1));
      // A sample whose files cannot be read is replaced by another draw, and counted.
      for (int attempt = 0;; ++attempt) {
        const double u = std::uniform_real_distribution<double>(0, cumulative_.back())(rng);
        const size_t index = std::min(
            pairs_.size() - 1,
            static_cast<size_t>(std::upper_bound(cumulative_.begin(), cumulative_.end(), u) -
                                cumulative_.begin()));
        try {
          torch::Tensor a = LoadImage(pairs_[index].image1, options_.data, &rng);
          torch::Tensor c = LoadImage(pairs_[index].image2, options_.data, &rng);
          first.push_back(a);
          second.push_back(c);
          break;
        } catch (const std::runtime_error& error) {
          ++batch.failed;
          SPDLOG_WARN("training sample skipped: {}", error.what());
          if (attempt > 20)
            throw std::runtime_error("more than 20 unreadable samples in a row; last: " +
                                     std::string(error.what()));
        }
      }
      // The sample's mask: its own draw, so that it does not depend on which rank holds it.
      auto generator = at::detail::createCPUGenerator(SeedFor(options_.seed, m, k, 2));
      const torch::Tensor noise = torch::rand({n}, generator);
      masks.push_back(torch::argsort(torch::argsort(noise)) < mask_count_);
    }
    batch.img1 = torch::stack(first);
    batch.img2 = torch::stack(second);
    batch.mask = torch::stack(masks);
    return batch;
  }

  const int64_t mask_count_;
  const int first_sample_, local_batch_;
  const std::vector<PairSample>& pairs_;
  const TrainOptions& options_;
  std::vector<double> cumulative_;
  std::vector<std::thread> threads_;
  std::mutex mutex_;
  std::condition_variable wake_, ready_;
  std::map<int64_t, Batch> done_;
  int64_t next_job_, next_get_;
  bool stop_ = false;
  std::exception_ptr error_;
};

// What a run trains on: the number of pairs and a fingerprint of their files in order (and of the
// filters that chose them), written to <run>/data.json.
nlohmann::json DataRecord(const std::vector<PairSample>& pairs, const DataOptions& data) {
  std::string key;
  for (const PairSample& p : pairs) key += p.image1 + '\t' + p.image2 + '\t' + p.dataset + '\n';
  nlohmann::json weights = nlohmann::json::object();
  for (const auto& [name, weight] : data.weights) weights[name] = weight;
  key += weights.dump() + "\n" + std::to_string(data.augment) + " " + std::to_string(data.jitter);
  return {{"pairs", pairs.size()},       {"fingerprint", HashHex(key)},
          {"catalogue", data.catalogue}, {"listings", data.listings},
          {"datasets", data.datasets},   {"min_quality", data.min_quality},
          {"max_pairs", data.max_pairs}};
}

// Back to an 8-bit BGR image: 3 x H x W normalised -> H x W x 3.
cv::Mat ToBgr(const torch::Tensor& image) {
  torch::Tensor t = image.detach().clone();
  for (int c = 0; c < 3; ++c) t[c].mul_(kStd[c]).add_(kMean[c]);
  t = t.clamp(0, 1).mul(255).round().to(torch::kUInt8).permute({1, 2, 0}).contiguous();
  cv::Mat rgb(static_cast<int>(t.size(0)), static_cast<int>(t.size(1)), CV_8UC3, t.data_ptr());
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

// Rows of: reference (image 2), masked image 1, completion (visible patches of image 1 + the
// prediction of the masked ones), image 1 - as the paper's appendix figures.
void WriteCompletionFigure(CrocoNet& net, const Batch& batch, bool normalize_targets,
                           const std::string& path) {
  torch::NoGradGuard no_grad;
  const int rows = static_cast<int>(std::min<int64_t>(2, batch.img1.size(0)));
  const torch::Tensor img1 = batch.img1.narrow(0, 0, rows), img2 = batch.img2.narrow(0, 0, rows);
  const torch::Tensor mask = batch.mask.narrow(0, 0, rows);
  const CrocoOutput out = net->forward(img1, img2, mask);
  torch::Tensor prediction = out.prediction;
  if (normalize_targets) {
    const torch::Tensor mean = out.target.mean(-1, true), var = out.target.var(-1, true, true);
    prediction = prediction * torch::sqrt(var + 1e-6) + mean;
  }
  const torch::Tensor m = mask.unsqueeze(-1);
  const torch::Tensor completed = net->Unpatchify(torch::where(m, prediction, out.target));
  const torch::Tensor masked =
      net->Unpatchify(torch::where(m, torch::zeros_like(out.target), out.target));
  std::vector<cv::Mat> lines;
  for (int r = 0; r < rows; ++r) {
    cv::Mat line;
    cv::hconcat(
        std::vector<cv::Mat>{ToBgr(img2[r]), ToBgr(masked[r]), ToBgr(completed[r]), ToBgr(img1[r])},
        line);
    lines.push_back(line);
  }
  cv::Mat figure;
  cv::vconcat(lines, figure);
  std::vector<uchar> bytes;
  cv::imencode(".png", figure, bytes);
  WriteFileAtomically(path, std::string(bytes.begin(), bytes.end()));
}

}  // namespace

std::string DataOptions::Check() const {
  std::ostringstream problem;
  if (catalogue.empty() && listings.empty()) problem << "give a catalogue or listing folders; ";
  if (!catalogue.empty() && !catalogue_reader) problem << "a catalogue needs a catalogue reader; ";
  if (!(jitter >= 0 && jitter < 1)) problem << "jitter must be in [0, 1); ";
  for (const auto& [name, w] : weights)
    if (!(w > 0)) problem << "weight of dataset " << name << " must be > 0; ";
  if (max_pairs < 0) problem << "max_pairs must be >= 0; ";
  return JoinedProblems(problem);
}

std::string TrainOptions::Check() const {
  std::ostringstream problem;
  try {
    CrocoConfig::Preset(preset);
  } catch (const std::exception& e) {
    problem << e.what() << "; ";
  }
  if (run_dir.empty()) problem << "run_dir is required; ";
  if (steps < 1) problem << "steps must be >= 1; ";
  if (batch_size < 1 || accumulation < 1) problem << "batch_size and accumulation must be >= 1; ";
  if (const std::string d = distributed.Check(); !d.empty()) problem << d << "; ";
  if (distributed.world_size > 1 && batch_size % distributed.world_size != 0)
    problem << "the batch size (" << batch_size << " pairs per forward over all ranks) must be a "
            << "multiple of the world size (" << distributed.world_size << "); ";
  if (!(base_lr > 0) || min_lr < 0 || min_lr > base_lr)
    problem << "need base_lr > 0 and 0 <= min_lr <= base_lr; ";
  if (warmup_steps < 0 || warmup_steps >= steps) problem << "warmup_steps must be in [0, steps); ";
  if (workers < 1 || prefetch < 1) problem << "workers and prefetch must be >= 1; ";
  if (checkpoint_every < 1 || keep_checkpoints < 1)
    problem << "checkpoint_every and keep_checkpoints must be >= 1; ";
  if (log_every < 1 || figure_every < 0) problem << "log_every must be >= 1, figure_every >= 0; ";
  if (on_data_change != "refuse" && on_data_change != "restart")
    problem << "on_data_change must be refuse or restart, not '" << on_data_change << "'; ";
  if (const std::string d = data.Check(); !d.empty()) problem << d << "; ";
  return JoinedProblems(problem);
}

std::vector<PairSample> CollectPairs(const DataOptions& options) {
  std::vector<PairSample> pairs;
  if (!options.catalogue.empty()) {
    if (!fs::exists(options.catalogue))
      throw std::runtime_error(options.catalogue + ": catalogue does not exist");
    if (!options.catalogue_reader)
      throw std::invalid_argument(options.catalogue + ": no catalogue reader given");
    for (PairSample& p : options.catalogue_reader(options.catalogue, options.min_quality)) {
      if (!options.datasets.empty() && std::find(options.datasets.begin(), options.datasets.end(),
                                                 p.dataset) == options.datasets.end())
        continue;
      pairs.push_back(std::move(p));
    }
    if (pairs.empty())
      throw std::runtime_error(options.catalogue +
                               ": no extracted crop pairs match (run xvc-crops and xvc-extract)");
  }
  for (const std::string& dir : options.listings) {
    const std::string listing = (fs::path(dir) / "listing.txt").string();
    const std::string name = fs::path(dir).lexically_normal().filename().string();
    size_t before = pairs.size();
    for (const std::string& line : ReadLines(listing)) {
      if (line.empty() || line[0] == '#') continue;
      pairs.push_back({(fs::path(dir) / (line + "_1.jpg")).string(),
                       (fs::path(dir) / (line + "_2.jpg")).string(), name});
    }
    if (pairs.size() == before) throw std::runtime_error(listing + ": lists no pairs");
  }
  if (options.max_pairs > 0 && static_cast<int>(pairs.size()) > options.max_pairs)
    pairs.resize(options.max_pairs);
  return pairs;
}

std::string InferOptions::Check() const {
  std::ostringstream problem;
  try {
    CrocoConfig::Preset(preset);
  } catch (const std::exception& e) {
    problem << e.what() << "; ";
  }
  if (weights.empty()) problem << "weights (a state dict) are required; ";
  if (image1.empty() || image2.empty()) problem << "image1 and image2 are required; ";
  if (out_dir.empty()) problem << "out_dir is required; ";
  return JoinedProblems(problem);
}

InferResult InferCompletion(const InferOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  CrocoNet net(CrocoConfig::Preset(options.preset));
  LoadStateDict(net, options.weights);
  net->eval();
  DataOptions plain;
  plain.augment = false;
  std::mt19937_64 unused(0);
  Batch batch;
  batch.img1 = LoadImage(options.image1, plain, &unused).unsqueeze(0);
  batch.img2 = LoadImage(options.image2, plain, &unused).unsqueeze(0);
  const int64_t n = net->config.NumPatches();
  if (!options.mask_file.empty()) {
    batch.mask = torch::zeros({1, n}, torch::kBool);
    const std::vector<std::string> tokens =
        SplitTokens(ReadFileToString(options.mask_file), " \t\r\n,");
    for (const std::string& token : tokens) {
      double value = 0;
      if (!ParseDouble(token, &value) || value != std::floor(value) || value < 0 || value >= n)
        throw std::runtime_error(options.mask_file + ": '" + token +
                                 "' is not a token index in [0, " + std::to_string(n) + ")");
      batch.mask[0][static_cast<int64_t>(value)] = true;
    }
    if (batch.mask.sum().item<int64_t>() == n)
      throw std::runtime_error(options.mask_file +
                               ": masks every token; at least one must stay visible");
  } else {
    auto generator = at::detail::createCPUGenerator(options.mask_seed);
    const torch::Tensor noise = torch::rand({1, n}, generator);
    batch.mask =
        torch::argsort(torch::argsort(noise, int64_t{1}), int64_t{1}) < net->config.NumMasked();
  }
  torch::NoGradGuard no_grad;
  const CrocoOutput out = net->forward(batch.img1, batch.img2, batch.mask);
  InferResult result;
  result.masked = static_cast<int>(batch.mask.sum().item<int64_t>());
  result.loss = MaskedMseLoss(out.prediction, out.mask, out.target).item<double>();
  fs::create_directories(options.out_dir);
  c10::Dict<std::string, torch::Tensor> dict;
  dict.insert("prediction", out.prediction.contiguous());
  dict.insert("mask", batch.mask.contiguous());
  dict.insert("target", out.target.contiguous());
  dict.insert("img1", batch.img1.contiguous());
  dict.insert("img2", batch.img2.contiguous());
  const std::vector<char> bytes = torch::pickle_save(c10::IValue(dict));
  result.tensor_path = (fs::path(options.out_dir) / "prediction.pt").string();
  WriteFileAtomically(result.tensor_path, std::string(bytes.begin(), bytes.end()));
  result.figure_path = (fs::path(options.out_dir) / "completion.png").string();
  WriteCompletionFigure(net, batch, /*normalize_targets=*/true, result.figure_path);
  return result;
}

double MeasureLoaderImagesPerSecond(const std::vector<PairSample>& pairs, const DataOptions& data,
                                    int batch_size, int batches, int workers) {
  TrainOptions options;
  options.data = data;
  options.batch_size = batch_size;
  options.workers = workers;
  Loader loader(pairs, options, 0, 176, 0, batch_size);
  loader.Get();  // warm-up: threads started, first batch
  const auto start = std::chrono::steady_clock::now();
  for (int k = 0; k < batches; ++k) loader.Get();
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return 2.0 * batch_size * batches / seconds;
}

double LearningRate(const TrainOptions& options, int64_t step) {
  const double max_lr = options.base_lr * options.batch_size * options.accumulation / 256.0;
  if (step <= options.warmup_steps)
    return max_lr * step / std::max<int64_t>(1, options.warmup_steps);
  const double progress = static_cast<double>(step - options.warmup_steps) /
                          std::max<int64_t>(1, options.steps - options.warmup_steps);
  return options.min_lr + (max_lr - options.min_lr) * 0.5 * (1 + std::cos(M_PI * progress));
}

namespace {

// Rank 0's part of starting a run: stale temporaries removed, data.json checked against the
// checkpoints' data and rewritten, the newest intact checkpoint (or the initial weights) loaded.
// Returns the steps already done.
int64_t PrepareRunDirectory(const fs::path& run_dir, const std::vector<PairSample>& pairs,
                            const nlohmann::json& data_record, const TrainOptions& options,
                            CrocoNet& net, torch::optim::AdamW& optimizer) {
  RemoveStaleCheckpointTemporaries(run_dir);
  // The data this run trains on (data_record); a run started on other data is not resumed.
  const fs::path data_path = run_dir / "data.json";
  if (!Checkpoints(run_dir).empty()) {
    std::string started_on;
    if (fs::exists(data_path)) {
      try {
        const nlohmann::json previous = nlohmann::json::parse(ReadFileToString(data_path.string()));
        if (previous.value("fingerprint", "") != data_record["fingerprint"])
          started_on = std::to_string(previous.value("pairs", 0)) + " pairs (fingerprint " +
                       previous.value("fingerprint", std::string("?")) + ")";
      } catch (const nlohmann::json::exception& error) {
        started_on = "data that " + data_path.string() + " no longer describes (" +
                     std::string(error.what()) + ")";
      }
    } else {
      SPDLOG_WARN(
          "{}: the run has checkpoints but no record of its data; resuming on the "
          "current data and recording it",
          run_dir.string());
    }
    if (!started_on.empty()) {
      const std::string change = run_dir.string() + " was started on " + started_on +
                                 "; the data now gives " + std::to_string(pairs.size()) +
                                 " pairs (fingerprint " +
                                 data_record["fingerprint"].get<std::string>() + ")";
      if (options.on_data_change != "restart")
        throw std::runtime_error(change +
                                 ": not resuming. Use another --run-dir, or --on-data-change "
                                 "restart to start this run anew on the new data");
      SPDLOG_WARN("{}: starting anew (--on-data-change restart); its checkpoints are removed",
                  change);
      for (const auto& [step, path] : Checkpoints(run_dir)) fs::remove(path);
      fs::remove(run_dir / "losses.csv");
    }
  }
  WriteFileAtomically(data_path.string(), data_record.dump(2) + "\n");

  const int64_t done_steps = ResumeFromNewestCheckpoint(run_dir, *net, optimizer);
  if (done_steps == 0 && !options.init_weights.empty()) {
    LoadStateDict(net, options.init_weights);
    SPDLOG_INFO("initial weights from {}", options.init_weights);
  }
  return done_steps;
}

}  // namespace

// The settings that decide what a data-parallel run computes, named as xvc-train's options. Left
// out: where each rank reads and writes (paths differ between hosts; the data themselves are
// compared by fingerprint), its threads and loader, and what only rank 0 does (checkpoints, logs).
nlohmann::json RankInvariantSettings(const TrainOptions& o) {
  nlohmann::json weights = nlohmann::json::object();
  for (const auto& [name, weight] : o.data.weights) weights[name] = weight;
  return {{"preset", o.preset},
          {"steps", o.steps},
          {"batch-size", o.batch_size},
          {"accumulation", o.accumulation},
          {"base-lr", o.base_lr},
          {"min-lr", o.min_lr},
          {"warmup-steps", o.warmup_steps},
          {"weight-decay", o.weight_decay},
          {"beta1", o.beta1},
          {"beta2", o.beta2},
          {"clip-grad-norm", o.clip_grad_norm},
          {"normalize-targets", o.normalize_targets},
          {"seed", o.seed},
          {"dataset", o.data.datasets},
          {"min-quality", o.data.min_quality},
          {"weight", weights},
          {"max-pairs", o.data.max_pairs},
          {"augment", o.data.augment},
          {"jitter", o.data.jitter}};
}

TrainSummary Train(const TrainOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  // Data-parallel: the process group first (it tells how many ranks share this machine).
  const std::unique_ptr<ProcessGroup> group = StartRunProcess(options.distributed, options.threads);
  const int rank = group ? group->rank() : 0, world = group ? group->size() : 1;
  const bool lead = rank == 0;
  UseCachingCpuAllocator(options.caching_allocator);
  UseFusedCpuKernels(options.fused_cpu_kernels);
  const fs::path run_dir = fs::absolute(options.run_dir);
  if (lead) fs::create_directories(run_dir);

  // The ranks train one model: the settings that decide what it computes must be the same on
  // every rank (another preset would fail deep in Gloo, another seed would train silently on other
  // samples than one process would). Checked before anything is built.
  if (group) {
    const nlohmann::json mine = RankInvariantSettings(options);
    const std::vector<std::string> all = group->AllGather("settings", mine.dump());
    std::string differences;
    const nlohmann::json first = nlohmann::json::parse(all[0]);
    for (size_t r = 1; r < all.size(); ++r) {
      const nlohmann::json other = nlohmann::json::parse(all[r]);
      for (const auto& [key, value] : first.items())
        if (!other.contains(key) || other[key] != value)
          differences += "; rank " + std::to_string(r) + " has --" + key + " " +
                         (other.contains(key) ? other[key].dump() : "(none)") + ", rank 0 " +
                         value.dump();
    }
    if (!differences.empty())
      throw std::runtime_error(
          "the ranks' training settings differ (every rank must be started "
          "with the same ones)" +
          differences);
  }

  // Every rank reads the pairs; they must agree on them.
  std::vector<PairSample> pairs;
  std::exception_ptr data_error;
  try {
    pairs = CollectPairs(options.data);
  } catch (...) {
    if (!group) throw;
    data_error = std::current_exception();
  }
  const nlohmann::json data_record =
      data_error ? nlohmann::json::object() : DataRecord(pairs, options.data);
  if (group) {
    const uint64_t fingerprint =
        data_error ? 0 : Fnv1a64(data_record["fingerprint"].get<std::string>()) | 1;
    const bool same = group->AllEqual(fingerprint);
    if (data_error) std::rethrow_exception(data_error);
    if (!same)
      throw std::runtime_error(
          "rank " + std::to_string(rank) + " has " + std::to_string(pairs.size()) +
          " pairs, but the ranks do not all read the same pairs (another catalogue or filter, a "
          "catalogue changing under the run, or a rank that could not read it); every rank must "
          "see the same data");
  }

  torch::manual_seed(options.seed);  // initial weights
  CrocoNet net(CrocoConfig::Preset(options.preset));
  net->train();

  // AdamW; no weight decay on biases and one-dimensional parameters (norms); the mask token decays.
  const std::unique_ptr<torch::optim::AdamW> adamw =
      MakeAdamW(*net, options.beta1, options.beta2, options.weight_decay);
  torch::optim::AdamW& optimizer = *adamw;

  // Rank 0 prepares the run directory and picks the checkpoint; the other ranks then load the
  // same one (the run directory is on a filesystem all ranks see).
  int64_t done_steps = 0;
  std::exception_ptr setup_error;
  if (lead) {
    try {
      done_steps = PrepareRunDirectory(run_dir, pairs, data_record, options, net, optimizer);
    } catch (...) {
      if (!group) throw;
      setup_error = std::current_exception();
      done_steps = -1;
    }
  }
  const std::vector<torch::Tensor> parameters = net->parameters();
  if (group)
    done_steps = StartRanksTogether(*group, done_steps, setup_error, run_dir, *net, optimizer);

  // The loss CSV keeps the rows of the steps the checkpoint covers.
  const std::string csv_path = (run_dir / "losses.csv").string();
  std::vector<std::pair<int64_t, double>> curve;
  std::ofstream csv;
  if (lead) {
    std::string kept =
        "step,loss,lr,grad_norm,images_per_second,data_wait_share,allreduce_seconds\n";
    if (fs::exists(csv_path)) {
      const auto lines = ReadLines(csv_path);
      for (size_t k = 1; k < lines.size(); ++k) {
        const auto comma = lines[k].find(',');
        if (comma == std::string::npos) continue;
        const int64_t step = std::stoll(lines[k].substr(0, comma));
        if (step > done_steps) continue;
        // Rows of runs before the all-reduce column get an empty one.
        kept += lines[k] + (std::count(lines[k].begin(), lines[k].end(), ',') == 5 ? ",\n" : "\n");
        curve.emplace_back(step, std::stod(lines[k].substr(comma + 1)));
      }
    }
    WriteFileAtomically(csv_path, kept);
    csv.open(csv_path, std::ios::app);
  }

  TrainSummary summary;
  summary.first_step = done_steps + 1;
  if (done_steps >= options.steps) {
    if (lead) SPDLOG_INFO("run already complete at step {}", done_steps);
    summary.first_step = summary.last_step = done_steps;
    if (!curve.empty()) summary.first_loss = curve.front().second;
    if (!curve.empty()) summary.last_loss = curve.back().second;
  }
  const int64_t per_step = options.accumulation;
  const int local_batch = options.batch_size / world;
  Loader loader(pairs, options, done_steps * per_step, net->config.NumMasked(), rank * local_batch,
                local_batch);
  if (lead)
    SPDLOG_INFO(
        "training {} on {} pairs: {} steps x {} x {} images{}, lr {:.3g}, {} LibTorch threads, "
        "run {}",
        options.preset, pairs.size(), options.steps, options.batch_size, options.accumulation,
        world > 1 ? " over " + std::to_string(world) + " ranks" : std::string(),
        LearningRate(options, std::min(options.steps, std::max<int64_t>(1, options.warmup_steps))),
        torch::get_num_threads(), run_dir.string());
  const auto start = std::chrono::steady_clock::now();
  double wait_seconds = 0, window_wait = 0, allreduce_seconds = 0;
  auto window_start = start;
  int64_t window_images = 0;
  Batch last_batch;
  for (int64_t step = done_steps + 1; step <= options.steps; ++step) {
    const double lr = LearningRate(options, step);
    for (auto& group_options : optimizer.param_groups())
      static_cast<torch::optim::AdamWOptions&>(group_options.options()).lr(lr);
    double loss_value = 0;
    for (int a = 0; a < options.accumulation; ++a) {
      const auto wait_start = std::chrono::steady_clock::now();
      Batch batch = loader.Get();
      const double waited =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - wait_start).count();
      wait_seconds += waited;
      window_wait += waited;
      const CrocoOutput out = net->forward(batch.img1, batch.img2, batch.mask);
      const torch::Tensor loss =
          MaskedMseLoss(out.prediction, out.mask, out.target, options.normalize_targets) /
          options.accumulation;
      loss.backward();
      loss_value += loss.item<double>();
      window_images += 2 * options.batch_size;
      last_batch = std::move(batch);
    }
    // Every sample masks the same number of tokens, so the mean of the ranks' losses (and of
    // their gradients) is the loss (and the gradient) of the whole global batch.
    double step_allreduce = 0;
    if (group) {
      torch::Tensor extra = torch::tensor({loss_value}, torch::kFloat64);
      step_allreduce = group->AverageGradients(parameters, &extra);
      loss_value = extra[0].item<double>() / world;
      allreduce_seconds += step_allreduce;
    }
    if (!std::isfinite(loss_value)) {
      const auto saved = Checkpoints(run_dir);
      throw std::runtime_error(
          "non-finite loss (" + std::to_string(loss_value) + ") at step " + std::to_string(step) +
          ", learning rate " + std::to_string(lr) + "; the newest checkpoint is " +
          (saved.empty() ? std::string("none") : saved.back().second.string()) +
          "; lower --base-lr or add warm-up");
    }
    const double grad_norm = torch::nn::utils::clip_grad_norm_(
        parameters, options.clip_grad_norm > 0 ? options.clip_grad_norm : 1e30, 2.0);
    optimizer.step();
    optimizer.zero_grad();
    if (step == summary.first_step) summary.first_loss = loss_value;
    summary.last_loss = loss_value;
    summary.last_step = step;
    curve.emplace_back(step, loss_value);
    const auto now = std::chrono::steady_clock::now();
    const double window = std::chrono::duration<double>(now - window_start).count();
    const double rate = window > 0 ? window_images / window : 0;
    if (lead) {
      char row[320];
      std::snprintf(row, sizeof(row), "%lld,%.9g,%.6g,%.6g,%.4g,%.4g,%s\n",
                    static_cast<long long>(step), loss_value, lr, grad_norm, rate,
                    window > 0 ? window_wait / window : 0,
                    group ? std::to_string(step_allreduce).c_str() : "");
      csv << row;
      csv.flush();
    }
    if (lead && (step % options.log_every == 0 || step == options.steps)) {
      const double elapsed = std::chrono::duration<double>(now - start).count();
      const double eta = elapsed / (step - done_steps) * (options.steps - step);
      SPDLOG_INFO(
          "step {}/{}: loss {:.4f}, lr {:.3g}, grad norm {:.3g}, {:.1f} images/s, data wait "
          "{:.0f}%{}, ETA {:.0f} s",
          step, options.steps, loss_value, lr, grad_norm, rate,
          100 * window_wait / std::max(window, 1e-9),
          group ? ", all-reduce " + std::to_string(static_cast<int>(1000 * step_allreduce)) + " ms"
                : std::string(),
          eta);
    }
    if (step % options.log_every == 0 || step == options.steps) {
      window_start = now;
      window_images = 0;
      window_wait = 0;
    }
    if (step % options.checkpoint_every == 0 || step == options.steps) {
      if (group) group->CheckReplicasIdentical(parameters, "after step " + std::to_string(step));
      if (lead)
        SaveCheckpoint(run_dir, step, step * per_step * options.batch_size, *net, optimizer,
                       options.keep_checkpoints);
    }
    if (lead &&
        ((options.figure_every > 0 && step % options.figure_every == 0) || step == options.steps)) {
      WriteCompletionFigure(net, last_batch, options.normalize_targets,
                            (run_dir / "completion.png").string());
      WriteLossCurve(curve, (run_dir / "loss.png").string(), "masked loss");
    }
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const int64_t run_steps = std::max<int64_t>(0, summary.last_step - done_steps);
  summary.images_per_second =
      summary.seconds > 0 ? run_steps * per_step * options.batch_size * 2 / summary.seconds : 0;
  summary.data_wait_share = summary.seconds > 0 ? wait_seconds / summary.seconds : 0;
  summary.allreduce_seconds_per_step = run_steps > 0 ? allreduce_seconds / run_steps : 0;
  summary.export_path = (run_dir / ("croco-" + options.preset + "-state_dict.pt")).string();
  if (lead) SaveStateDict(net, summary.export_path);
  // The others wait for rank 0's export, so that a launcher seeing all ranks end finds it.
  if (group) group->Barrier();
  return summary;
}

}  // namespace xvc::croco
