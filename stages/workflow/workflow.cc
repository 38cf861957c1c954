#include "stages/workflow/workflow.h"

#include <spdlog/spdlog.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iomanip>
#include <map>
#include <sstream>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/catalogue/catalogue.h"
#include "stages/framework/stage.h"
#include "stages/manifest/manifest.h"
#include "stages/manifest/yaml_util.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

std::vector<char*> Argv(const std::string& program, const std::vector<std::string>& arguments) {
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(program.c_str()));
  for (const auto& a : arguments) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  return argv;
}

int WaitFor(pid_t pid) {
  int status = 0;
  while (waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) return 127;
  }
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  if (WIFSIGNALED(status)) return 128 + WTERMSIG(status);
  return 127;
}

// Converts one YAML arg to command-line words per the stage's option description.
void AppendArgument(const std::string& path, const std::string& key, const YAML::Node& value,
                    const nlohmann::json& option, std::vector<StepArgument>* out) {
  const std::string type = option.value("type", "");
  const int line = YamlLine(value);
  auto check_scalar = [&](const YAML::Node& v) {
    if (!v.IsScalar())
      throw DataError(path, LineLocation(YamlLine(v)),
                      "key '" + key + "': expected a single value");
    const std::string text = ExpandEnvironment(path, YamlLine(v), v.as<std::string>());
    double number = 0;
    if (type == "INT" || type == "UINT") {
      char* end = nullptr;
      std::strtoll(text.c_str(), &end, 10);
      if (text.empty() || *end != '\0')
        throw DataError(path, LineLocation(YamlLine(v)),
                        "key '" + key + "': expected an integer, got '" + text + "'");
    } else if (type == "FLOAT") {
      if (!ParseDouble(text, &number))
        throw DataError(path, LineLocation(YamlLine(v)),
                        "key '" + key + "': expected a number, got '" + text + "'");
    }
    return text;
  };
  if (option.value("flag", false)) {
    bool on = false;
    if (!value.IsScalar() || !YAML::convert<bool>::decode(value, on))
      throw DataError(path, LineLocation(line), "key '" + key + "': expected true or false");
    if (on) out->push_back(OptionWords(key, {}));
    return;
  }
  if (value.IsSequence()) {
    if (!option.value("multiple", false))
      throw DataError(path, LineLocation(line), "key '" + key + "': takes one value, not a list");
    if (value.size() == 0) return;
    std::vector<std::string> values;
    for (const YAML::Node& item : value) values.push_back(check_scalar(item));
    out->push_back(OptionWords(key, values));
    return;
  }
  out->push_back(OptionWords(key, {check_scalar(value)}));
}

std::vector<std::string> Flattened(const std::vector<StepArgument>& options) {
  std::vector<std::string> words;
  for (const StepArgument& option : options)
    words.insert(words.end(), option.words.begin(), option.words.end());
  return words;
}

}  // namespace

StepArgument OptionWords(const std::string& key, const std::vector<std::string>& values) {
  StepArgument option{key, {}};
  const bool dashed = std::any_of(values.begin(), values.end(),
                                  [](const std::string& v) { return !v.empty() && v[0] == '-'; });
  if (!dashed) {
    option.words.push_back("--" + key);
    option.words.insert(option.words.end(), values.begin(), values.end());
  } else {
    for (const std::string& v : values) option.words.push_back("--" + key + "=" + v);
  }
  return option;
}

std::string DescribeExitCode(int code) {
  if (code > 128 && code < 128 + 65) {
    const int signal = code - 128;
    const char* name = sigabbrev_np(signal);
    const char* what = sigdescr_np(signal);
    if (name != nullptr)
      return std::string("killed by SIG") + name + (what ? std::string(" (") + what + ")" : "");
  }
  return "exit code " + std::to_string(code);
}

bool IsSafeStepName(const std::string& name) {
  if (name.empty() || name.size() > 64 || name[0] == '-' || name[0] == '.') return false;
  return std::all_of(name.begin(), name.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.';
  });
}

std::string ShellQuoted(const std::string& word) {
  const bool plain = !word.empty() && std::all_of(word.begin(), word.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || std::strchr("_./=:@%+,-", c) != nullptr;
  });
  if (plain) return word;
  std::string quoted = "'";
  for (const char c : word) quoted += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return quoted + "'";
}

