// xvc-evaluate: a CroCo-Stereo / CroCo-Flow model over a benchmark folder in its own layout, by
// tiled inference; writes each prediction (PFM disparity or .flo flow, named after the pair), its
// merged scale map, and metrics.json (per pair and overall).
#include <spdlog/spdlog.h>

#include <filesystem>

#include "geometry/file_util.h"
#include "stages/framework/stage.h"
#include "training/benchmarks/layouts.h"
#include "training/croco_downstream.h"
#include "training/downstream_inference.h"
#include "training/finetune.h"
#include "training/torch_runtime.h"

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);  // first: it may re-execute the program
  using namespace xvc;
  CLI::App app("Evaluates a stereo or optical-flow model on a benchmark by tiled inference.",
               "evaluate");
  croco::EvaluateOptions options;
  std::string task_name = "stereo", preset = "tiny", weights, tile, loss = "laplacian",
              log_level = "info";
  std::vector<int> head_layers;
  int head_features = 256;
  std::string benchmark_list;
  for (const std::string& name : benchmarks::BenchmarkNames())
    benchmark_list += (benchmark_list.empty() ? "" : ", ") + name;
  app.add_option("--benchmark", options.benchmark, benchmark_list)->required();
  app.add_option("--root", options.root, "The benchmark's folder, as its download unpacks")
      ->required();
  app.add_option("--task", task_name,
                 "stereo or flow (default stereo; sintel and flyingchairs: flow)");
  app.add_option("--weights", weights,
                 "xvc-finetune's or naver/croco's stereoflow state dict, or a pre-training one "
                 "(head untrained); without it an untrained model of --preset");
  app.add_option("--preset", preset, "tiny, mini, vitb_small, vitb_base, vitl_base (default tiny)");
  app.add_option("--loss", loss,
                 "laplacian (default), laplacian_unbounded or l1: the model's scale channel");
  app.add_option("--head-features", head_features,
                 "DPT feature width (default 256, naver/croco's)");
  app.add_option("--head-layers", head_layers,
                 "DPT layer widths, four numbers (default 96 192 384 768)")
      ->expected(4);
  app.add_option("--tile", tile,
                 "Tile HxW (default the task's training crop: 352x704 stereo, 320x384 flow)");
  app.add_option("--overlap", options.tiling.overlap, "Tile overlap ratio in [0, 1) (default 0.7)");
  app.add_option("--tile-batch", options.tiling.batch, "Tiles per forward (default 1)");
  app.add_option("--pass", options.pass,
                 "sceneflow / sintel rendering pass: final (default) or clean");
  app.add_option("--max-pairs", options.max_pairs, "Evaluate the first N pairs only (0: all)");
  app.add_option("--out", options.out_dir, "Output folder: predictions and metrics.json")
      ->required();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  bool progress = true, caching_allocator = true;
  int threads = 0;
  app.add_option("--threads", threads, "LibTorch threads (0 = all cores)");
  app.add_flag("!--no-caching-allocator", caching_allocator,
               "LibTorch's own CPU allocator instead of xvc's caching one (slower)");
  app.add_flag("!--no-progress", progress, "No line per pair (the summary only)");
  const StageHelp help{
      {"xvc-evaluate --benchmark middlebury --root MiddEval3 --weights out/finetune/stereo.pt "
       "--preset vitl_base --out out/eval/middlebury",
       "xvc-evaluate --benchmark eth3d --root eth3d --preset tiny --tile 224x448 --out "
       "out/eval/untrained"},
      true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    TorchThreadOptions thread_options;
    thread_options.intra_op_threads = threads;
    ConfigureTorchThreads(thread_options);
    UseCachingCpuAllocator(caching_allocator);
    if (options.benchmark == "sintel" || options.benchmark == "flyingchairs") {
      if (app.count("--task") == 0) task_name = "flow";
    }
    // xvc-finetune's description of its state dict (<weights>.json) gives the model; options given
    // on the command line override it.
    nlohmann::json description;
    if (!weights.empty() && std::filesystem::exists(weights + ".json")) {
      description = nlohmann::json::parse(ReadFileToString(weights + ".json"));
      const croco::DownstreamConfig described =
          croco::ModelFromDescription(description, weights + ".json");
      if (app.count("--task") == 0) task_name = benchmarks::TaskName(described.task);
      if (app.count("--preset") == 0) preset = described.backbone.preset;
      if (app.count("--loss") == 0) loss = croco::DownstreamLossName(described.loss);
      if (app.count("--head-features") == 0) head_features = described.head.feature_dim;
      if (app.count("--head-layers") == 0)
        head_layers.assign(described.head.layer_dims.begin(), described.head.layer_dims.end());
      if (tile.empty())
        tile = std::to_string(described.tile_height) + "x" + std::to_string(described.tile_width);
      SPDLOG_INFO("{}: {} model, tiles {} (from its .json)", weights, preset, tile);
    }
    if (task_name != "stereo" && task_name != "flow")
      throw std::invalid_argument("--task must be stereo or flow, not '" + task_name + "'");
    const benchmarks::Task task =
        task_name == "stereo" ? benchmarks::Task::kStereo : benchmarks::Task::kFlow;
    croco::DownstreamConfig config = croco::DownstreamConfig::ForTask(task, preset);
    config.loss = croco::ParseDownstreamLoss(loss);
    config.head.feature_dim = head_features;
    if (!head_layers.empty())
      std::copy(head_layers.begin(), head_layers.end(), config.head.layer_dims.begin());
    if (!description.is_null()) config.head.last_dim = description.value("head_last", 32);
    if (!tile.empty()) croco::SetTile(tile, &config);
    options.tiling.tile_height = config.tile_height;
    options.tiling.tile_width = config.tile_width;
    torch::manual_seed(0);  // an untrained model (and a pre-trained one's head) is reproducible
    croco::CrocoDownstream model(config);
    nlohmann::json identity = {{"preset", preset},
                               {"task", task_name},
                               {"loss", loss},
                               {"head_features", config.head.feature_dim},
                               {"head_layers", config.head.layer_dims}};
    if (!weights.empty()) {
      const croco::LoadedWeights loaded = croco::LoadDownstreamWeights(model, weights);
      identity["weights"] = weights;
      identity["weights_kind"] = loaded.kind;
      identity["weights_sha"] = HashHex(ReadFileToString(weights)).substr(0, 16);
      if (loaded.kind == "pretraining")
        spdlog::warn("{}: pre-training weights, the stereo/flow head is untrained", weights);
    } else {
      identity["weights"] = "untrained (seed 0)";
    }
    SPDLOG_INFO("xvc-evaluate: {} on {} ({}), {} tiles {}x{}, overlap {}", preset,
                options.benchmark, task_name, croco::DownstreamLossName(config.loss),
                config.tile_height, config.tile_width, options.tiling.overlap);
    const croco::EvaluateSummary summary = croco::EvaluateBenchmark(
        model, options, identity,
        progress ? std::function<void(const std::string&)>(
                       [](const std::string& line) { SPDLOG_INFO("{}", line); })
                 : nullptr);
    const nlohmann::json& overall = summary.metrics["overall"]["all"];
    const char* key = task == benchmarks::Task::kStereo ? "avgerr" : "EPE";
    const char* bad = task == benchmarks::Task::kStereo ? "bad@1.0" : "bad@3.0";
    SPDLOG_INFO(
        "xvc-evaluate: {} pairs, {} evaluated ({} reused), {} failed, {} without ground truth; "
        "overall {} {} px, {} {} %; wrote {}/metrics.json",
        summary.pairs, summary.evaluated, summary.reused, summary.failed,
        summary.without_ground_truth, key, overall[key].dump(), bad, overall[bad].dump(),
        options.out_dir);
    return summary.failed > 0 ? kExitUnitsFailed : kExitOk;
  });
}
