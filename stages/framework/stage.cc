#include "stages/framework/stage.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <numeric>
#include <optional>
#include <random>
#include <regex>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/catalogue/json_text.h"
#include "stages/catalogue/version.h"

namespace xvc {

ShardSpec ShardSpec::Parse(const std::string& text) {
  ShardSpec shard;
  const size_t slash = text.find('/');
  try {
    if (slash == std::string::npos) throw std::invalid_argument("");
    size_t used = 0;
    shard.index = std::stoi(text.substr(0, slash), &used);
    if (used != slash) throw std::invalid_argument("");
    shard.count = std::stoi(text.substr(slash + 1), &used);
    if (used != text.size() - slash - 1) throw std::invalid_argument("");
  } catch (const std::exception&) {
    throw std::invalid_argument("--shard must be K/N (for example 0/4), got '" + text + "'");
  }
  if (shard.count < 1 || shard.index < 0 || shard.index >= shard.count)
    throw std::invalid_argument("--shard K/N needs 0 <= K < N, got '" + text + "'");
  return shard;
}

bool ShardSpec::Contains(const std::string& unit) const {
  return count <= 1 || static_cast<int>(Fnv1a64(unit) % static_cast<uint64_t>(count)) == index;
}

std::string CommonStageOptions::Check() const {
  if (catalogue.empty()) return "--catalogue is required";
  if (threads < 0) return "--threads must be >= 0, got " + std::to_string(threads);
  if (!shard.empty()) {
    try {
      ShardSpec::Parse(shard);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
  }
  return "";
}

nlohmann::json CommonStageOptions::ToJson() const {
  return {{"catalogue", catalogue}, {"force", force},     {"shard", shard},
          {"units", units},         {"dataset", dataset}, {"threads", threads}};
}

void AddCommonOptions(CLI::App* app, CommonStageOptions* options, bool catalogue_required) {
  auto* catalogue = app->add_option("--catalogue", options->catalogue, "The catalogue SQLite file");
  if (catalogue_required) catalogue->required();
  app->add_flag("--force", options->force,
                "Redo units that are already done with the same configuration");
  app->add_option("--shard", options->shard, "Only the units of shard K of N (0-based), e.g. 0/4");
  app->add_option(
      "--units", options->units,
      "Only these units: <dataset>/<scene>, <scene>, or a folder of either (0001: 0001/0, 0001/1)");
  app->add_option("--dataset", options->dataset, "Only the scenes of this dataset");
  app->add_option("--threads", options->threads, "Worker threads (0 = all cores)");
  app->add_option("--log-level", options->log_level, "trace, debug, info, warn, error or off");
  app->add_flag("!--no-progress", options->progress, "No progress display");
  app->add_flag("--pending", options->pending,
                "List the units not done with this configuration and exit without computing");
}

void AddDistributedOptions(CLI::App* app, std::string* mode, double* timeout_seconds) {
  app->add_option("--distributed", *mode,
                  "auto: data-parallel when a launcher set RANK/WORLD_SIZE/MASTER_ADDR/MASTER_PORT "
                  "(torchrun) or runs this under srun (SLURM_PROCID, SLURM_STEP_NUM_TASKS); off: "
                  "one process whatever the environment says")
      ->check(CLI::IsMember({"auto", "off"}))
      ->capture_default_str();
  app->add_option("--dist-timeout", *timeout_seconds,
                  "Seconds a rank waits for the others (rendezvous, each collective) before the "
                  "run fails")
      ->capture_default_str();
}

std::string StageSummary::OneLine(const std::string& stage) const {
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer),
                "xvc-%s: %d units: %d done, %d skipped, %d failed, %d not eligible; %.1f s",
                stage.c_str(), units, done, skipped, failed, not_eligible, seconds);
  std::string line = buffer;
  for (const auto& [reason, count] : failure_reasons)
    line += "\n  failed x" + std::to_string(count) + ": " + reason;
  for (const auto& [reason, count] : item_skips)
    line += "\n  " + item_label + " skipped x" + std::to_string(count) + ": " + reason;
  for (const std::string& warning : warnings) line += "\n  warning: " + warning;
  return line;
}

