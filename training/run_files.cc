#include "training/run_files.h"

#include <signal.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "geometry/file_util.h"
#include "training/distributed.h"
#include "training/torch_runtime.h"

namespace xvc::croco {
namespace fs = std::filesystem;
namespace {

std::string ArchiveKey(const std::string& name) {
  std::string key = name;
  std::replace(key.begin(), key.end(), '.', '|');
  return key;
}

}  // namespace

std::unique_ptr<torch::optim::AdamW> MakeAdamW(torch::nn::Module& model, double beta1, double beta2,
                                               double weight_decay) {
  std::vector<torch::Tensor> decay, no_decay;
  for (const auto& item : model.named_parameters()) {
    const std::string& key = item.key();
    const bool is_bias = key.size() >= 5 && key.compare(key.size() - 5, 5, ".bias") == 0;
    (item.value().dim() <= 1 || is_bias ? no_decay : decay).push_back(item.value());
  }
  std::vector<torch::optim::OptimizerParamGroup> groups;
  groups.emplace_back(
      decay, std::make_unique<torch::optim::AdamWOptions>(
                 torch::optim::AdamWOptions(0).betas({beta1, beta2}).weight_decay(weight_decay)));
  groups.emplace_back(no_decay,
                      std::make_unique<torch::optim::AdamWOptions>(
                          torch::optim::AdamWOptions(0).betas({beta1, beta2}).weight_decay(0)));
  return std::make_unique<torch::optim::AdamW>(std::move(groups),
                                               torch::optim::AdamWOptions(0).betas({beta1, beta2}));
}

std::string CheckpointName(int64_t step) {
  char name[64];
  std::snprintf(name, sizeof(name), "checkpoint-%08lld.pt", static_cast<long long>(step));
  return name;
}

std::vector<std::pair<int64_t, fs::path>> Checkpoints(const fs::path& dir) {
  std::vector<std::pair<int64_t, fs::path>> result;
  if (!fs::exists(dir)) return result;
  for (const auto& entry : fs::directory_iterator(dir)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("checkpoint-", 0) == 0 && name.size() == 22 && name.substr(19) == ".pt")
      result.emplace_back(std::stoll(name.substr(11, 8)), entry.path());
  }
  std::sort(result.begin(), result.end());
  return result;
}

void SaveCheckpoint(const fs::path& dir, int64_t step, int64_t samples, torch::nn::Module& model,
                    torch::optim::AdamW& optimizer, int keep) {
  torch::serialize::OutputArchive archive;
  for (const auto& item : model.named_parameters())
    archive.write("model_" + ArchiveKey(item.key()), item.value());
  for (const auto& item : model.named_buffers())
    archive.write("model_" + ArchiveKey(item.key()), item.value(), /*is_buffer=*/true);
  torch::serialize::OutputArchive optimizer_archive;
  optimizer.save(optimizer_archive);
  archive.write("optimizer", optimizer_archive);
  archive.write("step", torch::tensor(step));
  archive.write("samples", torch::tensor(samples));
  const fs::path target = dir / CheckpointName(step);
  const std::string temporary = target.string() + ".tmp." + std::to_string(::getpid());
  archive.save_to(temporary);
  fs::rename(temporary, target);
  const auto all = Checkpoints(dir);
  for (size_t k = 0; k + keep < all.size(); ++k) fs::remove(all[k].second);
}

int64_t LoadCheckpoint(const fs::path& path, torch::nn::Module& model,
                       torch::optim::AdamW& optimizer) {
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path.string());
  } catch (const std::exception& error) {
    throw std::runtime_error(
        path.string() + ": unreadable checkpoint: " + std::string(error.what()).substr(0, 300));
  }
  torch::NoGradGuard no_grad;
  for (auto& item : model.named_parameters()) {
    torch::Tensor value;
    if (!archive.try_read("model_" + ArchiveKey(item.key()), value))
      throw std::runtime_error(path.string() + ": checkpoint lacks " + item.key() +
                               " (another preset?)");
    if (value.sizes() != item.value().sizes())
      throw std::runtime_error(path.string() + ": " + item.key() +
                               " has another shape (another preset?)");
    item.value().copy_(value);
  }
  torch::serialize::InputArchive optimizer_archive;
  archive.read("optimizer", optimizer_archive);
  optimizer.load(optimizer_archive);
  torch::Tensor step;
  archive.read("step", step);
  return step.item<int64_t>();
}

int64_t ResumeFromNewestCheckpoint(const fs::path& dir, torch::nn::Module& model,
                                   torch::optim::AdamW& optimizer) {
  const auto checkpoints = Checkpoints(dir);
  if (checkpoints.empty()) return 0;
  // The newest intact checkpoint: a damaged one (a disk error, a copy cut short) is set aside
  // as <name>.damaged and the one before it is used.
  std::vector<std::string> damaged;
  for (auto it = checkpoints.rbegin(); it != checkpoints.rend(); ++it) {
    try {
      const int64_t done_steps = LoadCheckpoint(it->second, model, optimizer);
      SPDLOG_INFO("resuming from {} (step {})", it->second.string(), done_steps);
      return done_steps;
    } catch (const std::exception& error) {
      SPDLOG_ERROR("{}; set aside as {}.damaged, trying the previous checkpoint", error.what(),
                   it->second.filename().string());
      fs::rename(it->second, it->second.string() + ".damaged");
      damaged.push_back(it->second.string());
    }
  }
  throw std::runtime_error(dir.string() + ": no intact checkpoint to resume from (" +
                           std::to_string(damaged.size()) +
                           " damaged, set aside as *.damaged); move them away to start anew");
}

