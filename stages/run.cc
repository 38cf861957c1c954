// xvc-run: executes a declarative workflow (workflows/*.yaml), checking every exit code; rerun to
// resume.
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>

#include "stages/catalogue/json_text.h"
#include "stages/framework/stage.h"
#include "stages/workflow/workflow.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Run a workflow: stages in order, resumable, with --dry-run (what is out of date), --from, "
      "--until and --only.",
      "run");
  std::string path, log_level = "info";
  RunWorkflowOptions options;
  bool force = false;
  // The stage binaries sit beside this one by default.
  options.bin_dir = std::filesystem::canonical("/proc/self/exe").parent_path().string();
  app.add_option("workflow", path, "The workflow file")->required();
  app.add_option("--bin-dir", options.bin_dir, "Folder of the xvc-<stage> binaries");
  app.add_flag("--dry-run", options.dry_run,
               "Print the steps that are out of date (shell-quoted commands) without running");
  app.add_option("--from", options.from, "Start at this step");
  app.add_option("--until", options.until, "Stop after this step (with --from: a range)");
  app.add_option("--only", options.only, "Run only this step");
  app.add_flag("--force", force, "Pass --force to every catalogue stage");
  std::string shard, dataset;
  std::vector<std::string> units;
  int threads = -1;
  app.add_option("--shard", shard, "Pass --shard K/N to every step that takes it");
  app.add_option("--units", units, "Pass --units to every step that takes it (only these scenes)");
  app.add_option("--dataset", dataset, "Pass --dataset to every step that takes it");
  app.add_option("--threads", threads,
                 "Pass --threads to every step that takes it (-1: each step's own setting)");
  bool plan_json = false;
  app.add_flag("--plan-json", plan_json,
               "Print the validated plan as JSON (what workflows/Snakefile runs) and exit");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{{"xvc-run workflows/demo.yaml",
                        "PHOTOS=~/photos XVC_WORK=~/xvc xvc-run workflows/photos.yaml --dry-run",
                        "xvc-run workflows/megadepth.yaml --from crops --units 0001"},
                       true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (!options.from.empty() && !options.only.empty())
      throw std::invalid_argument("give --from or --only, not both");
    if (force) options.stage_options.push_back({"--force"});
    if (!shard.empty()) options.stage_options.push_back({"--shard", shard});
    if (!dataset.empty()) options.stage_options.push_back({"--dataset", dataset});
    if (!units.empty()) {
      std::vector<std::string> option = {"--units"};
      option.insert(option.end(), units.begin(), units.end());
      options.stage_options.push_back(option);
    }
    if (threads >= 0) options.stage_options.push_back({"--threads", std::to_string(threads)});
    const Workflow workflow = ReadWorkflow(path, options.bin_dir);
    if (plan_json) {
      std::printf("%s\n", JsonText(WorkflowPlan(workflow, options.bin_dir), 2).c_str());
      return kExitOk;
    }
    SPDLOG_INFO("workflow {}: {} steps, workdir {}, catalogue {}", workflow.name,
                workflow.steps.size(), workflow.workdir, workflow.catalogue);
    return RunWorkflow(workflow, options);
  });
}
