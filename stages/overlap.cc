// xvc-overlap: candidate pairs per scene with IoU of visible sets, viewpoint angle and CroCo v2
// score.
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app("Candidate pairs per scene: IoU of visible sets, angle, score.", "overlap");
  CommonStageOptions common;
  OverlapStageOptions options;
  AddCommonOptions(&app, &common);
  app.add_option("--min-iou", options.overlap.min_iou,
                 "Keep candidate pairs with at least this IoU");
  app.add_option("--min-shared", options.overlap.min_shared,
                 "... and at least this many shared points");
  app.add_option("--max-camera-distance", options.overlap.max_camera_distance,
                 "> 0: pair only images whose camera centres are at most this far apart (model "
                 "units; kd-tree candidates); 0 = every pair sharing a point (inverted index)");
  app.add_option(
      "--same-session-factor", options.same_session_factor,
      "IoU factor for two images of one capture session (< 0 = auto: 0.8 for kapture, else 1)");
  const StageHelp help{{"xvc-overlap --catalogue out/catalogue.sqlite --min-iou 0.05"}, true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-overlap configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunOverlap(options, common);
    SPDLOG_INFO("{}", summary.OneLine("overlap"));
    return summary.ExitCode();
  });
}
