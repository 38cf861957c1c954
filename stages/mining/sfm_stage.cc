#include "stages/mining/sfm_stage.h"

#include <fcntl.h>
#include <signal.h>
#include <spdlog/spdlog.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "geometry/model_check.h"
#include "stages/catalogue/catalogue.h"
#include "stages/catalogue/json_text.h"
#include "stages/catalogue/sqlite.h"
#include "stages/catalogue/version.h"
#include "stages/framework/stage.h"

#ifndef XVC_COLMAP_PROGRAM
#define XVC_COLMAP_PROGRAM "colmap"
#endif
#ifndef XVC_COLMAP_VERSION
#define XVC_COLMAP_VERSION "unknown"
#endif

namespace xvc {
namespace fs = std::filesystem;
namespace {

// The COLMAP process a run started, recorded in <work>/colmap.pid as "<pid> <start ticks>" while
// it runs: xvc-sfm killed with -9 takes its child with it (PR_SET_PDEATHSIG), and a rerun stops
// one that is still there (it would hold the database's lock) before it starts.
void StopLeftoverChild(const fs::path& pid_file) {
  if (!fs::exists(pid_file)) return;
  std::istringstream in(ReadFileToString(pid_file.string()));
  long pid = 0;
  std::string start;
  in >> pid >> start;
  if (pid > 0 && !start.empty() && ProcessStartTicks(pid) == start) {
    SPDLOG_WARN("a COLMAP process (pid {}) of an interrupted run is still running; stopping it",
                pid);
    ::kill(static_cast<pid_t>(pid), SIGTERM);
    for (int k = 0; k < 100 && ProcessStartTicks(pid) == start; ++k)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    if (ProcessStartTicks(pid) == start) ::kill(static_cast<pid_t>(pid), SIGKILL);
    for (int k = 0; k < 100 && ProcessStartTicks(pid) == start; ++k)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  fs::remove(pid_file);
}

// Runs the program with stdout and stderr into `log`, QT on the offscreen platform (no display).
// The child dies with this process; while it runs its pid is in `pid_file`.
// How far a COLMAP step is, from the end of its log: feature extraction and matching count
// "[k/n]" (files, blocks), the mapper the images registered so far. "" when the log says nothing.
std::string ColmapProgress(const std::string& log, double elapsed_seconds) {
  std::ifstream in(log, std::ios::binary);
  if (!in) return "";
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  const std::streamoff from = std::max<std::streamoff>(0, size - 16384);
  in.seekg(from);
  std::string tail(static_cast<size_t>(size - from), '\0');
  in.read(tail.data(), static_cast<std::streamsize>(tail.size()));
  // "Processed file [3/7]"; the exhaustive matcher's "Matching block [2/4, 3/4]" (row, column).
  static const std::regex counted(R"(\[(\d+)/(\d+)(?:, (\d+)/(\d+))?\])");
  static const std::regex registered(R"(Registering image #\d+ \((\d+)\))");
  std::smatch match, last;
  bool found = false;
  for (auto it = tail.cbegin(); std::regex_search(it, tail.cend(), match, counted);
       it = match.suffix().first) {
    last = match;
    found = true;
  }
  if (found) {
    double k = std::stod(last[1].str()), n = std::stod(last[2].str());
    if (last[3].matched) {
      const double columns = std::stod(last[4].str());
      k = (k - 1) * columns + std::stod(last[3].str());
      n *= columns;
    }
    std::string text = ", " + std::to_string(static_cast<long long>(k)) + " of " +
                       std::to_string(static_cast<long long>(n));
    if (k > 0 && n >= k) text += " (ETA " + DurationText(elapsed_seconds * (n - k) / k) + ")";
    return text;
  }
  for (auto it = tail.cbegin(); std::regex_search(it, tail.cend(), match, registered);
       it = match.suffix().first) {
    last = match;
    found = true;
  }
  return found ? ", " + last[1].str() + " images registered" : "";
}

int RunLogged(const std::string& program, const std::vector<std::string>& arguments,
              const std::string& log, const fs::path& pid_file, const std::string& step,
              double progress_seconds) {
  const pid_t parent = ::getpid();
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error(std::string("fork failed: ") + std::strerror(errno));
  if (pid == 0) {
    // SIGKILL when the parent goes (even by kill -9); the parent may be gone already.
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (::getppid() != parent) _exit(127);
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      dup2(fd, STDOUT_FILENO);
      dup2(fd, STDERR_FILENO);
      close(fd);
    }
    setenv("QT_QPA_PLATFORM", "offscreen", 1);
    std::vector<std::string> all = {program};
    all.insert(all.end(), arguments.begin(), arguments.end());
    std::vector<char*> argv;
    for (std::string& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    execvp(program.c_str(), argv.data());
    std::fprintf(stderr, "cannot execute %s: %s\n", program.c_str(), std::strerror(errno));
    _exit(127);
  }
  try {
    WriteFileAtomically(pid_file.string(),
                        std::to_string(pid) + " " + ProcessStartTicks(pid) + "\n");
  } catch (const std::exception&) {
    // Only the resume check needs it.
  }
  // Waits, logging every progress_seconds how long the step has run and how far its log says it is
  // (COLMAP's steps take hours on thousands of photos).
  int status = 0;
  const auto start = std::chrono::steady_clock::now();
  auto next = start + std::chrono::duration<double>(progress_seconds);
  for (;;) {
    const pid_t waited = waitpid(pid, &status, WNOHANG);
    if (waited == pid || (waited < 0 && errno != EINTR)) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    const auto now = std::chrono::steady_clock::now();
    if (now < next) continue;
    next += std::chrono::duration<double>(progress_seconds);
    const double elapsed = std::chrono::duration<double>(now - start).count();
    SPDLOG_INFO("colmap {}: {} so far{}; log {}", step, DurationText(elapsed),
                ColmapProgress(log, elapsed), log);
  }
  fs::remove(pid_file);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

std::string LogTail(const std::string& log, size_t lines) {
  std::vector<std::string> all;
  try {
    all = ReadLines(log);
  } catch (const std::exception&) {
    return "(no log)";
  }
  std::string text;
  for (size_t k = all.size() > lines ? all.size() - lines : 0; k < all.size(); ++k)
    text += "\n    " + all[k];
  return text;
}

bool IsPhoto(const fs::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
  return ext == ".jpg" || ext == ".jpeg" || ext == ".png";
}

// What to try when COLMAP's mapper found no pair to start from, or "" when that is not the cause.
std::string MapperHint(const std::string& log) {
  const std::string text = fs::exists(log) ? ReadFileToString(log) : "";
  if (text.find("No good initial image pair") == std::string::npos) return "";
  return "\nCOLMAP found no pair of photos to start the model from (its log: \"No good initial "
         "image pair found\"). Try, in this order:\n"
         "  - photos taken walking forward, or from nearby places: --colmap-option "
         "mapper:--Mapper.init_max_forward_motion=1 --colmap-option "
         "mapper:--Mapper.init_min_tri_angle=2 --colmap-option "
         "mapper:--Mapper.init_min_num_inliers=30 (COLMAP's defaults: 0.95, 16 degrees, 100), "
         "with --min-model-size 2 to keep models of two photos;\n"
         "  - photos without EXIF focal length: give the camera, e.g. --camera-model "
         "SIMPLE_PINHOLE --single-camera --colmap-option "
         "feature_extractor:--ImageReader.camera_params=F,CX,CY (pixels);\n"
         "  - few features: --max-image-size 3200; or add photos that overlap more.";
}

// A sub-model with fewer 3D points than this per registered image is rejected: its visible sets
// would be a handful of points (a 4-image, 6-point model seen here beat a 3-image, 169-point one).
constexpr size_t kMinPointsPerImage = 10;

struct MapperAttempt {
  int models = 0;                          // usable sub-models
  int registered = 0;                      // images of the largest usable sub-model
  size_t points = 0;                       // its 3D points
  int rejected = 0;                        // collapsed sub-models removed
  int thin = 0;                            // sub-models with too few points removed
  std::set<std::string> registered_names;  // images of the usable sub-models
};

// Reads every sub-model the mapper wrote under `dir`, removes the collapsed ones and numbers the
// rest 0, 1, ... in COLMAP's order.
MapperAttempt KeepUsableModels(const fs::path& dir, int attempt) {
  MapperAttempt result;
  std::vector<fs::path> kept;
  for (const std::string& name : ColmapModelSubfolders(dir.string())) {
    const fs::path folder = dir / name;
    const ColmapModel model = ReadColmapModel(folder.string());
    const double collapsed = CollapsedPointShare(model);
    if (model.points.size() < kMinPointsPerImage * model.images.size()) {
      SPDLOG_WARN(
          "colmap mapper attempt {}: sub-model {} ({} images, {} points) rejected: fewer than {} "
          "points per image (too thin to tell which images overlap)",
          attempt + 1, folder.filename().string(), model.images.size(), model.points.size(),
          kMinPointsPerImage);
      fs::remove_all(folder);
      ++result.thin;
      continue;
    }
    if (collapsed > kMaxCollapsedPointShare) {
      SPDLOG_WARN(
          "colmap mapper attempt {}: sub-model {} ({} images, {} points) rejected: {:.0f} % of its "
          "points lie at a camera centre (a collapsed reconstruction)",
          attempt + 1, folder.filename().string(), model.images.size(), model.points.size(),
          100 * collapsed);
      fs::remove_all(folder);
      ++result.rejected;
      continue;
    }
    if (const double depth_share = PointDepthShareOfCameraExtent(model);
        depth_share < kMinPointDepthShareOfCameraExtent) {
      SPDLOG_WARN(
          "colmap mapper attempt {}: sub-model {} ({} images, {} points) rejected: its points lie "
          "at a median depth of {:.1e} of the distance between its farthest cameras (a collapsed "
          "reconstruction)",
          attempt + 1, folder.filename().string(), model.images.size(), model.points.size(),
          depth_share);
      fs::remove_all(folder);
      ++result.rejected;
      continue;
    }
    if (static_cast<int>(model.images.size()) > result.registered) {
      result.registered = static_cast<int>(model.images.size());
      result.points = model.points.size();
    }
    ++result.models;
    for (const auto& [id, image] : model.images) result.registered_names.insert(image.name);
    kept.push_back(folder);
  }
  for (size_t k = 0; k < kept.size(); ++k) fs::rename(kept[k], dir / ("kept-" + std::to_string(k)));
  for (size_t k = 0; k < kept.size(); ++k)
    fs::rename(dir / ("kept-" + std::to_string(k)), dir / std::to_string(k));
  return result;
}

// The matcher step as the mapper step reruns it: its arguments, and its marker (removed while
// the matches are redone, so that a run killed then redoes the matching when resumed).
struct MatcherRerun {
  std::vector<std::string> arguments;
  fs::path marker;
  std::string marker_text;
};

// The mapper step: up to options.mapper_attempts runs per matching round (see SfmStageOptions);
// the best attempt's usable sub-models end up in `models`, its figures in `summary`.
void RunMapperAttempts(const std::string& program, const std::vector<std::string>& arguments,
                       const MatcherRerun& matcher, const std::string& database,
                       const SfmStageOptions& options, int photos, const fs::path& scene,
                       const fs::path& models, const fs::path& work, SfmStageSummary* summary) {
  const fs::path attempts_dir = work / "mapper-attempts";
  fs::remove_all(attempts_dir);
  MapperAttempt best;
  fs::path best_dir;
  std::string last_log;
  const int total = options.mapper_attempts * options.matching_rounds;
  summary->matching_rounds = 1;
  for (int k = 0; k < total; ++k) {
    if (k > 0 && k % options.mapper_attempts == 0) {
      // Another matching round: COLMAP's geometric verification draws again.
      const int round = k / options.mapper_attempts + 1;
      summary->matching_rounds = round;
      const std::string log = (work / ("matcher-" + std::to_string(round) + ".log")).string();
      SPDLOG_INFO("colmap {} again (matching round {} of {}) ...", matcher.arguments[0], round,
                  options.matching_rounds);
      fs::remove(matcher.marker);
      Database(database, false).Execute("DELETE FROM matches; DELETE FROM two_view_geometries;");
      const int code = RunLogged(program, matcher.arguments, log, work / "colmap.pid",
                                 matcher.arguments[0], options.progress_seconds);
      if (code != 0)
        throw std::runtime_error("colmap " + matcher.arguments[0] + " failed (exit " +
                                 std::to_string(code) + ") for " + scene.string() + "; log " + log +
                                 ":" + LogTail(log, 8));
      WriteFileAtomically(matcher.marker.string(), matcher.marker_text);
    }
    const fs::path dir = attempts_dir / std::to_string(k);
    fs::create_directories(dir);
    const int min_model_size =
        k == 0 ? options.min_model_size : std::max(options.min_model_size, best.registered + 1);
    std::vector<std::string> args = {arguments[0], "--random_seed",
                                     std::to_string(k % options.mapper_attempts)};
    if (k % options.mapper_attempts > 0) {
      args.push_back("--Mapper.init_num_trials");
      args.push_back(std::to_string(options.retry_init_trials));
    }
    for (size_t a = 1; a < arguments.size(); ++a) {
      args.push_back(arguments[a]);
      if (a + 1 == arguments.size()) continue;
      if (arguments[a] == "--output_path") {
        args.push_back(dir.string());
        ++a;
      } else if (arguments[a] == "--Mapper.min_model_size") {
        args.push_back(std::to_string(min_model_size));
        ++a;
      }
    }
    last_log =
        (work / (k == 0 ? std::string("mapper.log") : "mapper-" + std::to_string(k + 1) + ".log"))
            .string();
    SPDLOG_INFO("colmap mapper ({} photos{}) ...; log {}", photos,
                k == 0 ? std::string()
                       : ", attempt " + std::to_string(k + 1) + ", --random_seed " +
                             std::to_string(k % options.mapper_attempts) + ", models of at least " +
                             std::to_string(min_model_size) + " photos",
                last_log);
    const auto start = std::chrono::steady_clock::now();
    const int code =
        RunLogged(program, args, last_log, work / "colmap.pid", "mapper", options.progress_seconds);
    // COLMAP's mapper exits 1 when it made no model at all: an attempt without a result.
    if (code != 0 &&
        !(ColmapModelSubfolders(dir.string()).empty() &&
          ReadFileToString(last_log).find("failed to create sparse model") != std::string::npos)) {
      throw std::runtime_error("colmap mapper failed (exit " + std::to_string(code) + ") for " +
                               scene.string() + "; log " + last_log + ":" + LogTail(last_log, 8) +
                               MapperHint(last_log));
    }
    ++summary->mapper_attempts;
    const MapperAttempt attempt = KeepUsableModels(dir, k);
    summary->models_rejected += attempt.rejected;
    summary->models_thin += attempt.thin;
    SPDLOG_INFO("colmap mapper done in {:.1f} s: largest usable model {} of {} photos",
                std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(),
                attempt.registered, photos);
    if (attempt.registered > best.registered) {
      if (!best_dir.empty()) fs::remove_all(best_dir);
      best = attempt;
      best_dir = dir;
    } else {
      fs::remove_all(dir);
    }
    if (best.registered >= options.good_model_share * photos) break;
    // A new matching round only when this round gave no usable model at all (matching costs far
    // more than mapping).
    if ((k + 1) % options.mapper_attempts == 0 && !best_dir.empty()) break;
  }
  fs::remove_all(models);
  fs::create_directories(models.parent_path());
  if (best_dir.empty()) {
    fs::remove_all(attempts_dir);
    throw std::runtime_error("colmap mapper gave no usable model for " + scene.string() + " in " +
                             std::to_string(summary->mapper_attempts) + " attempts (" +
                             std::to_string(summary->models_rejected) +
                             " collapsed sub-models rejected, " +
                             std::to_string(summary->models_thin) +
                             " with too few points; too little overlap or texture?); log " +
                             last_log + ":" + LogTail(last_log, 6) + MapperHint(last_log));
  }
  fs::rename(best_dir, models);
  fs::remove_all(attempts_dir);
  summary->models = best.models;
  summary->registered = best.registered;
  summary->points = best.points;
  summary->registered_names = best.registered_names;
  if (best.registered < options.good_model_share * photos) {
    summary->target_share_missed = true;
    SPDLOG_WARN(
        "colmap mapper: the largest model registers {} of {} photos, under the target share {:g} "
        "(--good-model-share), after {} attempts; the photos left out are not mined",
        best.registered, photos, options.good_model_share, summary->mapper_attempts);
  }
}

}  // namespace

std::string SfmStageOptions::Check() const {
  std::ostringstream problem;
  if (images.empty()) problem << "images (the photo folder) is required; ";
  if (root.empty()) problem << "root (the dataset root to write) is required; ";
  if (scene.find('/') != std::string::npos || !StaysUnderBase(scene))
    problem << "scene must be one folder name below the root (not '" << scene << "'); ";
  if (matcher != "exhaustive" && matcher != "sequential")
    problem << "matcher must be exhaustive or sequential; ";
  if (!FindCameraModel(camera_model))
    problem << "unknown COLMAP camera model '" << camera_model << "'; ";
  if (max_image_size < 100) problem << "max_image_size must be >= 100; ";
  if (min_model_size < 2) problem << "min_model_size must be >= 2; ";
  if (mapper_attempts < 1) problem << "mapper_attempts must be >= 1; ";
  if (retry_init_trials < 1) problem << "retry_init_trials must be >= 1; ";
  if (!(progress_seconds > 0)) problem << "progress_seconds must be > 0; ";
  if (matching_rounds < 1) problem << "matching_rounds must be >= 1; ";
  if (!(good_model_share > 0 && good_model_share <= 1))
    problem << "good_model_share must be in (0, 1]; ";
  if (threads < 0) problem << "threads must be >= 0; ";
  for (const std::string& option : colmap_options) {
    const size_t colon = option.find(':');
    const std::string step = option.substr(0, colon);
    if (colon == std::string::npos ||
        (step != "feature_extractor" && step != "matcher" && step != "mapper") ||
        option.compare(colon + 1, 2, "--") != 0 || option.find('=', colon) == std::string::npos)
      problem << "--colmap-option '" << option
              << "' is not STEP:--Name=value with STEP feature_extractor, matcher or mapper "
                 "(e.g. mapper:--Mapper.init_min_tri_angle=8); ";
  }
  return JoinedProblems(problem);
}

nlohmann::json SfmStageOptions::ToJson() const {
  const std::string program = colmap.empty() ? XVC_COLMAP_PROGRAM : colmap;
  return {{"images", fs::absolute(images).lexically_normal().string()},
          {"root", fs::absolute(root).lexically_normal().string()},
          {"scene", scene},
          {"matcher", matcher},
          {"camera_model", camera_model},
          {"single_camera", single_camera},
          {"max_image_size", max_image_size},
          {"min_model_size", min_model_size},
          {"mapper_attempts", mapper_attempts},
          {"good_model_share", good_model_share},
          {"retry_init_trials", retry_init_trials},
          {"matching_rounds", matching_rounds},
          {"threads", threads},
          {"colmap_options", colmap_options},
          {"colmap", program},
          // The version of the colmap found at build time; another program's is not known.
          {"colmap_version", program == XVC_COLMAP_PROGRAM ? XVC_COLMAP_VERSION : "unknown"}};
}

ColmapStepMarkers ComputeColmapStepMarkers(const std::string& listing,
                                           const std::vector<std::vector<std::string>>& arguments,
                                           const std::vector<std::string>& extras) {
  auto is_thread_count = [](const std::string& a) {
    const std::string suffix = ".num_threads";
    return a.size() > suffix.size() && a.rfind("--", 0) == 0 &&
           a.compare(a.size() - suffix.size(), suffix.size(), suffix) == 0;
  };
  ColmapStepMarkers markers;
  std::string current = HashHex(listing), legacy = current;
  for (size_t k = 0; k < arguments.size(); ++k) {
    std::string with_threads = legacy, without_threads = current;
    for (size_t i = 0; i < arguments[k].size(); ++i) {
      with_threads += " " + arguments[k][i];
      if (is_thread_count(arguments[k][i])) {
        // Its value goes too (the legacy text keeps both).
        if (i + 1 < arguments[k].size()) with_threads += " " + arguments[k][++i];
        continue;
      }
      without_threads += " " + arguments[k][i];
    }
    const std::string extra = k < extras.size() ? extras[k] : std::string();
    legacy = HashHex(with_threads + extra);
    current = HashHex(without_threads + extra);
    markers.legacy.push_back(legacy);
    markers.current.push_back(current);
  }
  return markers;
}

SfmStageSummary RunSfm(const SfmStageOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  const auto start = std::chrono::steady_clock::now();
  const std::string program = options.colmap.empty() ? XVC_COLMAP_PROGRAM : options.colmap;
  const int threads = options.threads > 0
                          ? options.threads
                          : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  if (!fs::is_directory(options.images))
    throw DataError(options.images, "", "photo folder does not exist");
  const fs::path scene = fs::path(options.root) / options.scene;
  const fs::path images = scene / "images", work = scene / ".xvc-sfm";
  fs::create_directories(images);
  fs::create_directories(work);

  SfmStageSummary summary;
  StopLeftoverChild(work / "colmap.pid");
  // When each COLMAP step last ran (ISO 8601 UTC), for the catalogue's stage-runs table: a step
  // skipped now keeps the times of the run that did it.
  nlohmann::json step_times = nlohmann::json::object();
  if (const fs::path previous = work / "summary.json"; fs::is_regular_file(previous)) {
    const nlohmann::json old =
        nlohmann::json::parse(ReadFileToString(previous.string()), nullptr, false);
    if (old.is_object() && old.contains("run") && old["run"].is_object() &&
        old["run"].contains("steps") && old["run"]["steps"].is_object())
      step_times = old["run"]["steps"];
  }
  // 1. The photos, checked and put into <scene>/images: hard links where the file system allows
  // (photos are not stored twice), else copies with the photo's modification time. The copy
  // follows the folder: a photo removed (or now unreadable) leaves it, a changed one (size or
  // modification time) is linked or copied anew, and every step reruns (the listing below is in
  // each step's configuration). Only files xvc-sfm put there (recorded in .xvc-sfm/photos.txt)
  // are ever removed.
  std::vector<fs::path> photos;
  {
    std::error_code error;
    for (fs::directory_iterator it(options.images, error), end; !error && it != end;
         it.increment(error)) {
      if (!IsPhoto(it->path())) continue;
      std::error_code status_error;
      const bool regular = it->is_regular_file(status_error);
      if (status_error) {
        SPDLOG_WARN("photo left out: {}: {}", it->path().string(), status_error.message());
        ++summary.images_skipped;
        continue;
      }
      if (regular) photos.push_back(it->path());
    }
    if (error)
      throw DataError(options.images, "", "cannot list the photo folder: " + error.message());
  }
  std::sort(photos.begin(), photos.end());
  const fs::path placed_record = work / "photos.txt";
  std::set<std::string> placed_before;
  if (fs::exists(placed_record))
    for (const std::string& name : ReadLines(placed_record.string()))
      if (!name.empty()) placed_before.insert(name);
  std::string listing, placed;
  std::vector<std::string> names;
  for (const fs::path& photo : photos) {
    try {
      CheckImage(photo.string());
    } catch (const DataError& error) {
      SPDLOG_WARN("photo left out: {}", error.what());
      ++summary.images_skipped;
      continue;
    }
    const std::string name = photo.filename().string();
    const fs::path target = images / name;
    const auto size = fs::file_size(photo);
    const auto modified = fs::last_write_time(photo);
    std::error_code same_error;
    const bool current =
        fs::exists(target) &&
        (fs::equivalent(photo, target, same_error) ||
         (fs::file_size(target) == size && fs::last_write_time(target) == modified));
    if (!current) {
      // Recorded first: a run killed between the record and the copy still owns the file.
      placed_before.insert(name);
      std::string record;
      for (const std::string& n : placed_before) record += n + "\n";
      WriteFileAtomically(placed_record.string(), record);
      fs::remove(target);
      std::error_code link_error;
      fs::create_hard_link(photo, target, link_error);
      if (link_error) {
        fs::copy_file(photo, target, fs::copy_options::overwrite_existing);
        fs::last_write_time(target, modified);
      }
    }
    listing += name + ":" + std::to_string(size) + ":" +
               std::to_string(modified.time_since_epoch().count()) + ";";
    placed += name + "\n";
    names.push_back(name);
    ++summary.images;
  }
  // Photos placed by an earlier run that are no longer in the folder (or no longer readable).
  const std::set<std::string> now(names.begin(), names.end());
  for (const std::string& name : placed_before) {
    if (now.count(name) || !StaysUnderBase(name)) continue;
    if (fs::exists(images / name)) {
      SPDLOG_INFO("{} is no longer among the photos: removed from {}", name, images.string());
      fs::remove(images / name);
    }
    ++summary.images_removed;
  }
  WriteFileAtomically(placed_record.string(), placed);
  if (summary.images < 2)
    throw DataError(options.images, "",
                    "needs at least two readable photos (jpg, jpeg, png), found " +
                        std::to_string(summary.images));
  // COLMAP reads exactly these photos, whatever else the images folder holds.
  const std::string image_list = (work / "image-list.txt").string();
  {
    std::string text;
    for (const std::string& name : names) text += name + "\n";
    WriteFileAtomically(image_list, text);
  }

  // 2-4. COLMAP, each step skipped when its marker holds the same configuration.
  const std::string database = (scene / "database.db").string();
  const fs::path models = scene / "sparse" / "manhattan";
  const std::string threads_text = std::to_string(threads);
  struct Step {
    std::string name;
    std::vector<std::string> arguments;
    std::vector<fs::path> outputs;  // removed before a (re)run
  };
  std::vector<Step> steps = {
      {"feature_extractor",
       {"feature_extractor", "--database_path", database, "--image_path", images.string(),
        "--image_list_path", image_list, "--ImageReader.camera_model", options.camera_model,
        "--ImageReader.single_camera", options.single_camera ? "1" : "0",
        "--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", threads_text,
        "--SiftExtraction.max_image_size", std::to_string(options.max_image_size)},
       {database, database + "-shm", database + "-wal"}},
      {options.matcher + "_matcher",
       {options.matcher + "_matcher", "--database_path", database, "--SiftMatching.use_gpu", "0",
        "--SiftMatching.num_threads", threads_text},
       {}},
      {"mapper",
       {"mapper", "--database_path", database, "--image_path", images.string(), "--output_path",
        models.string(), "--Mapper.num_threads", threads_text, "--Mapper.min_model_size",
        std::to_string(options.min_model_size)},
       {models}}};
  // The user's COLMAP options for each step, after xvc's (COLMAP takes the last value given).
  for (size_t k = 0; k < steps.size(); ++k) {
    for (const std::string& option : options.colmap_options) {
      const size_t colon = option.find(':'), equals = option.find('=', colon);
      const std::string target = option.substr(0, colon);
      if (target == steps[k].name || (target == "matcher" && k == 1)) {
        steps[k].arguments.push_back(option.substr(colon + 1, equals - colon - 1));
        steps[k].arguments.push_back(option.substr(equals + 1));
      }
    }
  }
  std::vector<std::vector<std::string>> step_arguments;
  std::vector<std::string> step_extras;
  for (const Step& step : steps) {
    step_arguments.push_back(step.arguments);
    step_extras.push_back(step.name != "mapper"
                              ? std::string()
                              : " attempts=" + std::to_string(options.mapper_attempts) +
                                    " share=" + std::to_string(options.good_model_share) +
                                    " trials=" + std::to_string(options.retry_init_trials) +
                                    " rounds=" + std::to_string(options.matching_rounds));
  }
  const ColmapStepMarkers markers = ComputeColmapStepMarkers(listing, step_arguments, step_extras);
  const std::string matcher_chain = markers.current[1];
  for (size_t k = 0; k < steps.size(); ++k) {
    const Step& step = steps[k];
    const std::string& chain = markers.current[k];
    const fs::path marker = work / (step.name + ".done");
    if (fs::exists(marker)) {
      const std::string held = ReadFileToString(marker.string());
      if (held == markers.legacy[k]) WriteFileAtomically(marker.string(), chain);  // older format
      if (held == chain || held == markers.legacy[k]) {
        summary.steps_skipped.push_back(step.name);
        continue;
      }
    }
    // Later steps depend on this one: their markers go too.
    for (size_t later = k; later < steps.size(); ++later)
      fs::remove(work / (steps[later].name + ".done"));
    for (const fs::path& output : step.outputs) fs::remove_all(output);
    if (step.name == "mapper") {
      const MatcherRerun matcher = {steps[1].arguments, work / (steps[1].name + ".done"),
                                    matcher_chain};
      const std::string mapper_started = NowIso8601();
      const auto mapper_start = std::chrono::steady_clock::now();
      RunMapperAttempts(program, step.arguments, matcher, database, options, summary.images, scene,
                        models, work, &summary);
      step_times[step.name] = {
          {"started", mapper_started},
          {"finished", NowIso8601()},
          {"seconds",
           std::chrono::duration<double>(std::chrono::steady_clock::now() - mapper_start).count()}};
      WriteFileAtomically(marker.string(), chain);
      summary.steps_run.push_back(step.name);
      continue;
    }
    const std::string log = (work / (step.name + ".log")).string();
    SPDLOG_INFO("colmap {} ({} photos) ...; log {}", step.name, summary.images, log);
    const auto step_start = std::chrono::steady_clock::now();
    const std::string step_started = NowIso8601();
    const int code = RunLogged(program, step.arguments, log, work / "colmap.pid", step.name,
                               options.progress_seconds);
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - step_start).count();
    if (code != 0) {
      throw std::runtime_error("colmap " + step.name + " failed (exit " + std::to_string(code) +
                               ") for " + scene.string() + "; log " + log + ":" + LogTail(log, 8) +
                               MapperHint(log));
    }
    SPDLOG_INFO("colmap {} done in {:.1f} s", step.name, seconds);
    step_times[step.name] = {
        {"started", step_started}, {"finished", NowIso8601()}, {"seconds", seconds}};
    WriteFileAtomically(marker.string(), chain);
    summary.steps_run.push_back(step.name);
  }

  // A skipped mapper step: the models of the earlier run must read back; the largest is reported.
  // (A mapper step that ran has read its models already.)
  if (summary.mapper_attempts == 0) {
    for (const std::string& name : ColmapModelSubfolders(models.string())) {
      const ColmapModel model = ReadColmapModel((models / name).string());
      ++summary.models;
      for (const auto& [id, image] : model.images) summary.registered_names.insert(image.name);
      if (static_cast<int>(model.images.size()) > summary.registered) {
        summary.registered = static_cast<int>(model.images.size());
        summary.points = model.points.size();
      }
    }
  }
  if (summary.models == 0) {
    const std::string log = (work / "mapper.log").string();
    fs::remove(work / "mapper.done");
    throw std::runtime_error("colmap mapper registered no images for " + scene.string() +
                             " (too little overlap or texture?); log " + log + ":" +
                             LogTail(log, 6) + MapperHint(log));
  }
  // The photos no sub-model registered: not mined, named so that a user sees which (an ingest of
  // the scene lists the registered ones only).
  for (const std::string& name : names)
    if (!summary.registered_names.count(name)) summary.unregistered.push_back(name);
  for (const std::string& name : summary.unregistered)
    SPDLOG_WARN("photo not registered by COLMAP (not mined): {}", (images / name).string());
  // For ingest and the report: which photos COLMAP was given and which it did not register, and
  // the run itself (configuration, when each step ran) for the stage-runs table and provenance.
  nlohmann::json run = {{"config", options.ToJson()}, {"steps", nlohmann::json::object()},
                        {"models", summary.models},   {"registered", summary.registered},
                        {"points", summary.points},   {"xvc_version", XvcVersion()}};
  std::string started, finished;
  for (const Step& step : steps) {
    if (!step_times.contains(step.name) || !step_times[step.name].is_object()) continue;
    const nlohmann::json& t = step_times[step.name];
    run["steps"][step.name] = t;
    const std::string a = t.value("started", ""), b = t.value("finished", "");
    if (!a.empty() && (started.empty() || a < started)) started = a;
    if (b > finished) finished = b;
  }
  run["started"] = started;
  run["finished"] = finished;
  WriteFileAtomically((work / "summary.json").string(),
                      JsonText({{"photos", names.size()},
                                {"unregistered", summary.unregistered},
                                {"left_out", summary.images_skipped},
                                {"run", run}},
                               2) +
                          "\n");
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace xvc
