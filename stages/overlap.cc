// xvc-overlap: candidate pairs per scene with IoU of visible sets, viewpoint angle and CroCo v2
// score.
#include <spdlog/spdlog.h>

#include "stages/runtime/stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app("Candidate pairs per scene: IoU of visible sets (inverted index), angle, score.",
               "overlap");
  CommonStageOptions common;
  OverlapOptions options;
  AddCommonOptions(&app, &common);
  app.add_option("--min-iou", options.min_iou, "Keep candidate pairs with at least this IoU");
  app.add_option("--min-shared", options.min_shared, "... and at least this many shared points");
  return StageMain(&app, argc, argv, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-overlap configuration: {}", ToJson(options).dump());
    const StageSummary summary = RunOverlap(options, common);
    SPDLOG_INFO("{}", summary.OneLine("overlap"));
    return summary.ExitCode();
  });
}
