// xvc-finetune: CroCo-Stereo / CroCo-Flow fine-tuning from a pre-trained CroCo v2 model
// (xvc-train's export or naver/croco's checkpoint) on benchmark-layout datasets (xvc-render's
// stereo or flow pairs, Middlebury, ETH3D, KITTI, SceneFlow, Sintel, FlyingChairs), resumable after
// kill -9.
#include "training/finetune.h"

#include <spdlog/spdlog.h>

#include "stages/framework/stage.h"
#include "training/torch_runtime.h"

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);  // first: it may re-execute the program
  using namespace xvc;
  CLI::App app("Fine-tunes a CroCo v2 model for stereo matching or optical flow.", "finetune");
  std::string task_name = "stereo", preset = "tiny", tile, loss = "laplacian", log_level = "info";
  std::vector<std::string> data;
  std::vector<int> head_layers;
  int head_features = 256;
  croco::FinetuneOptions o;
  // Shown with the stereo defaults; a flow run takes the flow ones for the options it is not given.
  const croco::FinetuneOptions stereo_defaults =
      croco::FinetuneOptions::ForTask(benchmarks::Task::kStereo, "tiny");
  double lr = stereo_defaults.lr, epochs = stereo_defaults.epochs;
  int batch = stereo_defaults.batch_size;
  int64_t epoch_pairs = stereo_defaults.epoch_pairs;
  bool no_augment = false;
  app.add_option("--task", task_name, "stereo (default) or flow");
  app.add_option("--preset", preset,
                 "tiny (default), mini, vitb_small, vitb_base or vitl_base (the paper's)");
  app.add_option(
         "--data", data,
         "benchmark:folder[:weight], repeatable: the mix (rendered, middlebury, eth3d, kitti2012, "
         "kitti2015, sceneflow, sintel, flyingchairs); a sample comes from a dataset with "
         "probability weight / sum (default weight: its pair count)")
      ->required();
  app.add_option("--run-dir", o.run_dir,
                 "Run folder: checkpoints, losses.csv, loss.png, the state dict")
      ->required();
  app.add_option("--init", o.init_weights,
                 "Start from these weights: xvc-train's export or naver/croco's CroCo checkpoint "
                 "(encoder and decoder; the head starts fresh), or a stereo/flow state dict");
  app.add_option("--loss", loss,
                 "laplacian (default), laplacian_unbounded (ETH3D's) or l1 (no scale)");
  app.add_option("--head-features", head_features, "DPT feature width (default 256)");
  app.add_option("--head-layers", head_layers,
                 "DPT layer widths, four numbers (default 96 192 384 768)")
      ->expected(4);
  app.add_option("--tile", tile, "Training crop HxW (default 352x704 stereo, 320x384 flow)");
  app.add_option("--batch-size", batch, "Pairs per step (flow: 8)");
  app.add_option("--lr", lr, "Learning rate (flow: 2e-5)");
  app.add_option("--min-lr", o.min_lr, "Where the cosine ends (default 0)");
  app.add_option("--weight-decay", o.weight_decay, "AdamW weight decay (default 0.05)");
  app.add_option("--epochs", epochs, "Epochs (flow: 240)");
  app.add_option("--epoch-pairs", epoch_pairs,
                 "Samples per epoch (0: the mix's pair count; flow: 30000)");
  app.add_option("--steps", o.steps, "Optimizer steps, replacing --epochs");
  app.add_option("--warmup-epochs", o.warmup_epochs, "Linear warm-up (default 1 epoch)");
  app.add_flag("--no-augment", no_augment, "No augmentation: random crops only");
  app.add_option("--seed", o.seed, "Seed of the initial head, the sampling and the augmentation");
  app.add_option("--checkpoint-every", o.checkpoint_every,
                 "Steps between checkpoints (default 100)");
  app.add_option("--keep-checkpoints", o.keep_checkpoints, "Checkpoints kept (default 2)");
  app.add_option("--log-every", o.log_every, "Steps between log lines (default 10)");
  app.add_option("--threads", o.threads, "LibTorch threads (0 = all cores)");
  app.add_flag("!--no-caching-allocator", o.caching_allocator,
               "LibTorch's own CPU allocator instead of xvc's caching one (slower)");
  std::string distributed = "auto";
  double dist_timeout = 1800;
  AddDistributedOptions(&app, &distributed, &dist_timeout);
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{
      {"xvc-finetune --data rendered:out/rendered-stereo --init out/train/croco-tiny-state_dict.pt "
       "--tile 224x448 --steps 200 --batch-size 4 --lr 1e-4 --run-dir out/finetune",
       "xvc-finetune --preset vitl_base --data sceneflow:SceneFlow --data middlebury:MiddEval3:50 "
       "--init CroCo_V2_ViTLarge_BaseDecoder.pth --run-dir out/crocostereo"},
      false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (task_name != "stereo" && task_name != "flow")
      throw std::invalid_argument("--task must be stereo or flow, not '" + task_name + "'");
    const benchmarks::Task task =
        task_name == "stereo" ? benchmarks::Task::kStereo : benchmarks::Task::kFlow;
    croco::FinetuneOptions options = croco::FinetuneOptions::ForTask(task, preset);
    options.run_dir = o.run_dir;
    options.init_weights = o.init_weights;
    options.min_lr = o.min_lr;
    options.weight_decay = o.weight_decay;
    options.steps = o.steps;
    options.warmup_epochs = o.warmup_epochs;
    options.seed = o.seed;
    options.checkpoint_every = o.checkpoint_every;
    options.keep_checkpoints = o.keep_checkpoints;
    options.log_every = o.log_every;
    options.threads = o.threads;
    options.caching_allocator = o.caching_allocator;
    if (task == benchmarks::Task::kStereo || app.count("--lr")) options.lr = lr;
    if (task == benchmarks::Task::kStereo || app.count("--epochs")) options.epochs = epochs;
    if (task == benchmarks::Task::kStereo || app.count("--batch-size")) options.batch_size = batch;
    if (task == benchmarks::Task::kStereo || app.count("--epoch-pairs"))
      options.epoch_pairs = epoch_pairs;
    options.augment.enabled = !no_augment;
    options.model.loss = croco::ParseDownstreamLoss(loss);
    options.model.head.feature_dim = head_features;
    if (!head_layers.empty())
      std::copy(head_layers.begin(), head_layers.end(), options.model.head.layer_dims.begin());
    if (!tile.empty()) croco::SetTile(tile, &options.model);
    for (const std::string& text : data)
      options.datasets.push_back(croco::ParseFinetuneDataset(text));
    if (distributed == "auto") options.distributed = croco::DistributedOptionsFromEnvironment();
    options.distributed.timeout_seconds = dist_timeout;
    const croco::FinetuneSummary s = croco::Finetune(options);
    if (options.distributed.rank != 0) return kExitOk;  // rank 0 reports
    SPDLOG_INFO(
        "xvc-finetune: steps {}-{} of {}, loss {:.4f} -> {:.4f}, {:.2f} pairs/s; wrote {} (and "
        ".json)",
        s.first_step, s.last_step, s.total_steps, s.first_loss, s.last_loss, s.pairs_per_second,
        s.export_path);
    return kExitOk;
  });
}
