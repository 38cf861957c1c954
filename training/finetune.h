#pragma once
// CroCo-Stereo / CroCo-Flow fine-tuning (paper appendix, "Training details"): random crops of the
// training tile from a mix of datasets in their benchmarks' layouts, the appendix's augmentations,
// AdamW (0.9, 0.95) with weight decay 0.05 (not on biases and norms), one warm-up epoch then a
// half-cycle cosine to 0 per step, the Laplacian loss of Sec. 4; numbered checkpoints with exact
// resume after kill -9, a loss CSV and curve, and a state dict Python's torch.load reads (with a
// JSON beside it describing the model, which xvc-evaluate reads).
//
// Determinism: every random draw of sample k of step s (which dataset and pair, the augmentation,
// the crop) is a function of (seed, s, k) alone, so a resumed run repeats exactly what the
// uninterrupted run did.

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "training/benchmarks/layouts.h"
#include "training/croco_downstream.h"
#include "training/distributed.h"

namespace xvc::croco {

// One dataset of the mix: a benchmark layout (benchmarks::BenchmarkNames()), its folder, and its
// sampling weight: a sample comes from this dataset with probability weight / (sum of weights).
// Weight 0 (the default) stands for the dataset's pair count, so that without weights every pair
// is equally likely (naver/croco's "50x Middlebury" is weight 50 x its pair count).
struct FinetuneDataset {
  std::string benchmark, root;
  double weight = 0;
  std::string pass = "final";
};
// "benchmark:root" or "benchmark:root:weight" (the root may not contain ':').
FinetuneDataset ParseFinetuneDataset(const std::string& text);

// The appendix's augmentations, with its probabilities and ranges; stereo and flow defaults differ
// (ForTask).
struct AugmentOptions {
  bool enabled = true;
  double colour_prob = 1.0;      // colour jitter (brightness, contrast, saturation 0.4, hue 0.1)
  double asymmetric_prob = 0.2;  // ... drawn separately for each image
  // Up-down flip of both images and the truth (flow: v negated); naver/croco's stereo augmentor and
  // its flow one (unimatch's, RAFT's) both flip 10 %.
  double vertical_flip_prob = 0.1;
  // Flow only: left-right flip of both images and the flow (u negated), as unimatch's and RAFT's
  // flow augmentation (naver/croco's follows it); stereo cannot (left and right would swap).
  double horizontal_flip_prob = 0.0;  // flow: 0.5
  double scale_prob = 0.8;
  double min_log2_scale = -0.2, max_log2_scale = 0.4;  // flow: 0.5
  double stretch_prob = 0.8;
  double max_log2_stretch = 0.2;   // x and y scaled differently by 2^U(-0.2, 0.2)
  double right_jitter_prob = 0.5;  // stereo: image 2 rotated up to 0.1 deg, shifted up to 2 px in y
  static AugmentOptions ForTask(Task task);
};

// One training sample after augmentation and cropping: two 8-bit BGR crops of the tile size and
// the ground truth (CV_32FC1 disparity or CV_32FC2 flow, +inf unknown) for image 1.
struct FinetuneSample {
  cv::Mat image1, image2, truth;
};
// Augments and crops a pair (images of one size, ground truth of that size) with the draws of
// `rng`: the tile must fit after scaling (smaller images are first enlarged so that it does).
FinetuneSample AugmentAndCrop(const cv::Mat& image1, const cv::Mat& image2, const cv::Mat& truth,
                              Task task, int tile_height, int tile_width,
                              const AugmentOptions& options, uint64_t seed);

struct FinetuneOptions {
  DownstreamConfig model;  // task, preset, head, loss, tile
  std::string run_dir;
  std::vector<FinetuneDataset> datasets;
  std::string init_weights;  // xvc-train's export, a CroCo checkpoint, or a stereo/flow state dict
  int batch_size = 6;        // stereo 6, flow 8
  double lr = 3e-5;          // stereo 3e-5, flow 2e-5 (absolute, as naver/croco's)
  double min_lr = 0.0;
  double weight_decay = 0.05;
  double beta1 = 0.9, beta2 = 0.95;
  int64_t epoch_pairs = 0;  // samples per epoch (0: the mix's pair count)
  double epochs = 32;       // stereo 32, flow 240
  int64_t steps = 0;        // when > 0, replaces epochs x steps per epoch
  double warmup_epochs = 1.0;
  AugmentOptions augment;
  uint64_t seed = 0;
  int64_t checkpoint_every = 100;
  int keep_checkpoints = 2;
  int64_t log_every = 10;
  int threads = 0;
  // xvc's caching CPU allocator (training/torch_runtime.h): without it the head's full-resolution
  // maps cost a page fault per page on every step (a stereo step of the tiny preset at 352 x 704
  // took 1.7x as long on the dev VM).
  bool caching_allocator = true;
  // Data-parallel fine-tuning (training/distributed.h): each of N ranks draws batch_size / N of
  // every step's samples (those one process would draw), gradients are averaged over Gloo, rank 0
  // writes the run folder. One process when world_size is 1.
  DistributedOptions distributed;
  std::string Check() const;
  // The defaults of a task: tile, batch, lr, epochs, augmentation.
  static FinetuneOptions ForTask(Task task, const std::string& preset);
};

struct FinetuneSummary {
  int64_t first_step = 0, last_step = 0, total_steps = 0, steps_per_epoch = 0;
  double first_loss = 0, last_loss = 0, seconds = 0, pairs_per_second = 0;
  int64_t pairs = 0;        // in the mix
  std::string export_path;  // the state dict; its description is export_path + ".json"
};

// Fine-tunes, resuming from the newest checkpoint in run_dir when there is one. Throws
// std::runtime_error on a non-finite loss (naming the step) or when no dataset has a pair with
// ground truth; a pair whose files fail to read is named in the log and replaced by another draw.
FinetuneSummary Finetune(const FinetuneOptions& options);

// The model description written beside a fine-tuned state dict, and read back.
nlohmann::json DescribeModel(const DownstreamConfig& config);
DownstreamConfig ModelFromDescription(const nlohmann::json& description, const std::string& path);

// The learning rate of step s (1-based): linear warm-up, then half-cycle cosine to min_lr.
double FinetuneLearningRate(const FinetuneOptions& options, int64_t step, int64_t warmup_steps,
                            int64_t total_steps);

}  // namespace xvc::croco