int RunProcess(const std::string& program, const std::vector<std::string>& arguments,
               const std::string& cwd) {
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error(std::string("fork failed: ") + std::strerror(errno));
  if (pid == 0) {
    if (!cwd.empty() && chdir(cwd.c_str()) != 0) _exit(126);
    std::vector<char*> argv = Argv(program, arguments);
    execv(program.c_str(), argv.data());
    std::fprintf(stderr, "cannot execute %s: %s\n", program.c_str(), std::strerror(errno));
    _exit(127);
  }
  return WaitFor(pid);
}

int RunProcessCapture(const std::string& program, const std::vector<std::string>& arguments,
                      std::string* output, const std::string& cwd) {
  int fds[2];
  if (pipe(fds) != 0) throw std::runtime_error("pipe failed");
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error(std::string("fork failed: ") + std::strerror(errno));
  if (pid == 0) {
    if (!cwd.empty() && chdir(cwd.c_str()) != 0) _exit(126);
    dup2(fds[1], STDOUT_FILENO);
    close(fds[0]);
    close(fds[1]);
    std::vector<char*> argv = Argv(program, arguments);
    execv(program.c_str(), argv.data());
    _exit(127);
  }
  close(fds[1]);
  char buffer[4096];
  ssize_t n;
  output->clear();
  while ((n = read(fds[0], buffer, sizeof(buffer))) > 0) output->append(buffer, n);
  close(fds[0]);
  return WaitFor(pid);
}

namespace {

// Throws one DataError naming every environment variable the workflow and its manifests use but
// the environment does not set, each with where it is used: in the values xvc expands (workdir,
// catalogue, datasets, the steps' args; a manifest's root).
void CheckVariablesSet(const std::string& path, const YAML::Node& root) {
  std::vector<std::pair<std::string, std::string>> unset;
  const auto add = [&](const std::string& file, const YAML::Node& node) {
    if (!node) return;
    const auto more = UnsetVariables(file, node);
    unset.insert(unset.end(), more.begin(), more.end());
  };
  if (!root.IsMap()) return;  // named where it is read
  for (const char* key : {"workdir", "catalogue", "datasets"}) add(path, root[key]);
  if (root["steps"] && root["steps"].IsSequence())
    for (const YAML::Node& step : root["steps"])
      if (step.IsMap()) add(path, step["args"]);
  const std::string base = fs::absolute(fs::path(path)).parent_path().string();
  if (root["datasets"] && root["datasets"].IsSequence()) {
    for (const YAML::Node& item : root["datasets"]) {
      if (!item.IsScalar() || !UnsetVariables(path, item).empty()) continue;
      const std::string manifest = ResolvePath(path, YamlLine(item), item.Scalar(), base);
      try {
        const YAML::Node loaded = LoadYamlFile(manifest);
        if (loaded.IsMap()) add(manifest, loaded["root"]);
      } catch (const DataError&) {
        // A missing or malformed manifest is named where it is read.
      }
    }
  }
  if (unset.empty()) return;
  std::vector<std::string> names;
  std::map<std::string, std::string> where;
  for (const auto& [name, location] : unset) {
    if (!where.count(name)) names.push_back(name);
    where[name] += (where[name].empty() ? "" : ", ") + location;
  }
  std::string message = names.size() == 1 ? "environment variable " : "environment variables ";
  for (size_t i = 0; i < names.size(); ++i)
    message += (i == 0 ? "" : ", ") + names[i] + " (" + where[names[i]] + ")";
  message += names.size() == 1 ? " is not set" : " are not set";
  message += "; set " + std::string(names.size() == 1 ? "it" : "them") +
             " on the command line, e.g. " + names.front() + "=/path/to/data xvc-run " + path;
  throw DataError(path, "", message);
}

}  // namespace

