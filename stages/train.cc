// xvc-train: CroCo v2 pre-training from the catalogue's crop pairs (or naver/croco listing.txt
// folders); resumable, exports a state dict Python's torch.load reads.
#include <spdlog/spdlog.h>

#include <cstdio>
#include <stdexcept>
#include <string>

#include "stages/catalogue/catalogue.h"
#include "stages/catalogue/sqlite.h"
#include "stages/framework/stage.h"
#include "training/torch_runtime.h"
#include "training/trainer.h"

namespace {

// Where the catalogue's funnel stops before extracted crop pairs, and what to change, for the error
// of a training that has nothing to train on.
std::string NoCropPairsReason(xvc::Catalogue* catalogue) {
  auto count = [&](const char* sql) {
    xvc::Statement s = catalogue->db().Prepare(sql);
    return s.Step() ? s.ColumnInt(0) : 0;
  };
  const int64_t images = count("SELECT COUNT(*) FROM images");
  const int64_t pairs = count("SELECT COUNT(*) FROM pairs");
  const int64_t selected = count("SELECT COUNT(*) FROM pairs WHERE selected = 1");
  const int64_t crops = count("SELECT COUNT(*) FROM crops");
  std::string text = "no extracted crop pairs to train on; the catalogue has " +
                     std::to_string(images) + " images, " + std::to_string(pairs) +
                     " candidate pairs, " + std::to_string(selected) + " selected, " +
                     std::to_string(crops) + " crop pairs: ";
  if (images == 0) return text + "ingest found no images (run xvc-ingest; see its log)";
  if (pairs == 0)
    return text + "no two images see enough of the same scene (xvc-overlap --min-iou)";
  if (selected == 0) {
    xvc::Statement best = catalogue->db().Prepare(
        "SELECT score, iou, angle_deg FROM pairs ORDER BY score DESC LIMIT 1");
    best.Step();
    char line[320];
    std::snprintf(line, sizeof(line),
                  "no candidate pair scores above xvc-select's --min-score (the best: %.3f, IoU "
                  "%.2f at %.1f degrees between the viewing directions; the score IoU * "
                  "4cos(a)(1 - cos(a)) peaks at 60 degrees, so photos from nearly the same "
                  "viewpoint score low: add photos from further around the scene)",
                  best.ColumnDouble(0), best.ColumnDouble(1), best.ColumnDouble(2));
    return text + line;
  }
  if (crops == 0) {
    std::string reasons;
    xvc::Statement why = catalogue->db().Prepare(
        "SELECT reason, COUNT(*) FROM crop_pairs WHERE status != 'ok' GROUP BY reason ORDER BY 2 "
        "DESC LIMIT 3");
    while (why.Step())
      reasons.append((reasons.empty() ? "" : "; ") + why.ColumnText(0) + " (" +
                     std::to_string(why.ColumnInt(1)) + " pairs)");
    return text + "xvc-crops found no crop pair on the selected pairs" +
           (reasons.empty() ? std::string(" (run xvc-crops)") : ": " + reasons);
  }
  return text + "none is extracted above --min-quality (run xvc-extract)";
}

// What the trainer reads of a catalogue: the extracted crops of its selected pairs.
std::vector<xvc::croco::PairSample> CataloguePairs(const std::string& path, double min_quality) {
  xvc::Catalogue catalogue(path, xvc::Catalogue::OpenMode::kExisting);
  std::vector<xvc::croco::PairSample> pairs;
  for (xvc::ExtractedCropPair& p : catalogue.ExtractedCropPairs(min_quality))
    pairs.push_back({std::move(p.path1), std::move(p.path2), std::move(p.dataset)});
  if (pairs.empty()) throw std::runtime_error(path + ": " + NoCropPairsReason(&catalogue));
  return pairs;
}

}  // namespace

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);  // first: it may re-execute the program
  using namespace xvc;
  CLI::App app("CroCo v2 pre-training (LibTorch) on extracted crop pairs; rerun to resume.",
               "train");
  croco::TrainOptions options;
  options.data.catalogue_reader = CataloguePairs;
  std::string log_level = "info";
  std::vector<std::string> weights;
  app.add_option("--catalogue", options.data.catalogue, "Catalogue with extracted crops");
  app.add_option("--listing", options.data.listings,
                 "naver/croco folder with listing.txt (repeatable)");
  app.add_option("--dataset", options.data.datasets, "Only these catalogue datasets (repeatable)");
  app.add_option("--min-quality", options.data.min_quality,
                 "Only crops with at least this fit quality");
  app.add_option("--weight", weights,
                 "Sampling weight per dataset, NAME=W (repeatable; default 1)");
  app.add_option("--max-pairs", options.data.max_pairs, "Use only the first n pairs (0 = all)");
  app.add_flag("--augment,!--no-augment", options.data.augment,
               "Random 224 crops and colour jitter");
  app.add_option("--jitter", options.data.jitter, "Colour jitter strength: factors in [1-j, 1+j]");
  app.add_option("--run-dir", options.run_dir, "Checkpoints, losses.csv, figures, export")
      ->required();
  app.add_option("--preset", options.preset,
                 "tiny, mini, vitb_small, vitb_base, vitl_base or croco_v1");
  app.add_option("--steps", options.steps, "Optimizer steps");
  app.add_option("--batch-size", options.batch_size, "Pairs per forward");
  app.add_option("--accumulation", options.accumulation, "Forwards per optimizer step");
  app.add_option("--base-lr", options.base_lr, "lr = base-lr * effective batch / 256");
  app.add_option("--min-lr", options.min_lr, "Final learning rate of the cosine decay");
  app.add_option("--warmup-steps", options.warmup_steps, "Linear warm-up steps");
  app.add_option("--weight-decay", options.weight_decay,
                 "AdamW weight decay (not on biases and norms)");
  app.add_option("--clip-grad-norm", options.clip_grad_norm, "Clip the gradient norm (0 = off)");
  app.add_flag("--normalize-targets,!--no-normalize-targets", options.normalize_targets,
               "Targets normalised per patch (mean, unbiased variance)");
  app.add_option("--seed", options.seed, "Seed of the weights, sampling, augmentation and masks");
  app.add_option("--data-threads,--workers", options.workers,
                 "Threads decoding and augmenting the crops (--workers: the old name)");
  app.add_option("--prefetch", options.prefetch, "Batches prepared ahead");
  app.add_option("--checkpoint-every", options.checkpoint_every, "Steps between checkpoints");
  app.add_option("--keep-checkpoints", options.keep_checkpoints, "Checkpoints kept");
  app.add_option("--figure-every", options.figure_every,
                 "Steps between completion figures (0 = end only)");
  app.add_option("--log-every", options.log_every, "Steps between progress lines");
  app.add_option("--threads", options.threads, "LibTorch threads (0 = all cores)");
  app.add_flag("--caching-allocator,!--no-caching-allocator", options.caching_allocator,
               "CPU tensors from xvc's caching allocator (default on)");
  app.add_flag("--fused-kernels,!--reference-kernels", options.fused_cpu_kernels,
               "Fused CPU attention and GELU kernels, or ATen's composite operators (reference)");
  app.add_option("--init", options.init_weights,
                 "Start from this state dict (xvc export or re-saved CroCo checkpoint)");
  app.add_option("--on-data-change", options.on_data_change,
                 "When --run-dir was started on other data: refuse (an error) or restart (a new "
                 "run, its old checkpoints removed)")
      ->check(CLI::IsMember({"refuse", "restart"}));
  std::string distributed = "auto";
  double dist_timeout = 1800, bucket_mb = 25;
  AddDistributedOptions(&app, &distributed, &dist_timeout);
  app.add_option("--bucket-mb", bucket_mb, "Gradients are all-reduced in buckets of this size")
      ->capture_default_str();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{
      {"xvc-train --catalogue out/catalogue.sqlite --run-dir out/train --steps 1000",
       "xvc-train --listing data/ARKitScenes_crops --run-dir out/train --preset vitb_base"},
      false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    for (const std::string& w : weights) {
      const auto at = w.find('=');
      if (at == std::string::npos || at == 0)
        throw std::invalid_argument("--weight expects NAME=W, got '" + w + "'");
      options.data.weights[w.substr(0, at)] = std::stod(w.substr(at + 1));
    }
    if (distributed == "auto") options.distributed = croco::DistributedOptionsFromEnvironment();
    options.distributed.timeout_seconds = dist_timeout;
    options.distributed.bucket_bytes = static_cast<int64_t>(bucket_mb * (1 << 20));
    const croco::TrainSummary s = croco::Train(options);
    if (options.distributed.rank != 0) return kExitOk;  // rank 0 reports
    SPDLOG_INFO(
        "xvc-train: steps {}..{}, loss {:.4f} -> {:.4f}, {:.1f} images/s, data wait {:.1f}%, "
        "{}{:.1f} s; exported {}",
        s.first_step, s.last_step, s.first_loss, s.last_loss, s.images_per_second,
        100 * s.data_wait_share,
        options.distributed.enabled()
            ? fmt::format("{} ranks, all-reduce {:.3f} s/step, ", options.distributed.world_size,
                          s.allreduce_seconds_per_step)
            : std::string(),
        s.seconds, s.export_path);
    return kExitOk;
  });
}
