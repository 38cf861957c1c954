#include "stages/mining/crops_stage.h"

#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <optional>
#include <sstream>
#include <unordered_map>

#include "cropping/extract.h"
#include "geometry/epipolar.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "geometry/mesh.h"
#include "stages/catalogue/json_text.h"
#include "stages/framework/stage_messages.h"
#include "stages/mining/scene_tracks.h"

namespace xvc {
namespace fs = std::filesystem;

namespace {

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
  for (const std::string& p :
       {crop.Check(), depth.Check(), matching.Check(), track_veto.Check(), content.Check()})
    if (!p.empty()) problem << p << "; ";
  if (ground_truth_stride < 1) problem << "ground_truth_stride must be >= 1; ";
  return JoinedProblems(problem);
}

nlohmann::json CropsStageOptions::ToJson() const {
  nlohmann::json json = {
      {"source", source},
      {"holdout_share", holdout_share},
      {"crop",
       {{"crop_size_px", crop.crop_size_px},
        {"crop_shares", crop.crop_shares},
        {"smallest_crop_px", crop.smallest_crop_px},
        {"size_preference", crop.size_preference},
        {"packing", crop.packing},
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
        {"max_fit_correspondences", crop.max_fit_correspondences},
        {"max_second_placement_share", crop.max_second_placement_share}}},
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
        {"twin_ratio", matching.twin_ratio},
        {"twin_neighbours", matching.twin_neighbours},
        {"max_image_side_px", matching.max_image_side_px},
        {"affine_max_tilt", matching.affine_max_tilt},
        {"quasi_dense_stride_px", matching.quasi_dense_stride_px},
        {"quasi_dense_half_window_px", matching.quasi_dense_half_window_px},
        {"quasi_dense_min_std", matching.quasi_dense_min_std},
        {"quasi_dense_min_zncc", matching.quasi_dense_min_zncc},
        {"quasi_dense_min_margin", matching.quasi_dense_min_margin}}},
      {"ground_truth", ground_truth},
      {"ground_truth_stride", ground_truth_stride},
      {"track_veto",
       {{"enabled", track_veto.enabled},
        {"min_observations", track_veto.min_observations},
        {"min_covisible_share", track_veto.min_covisible_share},
        {"min_covisible", track_veto.min_covisible},
        {"min_inside_share", track_veto.min_inside_share},
        {"projected", track_veto.projected},
        {"min_projected_inside_share", track_veto.min_projected_inside_share}}},
      {"content",
       {{"enabled", content.enabled},
        {"measure_side_px", content.measure_side_px},
        {"grid", content.grid},
        {"flat_std", content.flat_std},
        {"max_flat_share", content.max_flat_share},
        {"max_coherence", content.max_coherence}}}};
  // DeepMatching's settings only where it runs (so that catalogues cut without it keep theirs).
  if (matching.deep_matching)
    json["matching"]["deep"] = {{"max_side_px", matching.deep.max_side_px},
                                {"levels", matching.deep.levels},
                                {"rectification", matching.deep.rectification},
                                {"flat_share", matching.deep.flat_share},
                                {"reciprocal_cells", matching.deep.reciprocal_cells},
                                {"min_score", matching.deep.min_score},
                                {"epipolar_share", matching.deep_epipolar_share}};
  // The alignment and the model's epipolar geometry only where used (catalogues cut without them
  // keep theirs).
  if (matching.deep_matching && (matching.deep_align || matching.deep_model_epipolar)) {
    json["matching"]["deep"]["align"] = matching.deep_align;
    json["matching"]["deep"]["align_min_rotation_deg"] = matching.deep_align_min_rotation_deg;
    json["matching"]["deep"]["align_min_scale_change"] = matching.deep_align_min_scale_change;
    json["matching"]["deep"]["model_epipolar"] = matching.deep_model_epipolar;
  }
  return json;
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
                             const std::vector<Observation>* observations2, const EmbreeScene* mesh,
                             const std::unordered_map<int64_t, Eigen::Vector3d>* points_world) {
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
        // As extraction decodes it: bounds checked on the header first, and a file whose data
        // end early is an error (not pixels filled with grey).
        ReadImageHeader(path);
        DecodedImage decoded;
        try {
          decoded = DecodeImageGrey(ReadFileToString(path));
        } catch (const std::bad_alloc&) {
          throw DataError(path, "", "not enough memory to decode the image");
        }
        if (decoded.grey.empty())
          throw DataError(path, "", "cannot decode the image: " + decoded.error);
        grey = std::move(decoded.grey);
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
      // The SfM model's own epipolar geometry where the poses come from one (tracks).
      std::optional<Eigen::Matrix3d> model_fundamental;
      if (use_tracks && have_tracks && options.matching.deep_matching &&
          options.matching.deep_model_epipolar)
        model_fundamental =
            FundamentalFromPoses(image1.Intrinsics().PinholePart(), image1.cam_from_world,
                                 image2.Intrinsics().PinholePart(), image2.cam_from_world);
      // No epipolar geometry where the poses are not finite or the camera centres coincide (a zero
      // matrix): the SIFT matches' matrix then stays.
      if (model_fundamental && (!model_fundamental->allFinite() || model_fundamental->isZero(0)))
        model_fundamental.reset();
      const std::vector<Correspondence> matches =
          MatchImages(grey1, grey2, options.matching, nullptr, use_tracks ? &shared.fit : nullptr,
                      model_fundamental ? &*model_fundamental : nullptr);
      correspondences.insert(correspondences.end(), matches.begin(), matches.end());
    }
    outcome.match_s = seconds_since(start);

    start = Clock::now();
    // The vetoes: the fit tracks of image 1 (observations of points not held out) against each
    // crop, and crop 1's content where image 1 is decoded.
    std::vector<Observation> fit1;
    if (use_tracks && have_tracks) {
      for (const Observation& o : *observations1)
        if (!IsHeldOutTrack(o.point_id, options.holdout_share)) fit1.push_back(o);
    }
    // Their 3D points projected into image 2 (the model's geometry, co-visible or not).
    const bool projected_veto =
        points_world && options.track_veto.enabled && options.track_veto.projected;
    const std::vector<Correspondence> fit_projected =
        !fit1.empty() && projected_veto ? ProjectIntoImage(fit1, *points_world, image2)
                                        : std::vector<Correspondence>();
    auto diagnose = [&](const CropPair& c) {
      CropDiagnostics d;
      if (!grey1.empty()) d.content = MeasureContent(grey1, c.rect1, options.content);
      if (!fit1.empty()) d.fit_tracks = ScoreCropWithTracks(fit1, shared.fit, c.rect1, c.rect2);
      if (projected_veto && !fit1.empty())
        d.fit_projected = ScoreCropWithTracks(fit1, fit_projected, c.rect1, c.rect2);
      return d;
    };
    const CropVeto veto = [&](const CropPair& c) -> std::string {
      const CropDiagnostics d = diagnose(c);
      if (!fit1.empty()) {
        if (std::string reason = TrackVeto(d.fit_tracks, options.track_veto,
                                           projected_veto ? &d.fit_projected : nullptr);
            !reason.empty())
          return reason;
      }
      return d.content ? ContentVeto(*d.content, options.content) : std::string();
    };
    const PairCrops crops = GenerateCrops(correspondences, image1.width, image1.height,
                                          image2.width, image2.height, options.crop, veto);
    outcome.vetoed = crops.vetoed;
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
    // The same observations with their points projected into image 2 (co-visible or not).
    const std::vector<Correspondence> projected_matches =
        have_tracks && points_world ? ProjectIntoImage(evaluation1, *points_world, image2)
                                    : std::vector<Correspondence>();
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
        if (points_world) {
          const CropTrackScore projected =
              ScoreCropWithTracks(evaluation1, projected_matches, c.rect1, c.rect2);
          crop.projected_precision = projected.precision();
          crop.projected_count = projected.covisible;
        }
      }
      outcome.crops.push_back(crop);
      outcome.diagnostics.push_back(diagnose(c));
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
        ObservationsOf(pair.image1_id), ObservationsOf(pair.image2_id), mesh.get(),
        tracks.points_world.empty() ? nullptr : &tracks.points_world);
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
          spdlog::debug("{}: pair {}: {}", unit.name, pairs[k].pair_id, results[k].detail);
          if (results[k].record.status != "ok")
            skips.Add(unit.name, {results[k].record.reason, results[k].detail});
        });
        progress.Finish();

        std::vector<CropPairRecord> records;
        std::vector<CropRecord> crops;
        std::map<std::string, int> unit_skips, unit_vetoed;
        int pairs_ok = 0;
        for (PairCropOutcome& r : results) {
          for (const auto& [reason, count] : r.vetoed) unit_vetoed[reason] += count;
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
        if (!unit_vetoed.empty()) text += "; crops vetoed: " + CountsText(unit_vetoed);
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
      if (crop.projected_precision) evaluation.projected.push_back(*crop.projected_precision);
      if (crop.track_covisible) evaluation.covisible.push_back(*crop.track_covisible);
      if (crop.true_share) evaluation.true_shares.push_back(*crop.true_share);
    }
  }
  evaluation.wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  return evaluation;
}

}  // namespace xvc