bool UnitMatches(const std::string& wanted, const std::string& dataset, const std::string& scene) {
  const std::string name = dataset + "/" + scene;
  const auto within = [&](const std::string& full) {
    return full == wanted ||
           (full.size() > wanted.size() && full.compare(0, wanted.size(), wanted) == 0 &&
            full[wanted.size()] == '/');
  };
  return !wanted.empty() && (within(name) || within(scene));
}

bool UnitSelected(const CommonStageOptions& common, const std::string& dataset,
                  const std::string& scene) {
  const std::string name = dataset + "/" + scene;
  if (!common.dataset.empty() && dataset != common.dataset) return false;
  if (!common.units.empty() &&
      std::none_of(common.units.begin(), common.units.end(),
                   [&](const std::string& wanted) { return UnitMatches(wanted, dataset, scene); }))
    return false;
  return common.shard.empty() || ShardSpec::Parse(common.shard).Contains(name);
}

std::vector<WorkUnit> SelectUnits(const StageContext& context,
                                  const std::vector<SceneRecord>& scenes, int* not_eligible) {
  std::vector<WorkUnit> units;
  *not_eligible = 0;
  for (const SceneRecord& scene : scenes) {
    const std::string name = scene.Unit();
    if (!UnitSelected(context.common, scene.dataset, scene.name)) continue;
    // Imported crop metadata has no geometry: only extraction applies to it.
    if (scene.dataset_kind == kImportedCropsKind && context.stage != "extract") {
      ++*not_eligible;
      continue;
    }
    if (scene.status != "ok" && scene.failed_stage != context.stage) {
      ++*not_eligible;
      continue;
    }
    units.push_back({name, scene.scene_id, scene.dataset, scene.name});
  }
  // A named dataset or unit that matches no scene is a typo, not an empty run.
  if (!context.common.dataset.empty() &&
      std::none_of(scenes.begin(), scenes.end(),
                   [&](const SceneRecord& s) { return s.dataset == context.common.dataset; }))
    throw std::invalid_argument("--dataset: no scene of a dataset '" + context.common.dataset +
                                "' in " + context.common.catalogue);
  for (const std::string& wanted : context.common.units) {
    const bool found = std::any_of(scenes.begin(), scenes.end(), [&](const SceneRecord& s) {
      return UnitMatches(wanted, s.dataset, s.name);
    });
    if (found) continue;
    std::string known;
    const size_t kShown = 10;
    for (size_t i = 0; i < std::min(scenes.size(), kShown); ++i)
      known.append((i == 0 ? "" : ", ") + scenes[i].Unit());
    if (scenes.size() > kShown)
      known.append(", ... (" + std::to_string(scenes.size()) + " in all; xvc-report lists them)");
    throw std::invalid_argument(
        "--units: no scene '" + wanted + "' in " + context.common.catalogue +
        (scenes.empty() ? " (it has no scenes)" : "; its scenes: " + known));
  }
  return units;
}

std::string FilesFingerprint(const std::vector<std::string>& paths) {
  std::string text;
  for (const std::string& path : paths) {
    std::error_code error;
    const auto status = std::filesystem::status(path, error);
    if (error || !std::filesystem::exists(status)) {
      text += path + "=missing;";
      continue;
    }
    const auto mtime = std::filesystem::last_write_time(path, error).time_since_epoch().count();
    const auto size =
        std::filesystem::is_regular_file(status) ? std::filesystem::file_size(path, error) : 0;
    text += path + "=" + std::to_string(size) + ":" + std::to_string(mtime) + ";";
  }
  return text;
}

std::string UnitConfigHash(const StageContext& context, Catalogue* catalogue,
                           const WorkUnit& work_unit) {
  const std::string& unit = work_unit.name;
  std::string material = context.stage + "\n" + JsonText(context.config);
  if (context.input_fingerprint) material += "\n" + context.input_fingerprint(work_unit);
  if (!context.upstream_stage.empty()) {
    const auto upstream = catalogue->FindStageRun(context.upstream_stage, unit);
    // The upstream row's hash and finish time identify the data consumed; both survive xvc-merge,
    // unlike the row id.
    material += "\n" + (upstream && upstream->status == "done" ? upstream->run_token : "none");
  }
  return HashHex(material);
}