Workflow ReadWorkflow(const std::string& path, const std::string& bin_dir) {
  const YAML::Node root = LoadYamlFile(path);
  CheckVariablesSet(path, root);
  CheckYamlKeys(
      path, root,
      {"workflow", "description", "workdir", "catalogue", "datasets", "on_unit_failure", "steps"},
      "a workflow");
  Workflow workflow;
  workflow.path = path;
  const std::string base = fs::absolute(fs::path(path)).parent_path().string();
  workflow.name = YamlString(path, root, "workflow", true);
  workflow.description = YamlString(path, root, "description", false);
  const std::string workdir = YamlString(path, root, "workdir", true);
  workflow.workdir = ResolvePath(path, YamlLine(root["workdir"]), workdir, base);
  const std::string catalogue = YamlString(path, root, "catalogue", false, "catalogue.sqlite");
  workflow.catalogue =
      ResolvePath(path, root["catalogue"] ? YamlLine(root["catalogue"]) : YamlLine(root), catalogue,
                  workflow.workdir);
  for (const std::string& m : YamlStringList(path, root, "datasets")) {
    workflow.manifests.push_back(ResolvePath(path, YamlLine(root["datasets"]), m, base));
  }
  const std::string on_failure = YamlString(path, root, "on_unit_failure", false, "continue");
  if (on_failure != "continue" && on_failure != "stop")
    throw DataError(path, LineLocation(YamlLine(root["on_unit_failure"])),
                    "key 'on_unit_failure': expected continue or stop, got '" + on_failure + "'");
  workflow.stop_on_unit_failure = on_failure == "stop";
  const YAML::Node steps = root["steps"];
  if (!steps || !steps.IsSequence() || steps.size() == 0)
    throw DataError(path, LineLocation(YamlLine(steps ? steps : root)),
                    "key 'steps': expected a non-empty list of steps");

  std::map<std::string, nlohmann::json> described;  // stage -> options by name
  for (const YAML::Node& node : steps) {
    CheckYamlKeys(path, node, {"stage", "name", "args"}, "a step");
    WorkflowStep step;
    step.line = YamlLine(node);
    step.stage = YamlString(path, node, "stage", true);
    step.name = YamlString(path, node, "name", false, step.stage);
    // Names become file names (markers, logs) and job names on the engines: a safe set only.
    if (!IsSafeStepName(step.stage))
      throw DataError(path, LineLocation(YamlLine(node["stage"])),
                      "key 'stage': '" + step.stage + "' is not a stage name");
    if (!IsSafeStepName(step.name))
      throw DataError(path, LineLocation(YamlLine(node["name"] ? node["name"] : node)),
                      "key 'name': step name '" + step.name +
                          "' may hold only letters, digits, '_', '-' and '.' (not first), at most "
                          "64 characters: it names files and cluster jobs");
    for (const WorkflowStep& other : workflow.steps) {
      if (other.name == step.name)
        throw DataError(path, LineLocation(step.line),
                        "step name '" + step.name + "' is used twice");
    }
    const std::string binary = (fs::path(bin_dir) / ("xvc-" + step.stage)).string();
    if (!described.count(step.stage)) {
      if (!fs::exists(binary))
        throw DataError(path, LineLocation(YamlLine(node["stage"])),
                        "key 'stage': unknown stage '" + step.stage + "' (no " + binary + ")");
      std::string text;
      if (RunProcessCapture(binary, {"--describe-options"}, &text) != 0)
        throw std::runtime_error(binary + " --describe-options failed");
      nlohmann::json by_name = nlohmann::json::object();
      for (const auto& option : nlohmann::json::parse(text))
        by_name[option["name"].get<std::string>()] = option;
      described[step.stage] = by_name;
    }
    const nlohmann::json& options = described[step.stage];
    for (const auto& [name, option] : options.items()) step.option_names.push_back(name);
    const YAML::Node args = node["args"];
    if (args) {
      if (!args.IsMap())
        throw DataError(path, LineLocation(YamlLine(args)), "key 'args': expected a mapping");
      for (auto it = args.begin(); it != args.end(); ++it) {
        const std::string key = it->first.as<std::string>();
        if (!options.contains(key) || key == "catalogue" ||
            (key == "manifest" && !workflow.manifests.empty())) {
          const std::string why = options.contains(key) ? " (set by the workflow itself)"
                                                        : " (see xvc-" + step.stage + " --help)";
          throw DataError(path, LineLocation(YamlLine(it->first)),
                          "unknown key '" + key + "' for stage " + step.stage + why);
        }
        for (const StepArgument& other : step.options)
          if (other.key == key)
            throw DataError(path, LineLocation(YamlLine(it->first)),
                            "key '" + key + "' is given twice in this step's args");
        AppendArgument(path, key, it->second, options[key], &step.options);
      }
    }
    step.uses_catalogue = options.contains("catalogue");
    if (step.uses_catalogue) {
      step.options.insert(step.options.begin(), OptionWords("catalogue", {workflow.catalogue}));
      if (options.contains("manifest")) {
        for (const std::string& m : workflow.manifests)
          step.options.push_back(OptionWords("manifest", {m}));
      }
    }
    step.arguments = Flattened(step.options);
    workflow.steps.push_back(step);
  }
  // Manifests are validated now, not halfway through the chain.
  for (const std::string& m : workflow.manifests) {
    if (!fs::exists(m))
      throw DataError(path, LineLocation(YamlLine(root["datasets"])),
                      "key 'datasets': manifest " + m + " does not exist");
  }
  return workflow;
}

