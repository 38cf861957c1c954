#pragma once
// The stage framework: what every xvc-<stage> binary shares.
//
// A stage works per work unit (a scene, named "<dataset>/<scene>"). For each unit it computes
// outside any transaction, then writes the unit's results and its `stage_runs` row in one
// transaction. On rerun a unit is skipped when its `stage_runs` row is "done" with the same
// configuration hash, unless --force; the hash covers the effective configuration and the upstream
// stage's run of the same unit, so redoing an upstream unit makes the downstream one stale. A unit
// that throws is recorded as failed with its reason (in its own transaction) and the others go on.
//
// Exit codes (documented in docs/stages.md): 0 all units succeeded or were skipped; 3 some units
// failed; 2 the stage could not run (bad arguments, unreadable catalogue or manifest).

#include <CLI/CLI.hpp>
#include <chrono>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "stages/catalogue/catalogue.h"

namespace xvc {

constexpr int kExitOk = 0;
constexpr int kExitCouldNotRun = 2;
constexpr int kExitUnitsFailed = 3;

struct ShardSpec {
  int index = 0;  // 0-based
  int count = 1;
  // "K/N" with 0 <= K < N. Throws std::invalid_argument with the rule.
  static ShardSpec Parse(const std::string& text);
  // Units are assigned by a hash of their name, so the assignment does not depend on the list's
  // order or on which other units exist.
  bool Contains(const std::string& unit) const;
};

struct CommonStageOptions {
  std::string catalogue;           // the catalogue file (only ingest and import create one)
  bool force = false;              // redo units even when done with the same configuration
  std::string shard;               // "K/N": only this shard's units
  std::vector<std::string> units;  // only these units ("<dataset>/<scene>" or "<scene>")
  std::string dataset;             // only this dataset's scenes
  int threads = 0;                 // worker threads, 0 = all cores
  std::string log_level = "info";
  bool progress = true;  // progress display on stderr
  // List the units that are not done with this configuration ("pending <stage> <unit>" lines on
  // stdout) and exit 0 without computing them (xvc-run --dry-run asks every step).
  bool pending = false;

  std::string Check() const;
  nlohmann::json ToJson() const;  // the options that change results are not here: only selection
};

// Adds --catalogue, --force, --shard, --units, --dataset, --threads, --log-level, --no-progress,
// --pending.
void AddCommonOptions(CLI::App* app, CommonStageOptions* options, bool catalogue_required = true);

struct WorkUnit {
  std::string name;      // "<dataset>/<scene>"
  int64_t scene_id = 0;  // 0 before ingest
  std::string dataset;
  std::string scene;
};

// Writes a unit's results inside the runner's transaction and returns a one-line summary of the
// unit.
using UnitWriter = std::function<std::string(Catalogue&)>;
// Computes a unit (outside any transaction) and returns its writer. Throws on failure.
using UnitComputer = std::function<UnitWriter(const WorkUnit&)>;

struct StageSummary {
  int units = 0, done = 0, skipped = 0, failed = 0, not_eligible = 0;
  std::map<std::string, int> failure_reasons;  // reason -> count
  // Items inside units (pairs, crops) skipped with a reason while the unit went on: reason ->
  // count.
  std::map<std::string, int> item_skips;
  std::string item_label = "items";
  std::vector<std::string> warnings;  // printed after the counts, "warning: ..."
  double seconds = 0;
  int ExitCode() const { return failed > 0 ? kExitUnitsFailed : kExitOk; }
  std::string OneLine(const std::string& stage) const;
};

struct StageContext {
  std::string stage;           // e.g. "visibility"
  std::string upstream_stage;  // e.g. "ingest"; "" for none
  nlohmann::json config;       // effective configuration of the options that change results
  CommonStageOptions common;
  // Optional: a fingerprint of a unit's input files (sizes, mtimes), folded into the unit's hash so
  // that a unit whose files changed on disk is redone.
  std::function<std::string(const WorkUnit&)> input_fingerprint;
};

// True when a --units entry names the unit "<dataset>/<scene>": the unit or the scene name, or a
// folder of either ("0001" names the sub-models "0001/0" and "0001/1" of a MegaDepth scene).
bool UnitMatches(const std::string& wanted, const std::string& dataset, const std::string& scene);

// True when the dataset, unit-list and shard filters of `common` let the unit "<dataset>/<scene>"
// through.
bool UnitSelected(const CommonStageOptions& common, const std::string& dataset,
                  const std::string& scene);

// Selects the units of `scenes` this invocation must consider: dataset, unit list and shard
// filters, and eligibility (scene ok, or failed at this very stage).
std::vector<WorkUnit> SelectUnits(const StageContext& context,
                                  const std::vector<SceneRecord>& scenes, int* not_eligible);

// Runs every unit per the rules above and logs the one-line summary.
StageSummary RunUnits(const StageContext& context, Catalogue* catalogue,
                      const std::vector<WorkUnit>& units, const UnitComputer& compute);

// A random 128-bit token, hex.
std::string NewRunToken();

// The hash a unit's stage_runs row carries: the configuration plus the upstream run it consumed.
std::string UnitConfigHash(const StageContext& context, Catalogue* catalogue, const WorkUnit& unit);

// "size:mtime" of each path (or "missing"), for StageContext::input_fingerprint.
std::string FilesFingerprint(const std::vector<std::string>& paths);

// A duration for people: "42 s", "3 min 05 s", "2 h 07 min".
std::string DurationText(double seconds);

// A progress display on stderr: a rewritten line on a terminal, a log line every 10 s otherwise.
class Progress {
 public:
  Progress(std::string label, int64_t total, bool enabled);
  ~Progress();
  void Tick(int64_t count = 1);  // thread-safe
  void Finish();

 private:
  void Print(bool final);
  std::string label_;
  int64_t total_;
  bool enabled_, is_tty_;
  int64_t done_ = 0;
  std::chrono::steady_clock::time_point start_, last_print_;
  std::mutex mutex_;
  bool finished_ = false;
};

// Sets up spdlog on stderr with the given level ("trace".."off"). Throws std::invalid_argument for
// others.
void SetUpLogging(const std::string& level);

// What a program's --help ends with: examples to start from, then its exit codes.
struct StageHelp {
  std::vector<std::string> examples;  // command lines, each starting with the program's name
  bool units_can_fail = false;        // works per unit and exits kExitUnitsFailed when some failed
};

// The shared skeleton of a stage's main: parses (printing --help, whose usage line and footer name
// the program xvc-<name>), handles --describe-options (a JSON list of the options, used by xvc-run
// to validate workflow files), sets up logging, calls `run`, and maps exceptions to
// kExitCouldNotRun with a clear message. A missing required option next to an unknown one is
// reported as the unknown one, with the closest option suggested (--catalog: --catalogue).
// --distributed (auto: data-parallel when a launcher's variables say so; off) and --dist-timeout,
// as the LibTorch trainers (xvc-train, xvc-finetune) take them.
void AddDistributedOptions(CLI::App* app, std::string* mode, double* timeout_seconds);

int StageMain(CLI::App* app, int argc, char** argv, const StageHelp& help,
              const std::function<int()>& run);

// The long option of `app` closest to what the user typed ("--min-scor" -> "--min-score"): a name
// it begins (3 characters at least) or within a third of its length in edit distance; "" if none.
std::string ClosestOption(const CLI::App& app, const std::string& typed);

// An error message with the options structs' field names (min_score) written as the options the
// user typed (--min-score), where a field is the subject ("min_score must be ...").
std::string InUsersWords(const CLI::App& app, std::string message);

}  // namespace xvc