std::string NewRunToken() {
  static std::random_device device;
  static std::mutex mutex;
  std::lock_guard<std::mutex> lock(mutex);
  const uint64_t a = (uint64_t(device()) << 32) ^ device(),
                 b = (uint64_t(device()) << 32) ^ device();
  char text[33];
  std::snprintf(text, sizeof(text), "%016llx%016llx", static_cast<unsigned long long>(a),
                static_cast<unsigned long long>(b));
  return text;
}

StageSummary RunUnits(const StageContext& context, Catalogue* catalogue,
                      const std::vector<WorkUnit>& units, const UnitComputer& compute) {
  SPDLOG_INFO("xvc-{} selection: {}", context.stage, JsonText(context.common.ToJson()));
  StageSummary summary;
  summary.units = static_cast<int>(units.size());
  // --threads caps every TBB parallel region of the units (kernels that take an explicit count get
  // it too).
  std::optional<tbb::global_control> thread_cap;
  if (context.common.threads > 0) {
    thread_cap.emplace(tbb::global_control::max_allowed_parallelism,
                       static_cast<size_t>(context.common.threads));
  }
  const auto start = std::chrono::steady_clock::now();
  const std::string config_text = JsonText(context.config);
  if (context.common.pending) {
    // Nothing is computed or written after this: the process ends here.
    int pending = 0;
    for (const WorkUnit& unit : units) {
      const auto previous = catalogue->FindStageRun(context.stage, unit.name);
      if (context.common.force || !previous || previous->status != "done" ||
          previous->config_hash != UnitConfigHash(context, catalogue, unit)) {
        std::printf("pending %s %s\n", context.stage.c_str(), unit.name.c_str());
        ++pending;
      }
    }
    std::printf("xvc-%s: %d of %zu units pending\n", context.stage.c_str(), pending, units.size());
    std::fflush(stdout);
    std::_Exit(kExitOk);
  }
  // The time the units computed so far took, for an estimate of what is left.
  int computed = 0;
  double computed_seconds = 0;
  std::optional<std::chrono::steady_clock::time_point> unit_start;
  for (size_t k = 0; k < units.size(); ++k) {
    const WorkUnit& unit = units[k];
    const std::string hash = UnitConfigHash(context, catalogue, unit);
    const auto previous = catalogue->FindStageRun(context.stage, unit.name);
    if (!context.common.force && previous && previous->status == "done" &&
        previous->config_hash == hash) {
      ++summary.skipped;
      SPDLOG_DEBUG("{}: skipped (done with the same configuration)", unit.name);
      continue;
    }
    const auto now = std::chrono::steady_clock::now();
    if (unit_start) {
      computed_seconds += std::chrono::duration<double>(now - *unit_start).count();
      ++computed;
    }
    unit_start = now;
    if (computed == 0) {
      SPDLOG_INFO("[{}/{}] {}", k + 1, units.size(), unit.name);
    } else {
      // An upper bound: some of the units left may be done already and skipped.
      SPDLOG_INFO("[{}/{}] {} (ETA {} for the {} units left, at {} each so far)", k + 1,
                  units.size(), unit.name,
                  DurationText(computed_seconds / computed * static_cast<double>(units.size() - k)),
                  units.size() - k, DurationText(computed_seconds / computed));
    }
    StageRunRecord run;
    run.stage = context.stage;
    run.unit = unit.name;
    run.config_hash = hash;
    run.config = config_text;
    run.started = NowIso8601();
    run.run_token = NewRunToken();
    try {
      UnitWriter writer = compute(unit);
      Transaction transaction(&catalogue->db());
      run.message = writer(*catalogue);
      run.finished = NowIso8601();
      run.status = "done";
      catalogue->RecordStageRun(run);
      if (unit.scene_id > 0) catalogue->SetSceneStatus(unit.scene_id, "ok", "", "");
      transaction.Commit();
      ++summary.done;
      SPDLOG_INFO("{}: {}", unit.name, run.message);
    } catch (const std::exception& error) {
      // The results transaction (if any) has rolled back; record the failure on its own.
      const std::string reason = error.what();
      SPDLOG_ERROR("{}: failed: {}", unit.name, reason);
      ++summary.failed;
      ++summary.failure_reasons[reason];
      run.finished = NowIso8601();
      run.status = "failed";
      run.message = reason;
      Transaction transaction(&catalogue->db());
      catalogue->RecordStageRun(run);
      if (unit.scene_id > 0)
        catalogue->SetSceneStatus(unit.scene_id, "failed", context.stage, reason);
      transaction.Commit();
    }
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

std::string DurationText(double seconds) {
  if (!(seconds >= 0) || seconds > 1e9) return "?";
  const long long s = std::llround(seconds);
  char text[64];
  if (s < 60)
    std::snprintf(text, sizeof(text), "%lld s", s);
  else if (s < 3600)
    std::snprintf(text, sizeof(text), "%lld min %02lld s", s / 60, s % 60);
  else
    std::snprintf(text, sizeof(text), "%lld h %02lld min", s / 3600, (s % 3600) / 60);
  return text;
}

Progress::Progress(std::string label, int64_t total, bool enabled)
    : label_(std::move(label)),
      total_(total),
      enabled_(enabled),
      is_tty_(::isatty(STDERR_FILENO) != 0),
      start_(std::chrono::steady_clock::now()),
      last_print_(start_) {}

Progress::~Progress() { Finish(); }

void Progress::Tick(int64_t count) {
  std::lock_guard<std::mutex> lock(mutex_);
  done_ += count;
  const auto now = std::chrono::steady_clock::now();
  const double since = std::chrono::duration<double>(now - last_print_).count();
  if (enabled_ && (is_tty_ ? since >= 0.25 : since >= 10.0)) {
    last_print_ = now;
    Print(false);
  }
}

void Progress::Finish() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (finished_) return;
  finished_ = true;
  if (enabled_ && is_tty_) Print(true);
}

void Progress::Print(bool final) {
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const double rate = elapsed > 0 ? done_ / elapsed : 0;
  const double eta = rate > 0 ? (total_ - done_) / rate : 0;
  char buffer[256];
  std::snprintf(buffer, sizeof(buffer), "%s %lld/%lld (%.0f%%) %.1f/s ETA %s", label_.c_str(),
                static_cast<long long>(done_), static_cast<long long>(total_),
                total_ > 0 ? 100.0 * done_ / total_ : 100.0, rate, DurationText(eta).c_str());
  if (is_tty_) {
    std::fprintf(stderr, "\r%s\033[K%s", buffer, final ? "\n" : "");
    std::fflush(stderr);
  } else {
    SPDLOG_INFO("{}", buffer);  // a log file's lines carry the time
  }
}

void SetUpLogging(const std::string& level) {
  const auto parsed = spdlog::level::from_str(level);
  if (parsed == spdlog::level::off && level != "off")
    throw std::invalid_argument(
        "--log-level must be trace, debug, info, warn, error or off, got '" + level + "'");
  auto logger = spdlog::stderr_color_mt("xvc");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("%Y-%m-%d %H:%M:%S.%e %^%l%$ %v");
  spdlog::set_level(parsed);
}

namespace {

// CLI11's help, except that a flag prints as a flag: no "{false}" after a negatable name.
class StageHelpFormatter : public CLI::Formatter {
 public:
  // "Usage: xvc-run ...", the name a user types, not the app's short name.
  std::string make_usage(const CLI::App* app, std::string name) const override {
    return CLI::Formatter::make_usage(app, name.empty() ? name : "xvc-" + name);
  }
  std::string make_option_name(const CLI::Option* option, bool positional) const override {
    static const std::regex braces(R"(\{[^}]*\})");
    return std::regex_replace(CLI::Formatter::make_option_name(option, positional), braces, "");
  }
};

size_t EditDistance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  std::iota(row.begin(), row.end(), size_t{0});
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diagonal = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t above = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = above;
    }
  }
  return row[b.size()];
}

}  // namespace

