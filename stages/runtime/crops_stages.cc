#include "stages/runtime/crops_stages.h"

#include <fcntl.h>
#include <signal.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <set>
#include <sstream>
#include <unordered_map>

#include "cropping/extract.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "geometry/mesh.h"
#include "stages/runtime/json_text.h"
#include "stages/runtime/pair_exports.h"
#include "stages/runtime/scene_tracks.h"

namespace xvc {
namespace fs = std::filesystem;

namespace {

std::string Joined(std::ostringstream& problem) {
  std::string text = problem.str();
  if (!text.empty()) text.resize(text.size() - 2);
  return text;
}

// A pair skipped inside a unit: the countable reason, and the detail for the log.
struct PairSkip {
  std::string reason, detail;
};

class SkipCounter {
 public:
  void Add(const std::string& unit, const PairSkip& skip) {
    Log(unit, skip, "pair");
    Count(skip.reason);
  }
  // The two halves of Add, for skips logged per one thing (an image) and counted per another (the
  // crops it takes with it).
  static void Log(const std::string& unit, const PairSkip& skip, const char* item) {
    SPDLOG_WARN("{}: {} skipped: {} ({})", unit, item, skip.reason, skip.detail);
  }
  void Count(const std::string& reason, int n = 1) {
    std::lock_guard<std::mutex> lock(mutex_);
    counts_[reason] += n;
  }
  std::map<std::string, int> counts() const { return counts_; }