nlohmann::json WorkflowPlan(const Workflow& workflow, const std::string& bin_dir) {
  nlohmann::json steps = nlohmann::json::array();
  for (const WorkflowStep& step : workflow.steps) {
    auto accepts = [&](const char* option) {
      return std::find(step.option_names.begin(), step.option_names.end(), option) !=
             step.option_names.end();
    };
    steps.push_back({{"name", step.name},
                     {"stage", step.stage},
                     {"binary", (fs::path(bin_dir) / ("xvc-" + step.stage)).string()},
                     {"arguments", step.arguments},
                     {"uses_catalogue", step.uses_catalogue},
                     {"shardable", step.uses_catalogue && accepts("shard")},
                     {"accepts_threads", accepts("threads")}});
  }
  return {{"workflow", workflow.name},
          {"path", workflow.path},
          {"workdir", workflow.workdir},
          {"catalogue", workflow.catalogue},
          {"on_unit_failure", workflow.stop_on_unit_failure ? "stop" : "continue"},
          {"bin_dir", bin_dir},
          {"steps", steps}};
}

namespace {

// The value of a step's option (its first value; "" when absent), from its command-line words.
std::string OptionValue(const std::vector<StepArgument>& options, const std::string& key) {
  for (const StepArgument& a : options) {
    if (a.key != key || a.words.empty()) continue;
    const std::string bound = "--" + key + "=";
    if (a.words[0].rfind(bound, 0) == 0) return a.words[0].substr(bound.size());
    if (a.words.size() > 1) return a.words[1];
  }
  return "";
}

}  // namespace

std::string WorkflowSummary(const Workflow& workflow, const std::vector<StepOutcome>& outcomes) {
  int done = 0, units_failed = 0;
  double seconds = 0;
  for (const StepOutcome& o : outcomes) {
    seconds += o.seconds;
    if (o.exit_code == kExitOk) ++done;
    if (o.exit_code == kExitUnitsFailed) ++units_failed;
  }
  std::ostringstream text;
  text << "xvc-run " << workflow.name << ": " << outcomes.size() << " of " << workflow.steps.size()
       << " steps run in " << std::fixed << std::setprecision(1) << seconds << " s (" << done
       << " done";
  if (units_failed > 0) text << ", " << units_failed << " with failed units";
  if (outcomes.size() > static_cast<size_t>(done + units_failed)) text << ", 1 could not run";
  text << ")";
  if (outcomes.size() < workflow.steps.size())
    text << "; " << workflow.steps.size() - outcomes.size() << " not run";
  text << "\n";
  // Failed scenes, from the catalogue (read-only: the summary never changes it).
  if (fs::exists(workflow.catalogue)) {
    try {
      Catalogue catalogue(workflow.catalogue, Catalogue::OpenMode::kReadOnly);
      const std::vector<SceneRecord> scenes = catalogue.Scenes();
      std::vector<const SceneRecord*> failed;
      for (const SceneRecord& s : scenes)
        if (s.status != "ok") failed.push_back(&s);
      if (!failed.empty()) {
        text << "failed scenes: " << failed.size() << " of " << scenes.size()
             << " (later steps went on without them; fix the input and rerun to retry them)\n";
        const size_t kShown = 20;
        for (size_t i = 0; i < std::min(failed.size(), kShown); ++i) {
          std::string reason = failed[i]->failure_reason;
          if (reason.size() > 240) reason = reason.substr(0, 240) + "...";
          text << "  " << failed[i]->Unit() << " at " << failed[i]->failed_stage << ": " << reason
               << "\n";
        }
        if (failed.size() > kShown)
          text << "  ... and " << failed.size() - kShown << " more (xvc-report lists them all)\n";
      }
    } catch (const std::exception& e) {
      text << "failed scenes: cannot read " << workflow.catalogue << ": " << e.what() << "\n";
    }
  }
  // Where the results are: the catalogue and what each step that ran wrote.
  std::vector<std::pair<std::string, std::string>> wrote;
  if (fs::exists(workflow.catalogue)) wrote.push_back({"catalogue", workflow.catalogue});
  for (const StepOutcome& o : outcomes) {
    if (o.exit_code != kExitOk && o.exit_code != kExitUnitsFailed) continue;
    for (const char* key : {"out", "run-dir", "into", "root"}) {
      const std::string value = OptionValue(o.options, key);
      if (value.empty()) continue;
      wrote.push_back({o.step, (fs::path(workflow.workdir) / value).lexically_normal().string()});
      break;
    }
  }
  if (!wrote.empty()) {
    size_t width = 0;
    for (const auto& [label, path] : wrote) width = std::max(width, label.size());
    text << "results:\n";
    for (const auto& [label, path] : wrote)
      text << "  " << label << std::string(width - label.size() + 2, ' ') << path << "\n";
  }
  return text.str();
}