std::string ClosestOption(const CLI::App& app, const std::string& typed) {
  std::string name = typed.substr(0, typed.find('='));
  while (!name.empty() && name[0] == '-') name.erase(0, 1);
  if (name.empty()) return "";
  std::string best;
  size_t best_distance = std::max<size_t>(2, name.size() / 3) + 1;
  for (const CLI::Option* option : app.get_options()) {
    for (const std::string& candidate : option->get_lnames()) {
      const size_t distance = EditDistance(name, candidate);
      const bool prefix = candidate.rfind(name, 0) == 0 && name.size() >= 3;
      if (prefix || distance < best_distance) {
        best_distance = prefix ? 0 : distance;
        best = "--" + candidate;
      }
    }
  }
  return best;
}

std::string InUsersWords(const CLI::App& app, std::string message) {
  // Options structs name their fields (min_score); the user typed --min-score.
  for (const CLI::Option* option : app.get_options()) {
    for (const std::string& name : option->get_lnames()) {
      std::string field = name;
      std::replace(field.begin(), field.end(), '-', '_');
      const std::regex word("(^|; |: )" + field + "( must| is required| \\(| needs)");
      message = std::regex_replace(message, word, "$1--" + name + "$2");
    }
  }
  return message;
}

namespace {

// The --help footer: the examples, then the exit codes.
std::string HelpFooter(const StageHelp& help) {
  std::string footer;
  if (!help.examples.empty()) {
    footer.append(help.examples.size() == 1 ? "Example:\n" : "Examples:\n");
    for (const std::string& example : help.examples) footer.append("  " + example + "\n");
    footer.push_back('\n');
  }
  footer.append(
      "Exit codes: 0 done (or nothing left to do); 2 could not run (a bad option, or an input "
      "missing or malformed: the message names it)");
  footer.append(help.units_can_fail ? "; 3 ran, but some units failed (each recorded in the "
                                      "catalogue with its reason; the others are done)."
                                    : ".");
  return footer;
}

// The first unknown option the user typed, as "unknown option X; did you mean Y?", or "".
std::string UnknownOptionMessage(const CLI::App& app) {
  for (const std::string& extra : app.remaining()) {
    if (extra.rfind("-", 0) != 0) continue;
    const std::string closest = ClosestOption(app, extra);
    return "unknown option " + extra + (closest.empty() ? "" : "; did you mean " + closest + "?");
  }
  return "";
}

}  // namespace

