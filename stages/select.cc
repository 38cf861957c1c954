// xvc-select: CroCo v2's greedy diverse pair selection per scene (writes pairs.selected).
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Greedy diverse selection: best pair first, then drop its images and their IoU > 0.75 "
      "neighbours.",
      "select");
  CommonStageOptions common;
  SelectStageOptions options;
  AddCommonOptions(&app, &common);
  app.add_option("--min-score", options.selection.min_score,
                 "Stop when no remaining pair scores above this")
      ->capture_default_str();
  app.add_option("--suppress-iou", options.selection.suppress_iou,
                 "Drop images with IoU above this to a selected image")
      ->capture_default_str();
  app.add_option("--min-shared-tracks", options.min_shared_tracks,
                 "Never select a pair whose images share fewer SfM tracks (0 = off; scenes with an "
                 "SfM model only)")
      ->capture_default_str();
  app.add_option("--strategy", options.strategy,
                 "greedy (the paper's rule) or random: per scene as many pairs as greedy selects, "
                 "drawn at random among the candidates (the pre-training ablation's control)")
      ->check(CLI::IsMember({"greedy", "random"}))
      ->capture_default_str();
  app.add_option("--random-seed", options.random_seed, "Seed of --strategy random")
      ->capture_default_str();
  const StageHelp help{
      {"xvc-select --catalogue out/catalogue.sqlite --min-score 0.1 --suppress-iou 0.75"}, true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-select configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunSelect(options, common);
    SPDLOG_INFO("{}", summary.OneLine("select"));
    return summary.ExitCode();
  });
}
