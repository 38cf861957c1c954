// Crop generation on real photographs: every candidate pair of each scene scoring at least
// --min-score (selected or not) cut with the crop stage's own per-pair code, on one thread (the
// cost per core) or on all (--threads 0), with the time split into decoding, matching (SIFT,
// verification, densification, tracks) and fitting, and the crops scored on held-out SfM tracks.
//
//   build/bench/bench_crops_real --catalogue <catalogue after xvc-overlap> [--min-score 0.05]
//       [--source auto] [--max-side 1600] [--threads 1]
#include <tbb/global_control.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <map>

#include "stages/catalogue/catalogue.h"
#include "stages/mining/crops_stage.h"

using namespace xvc;

namespace {
double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}
double ShareBelow(const std::vector<double>& v, double limit) {
  if (v.empty()) return 0;
  return static_cast<double>(
             std::count_if(v.begin(), v.end(), [&](double x) { return x < limit; })) /
         v.size();
}
}  // namespace

int main(int argc, char** argv) {
  std::string catalogue_path;
  double min_score = 0.05;
  int threads = 1;
  CropsStageOptions options;
  CLI::App app("Crop generation on real photos: yield, precision on held-out tracks, cost split");
  app.add_option("--catalogue", catalogue_path, "A catalogue after xvc-overlap")->required();
  app.add_option("--min-score", min_score, "Cut every candidate pair scoring at least this")
      ->capture_default_str();
  app.add_option("--source", options.source, "Correspondence source (as xvc-crops)")
      ->capture_default_str();
  app.add_option("--max-side", options.matching.max_image_side_px,
                 "Match images at most this large (longer side, pixels)")
      ->capture_default_str();
  app.add_option("--min-support", options.crop.min_support)->capture_default_str();
  app.add_option("--min-inlier-share", options.crop.min_inlier_share)->capture_default_str();
  app.add_option("--crop-shares", options.crop.crop_shares)->delimiter(',')->capture_default_str();
  app.add_option("--smallest-crop-px", options.crop.smallest_crop_px)->capture_default_str();
  app.add_option("--prefer", options.crop.size_preference,
                 "smallest-unscaled or larger (as xvc-crops)")
      ->check(CLI::IsMember({"smallest-unscaled", "larger"}))
      ->capture_default_str();
  app.add_option("--packing", options.crop.packing,
                 "fewest-conflicts or consistency (as xvc-crops)")
      ->check(CLI::IsMember({"fewest-conflicts", "consistency"}))
      ->capture_default_str();
  app.add_option("--match-affine-tilt", options.matching.affine_max_tilt,
                 "Affine simulations, 0 = plain SIFT (as xvc-crops)")
      ->capture_default_str();
  app.add_option("--quasi-dense-stride-px", options.matching.quasi_dense_stride_px,
                 "Quasi-dense propagation, 0 = off (as xvc-crops)")
      ->capture_default_str();
  app.add_option("--keypoints-per-cell", options.matching.max_keypoints_per_cell)
      ->capture_default_str();
  app.add_option("--match-ratio", options.matching.ratio)->capture_default_str();
  app.add_option("--guided-radius-share", options.matching.guided_radius_share)
      ->capture_default_str();
  app.add_option("--twin-ratio", options.matching.twin_ratio,
                 "Repeated patterns: twins weigh a match down (0 = off; as xvc-crops)")
      ->capture_default_str();
  app.add_option("--holdout-share", options.holdout_share)->capture_default_str();
  app.add_option("--max-second-placement-share", options.crop.max_second_placement_share)
      ->capture_default_str();
  app.add_option("--threads", threads, "Worker threads (0 = all cores)")->capture_default_str();
  bool verbose = false, no_veto = false;
  std::string csv_path;
  app.add_flag("--deep-matching", options.matching.deep_matching, "DeepMatching (as xvc-crops)");
  app.add_option("--deep-max-side-px", options.matching.deep.max_side_px)->capture_default_str();
  app.add_flag("--deep-align", options.matching.deep_align,
               "DeepMatching alignment (as xvc-crops)");
  app.add_flag("--deep-model-epipolar", options.matching.deep_model_epipolar,
               "DeepMatching checked against the model's epipolar geometry (as xvc-crops)");
  app.add_option("--max-coherence", options.content.max_coherence,
                 "Content veto: orientation coherence above which a crop is dropped (1 = off; as "
                 "xvc-crops)")
      ->capture_default_str();
  app.add_flag("--verbose", verbose, "One line per pair");
  app.add_flag("--no-veto", no_veto, "Keep crops the SfM-track and content vetoes would drop");
  app.add_option("--csv", csv_path,
                 "Write one row per kept crop (its scores and what the vetoes measured)");
  CLI11_PARSE(app, argc, argv);
  if (no_veto) {
    options.track_veto.enabled = false;
    options.content.enabled = false;
  }
  FILE* csv = csv_path.empty() ? nullptr : std::fopen(csv_path.c_str(), "w");
  if (csv)
    std::fprintf(csv,
                 "scene,pair_id,selected,score,side1,quality,support,precision,track_count,"
                 "covisible,flat_share,coherence,fit_in_crop1,fit_covisible,fit_inside_crop2,"
                 "left1,top1,left2,top2,side2,projected_precision,projected_count\n");
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                  threads);
  Catalogue catalogue(catalogue_path);
  for (const SceneRecord& scene : catalogue.Scenes()) {
    const SceneCropEvaluation e = EvaluateSceneCrops(&catalogue, scene, options, min_score);
    std::map<int64_t, PairRecord> pair_of;
    for (const PairRecord& p : catalogue.Pairs(scene.scene_id)) pair_of[p.pair_id] = p;
    const double cpu = e.decode_s + e.match_s + e.fit_s + e.score_s;
    std::printf(
        "%s/%s (%s): %d pairs, %d with crops, %d crops (%.2f per pair); precision median %.3f, "
        "%.1f %% below 0.5 (%zu scored); co-visible median %.3f\n",
        scene.dataset.c_str(), scene.name.c_str(), e.source.c_str(), e.pairs, e.pairs_with_crops,
        e.crops, e.pairs ? static_cast<double>(e.crops) / e.pairs : 0.0, Median(e.precisions),
        e.precisions.empty() ? 0.0
                             : 100.0 *
                                   std::count_if(e.precisions.begin(), e.precisions.end(),
                                                 [](double p) { return p < 0.5; }) /
                                   e.precisions.size(),
        e.precisions.size(), Median(e.covisible));
    if (!e.projected.empty())
      std::printf("  projected judge: median %.3f, %.1f %% below 0.5 (%zu scored)\n",
                  Median(e.projected), 100 * ShareBelow(e.projected, 0.5), e.projected.size());
    std::printf(
        "  wall %.2f s on %d thread(s): %.2f crop pairs/s, %.2f pairs/s; per core: %.2f crop "
        "pairs/s; time: decode %.0f %%, match %.0f %%, fit %.0f %%, score %.0f %% (%.2f s of "
        "work)\n",
        e.wall_s, threads, e.crops / e.wall_s, e.pairs / e.wall_s, cpu > 0 ? e.crops / cpu : 0.0,
        100 * e.decode_s / cpu, 100 * e.match_s / cpu, 100 * e.fit_s / cpu, 100 * e.score_s / cpu,
        cpu);
    for (const auto& [reason, count] : e.skips)
      std::printf("  skipped x%d: %s\n", count, reason.c_str());
    // What users get: the selected pairs alone (the score pushes them to wide baselines).
    int selected = 0, selected_crops = 0;
    std::vector<double> selected_precisions, selected_projected;
    std::map<std::string, int> vetoed;
    for (const PairCropOutcome& o : e.outcomes) {
      for (const auto& [reason, count] : o.vetoed) vetoed[reason] += count;
      const PairRecord& pair = pair_of.at(o.record.pair_id);
      if (pair.selected) {
        ++selected;
        selected_crops += static_cast<int>(o.crops.size());
        for (const CropRecord& crop : o.crops) {
          if (crop.track_precision) selected_precisions.push_back(*crop.track_precision);
          if (crop.projected_precision) selected_projected.push_back(*crop.projected_precision);
        }
      }
      for (size_t k = 0; csv && k < o.crops.size(); ++k) {
        const CropRecord& c = o.crops[k];
        const CropDiagnostics& d = o.diagnostics[k];
        std::fprintf(
            csv, "%s,%lld,%d,%.4f,%d,%.3f,%d,%s,%d,%s,%s,%s,%d,%d,%d,%d,%d,%d,%d,%d,%s,%d\n",
            scene.Unit().c_str(), static_cast<long long>(o.record.pair_id), pair.selected ? 1 : 0,
            pair.score, c.rect1.width(), c.quality, c.support,
            c.track_precision ? std::to_string(*c.track_precision).c_str() : "", c.track_count,
            c.track_covisible ? std::to_string(*c.track_covisible).c_str() : "",
            d.content ? std::to_string(d.content->flat_share).c_str() : "",
            d.content ? std::to_string(d.content->coherence).c_str() : "", d.fit_tracks.in_crop1,
            d.fit_tracks.covisible, d.fit_tracks.inside_crop2, c.rect1.left, c.rect1.top,
            c.rect2.left, c.rect2.top, c.rect2.width(),
            c.projected_precision ? std::to_string(*c.projected_precision).c_str() : "",
            c.projected_count);
      }
    }
    std::printf(
        "  selected pairs: %d, %d crops (%.2f per pair); precision median %.3f, min %.3f (%zu "
        "scored)\n",
        selected, selected_crops, selected ? static_cast<double>(selected_crops) / selected : 0.0,
        Median(selected_precisions),
        selected_precisions.empty()
            ? 0.0
            : *std::min_element(selected_precisions.begin(), selected_precisions.end()),
        selected_precisions.size());
    if (!selected_projected.empty())
      std::printf(
          "  selected pairs, projected judge: median %.3f, min %.3f, %.1f %% below 0.5 (%zu "
          "scored)\n",
          Median(selected_projected),
          *std::min_element(selected_projected.begin(), selected_projected.end()),
          100 * ShareBelow(selected_projected, 0.5), selected_projected.size());
    for (const auto& [reason, count] : vetoed)
      std::printf("  crops vetoed x%d: %s\n", count, reason.c_str());
    if (verbose)
      for (const PairCropOutcome& o : e.outcomes)
        std::printf("  pair %lld: %s %s: %zu crops; %s\n", static_cast<long long>(o.record.pair_id),
                    o.record.status.c_str(), o.record.reason.c_str(), o.crops.size(),
                    o.detail.c_str());
  }
  if (csv) std::fclose(csv);
  return 0;
}
