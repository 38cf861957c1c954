#pragma once
// xvc-run: declarative workflows (workflows/*.yaml) chaining the stage binaries.
//
//   workflow: demo                    # name
//   description: free text
//   workdir: ../demo-output           # relative to this file; stages run with it as current folder
//   catalogue: catalogue.sqlite       # relative to workdir; passed to every catalogue stage
//   datasets: [../data-manifests/demo.yaml]   # relative to this file; passed to ingest as
//   --manifest on_unit_failure: continue         # continue (default) | stop, when a stage exits 3
//   (some units failed) steps:
//     - stage: render                 # runs <bin-dir>/xvc-render
//       name: render                  # optional, defaults to the stage; used by --from / --only
//       args: {root: arkitscenes, frames: 120, scenes: [42000001]}
//
// Every step's args are checked against the stage's own option list (xvc-<stage>
// --describe-options) before anything runs: an unknown key or a value of the wrong type is an error
// with file, line and key. Each exit code is checked; the chain stops on a failure (exit 2, a
// crash, or 3 with on_unit_failure: stop). Rerunning resumes: every stage skips its done units.

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace xvc {

// One option of a step as command-line words: {"--key", values...}, or {"--key=v1", "--key=v2"}
// when a value starts with '-' (so that a value such as "--force" from ${ENV} stays a value).
struct StepArgument {
  std::string key;  // the option's name without dashes
  std::vector<std::string> words;
};

struct WorkflowStep {
  std::string name;
  std::string stage;
  std::vector<StepArgument> options;      // built from args (validated), the catalogue's included
  std::vector<std::string> arguments;     // `options` as one list of command-line words
  std::vector<std::string> option_names;  // the options the stage accepts (--describe-options)
  // The stage takes --catalogue (and --manifest) from the workflow: it accepts --catalogue (the
  // mining, export and report stages; not render, sfm, finetune or evaluate).
  bool uses_catalogue = false;
  int line = 0;
};

struct Workflow {
  std::string path;
  std::string name, description;
  std::string workdir;                 // absolute
  std::string catalogue;               // absolute
  std::vector<std::string> manifests;  // absolute
  bool stop_on_unit_failure = false;
  std::vector<WorkflowStep> steps;
};

// Step and stage names: letters, digits, '_', '-', '.' (not first), at most 64 characters.
bool IsSafeStepName(const std::string& name);
// The words of option `key` with `values`: "--key v..." or, when a value starts with '-',
// "--key=v" for each value.
StepArgument OptionWords(const std::string& key, const std::vector<std::string>& values);
// "exit code N", or for 128 + a signal number "killed by SIGSEGV (Segmentation fault)".
std::string DescribeExitCode(int code);

// Parses and validates a workflow file against the stage binaries in `bin_dir` (their
// --describe-options). Throws DataError naming the file, line and key.
Workflow ReadWorkflow(const std::string& path, const std::string& bin_dir);

struct RunWorkflowOptions {
  std::string bin_dir;
  bool dry_run = false;
  std::string from;   // start at this step
  std::string only;   // run only this step
  std::string until;  // stop after this step
  // Options appended to every step whose stage accepts them, each with its values:
  // {"--force"}, {"--shard", "0/4"}, {"--units", "a/1", "a/2"}, {"--threads", "4"}.
  std::vector<std::vector<std::string>> stage_options;
};

// The workflow as data, for engines that run it (workflows/Snakefile): name, workdir, catalogue,
// on_unit_failure, and per step its name, stage, binary, arguments (the catalogue's included),
// whether it works on the catalogue and whether it takes --shard (work split by scene).
nlohmann::json WorkflowPlan(const Workflow& workflow, const std::string& bin_dir);

// A step xvc-run ran: its name, exit code, wall time and the options it ran with.
struct StepOutcome {
  std::string step;
  int exit_code = 0;
  double seconds = 0;
  std::vector<StepArgument> options;
};

// What xvc-run prints at the end (also after a step stopped it): steps run, done and not run,
// the catalogue's failed scenes with their stage and reason, and where the results are (the
// catalogue, and each step's out, run-dir, into or root).
std::string WorkflowSummary(const Workflow& workflow, const std::vector<StepOutcome>& outcomes);

// The dry run's manifest checks: for each manifest of a workflow with an ingest step, what
// ReadManifest finds wrong (a root that does not exist, a glob that matches nothing, ...), unless a
// step before ingest (xvc-render, xvc-sfm) writes the root. Empty when all is well.
std::vector<std::string> DryRunManifestProblems(const Workflow& workflow);

// Runs the steps; returns 0 when every step succeeded, 3 when some units failed but the chain
// completed, 2 when a step could not run or the workflow stopped. With dry_run, prints only the
// steps that are out of date, as shell-quoted commands: a unit-based stage is asked which units are
// pending (--pending); once a step is out of date every later step is too (its inputs change);
// steps that are not tracked per unit (report, export, ...) rerun whenever the workflow runs.
int RunWorkflow(const Workflow& workflow, const RunWorkflowOptions& options);

// Runs a program with arguments (no shell) in `cwd`; returns its exit code, or 128 + signal when
// killed.
int RunProcess(const std::string& program, const std::vector<std::string>& arguments,
               const std::string& cwd);
// The same, capturing standard output (in `cwd` when not empty).
int RunProcessCapture(const std::string& program, const std::vector<std::string>& arguments,
                      std::string* output, const std::string& cwd = "");
// A word as a POSIX shell reads it back: as is when plain, else in single quotes.
std::string ShellQuoted(const std::string& word);

}  // namespace xvc