int StageMain(CLI::App* app, int argc, char** argv, const StageHelp& help,
              const std::function<int()>& run) {
  bool describe = false;
  app->add_flag("--describe-options", describe,
                "Print the options as JSON and exit (used by xvc-run)");
  app->set_version_flag("--version",
                        std::string("xvc-") + app->get_name() + " (xvc " + XvcVersion() + ")");
  // Every option shows its default (the bound variable's value now, before parsing).
  for (CLI::Option* option : app->get_options()) {
    if (option->get_expected_min() > 0 && !option->get_required()) option->capture_default_str();
  }
  app->formatter(std::make_shared<StageHelpFormatter>());
  app->footer(HelpFooter(help));
  try {
    app->parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app->exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app->exit(e);
  } catch (const CLI::ExtrasError& e) {
    if (!describe) {
      const std::string unknown = UnknownOptionMessage(*app);
      std::fprintf(stderr, "xvc-%s: error: %s\nRun with --help for the options.\n",
                   app->get_name().c_str(), unknown.empty() ? e.what() : unknown.c_str());
      return kExitCouldNotRun;
    }
  } catch (const CLI::ParseError& e) {
    if (describe) { /* fall through to describe even with missing required options */
    } else {
      // CLI11 checks required options before unknown ones: "--catalog x" would read "--catalogue
      // is required", hiding the typo behind it.
      const std::string unknown =
          dynamic_cast<const CLI::RequiredError*>(&e) ? UnknownOptionMessage(*app) : "";
      std::fprintf(stderr, "xvc-%s: error: %s\nRun with --help for the options.\n",
                   app->get_name().c_str(), unknown.empty() ? e.what() : unknown.c_str());
      return kExitCouldNotRun;
    }
  }
  if (describe) {
    nlohmann::json options = nlohmann::json::array();
    for (const CLI::Option* option : app->get_options()) {
      if (option->get_lnames().empty()) continue;
      const std::string name = option->get_lnames().front();
      if (name == "help" || name == "describe-options" || name == "version") continue;
      options.push_back(
          {{"name", name},
           {"type", option->get_type_name()},
           {"flag", option->get_expected_min() == 0},
           {"multiple", option->get_expected_max() > 1 || option->get_items_expected_max() > 1}});
    }
    std::cout << JsonText(options, 2) << std::endl;
    return kExitOk;
  }
  try {
    return run();
  } catch (const std::exception& error) {
    std::fflush(stdout);
    std::fprintf(stderr, "xvc-%s: error: %s\n", app->get_name().c_str(),
                 InUsersWords(*app, error.what()).c_str());
    return kExitCouldNotRun;
  }
}

}  // namespace xvc