 private:
  std::mutex mutex_;
  std::map<std::string, int> counts_;
};

std::string CountsText(const std::map<std::string, int>& counts) {
  std::string text;
  for (const auto& [reason, count] : counts)
    text += (text.empty() ? "" : ", ") + reason + " x" + std::to_string(count);
  return text;
}

bool IsPinhole(const ImageRecord& image) {
  return (image.camera_model == "PINHOLE" && image.params.size() == 4) ||
         (image.camera_model == "SIMPLE_PINHOLE" && image.params.size() == 3);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// xvc-crops

std::string CropsStageOptions::Check() const {
  std::ostringstream problem;
  if (source != "auto" && source != "geometry" && source != "matching" && source != "tracks" &&
      source != "tracks+matching")
    problem << "source must be auto, geometry, tracks, matching or tracks+matching (got '" << source
            << "'); ";
  if (!(holdout_share >= 0 && holdout_share < 1)) problem << "holdout_share must be in [0, 1); ";
  for (const std::string& p : {crop.Check(), depth.Check(), matching.Check()})
    if (!p.empty()) problem << p << "; ";
  if (ground_truth_stride < 1) problem << "ground_truth_stride must be >= 1; ";
  return Joined(problem);
}

nlohmann::json CropsStageOptions::ToJson() const {
  return {
      {"source", source},
      {"holdout_share", holdout_share},
      {"crop",
       {{"crop_size_px", crop.crop_size_px},
        {"crop_shares", crop.crop_shares},
        {"grid_stride_share", crop.grid_stride_share},
        {"loss_scale_share", crop.loss_scale_share},
        {"inlier_threshold_share", crop.inlier_threshold_share},
        {"min_support", crop.min_support},
        {"min_inlier_share", crop.min_inlier_share},
        {"max_scale_change", crop.max_scale_change},
        {"max_shift_share", crop.max_shift_share},
        {"min_pair_correspondences", crop.min_pair_correspondences},
        {"min_verified_correspondences", crop.min_verified_correspondences},
        {"max_crops_per_pair", crop.max_crops_per_pair},
        {"max_fit_correspondences", crop.max_fit_correspondences}}},
      {"depth", {{"stride_px", depth.stride_px}, {"relative_tolerance", depth.relative_tolerance}}},
      {"matching",
       {{"grid_cols", matching.grid_cols},
        {"grid_rows", matching.grid_rows},
        {"max_keypoints_per_cell", matching.max_keypoints_per_cell},
        {"ratio", matching.ratio},
        {"ransac_threshold_px", matching.ransac_threshold_px},
        {"densify", matching.densify},
        {"guided_ratio", matching.guided_ratio},
        {"guided_epipolar_px", matching.guided_epipolar_px},
        {"local_neighbours", matching.local_neighbours},
        {"local_radius_share", matching.local_radius_share},
        {"guided_radius_share", matching.guided_radius_share},
        {"guided_max_descriptor_distance", matching.guided_max_descriptor_distance},
        {"max_image_side_px", matching.max_image_side_px}}},
      {"ground_truth", ground_truth},
      {"ground_truth_stride", ground_truth_stride}};
}

std::string ResolveCropSource(const std::string& requested, const std::string& dataset_kind,
                              bool has_mesh, bool has_tracks) {
  if (requested != "auto") return requested;
  if (dataset_kind == "arkitscenes" && has_mesh) return "geometry";
  if (has_tracks) return "tracks+matching";
  return "matching";
}

PairCropOutcome CutPairCrops(const CropsStageOptions& options, const std::string& source,
                             const std::string& dataset_root, const ImageRecord& image1,
                             const ImageRecord& image2,
                             const std::vector<Observation>* observations1,
                             const std::vector<Observation>* observations2,
                             const EmbreeScene* mesh) {
  using Clock = std::chrono::steady_clock;
  auto seconds_since = [](Clock::time_point start) {
    return std::chrono::duration<double>(Clock::now() - start).count();
  };
  PairCropOutcome outcome;
  CropPairRecord& record = outcome.record;
  record.source = source;
  auto skip = [&](const std::string& reason, const std::string& detail) {
    record.status = "skipped";
    record.reason = reason;
    outcome.detail = detail;
    return outcome;
  };
  const bool use_matching = source == "matching" || source == "tracks+matching";
  const bool use_tracks = source == "tracks" || source == "tracks+matching";
  const bool have_tracks =
      observations1 && observations2 && !observations1->empty() && !observations2->empty();
  if (source == "tracks" && !have_tracks)
    return skip("no SfM observations",
                "the model has no observations of " + image1.path + " or " + image2.path);
  try {
    // The images: decoded for matching (raw pixels: EXIF orientation is ignored, as COLMAP and
    // naver/croco's extractor do); for the other sources a structural check is enough.
    auto start = Clock::now();
    cv::Mat grey1, grey2;
    for (const ImageRecord* image : {&image1, &image2}) {
      const std::string path = (fs::path(dataset_root) / image->path).string();
      int width = 0, height = 0;
      if (use_matching) {
        cv::Mat& grey = image == &image1 ? grey1 : grey2;
        RequireRegularFile(path);
        grey = cv::imread(path, cv::IMREAD_GRAYSCALE | cv::IMREAD_IGNORE_ORIENTATION);
        if (grey.empty()) throw DataError(path, "", "cannot decode the image");
        width = grey.cols;
        height = grey.rows;
      } else {
        const ImageHeader header = CheckImage(path);
        width = header.width;
        height = header.height;
      }
      if (width != image->width || height != image->height) {
        return skip("image size disagrees with the catalogue",
                    path + " is " + std::to_string(width) + "x" + std::to_string(height) +
                        ", the catalogue says " + std::to_string(image->width) + "x" +
                        std::to_string(image->height));
      }
    }
    outcome.decode_s = seconds_since(start);

    start = Clock::now();
    const bool depth_available = mesh && IsPinhole(image1) && IsPinhole(image2);
    if (source == "geometry" && !depth_available)
      throw std::runtime_error("source 'geometry' needs a scene mesh and pinhole cameras");
    cv::Mat depth1, depth2;
    if (depth_available && (source == "geometry" || options.ground_truth)) {
      depth1 = RenderDepthMap(*mesh, image1.Pinhole(), image1.cam_from_world);
      depth2 = RenderDepthMap(*mesh, image2.Pinhole(), image2.cam_from_world);
    }
    SharedTracks shared;
    if (have_tracks)
      shared = ShareTracks(*observations1, *observations2, use_tracks ? options.holdout_share : 0);
    record.shared_tracks = shared.num_shared();
    std::vector<Correspondence> correspondences;
    if (source == "geometry") {
      correspondences =
          DepthCorrespondences(depth1, image1.Pinhole(), image1.cam_from_world, depth2,
                               image2.Pinhole(), image2.cam_from_world, options.depth);
    }
    if (use_tracks) correspondences = shared.fit;
    if (use_matching) {
      const std::vector<Correspondence> matches =
          MatchImages(grey1, grey2, options.matching, nullptr, use_tracks ? &shared.fit : nullptr);
      correspondences.insert(correspondences.end(), matches.begin(), matches.end());
    }
    outcome.match_s = seconds_since(start);

    start = Clock::now();
    const PairCrops crops = GenerateCrops(correspondences, image1.width, image1.height,
                                          image2.width, image2.height, options.crop);
    outcome.fit_s = seconds_since(start);
    record.rotation_deg = crops.rotation_deg;
    record.rotation_estimate_deg = crops.rotation_estimate_deg;
    record.num_correspondences = crops.num_correspondences;
    record.num_verified = crops.num_verified;
    outcome.detail = std::to_string(crops.num_correspondences) + " correspondences (" +
                     std::to_string(crops.num_verified) + " verified, " +
                     std::to_string(record.shared_tracks) + " shared SfM tracks); " +
                     crops.CandidateCounts();
    if (!crops.skip_reason.empty()) return skip(crops.skip_reason, outcome.detail);

    start = Clock::now();
    // Scoring set: the held-out tracks when tracks were fitted, otherwise every observation.
    std::vector<Observation> evaluation1;
    if (have_tracks) {
      for (const Observation& o : *observations1)
        if (!use_tracks || IsHeldOutTrack(o.point_id, options.holdout_share))
          evaluation1.push_back(o);
    }
    std::vector<Correspondence> evaluation_matches = shared.held_out;
    if (!use_tracks)
      evaluation_matches.insert(evaluation_matches.end(), shared.fit.begin(), shared.fit.end());
    record.status = "ok";
    for (const CropPair& c : crops.crops) {
      CropRecord crop;
      crop.rect1 = c.rect1;
      crop.rect2 = c.rect2;
      crop.rotation_deg = c.rotation_deg;
      crop.angle_deg = c.angle_deg;
      crop.quality = c.quality;
      crop.support = c.support;
      if (options.ground_truth && !depth1.empty()) {
        crop.true_share =
            TrueCropShare(depth1, image1.Pinhole(), image1.cam_from_world, depth2, image2.Pinhole(),
                          image2.cam_from_world, c.rect1, c.rect2, options.ground_truth_stride,
                          options.depth.relative_tolerance);
      }
      if (have_tracks) {
        const CropTrackScore score =
            ScoreCropWithTracks(evaluation1, evaluation_matches, c.rect1, c.rect2);
        crop.track_precision = score.precision();
        crop.track_covisible = score.covisible_share();
        crop.track_count = score.covisible;
      }
      outcome.crops.push_back(crop);
    }
    outcome.score_s = seconds_since(start);
  } catch (const DataError& error) {
    return skip("unreadable image", error.what());
  }
  return outcome;
}

namespace {

// What every pair of a scene shares for crop generation: the resolved source, the SfM
// observations, the mesh and the images.
struct PreparedScene {
  std::string source;
  SceneTracks tracks;
  std::unique_ptr<EmbreeScene> mesh;
  std::unordered_map<int64_t, ImageRecord> images;

  const std::vector<Observation>* ObservationsOf(int64_t image_id) const {
    const auto it = tracks.observations.find(image_id);
    return it == tracks.observations.end() ? nullptr : &it->second;
  }
  PairCropOutcome Cut(const CropsStageOptions& options, const std::string& dataset_root,
                      const PairRecord& pair) const {
    PairCropOutcome outcome = CutPairCrops(
        options, source, dataset_root, images.at(pair.image1_id), images.at(pair.image2_id),
        ObservationsOf(pair.image1_id), ObservationsOf(pair.image2_id), mesh.get());
    outcome.record.pair_id = pair.pair_id;
    for (CropRecord& crop : outcome.crops) crop.pair_id = pair.pair_id;
    return outcome;
  }
};

// Reads what the scene's pairs need (nothing heavy when there are no pairs) and checks that the
// requested source can run on it.
PreparedScene PrepareScene(Catalogue* catalogue, const DatasetRecord& dataset,
                           const SceneRecord& scene, const CropsStageOptions& options,
                           bool has_pairs) {
  PreparedScene prepared;
  const bool has_mesh = dataset.kind == "arkitscenes" && !scene.geometry_path.empty();
  const std::vector<ImageRecord> image_list = catalogue->Images(scene.scene_id);
  for (const ImageRecord& image : image_list) prepared.images[image.image_id] = image;
  // Tracks are read whatever the source: when they are not fitted they still score the crops.
  if (has_pairs) prepared.tracks = LoadSceneTracks(dataset, scene, image_list);
  prepared.source = ResolveCropSource(options.source, dataset.kind, has_mesh,
                                      !prepared.tracks.observations.empty());
  if (prepared.source == "geometry" && !has_mesh) {
    throw std::runtime_error("source 'geometry' needs a scene mesh, and dataset kind '" +
                             dataset.kind + "' has none here; use source 'matching'");
  }
  if ((prepared.source == "tracks" || prepared.source == "tracks+matching") && has_pairs &&
      prepared.tracks.observations.empty()) {
    throw std::runtime_error("source '" + prepared.source + "' needs SfM observations, and the " +
                             dataset.kind + " model at " + scene.geometry_path +
                             " has none; use source 'matching'");
  }
  if (!prepared.tracks.observations.empty())
    SPDLOG_INFO("{}: {} SfM observations of {} points ({}), {} images without any", scene.Unit(),
                prepared.tracks.num_observations, prepared.tracks.num_points,
                prepared.tracks.positions, prepared.tracks.images_without_observations);
  if (has_pairs && (prepared.source == "geometry" || (options.ground_truth && has_mesh))) {
    prepared.mesh = std::make_unique<EmbreeScene>(
        ReadPly((fs::path(dataset.root) / scene.geometry_path).string()));
  }
  return prepared;
}

}  // namespace

StageSummary RunCrops(const CropsStageOptions& options, const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;
  const std::vector<SceneRecord> scenes = catalogue.Scenes(common.dataset);
  std::unordered_map<int64_t, SceneRecord> scene_of;
  for (const SceneRecord& s : scenes) scene_of[s.scene_id] = s;

  StageContext context{"crops", "select", options.ToJson(), common, {}};
  context.input_fingerprint = [&](const WorkUnit& unit) {
    const SceneRecord& scene = scene_of.at(unit.scene_id);
    if (scene.geometry_path.empty()) return std::string();
    const fs::path geometry = fs::path(datasets.at(unit.dataset).root) / scene.geometry_path;
    std::vector<std::string> files;
    if (fs::is_directory(geometry)) {
      // A COLMAP model folder or a kapture root: the files the tracks come from.
      for (const char* name : {"cameras.bin", "images.bin", "points3D.bin", "cameras.txt",
                               "images.txt", "points3D.txt", "reconstruction/observations.txt",
                               "reconstruction/points3d.txt", "sensors/trajectories.txt"})
        if (fs::exists(geometry / name)) files.push_back((geometry / name).string());
    } else {
      files.push_back(geometry.string());
    }
    return files.empty() ? std::string() : FilesFingerprint(files);
  };
  int not_eligible = 0;
  const std::vector<WorkUnit> units = SelectUnits(context, scenes, &not_eligible);
  SkipCounter skips;
  std::atomic<int> units_without_crops{0};
  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const SceneRecord& scene = scene_of.at(unit.scene_id);
        const DatasetRecord& dataset = datasets.at(unit.dataset);
        std::vector<PairRecord> pairs;
        for (const PairRecord& p : catalogue.Pairs(unit.scene_id))
          if (p.selected) pairs.push_back(p);
        const PreparedScene prepared =
            PrepareScene(&catalogue, dataset, scene, options, !pairs.empty());
        const std::string& source = prepared.source;

        std::vector<PairCropOutcome> results(pairs.size());
        Progress progress("crops " + unit.name + " pairs", static_cast<int64_t>(pairs.size()),
                          common.progress);
        tbb::parallel_for(size_t{0}, pairs.size(), [&](size_t k) {
          progress.Tick();
          results[k] = prepared.Cut(options, dataset.root, pairs[k]);
          if (results[k].record.status != "ok")
            skips.Add(unit.name, {results[k].record.reason, results[k].detail});
        });
        progress.Finish();

        std::vector<CropPairRecord> records;
        std::vector<CropRecord> crops;
        std::map<std::string, int> unit_skips;
        int pairs_ok = 0;
        for (PairCropOutcome& r : results) {
          records.push_back(r.record);
          if (r.record.status == "ok")
            ++pairs_ok;
          else
            ++unit_skips[r.record.reason];
          crops.insert(crops.end(), r.crops.begin(), r.crops.end());
        }
        std::string text = std::to_string(crops.size()) + " crops from " +
                           std::to_string(pairs_ok) + " of " + std::to_string(pairs.size()) +
                           " selected pairs (" + source + ")";
        if (!pairs.empty()) {
          char yield[64];
          std::snprintf(yield, sizeof(yield), ", %.2f crop pairs per selected pair",
                        static_cast<double>(crops.size()) / pairs.size());
          text += yield;
        }
        if (!unit_skips.empty()) text += "; skipped: " + CountsText(unit_skips);
        if (!pairs.empty() && crops.empty()) {
          ++units_without_crops;
          SPDLOG_WARN("{}: {} selected pairs but no crop was cut ({})", unit.name, pairs.size(),
                      CountsText(unit_skips));
        }
        return [records = std::move(records), crops = std::move(crops), text,
                scene_id = unit.scene_id](Catalogue& c) {
          c.ReplaceCrops(scene_id, records, crops);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  summary.item_label = "pairs";
  summary.item_skips = skips.counts();
  if (units_without_crops > 0)
    summary.warnings.push_back(std::to_string(units_without_crops.load()) +
                               " scene(s) with selected pairs yielded no crop");
  return summary;
}

SceneCropEvaluation EvaluateSceneCrops(Catalogue* catalogue, const SceneRecord& scene,
                                       const CropsStageOptions& options, double min_score) {
  const auto wall_start = std::chrono::steady_clock::now();
  DatasetRecord dataset;
  for (const DatasetRecord& d : catalogue->Datasets())
    if (d.name == scene.dataset) dataset = d;
  std::vector<PairRecord> pairs;
  for (const PairRecord& p : catalogue->Pairs(scene.scene_id))
    if (p.score >= min_score) pairs.push_back(p);
  const PreparedScene prepared = PrepareScene(catalogue, dataset, scene, options, !pairs.empty());
  SceneCropEvaluation evaluation;
  evaluation.source = prepared.source;
  evaluation.outcomes.resize(pairs.size());
  tbb::parallel_for(size_t{0}, pairs.size(), [&](size_t k) {
    evaluation.outcomes[k] = prepared.Cut(options, dataset.root, pairs[k]);
  });
  for (const PairCropOutcome& outcome : evaluation.outcomes) {
    ++evaluation.pairs;
    evaluation.decode_s += outcome.decode_s;
    evaluation.match_s += outcome.match_s;
    evaluation.fit_s += outcome.fit_s;
    evaluation.score_s += outcome.score_s;
    if (outcome.record.status != "ok") {
      ++evaluation.skips[outcome.record.reason];
      continue;
    }
    ++evaluation.pairs_with_crops;
    evaluation.crops += static_cast<int>(outcome.crops.size());
    for (const CropRecord& crop : outcome.crops) {
      if (crop.track_precision) evaluation.precisions.push_back(*crop.track_precision);
      if (crop.track_covisible) evaluation.covisible.push_back(*crop.track_covisible);
      if (crop.true_share) evaluation.true_shares.push_back(*crop.true_share);
    }
  }
  evaluation.wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  return evaluation;
}

// ---------------------------------------------------------------------------------------------
// xvc-extract

std::string ExtractOptions::Check() const {
  std::ostringstream problem;
  if (out.empty()) problem << "out (the output folder) is required; ";
  if (size < 16 || size > 4096) problem << "size must be in [16, 4096]; ";
  if (jpeg_quality < 1 || jpeg_quality > 100) problem << "jpeg_quality must be in [1, 100]; ";
  return Joined(problem);
}

nlohmann::json ExtractOptions::ToJson() const {
  return {{"out", fs::absolute(out).lexically_normal().string()},
          {"size", size},
          {"jpeg_quality", jpeg_quality},
          {"reduced_decode", reduced_decode}};
}

namespace {

// The listing parts of every catalogue that extracted into `out`, one file per catalogue, so that
// shards and separate catalogues sharing an output folder each contribute their crops and
// listing.txt is their union.
fs::path ListingPartsDir(const fs::path& out) { return out / ".xvc-listings"; }
fs::path ListingPart(const fs::path& out, const std::string& catalogue_path) {
  const std::string key =
      HashHex(fs::weakly_canonical(fs::absolute(catalogue_path)).lexically_normal().string());
  return ListingPartsDir(out) / ("catalogue-" + key + ".txt");
}

// Holds an exclusive flock on <out>/.xvc-listings/lock while listing parts are rewritten.
class ListingLock {
 public:
  explicit ListingLock(const fs::path& out) {
    fs::create_directories(ListingPartsDir(out));
    const std::string path = (ListingPartsDir(out) / "lock").string();
    fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) throw DataError(path, "", std::string("cannot open: ") + std::strerror(errno));
    while (::flock(fd_, LOCK_EX) != 0) {
      if (errno != EINTR) {
        const int error = errno;
        ::close(fd_);
        throw DataError(path, "", std::string("cannot lock: ") + std::strerror(error));
      }
    }
  }
  ~ListingLock() {
    ::flock(fd_, LOCK_UN);
    ::close(fd_);
  }
  ListingLock(const ListingLock&) = delete;
  ListingLock& operator=(const ListingLock&) = delete;

 private:
  int fd_ = -1;
};

// The extracted crops under `out` (both files recorded), sorted by stem: (stem relative to out,
// path1, path2).
struct ExtractedCrop {
  std::string stem, path1, path2;
};
std::vector<ExtractedCrop> ExtractedUnder(Catalogue* catalogue, const std::string& out,
                                          const std::string& dataset) {
  const std::string prefix = (fs::path(out) / "").string();
  Statement s = catalogue->db().Prepare(
      "SELECT xvc_resolve(c.path1), xvc_resolve(c.path2) FROM crops c JOIN pairs p USING "
      "(pair_id) JOIN scenes s ON "
      "s.scene_id = p.scene_id JOIN datasets d ON d.dataset_id = s.dataset_id WHERE c.path1 IS "
      "NOT NULL AND c.path2 IS NOT NULL AND (?1 = '' OR d.name = ?1)");
  s.Bind(1, dataset);
  std::vector<ExtractedCrop> result;
  while (s.Step()) {
    ExtractedCrop crop{"", s.ColumnText(0), s.ColumnText(1)};
    if (crop.path1.rfind(prefix, 0) != 0 || crop.path1.size() < prefix.size() + 6) continue;
    crop.stem = crop.path1.substr(prefix.size(), crop.path1.size() - prefix.size() - 6);
    result.push_back(std::move(crop));
  }
  std::sort(result.begin(), result.end(),
            [](const ExtractedCrop& a, const ExtractedCrop& b) { return a.stem < b.stem; });
  result.erase(
      std::unique(result.begin(), result.end(),
                  [](const ExtractedCrop& a, const ExtractedCrop& b) { return a.stem == b.stem; }),
      result.end());
  return result;
}

// Removes the temporaries an interrupted run of xvc left under `out`: "<file>.tmp.<pid>" where
// <file> is a file xvc records (or a listing file) and no process <pid> runs. Nothing else.
void RemoveOwnTemporaries(Catalogue* catalogue, const fs::path& out) {
  static const std::regex pattern(R"((.*)\.tmp\.([0-9]+)$)");
  for (const auto& entry : fs::recursive_directory_iterator(out)) {
    if (!entry.is_regular_file()) continue;
    const std::string path = entry.path().string();
    std::smatch match;
    if (!std::regex_match(path, match, pattern)) continue;
    const fs::path base = match[1].str();
    const bool ours = catalogue->IsWrittenFile(base.string()) || base == out / "listing.txt" ||
                      base.parent_path() == ListingPartsDir(out);
    if (!ours) continue;
    const long pid = std::strtol(match[2].str().c_str(), nullptr, 10);
    if (pid > 0 && pid != ::getpid() && ::kill(static_cast<pid_t>(pid), 0) == 0) continue;
    SPDLOG_INFO("removing the temporary {} left by an interrupted run", path);
    fs::remove(entry.path());
  }
}

}  // namespace

StageSummary RunExtract(const ExtractOptions& options, const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
  const fs::path out = fs::absolute(options.out).lexically_normal();
  fs::create_directories(out);
  RemoveOwnTemporaries(&catalogue, out);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;

  StageContext context{"extract", "crops", options.ToJson(), common, {}};
  int not_eligible = 0;
  const std::vector<WorkUnit> units =
      SelectUnits(context, catalogue.Scenes(common.dataset), &not_eligible);
  SkipCounter skips;
  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const DatasetRecord& dataset = datasets.at(unit.dataset);
        std::vector<CropRecord> crops = catalogue.Crops(unit.scene_id);
        std::unordered_map<int64_t, ImageRecord> images;
        for (ImageRecord& image : catalogue.Images(unit.scene_id))
          images[image.image_id] = std::move(image);
        std::unordered_map<int64_t, PairRecord> pair_of;
        for (const PairRecord& p : catalogue.Pairs(unit.scene_id)) pair_of[p.pair_id] = p;
        std::unordered_map<int64_t, bool> reversed;
        for (const CropPairRecord& p : catalogue.CropPairs(unit.scene_id))
          reversed[p.pair_id] = p.reversed;
        // The pair's two images in extraction order.
        auto images_of = [&](const PairRecord& pair) {
          const bool swap = reversed.count(pair.pair_id) && reversed.at(pair.pair_id);
          return std::make_pair(&images.at(swap ? pair.image2_id : pair.image1_id),
                                &images.at(swap ? pair.image1_id : pair.image2_id));
        };

        // Crops by source image: each image of the scene is decoded once for every crop half cut
        // from it (at reduced size when all of them shrink by 2x or more), whichever pairs they
        // belong to. Every file this unit may write is recorded before it is written.
        struct Half {
          size_t crop;  // index into crops
          int side;     // 0: crop 1 (image 1), 1: crop 2 (image 2, turned)
        };
        std::unordered_map<int64_t, std::vector<Half>> halves_of;
        std::vector<int64_t> order;                                   // images in first-use order
        std::unordered_map<int64_t, size_t> slot_of_image;            // index into order
        std::vector<std::array<size_t, 2>> image_slot(crops.size());  // per crop and side
        std::vector<std::string> stems(crops.size()), planned;
        for (size_t k = 0; k < crops.size(); ++k) {
          crops[k].path1.clear();
          crops[k].path2.clear();
          const auto pair = pair_of.find(crops[k].pair_id);
          if (pair == pair_of.end() || !pair->second.selected) continue;
          const auto [image1, image2] = images_of(pair->second);
          stems[k] = CropFileStem(unit.dataset, unit.scene, image1->path, image2->path,
                                  crops[k].rect1, crops[k].rect2, crops[k].rotation_deg);
          planned.push_back((out / stems[k]).string() + "_1.jpg");
          planned.push_back((out / stems[k]).string() + "_2.jpg");
          for (const auto& [side, image] : {std::pair{0, image1}, std::pair{1, image2}}) {
            auto [it, added] = slot_of_image.try_emplace(image->image_id, order.size());
            if (added) order.push_back(image->image_id);
            halves_of[image->image_id].push_back({k, side});
            image_slot[k][side] = it->second;
          }
        }
        {
          Transaction transaction(&catalogue.db());
          catalogue.RecordWrittenFiles(unit.dataset, unit.scene, planned);
          transaction.Commit();
        }
        // Per crop and side: kWritten once its file is, kImageFailed or kOutside when it cannot be.
        // Each slot, like each image's failure, is set only by the one task of its image.
        enum : uint8_t { kPending, kWritten, kImageFailed, kOutside };
        std::vector<std::array<uint8_t, 2>> state(crops.size(), {kPending, kPending});
        std::vector<std::string> image_failure(order.size());  // the reason, counted per crop
        Progress progress("extract " + unit.name + " images", static_cast<int64_t>(order.size()),
                          common.progress);
        tbb::parallel_for(
            tbb::blocked_range<size_t>(0, order.size(), 1),
            [&](const tbb::blocked_range<size_t>& r) {
              for (size_t g = r.begin(); g != r.end(); ++g) {
                progress.Tick();
                const ImageRecord& image = images.at(order[g]);
                const std::vector<Half>& halves = halves_of.at(order[g]);
                auto fail_all = [&](const std::string& reason, const std::string& detail) {
                  SkipCounter::Log(unit.name, {reason, detail}, "image");
                  image_failure[g] = reason;
                  for (const Half& h : halves) state[h.crop][h.side] = kImageFailed;
                };
                const std::string path = (fs::path(dataset.root) / image.path).string();
                std::vector<CropRect> rects;
                for (const Half& h : halves)
                  rects.push_back(h.side == 0 ? crops[h.crop].rect1 : crops[h.crop].rect2);
                DecodedSource source;
                try {
                  source = DecodeForCrops(
                      path, options.reduced_decode ? ReducedDecodeScale(rects, options.size) : 1);
                } catch (const DataError& e) {
                  fail_all("unreadable image", e.what());
                  continue;
                }
                if (source.pixels.empty()) {
                  fail_all("unreadable image", path + ": cannot decode the image");
                  continue;
                }
                if (image.width > 0 &&
                    (source.full_width != image.width || source.full_height != image.height)) {
                  fail_all("image size disagrees with the catalogue",
                           path + " is " + std::to_string(source.full_width) + "x" +
                               std::to_string(source.full_height) + ", the catalogue says " +
                               std::to_string(image.width) + "x" + std::to_string(image.height));
                  continue;
                }
                for (size_t i = 0; i < halves.size(); ++i) {
                  const Half& h = halves[i];
                  const CropRecord& crop = crops[h.crop];
                  if (!rects[i].InsideImage(source.full_width, source.full_height)) {
                    state[h.crop][h.side] = kOutside;
                    continue;
                  }
                  const std::string file =
                      (out / stems[h.crop]).string() + (h.side == 0 ? "_1.jpg" : "_2.jpg");
                  WriteJpegAtomically(
                      file,
                      PrepareCrop(source, rects[i], h.side == 0 ? 0 : crop.rotation_deg,
                                  options.size),
                      options.jpeg_quality);
                  state[h.crop][h.side] = kWritten;
                }
              }
            });
        // A crop is extracted when both its files are; a lone half (the other image failed) goes.
        int written = 0;
        for (size_t k = 0; k < crops.size(); ++k) {
          if (stems[k].empty()) continue;
          const std::string stem = (out / stems[k]).string();
          if (state[k][0] == kWritten && state[k][1] == kWritten) {
            crops[k].path1 = stem + "_1.jpg";
            crops[k].path2 = stem + "_2.jpg";
            ++written;
            continue;
          }
          const int failed_side = state[k][0] == kImageFailed   ? 0
                                  : state[k][1] == kImageFailed ? 1
                                                                : -1;
          if (failed_side >= 0)
            skips.Count(image_failure[image_slot[k][failed_side]]);
          else
            skips.Add(unit.name,
                      {"crop outside the image", "crop " + std::to_string(crops[k].crop_id)});
          for (int side : {0, 1})
            if (state[k][side] == kWritten) fs::remove(stem + (side == 0 ? "_1.jpg" : "_2.jpg"));
        }
        progress.Finish();
        // Files this unit wrote earlier under `out` that no crop of it names any more (the crops
        // were redone, a pair was deselected, an image became unreadable).
        std::set<std::string> current;
        for (const CropRecord& crop : crops) {
          if (!crop.path1.empty()) current.insert(crop.path1);
          if (!crop.path2.empty()) current.insert(crop.path2);
        }
        std::vector<std::string> stale;
        for (const std::string& path :
             catalogue.WrittenFiles((out / "").string(), unit.dataset, unit.scene))
          if (!current.count(path)) stale.push_back(path);
        // Recorded files that are not there (planned for crops that could not be cut) are only
        // forgotten; the message counts what is removed.
        const auto on_disk = std::count_if(
            stale.begin(), stale.end(), [](const std::string& path) { return fs::exists(path); });
        const std::string text = std::to_string(written) + " crop pairs written of " +
                                 std::to_string(crops.size()) + " crops" +
                                 (on_disk == 0 ? std::string()
                                               : ", " + std::to_string(on_disk) +
                                                     " stale files of earlier runs removed");
        return [crops = std::move(crops), stale = std::move(stale), text](Catalogue& c) {
          c.SetCropPaths(crops);
          for (const std::string& path : stale) fs::remove(path);
          c.ForgetWrittenFiles(stale);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  summary.item_label = "crops";
  summary.item_skips = skips.counts();
  const int lines = WriteListing(&catalogue, out.string(), common.dataset);
  SPDLOG_INFO("{}: {} crop pairs listed", (out / "listing.txt").string(), lines);
  return summary;
}

int WriteListing(Catalogue* catalogue, const std::string& out_arg, const std::string& dataset) {
  const fs::path out = fs::absolute(out_arg).lexically_normal();
  ListingLock lock(out);
  // This catalogue's part, then the union of every part whose two files are on disk.
  std::string part;
  for (const ExtractedCrop& crop : ExtractedUnder(catalogue, out.string(), dataset))
    part += crop.stem + "\n";
  WriteFileAtomically(ListingPart(out, catalogue->path()).string(), part);
  std::set<std::string> stems;
  for (const auto& entry : fs::directory_iterator(ListingPartsDir(out))) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_regular_file() || name.rfind("catalogue-", 0) != 0 ||
        entry.path().extension() != ".txt")
      continue;
    for (const std::string& stem : ReadLines(entry.path().string())) {
      if (stem.empty() || stems.count(stem)) continue;
      if (fs::is_regular_file(out / (stem + "_1.jpg")) &&
          fs::is_regular_file(out / (stem + "_2.jpg")))
        stems.insert(stem);
    }
  }
  std::string text = "# pair_path\n";
  for (const std::string& stem : stems) text += stem + "\n";
  WriteFileAtomically((out / "listing.txt").string(), text);
  return static_cast<int>(stems.size());
}

ExtractionCheck CheckExtraction(Catalogue* catalogue, const std::string& out_arg, bool prune) {
  const std::string out = fs::absolute(out_arg).lexically_normal().string();
  ExtractionCheck check;
  const std::vector<ExtractedCrop> crops = ExtractedUnder(catalogue, out, "");
  std::set<std::string> known;
  std::set<std::string> stems;
  for (const ExtractedCrop& crop : crops) {
    ++check.crops_extracted;
    stems.insert(crop.stem);
    for (const std::string& path : {crop.path1, crop.path2}) {
      known.insert(path);
      if (!fs::is_regular_file(path)) check.missing.push_back(path);
    }
  }
  // Orphans: files this catalogue records as written under `out` that no crop names. Only these
  // may be pruned; files xvc did not write are reported and left alone.
  std::vector<std::string> forgotten;
  for (const std::string& path : catalogue->WrittenFiles((fs::path(out) / "").string())) {
    if (known.count(path) || !fs::exists(path)) continue;
    check.orphaned.push_back(path);
    if (prune) {
      fs::remove(path);
      forgotten.push_back(path);
    }
  }
  if (!forgotten.empty()) {
    Transaction transaction(&catalogue->db());
    catalogue->ForgetWrittenFiles(forgotten);
    transaction.Commit();
  }
  const fs::path listing = fs::path(out) / "listing.txt";
  if (fs::exists(out)) {
    for (auto it = fs::recursive_directory_iterator(out); it != fs::recursive_directory_iterator();
         ++it) {
      if (it->is_directory() && it->path() == ListingPartsDir(out)) {
        it.disable_recursion_pending();
        continue;
      }
      if (!it->is_regular_file() || it->path() == listing) continue;
      const std::string path = it->path().lexically_normal().string();
      if (!known.count(path) && !catalogue->IsWrittenFile(path)) check.foreign.push_back(path);
    }
  }
  if (!fs::exists(listing)) {
    if (!crops.empty()) check.listing_problems.push_back(listing.string() + " is missing");
  } else {
    std::set<std::string> listed;
    for (const std::string& line : ReadLines(listing.string())) {
      if (line.empty() || line[0] == '#') continue;
      listed.insert(line);
      if (!fs::is_regular_file(fs::path(out) / (line + "_1.jpg")) ||
          !fs::is_regular_file(fs::path(out) / (line + "_2.jpg")))
        check.listing_problems.push_back("listed but not extracted: " + line);
    }
    for (const std::string& stem : stems)
      if (!listed.count(stem))
        check.listing_problems.push_back("extracted but not listed: " + stem);
  }
  std::sort(check.orphaned.begin(), check.orphaned.end());
  std::sort(check.foreign.begin(), check.foreign.end());
  return check;
}

// ---------------------------------------------------------------------------------------------
// xvc-export, xvc-import-crops

int ExportCropsRelease(Catalogue* catalogue, const std::string& dataset, const std::string& path) {
  const std::string name = ExportedDataset(catalogue, dataset).name;
  Statement s = catalogue->db().Prepare(
      "SELECT c.pair_id, i1.path, i2.path, COALESCE(cp.reversed, 0), c.rotation, l1, r1, t1, "
      "b1, l2, r2, t2, b2 FROM crops c JOIN pairs p USING (pair_id) "
      "JOIN images i1 ON i1.image_id = p.image1_id JOIN images i2 ON i2.image_id = p.image2_id "
      "JOIN scenes s ON s.scene_id = p.scene_id JOIN datasets d ON d.dataset_id = s.dataset_id "
      "LEFT JOIN crop_pairs cp ON cp.pair_id = c.pair_id WHERE p.selected = 1 AND d.name = ?1 "
      "ORDER BY s.name, p.pair_id, c.crop_id");
  s.Bind(1, name);
  std::vector<ReleaseCropPair> pairs;
  // One header per run of crops of the same pair and rotation (crops carry their own rotation).
  int64_t last_pair = -1, last_rotation = 0;
  int lines = 0;
  while (s.Step()) {
    if (s.ColumnInt(0) != last_pair || s.ColumnInt(4) != last_rotation) {
      last_pair = s.ColumnInt(0);
      last_rotation = s.ColumnInt(4);
      ReleaseCropPair pair;
      const bool swap = s.ColumnInt(3) != 0;
      pair.image1 = s.ColumnText(swap ? 2 : 1);
      pair.image2 = s.ColumnText(swap ? 1 : 2);
      pair.rotation_deg = static_cast<int>(s.ColumnInt(4));
      pairs.push_back(std::move(pair));
    }
    auto v = [&](int column) { return static_cast<int>(s.ColumnInt(column)); };
    pairs.back().crops.emplace_back(CropRect{v(5), v(7), v(6), v(8)},
                                    CropRect{v(9), v(11), v(10), v(12)});
    ++lines;
  }
  WriteCropsRelease(path, pairs, "dataset " + name);
  return lines;
}

std::string ImportCropsOptions::Check() const {
  std::ostringstream problem;
  if (crops.empty()) problem << "crops (the crops_release.txt) is required; ";
  if (dataset.empty()) problem << "dataset (a name for the imported dataset) is required; ";
  if (root.empty()) problem << "root (the folder image paths are relative to) is required; ";
  if (scene_depth < 0) problem << "scene_depth must be >= 0; ";
  return Joined(problem);
}

ImportSummary ImportCropsRelease(Catalogue* catalogue, const ImportCropsOptions& options) {
  const std::vector<ReleaseCropPair> pairs = ReadCropsRelease(options.crops);
  const std::string root = fs::absolute(options.root).lexically_normal().string();
  if (!fs::is_directory(root)) throw DataError(root, "", "dataset root is not a folder");
  // Scene of a pair: the first scene_depth folders of its first image.
  auto scene_of = [&](const std::string& image) {
    if (options.scene_depth == 0) return std::string("all");
    std::string scene;
    int depth = 0;
    for (const auto& part : fs::path(image).parent_path()) {
      if (depth++ == options.scene_depth) break;
      scene += (scene.empty() ? "" : "/") + part.string();
    }
    return scene.empty() ? std::string("all") : scene;
  };
  std::map<std::string, std::vector<const ReleaseCropPair*>> by_scene;
  for (const ReleaseCropPair& pair : pairs) by_scene[scene_of(pair.image1)].push_back(&pair);

  ImportSummary summary;
  const int64_t dataset_id = catalogue->UpsertDataset(options.dataset, kImportedCropsKind, root);
  const std::string token_input = HashHex(ReadFileToString(options.crops));
  for (const auto& [scene_name, scene_pairs] : by_scene) {
    Transaction transaction(&catalogue->db());
    const int64_t scene_id = catalogue->UpsertScene(dataset_id, scene_name, scene_name, "");
    // Images in order of first appearance, with their size from the file header when present.
    std::vector<ImageRecord> images;
    std::unordered_map<std::string, size_t> index_of;
    int missing = 0;
    auto image_index = [&](const std::string& path) {
      auto [it, inserted] = index_of.emplace(path, images.size());
      if (inserted) {
        ImageRecord image;
        image.path = path;
        image.camera_model = "UNKNOWN";
        image.session = scene_name;
        try {
          const ImageHeader header = CheckImage((fs::path(root) / path).string());
          image.width = header.width;
          image.height = header.height;
        } catch (const DataError& error) {
          ++missing;
          SPDLOG_WARN("{}", error.what());
        }
        images.push_back(image);
      }
      return it->second;
    };
    for (const ReleaseCropPair* pair : scene_pairs) {
      image_index(pair->image1);
      image_index(pair->image2);
    }
    const std::vector<int64_t> ids = catalogue->ReplaceImages(scene_id, images);
    // Pairs (image1_id < image2_id), merging repeated headers of the same two images.
    std::map<std::pair<int64_t, int64_t>, size_t> pair_index;
    std::vector<PairRecord> records;
    std::vector<CropPairRecord> crop_pairs;
    // Each crop keeps its own header's rotation; a header listing the pair in the other order than
    // the first one had gets its rectangles swapped and its rotation inverted, so that rect1 is
    // always on the pair's first image as the stored `reversed` flag says.
    struct ImportedCrop {
      CropRect rect1, rect2;
      int rotation_deg = 0;
    };
    std::vector<std::vector<ImportedCrop>> crops_of;
    for (const ReleaseCropPair* pair : scene_pairs) {
      const int64_t a = ids[index_of.at(pair->image1)], b = ids[index_of.at(pair->image2)];
      if (a == b) {
        SPDLOG_WARN("{}: pair of an image with itself skipped: {}", options.crops, pair->image1);
        continue;
      }
      const auto key = std::minmax(a, b);
      auto [it, inserted] = pair_index.emplace(key, records.size());
      if (inserted) {
        PairRecord record;
        record.scene_id = scene_id;
        record.image1_id = key.first;
        record.image2_id = key.second;
        record.selected = true;
        records.push_back(record);
        CropPairRecord crop_pair;
        crop_pair.status = "ok";
        crop_pair.source = "imported";
        crop_pair.rotation_deg = pair->rotation_deg;
        crop_pair.rotation_estimate_deg = pair->rotation_deg;
        crop_pair.reversed = a > b;
        crop_pairs.push_back(crop_pair);
        crops_of.emplace_back();
      }
      const bool flipped = (a > b) != crop_pairs[it->second].reversed;
      if (flipped) ++summary.headers_flipped;
      for (const auto& [rect1, rect2] : pair->crops) {
        if (flipped)
          crops_of[it->second].push_back({rect2, rect1, InverseQuarterTurn(pair->rotation_deg)});
        else
          crops_of[it->second].push_back({rect1, rect2, pair->rotation_deg});
      }
    }
    catalogue->ReplacePairs(scene_id, records);
    const std::vector<PairRecord> stored = catalogue->Pairs(scene_id);
    std::map<std::pair<int64_t, int64_t>, int64_t> pair_id;
    for (const PairRecord& p : stored) pair_id[{p.image1_id, p.image2_id}] = p.pair_id;
    std::vector<CropRecord> crops;
    for (size_t k = 0; k < records.size(); ++k) {
      crop_pairs[k].pair_id = pair_id.at({records[k].image1_id, records[k].image2_id});
      crop_pairs[k].num_correspondences = 0;
      for (const ImportedCrop& imported : crops_of[k]) {
        CropRecord crop;
        crop.pair_id = crop_pairs[k].pair_id;
        crop.rect1 = imported.rect1;
        crop.rect2 = imported.rect2;
        crop.rotation_deg = imported.rotation_deg;
        crop.quality = 1.0;
        crops.push_back(crop);
      }
    }
    catalogue->ReplaceCrops(scene_id, crop_pairs, crops);
    nlohmann::json info = {{"imported_from", fs::absolute(options.crops).string()},
                           {"pairs", records.size()},
                           {"crops", crops.size()},
                           {"images_missing", missing}};
    catalogue->SetSceneInfo(scene_id, JsonText(info));
    catalogue->SetSceneStatus(scene_id, "ok", "", "");
    // Recorded as this unit's crops run, so that xvc-extract's resume logic sees its input.
    StageRunRecord run;
    run.stage = "crops";
    run.unit = options.dataset + "/" + scene_name;
    run.config =
        JsonText(nlohmann::json({{"imported_from", fs::absolute(options.crops).string()}}));
    run.config_hash = HashHex(run.config + token_input);
    run.started = run.finished = NowIso8601();
    run.status = "done";
    run.message = "imported " + std::to_string(crops.size()) + " crops of " +
                  std::to_string(records.size()) + " pairs";
    run.run_token = NewRunToken();
    catalogue->RecordStageRun(run);
    transaction.Commit();
    ++summary.scenes;
    summary.pairs += static_cast<int>(records.size());
    summary.crops += static_cast<int>(crops.size());
    summary.images += static_cast<int>(images.size());
    summary.images_missing += missing;
  }
  return summary;
}

}  // namespace xvc