// Removes "checkpoint-*.pt.tmp.<pid>" files that a run killed while saving left behind (their
// process is gone).
std::unique_ptr<ProcessGroup> StartRunProcess(const DistributedOptions& distributed, int threads) {
  std::unique_ptr<ProcessGroup> group;
  TorchThreadOptions torch_threads;
  torch_threads.intra_op_threads = threads;
  if (distributed.enabled()) {
    group = std::make_unique<ProcessGroup>(distributed);
    spdlog::set_pattern("%Y-%m-%d %H:%M:%S.%e [rank " + std::to_string(group->rank()) +
                        "] %^%l%$ %v");
    if (threads == 0) {
      const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
      torch_threads.intra_op_threads = std::max(1, cores / std::max(1, group->RanksOnThisHost()));
      torch_threads.blas_threads = torch_threads.intra_op_threads;
    }
  }
  ConfigureTorchThreads(torch_threads);
  return group;
}

int64_t StartRanksTogether(ProcessGroup& group, int64_t done_steps,
                           const std::exception_ptr& setup_error, const fs::path& dir,
                           torch::nn::Module& model, torch::optim::AdamW& optimizer) {
  std::vector<torch::Tensor> step{torch::tensor({done_steps}, torch::kInt64)};
  group.Broadcast(&step);
  done_steps = step[0][0].item<int64_t>();
  if (setup_error) std::rethrow_exception(setup_error);
  if (done_steps < 0)
    throw std::runtime_error("rank " + std::to_string(group.rank()) +
                             ": rank 0 could not set up the run (its log says why)");
  const std::vector<torch::Tensor> parameters = model.parameters();
  if (done_steps == 0) {
    // A fresh start: rank 0's initial weights everywhere (the same seed gives the same ones, this
    // makes sure; initial weights from a file are read by rank 0 only).
    std::vector<torch::Tensor> values;
    for (const torch::Tensor& p : parameters) values.push_back(p.detach());
    group.Broadcast(&values);
  } else if (group.rank() != 0) {
    const fs::path checkpoint = dir / CheckpointName(done_steps);
    if (LoadCheckpoint(checkpoint, model, optimizer) != done_steps)
      throw std::runtime_error(checkpoint.string() + ": holds another step than its name");
  }
  group.CheckReplicasIdentical(parameters, "at the start");
  return done_steps;
}

void RemoveStaleCheckpointTemporaries(const fs::path& dir) {
  if (!fs::exists(dir)) return;
  for (const auto& entry : fs::directory_iterator(dir)) {
    const std::string name = entry.path().filename().string();
    const size_t at = name.rfind(".pt.tmp.");
    if (!entry.is_regular_file() || name.rfind("checkpoint-", 0) != 0 || at == std::string::npos)
      continue;
    const std::string digits = name.substr(at + 8);
    if (digits.empty() || digits.find_first_not_of("0123456789") != std::string::npos) continue;
    const long pid = std::strtol(digits.c_str(), nullptr, 10);
    if (pid != ::getpid() && ::kill(static_cast<pid_t>(pid), 0) == 0) continue;  // still saving
    SPDLOG_INFO("removing {}, left by a run killed while saving a checkpoint",
                entry.path().string());
    fs::remove(entry.path());
  }
}

void WriteLossCurve(const std::vector<std::pair<int64_t, double>>& losses, const std::string& path,
                    const std::string& what) {
  if (losses.size() < 2) return;
  const int width = 640, height = 320, margin = 40;
  cv::Mat plot(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  double lo = losses[0].second, hi = lo;
  for (const auto& [s, l] : losses) {
    lo = std::min(lo, l);
    hi = std::max(hi, l);
  }
  if (hi <= lo) hi = lo + 1;
  const double s0 = static_cast<double>(losses.front().first),
               s1 = static_cast<double>(losses.back().first);
  auto point = [&](int64_t s, double l) {
    return cv::Point(
        margin + static_cast<int>((s - s0) / std::max(1.0, s1 - s0) * (width - 2 * margin)),
        height - margin - static_cast<int>((l - lo) / (hi - lo) * (height - 2 * margin)));
  };
  cv::rectangle(plot, cv::Point(margin, margin), cv::Point(width - margin, height - margin),
                cv::Scalar(0, 0, 0));
  for (size_t k = 1; k < losses.size(); ++k)
    cv::line(plot, point(losses[k - 1].first, losses[k - 1].second),
             point(losses[k].first, losses[k].second), cv::Scalar(219, 111, 42), 1, cv::LINE_AA);
  char text[128];
  std::snprintf(text, sizeof(text), "%s: %.4f .. %.4f, steps %lld .. %lld", what.c_str(), lo, hi,
                static_cast<long long>(losses.front().first),
                static_cast<long long>(losses.back().first));
  cv::putText(plot, text, cv::Point(margin, margin - 12), cv::FONT_HERSHEY_SIMPLEX, 0.45,
              cv::Scalar(0, 0, 0));
  std::vector<uchar> bytes;
  cv::imencode(".png", plot, bytes);
  WriteFileAtomically(path, std::string(bytes.begin(), bytes.end()));
}

}  // namespace xvc::croco
