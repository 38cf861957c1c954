#pragma once
// CroCo v2 pre-training from the catalogue's extracted crop pairs (or naver/croco listing.txt
// folders): data on worker threads, AdamW with CroCo's schedule, atomic checkpoints and exact
// resume, loss CSV, completion figures and a state-dict export Python reads.
//
// Determinism: every random draw of sample k of micro-batch m (which pair, crop positions, colour
// jitter, mask) is a function of (seed, m, k) alone, so a run resumed from the checkpoint of step s
// repeats exactly what the uninterrupted run did after s, and N data-parallel ranks, each drawing
// its own slice of k, train on exactly the samples one process would; the checkpoint still records
// the data position (samples consumed) and the step.

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "training/croco_model.h"
#include "training/distributed.h"

namespace xvc::croco {

struct PairSample {
  std::string image1, image2;  // 256x256 JPEGs (naver/croco's _1.jpg and _2.jpg)
  std::string dataset;
};

// Reads the crop pairs of a catalogue whose crops have both files extracted and quality >=
// min_quality, in a stable order; throws naming the catalogue when it cannot. Training knows no
// catalogue: xvc-train gives the catalogue library's query (Catalogue::ExtractedCropPairs).
using CatalogueReader =
    std::function<std::vector<PairSample>(const std::string& catalogue, double min_quality)>;

struct DataOptions {
  std::string catalogue;  // read crops with both files extracted (catalogue_reader) ...
  CatalogueReader catalogue_reader;
  std::vector<std::string> listings;      // ... and/or naver/croco folders holding listing.txt
  std::vector<std::string> datasets;      // catalogue filter (all when empty)
  double min_quality = 0;                 // catalogue filter on crops.quality
  std::map<std::string, double> weights;  // per-dataset sampling weight (default 1)
  int max_pairs = 0;                      // use only the first n pairs (0 = all)
  bool augment = true;  // random 224 crop per image + colour jitter; off: centre crop, no jitter
  double jitter = 0.4;  // brightness, contrast, saturation factors uniform in [1 - j, 1 + j]
  std::string Check() const;
};

// The pairs the options select, in a stable order (catalogue: by crop id; listings: file order).
// Throws std::runtime_error naming the source when nothing is found or a file is unreadable.
std::vector<PairSample> CollectPairs(const DataOptions& options);

struct TrainOptions {
  std::string preset = "tiny";
  std::string run_dir;
  int64_t steps = 1000;  // optimizer steps
  // Pairs per forward, over all ranks: with N ranks each draws its own batch_size / N of them
  // (the same pairs and augmentations a single process would draw for that step).
  int batch_size = 8;
  int accumulation = 1;     // forwards per optimizer step
  double base_lr = 1.5e-4;  // lr = base_lr * batch_size * accumulation / 256
  double min_lr = 0.0;
  int64_t warmup_steps = 0;  // linear warm-up, then cosine decay to min_lr at `steps`
  double weight_decay = 0.05;
  double beta1 = 0.9, beta2 = 0.95;
  double clip_grad_norm = 0;  // 0 = no clipping (the norm is logged anyway)
  bool normalize_targets = true;
  uint64_t seed = 0;
  int workers = 2;   // data threads
  int prefetch = 4;  // batches decoded ahead
  int64_t checkpoint_every = 100;
  int keep_checkpoints = 3;
  int64_t figure_every = 0;  // completion PNG and loss curve every n steps (0 = at the end only)
  int64_t log_every = 10;
  int threads = 0;  // LibTorch threads (0 = all cores)
  // LibTorch's CPU tensors from xvc's caching allocator (training/torch_runtime.h): a
  // vitb_small step at batch 16 spends several seconds in page faults without it on the dev VM.
  bool caching_allocator = true;
  // The fused CPU kernels (attention core, GELU) or ATen's composite operators (reference).
  bool fused_cpu_kernels = true;
  // Start from these weights (a plain state dict: an xvc export, or a naver/croco checkpoint
  // re-saved by scripts/croco-checkpoint-to-state-dict) instead of a fresh initialisation; ignored
  // when resuming from a checkpoint of the run.
  std::string init_weights;
  // When run_dir holds checkpoints of a run started on other data (data.json's fingerprint of the
  // pairs differs): "refuse" (an error naming both) or "restart" (checkpoints removed, a new run).
  std::string on_data_change = "refuse";
  DataOptions data;
  // Data-parallel training (training/distributed.h); one process when world_size is 1.
  DistributedOptions distributed;
  std::string Check() const;
};

struct TrainSummary {
  int64_t first_step = 0, last_step = 0;  // steps run by this invocation (1-based, inclusive)
  double first_loss = 0, last_loss = 0;
  double seconds = 0, images_per_second = 0, data_wait_share = 0;
  double allreduce_seconds_per_step = 0;  // data-parallel runs: the gradient all-reduce
  std::string export_path;
};

// Trains, resuming from the newest checkpoint in run_dir when there is one. Throws
// std::runtime_error on a non-finite loss (naming the step) or bad input.
TrainSummary Train(const TrainOptions& options);

struct InferOptions {
  std::string preset = "tiny";
  std::string weights;         // a plain state dict (SaveStateDict's, or Python's torch.save)
  std::string image1, image2;  // image 1 is masked; both centre-cropped to 224 (>= 224 pixels)
  std::string mask_file;       // masked token indices (0..195, row-major), whitespace separated ...
  uint64_t mask_seed = 0;      // ... or, without a file, a random mask of the preset's ratio
  std::string out_dir;         // prediction.pt and completion.png
  std::string Check() const;
};
struct InferResult {
  std::string tensor_path, figure_path;
  int masked = 0;
  double loss = 0;  // masked loss against image 1 (normalised targets)
};
// Writes <out>/prediction.pt, a dict torch.load reads: "prediction" (1 x 196 x 768, the head's
// output; in normalised-patch units), "mask" (1 x 196 bool), "target" (1 x 196 x 768, patchified
// image 1 after ImageNet normalisation), "img1", "img2" (1 x 3 x 224 x 224 network inputs); and
// <out>/completion.png (reference, masked, completion, image 1).
InferResult InferCompletion(const InferOptions& options);

// The data loader alone: images per second (two per pair) over `batches` batches of `batch_size`
// pairs decoded and augmented by `workers` threads.
double MeasureLoaderImagesPerSecond(const std::vector<PairSample>& pairs, const DataOptions& data,
                                    int batch_size, int batches, int workers);

// The learning rate of step s (1-based).
double LearningRate(const TrainOptions& options, int64_t step);

}  // namespace xvc::croco