std::vector<std::string> DryRunManifestProblems(const Workflow& workflow) {
  std::vector<std::string> problems;
  size_t ingest = workflow.steps.size();
  for (size_t k = 0; k < workflow.steps.size() && ingest == workflow.steps.size(); ++k)
    if (workflow.steps[k].stage == "ingest") ingest = k;
  if (ingest == workflow.steps.size()) return problems;
  for (const std::string& manifest : workflow.manifests) {
    try {
      const fs::path root = ManifestRoot(manifest);
      bool written_before = false;  // by a step before ingest: xvc-render, xvc-sfm
      for (size_t k = 0; k < ingest && !fs::exists(root); ++k) {
        const std::string written = OptionValue(workflow.steps[k].options, "root");
        if (written.empty()) continue;
        const fs::path folder = (fs::path(workflow.workdir) / written).lexically_normal();
        const auto inside = [](const fs::path& a, const fs::path& b) {
          const fs::path relative = a.lexically_relative(b);
          return !relative.empty() && *relative.begin() != "..";
        };
        written_before = written_before || inside(root, folder) || inside(folder, root);
      }
      if (!written_before) ReadManifest(manifest);
    } catch (const std::exception& e) {
      problems.push_back(e.what());
    }
  }
  return problems;
}

int RunWorkflow(const Workflow& workflow, const RunWorkflowOptions& options) {
  size_t first = 0, last = workflow.steps.size();
  auto find = [&](const std::string& name) {
    for (size_t k = 0; k < workflow.steps.size(); ++k)
      if (workflow.steps[k].name == name) return k;
    throw std::invalid_argument("no step named '" + name + "' in " + workflow.path);
  };
  if (!options.from.empty()) first = find(options.from);
  if (!options.until.empty()) last = find(options.until) + 1;
  if (first >= last)
    throw std::invalid_argument("--from " + options.from + " comes after --until " + options.until);
  if (!options.only.empty()) {
    first = find(options.only);
    last = first + 1;
  }
  if (!options.dry_run) fs::create_directories(workflow.workdir);
  const bool runs_ingest =
      std::any_of(workflow.steps.begin() + first, workflow.steps.begin() + last,
                  [](const WorkflowStep& s) { return s.stage == "ingest"; });
  if (options.dry_run && runs_ingest) {
    // What the real run's ingest would stop at: unset roots, roots that do not exist, globs that
    // match nothing.
    const std::vector<std::string> problems = DryRunManifestProblems(workflow);
    for (const std::string& problem : problems)
      std::fprintf(stderr, "xvc-run: the run would stop at ingest: %s\n", problem.c_str());
    if (!problems.empty()) return kExitCouldNotRun;
  }
  int result = kExitOk;
  std::string out_of_date_since;  // dry run: the first step found out of date
  int listed = 0;
  std::vector<std::string> untracked;  // dry run: steps without per-unit records, nothing before
  std::vector<StepOutcome> outcomes;   // the steps run, for the summary at the end
  for (size_t k = first; k < last; ++k) {
    const WorkflowStep& step = workflow.steps[k];
    std::vector<StepArgument> step_options = step.options;
    auto accepts = [&](const std::string& option) {
      const std::string name = option.substr(option.find_first_not_of('-'));
      return std::find(step.option_names.begin(), step.option_names.end(), name) !=
             step.option_names.end();
    };
    for (const std::vector<std::string>& option : options.stage_options) {
      if (option.empty() || !accepts(option[0])) continue;
      // The command line's value replaces the step's own (the whole option: its values are never
      // read as options).
      const std::string key = option[0].substr(option[0].find_first_not_of('-'));
      step_options.erase(std::remove_if(step_options.begin(), step_options.end(),
                                        [&](const StepArgument& a) { return a.key == key; }),
                         step_options.end());
      step_options.push_back(OptionWords(key, {option.begin() + 1, option.end()}));
    }
    const std::vector<std::string> arguments = Flattened(step_options);
    const std::string binary = (fs::path(options.bin_dir) / ("xvc-" + step.stage)).string();
    std::string command = ShellQuoted(binary);
    for (const auto& a : arguments) {
      // Appended in two steps: `" " + ShellQuoted(a)` trips GCC 12's false -Wrestrict (PR 105651).
      command += ' ';
      command += ShellQuoted(a);
    }
    if (options.dry_run) {
      std::string why;
      if (!out_of_date_since.empty()) {
        why = "after " + out_of_date_since;
      } else if (!accepts("--pending")) {
        untracked.push_back(step.name);  // nothing before it changes: named at the end
        continue;
      } else if (!fs::exists(workflow.catalogue)) {
        why = "no catalogue yet";
      } else {
        std::vector<std::string> ask = arguments;
        ask.push_back("--pending");
        ask.insert(ask.end(), {"--log-level", "error"});
        std::string output;
        const int code = RunProcessCapture(binary, ask, &output, workflow.workdir);
        int pending = 0;
        for (size_t at = output.find("pending "); at != std::string::npos;
             at = output.find("\npending ", at + 1))
          ++pending;
        if (code != kExitOk) {
          why =
              "cannot tell (xvc-" + step.stage + " --pending exited " + std::to_string(code) + ")";
        } else if (pending > 0) {
          why = std::to_string(pending) + (pending == 1 ? " unit" : " units") + " pending";
        }
      }
      if (why.empty()) continue;  // up to date
      if (out_of_date_since.empty()) out_of_date_since = step.name;
      std::printf("step %zu/%zu %s (%s):\n  cd %s && %s\n", k + 1, workflow.steps.size(),
                  step.name.c_str(), why.c_str(), ShellQuoted(workflow.workdir).c_str(),
                  command.c_str());
      ++listed;
      continue;
    }
    SPDLOG_INFO("step {}/{} {}: {}", k + 1, workflow.steps.size(), step.name, command);
    const auto start = std::chrono::steady_clock::now();
    const int code = RunProcess(binary, arguments, workflow.workdir);
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    outcomes.push_back({step.name, code, seconds, step_options});
    if (code == kExitOk) {
      SPDLOG_INFO("step {} done in {:.1f} s", step.name, seconds);
    } else if (code == kExitUnitsFailed && !workflow.stop_on_unit_failure) {
      SPDLOG_WARN("step {}: some units failed (exit 3); continuing, later stages skip them",
                  step.name);
      result = kExitUnitsFailed;
    } else {
      // Exit 2 is a bad option or input and exit 3 (on_unit_failure: stop) bad scenes, which a
      // rerun alone repeats; a crash or a kill resumes.
      std::string next = "Rerun to resume: finished steps and units are kept.";
      if (code == kExitCouldNotRun)
        next = "Fix what xvc-" + step.stage +
               " names above, then rerun: finished steps and units are kept.";
      if (code == kExitUnitsFailed)
        next = "Fix the failed scenes' inputs (below), then rerun: the others are kept.";
      SPDLOG_ERROR("step {} failed ({}) after {:.1f} s; stopping. {}", step.name,
                   DescribeExitCode(code), seconds, next);
      std::fputs(WorkflowSummary(workflow, outcomes).c_str(), stdout);
      std::fflush(stdout);
      return kExitCouldNotRun;
    }
  }
  if (!options.dry_run) {
    std::fputs(WorkflowSummary(workflow, outcomes).c_str(), stdout);
    std::fflush(stdout);
  }
  if (options.dry_run) {
    std::string names;
    for (const std::string& name : untracked) names += (names.empty() ? "" : ", ") + name;
    if (listed == 0) std::printf("every step tracked per unit is up to date\n");
    if (!names.empty())
      std::printf("not tracked per unit, so run on every xvc-run: %s\n", names.c_str());
  }
  return result;
}

}  // namespace xvc
