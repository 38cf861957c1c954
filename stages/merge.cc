// xvc-merge: combines shard catalogues into one, without duplicates.
#include "stages/catalogue/merge.h"

#include <spdlog/spdlog.h>

#include "stages/framework/stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app("Merge catalogues: scenes of each input replace the same scenes in the target.",
               "merge");
  std::string target, log_level = "info";
  std::vector<std::string> inputs;
  app.add_option("--into", target, "Target catalogue (created when missing)")->required();
  app.add_option("inputs", inputs, "Input catalogues")->required();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{
      {"xvc-merge --into all.sqlite shard-0/catalogue.sqlite shard-1/catalogue.sqlite"}, false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    const MergeSummary s = MergeCatalogues(target, inputs);
    SPDLOG_INFO(
        "xvc-merge: {} inputs, {} scenes, {} images, {} pairs, {} crops, {} stage runs into {}",
        s.inputs, s.scenes, s.images, s.pairs, s.crops, s.stage_runs, target);
    if (s.scenes_unchanged > 0)
      SPDLOG_INFO("{} scenes left as they were (the target holds the same runs)",
                  s.scenes_unchanged);
    for (const std::string& unit : s.kept_over_failed)
      SPDLOG_WARN("{}: failed in an input, the target's good copy is kept", unit);
    for (const std::string& unit : s.kept_more_complete)
      SPDLOG_WARN("{}: the target's copy completed more stages and is kept", unit);
    return kExitOk;
  });
}
