// Crop pairs from real photographs, judged on the SfM observations the fit did not see.
//
// The Sacre-Coeur fixture (ten real photos by different people, cameras and zoom, with its COLMAP
// model, tests/fixtures/real-photos) and maupertuis (four photos, as a COLMAP model and as
// kapture) go through the workflows as a user runs them; then every candidate pair scoring at
// least 0.05, selected or not, is cut in-process (EvaluateSceneCrops) and its crops scored on the
// held-out tracks: precision = share of crop 1's co-visible observations whose image-2 observation
// lies in crop 2. The figures print, so a regression shows its size. The bundled Middlebury and
// ETH3D stereo pairs, real photos with a dense ground truth, judge the crop correspondence pixel by
// pixel.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "cropping/content.h"
#include "cropping/correspondence.h"
#include "cropping/extract.h"
#include "cropping/tracks.h"
#include "stages/catalogue/catalogue.h"
#include "stages/mining/crops_stage.h"
#include "stages/mining/scene_tracks.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"
#include "training/benchmarks/formats.h"
#include "training/benchmarks/layouts.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

test::CommandResult RunWorkflow(const std::string& work, const std::string& name,
                                const std::string& extra = "") {
  return test::RunCommand("XVC_WORK='" + work + "' '" + test::BinDir() + "/xvc-run' '" +
                          test::SourceDir() + "/workflows/" + name + ".yaml' " + extra + " 2>&1");
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

double Min(const std::vector<double>& v) {
  return v.empty() ? 0 : *std::min_element(v.begin(), v.end());
}

double ShareBelow(const std::vector<double>& v, double limit) {
  if (v.empty()) return 0;
  return static_cast<double>(
             std::count_if(v.begin(), v.end(), [&](double x) { return x < limit; })) /
         v.size();
}

// The acceptance figures over every candidate pair scoring >= 0.05, printed and checked.
void CheckEvaluation(const std::string& label, const SceneCropEvaluation& e,
                     double min_crops_per_pair) {
  const double per_pair = e.pairs ? static_cast<double>(e.crops) / e.pairs : 0;
  std::printf(
      "[figures] %s: source %s, %d pairs with score >= 0.05, %d with crops, %d crops (%.2f per "
      "pair), %zu scored crops: median precision %.3f, below 0.5 %.1f %%, median co-visible %.3f; "
      "projected judge (%zu crops): median %.3f, below 0.5 %.1f %%; decode %.2f s, match %.2f s, "
      "fit %.2f s, wall %.2f s\n",
      label.c_str(), e.source.c_str(), e.pairs, e.pairs_with_crops, e.crops, per_pair,
      e.precisions.size(), Median(e.precisions), 100 * ShareBelow(e.precisions, 0.5),
      Median(e.covisible), e.projected.size(), Median(e.projected),
      100 * ShareBelow(e.projected, 0.5), e.decode_s, e.match_s, e.fit_s, e.wall_s);
  for (const auto& [reason, count] : e.skips)
    std::printf("  skipped x%d: %s\n", count, reason.c_str());
  ASSERT_GT(e.pairs, 0) << label;
  EXPECT_GE(per_pair, min_crops_per_pair) << label;
  ASSERT_FALSE(e.precisions.empty()) << label;
  EXPECT_GE(Median(e.precisions), 0.85) << label;
  EXPECT_LE(ShareBelow(e.precisions, 0.5), 0.05) << label;
}

SceneRecord OnlyScene(Catalogue* catalogue, const std::string& dataset) {
  const std::vector<SceneRecord> scenes = catalogue->Scenes(dataset);
  EXPECT_EQ(scenes.size(), 1u) << dataset;
  return scenes.empty() ? SceneRecord{} : scenes[0];
}

// Every selected pair that shares at least 30 tracks has crops, every pair a record, and the
// extracted crops are listed.
void CheckSelectedPairsYieldCrops(Catalogue* catalogue, const SceneRecord& scene) {
  std::map<int64_t, PairRecord> selected;
  for (const PairRecord& p : catalogue->Pairs(scene.scene_id))
    if (p.selected) selected[p.pair_id] = p;
  ASSERT_FALSE(selected.empty()) << scene.name;
  int with_crops = 0;
  for (const CropPairRecord& cp : catalogue->CropPairs(scene.scene_id)) {
    ASSERT_TRUE(selected.count(cp.pair_id));
    std::printf(
        "[figures] %s selected pair %lld: IoU %.2f, angle %.1f, %d shared tracks, %d "
        "verified of %d correspondences: %s %s\n",
        scene.name.c_str(), static_cast<long long>(cp.pair_id), selected[cp.pair_id].iou,
        selected[cp.pair_id].angle_deg, cp.shared_tracks, cp.num_verified, cp.num_correspondences,
        cp.status.c_str(), cp.reason.c_str());
    if (cp.shared_tracks >= 30) {
      EXPECT_EQ(cp.status, "ok") << cp.reason;
    }
    with_crops += cp.status == "ok";
  }
  EXPECT_EQ(catalogue->CropPairs(scene.scene_id).size(), selected.size());
  EXPECT_GE(with_crops, 1);
  for (const CropRecord& c : catalogue->Crops(scene.scene_id)) {
    EXPECT_TRUE(fs::exists(c.path1)) << c.path1;
    EXPECT_TRUE(c.track_precision.has_value() || c.track_count == 0);
  }
}

TEST(RealPhotos, SacreCoeurYieldsPreciseCropsOnEveryCandidatePair) {
  test::TempDir dir;
  const test::CommandResult run = RunWorkflow(dir.path().string(), "fixtures-sacre-coeur");
  ASSERT_EQ(run.exit_code, 0) << run.output;
  const std::string work = dir.path().string() + "/fixtures-sacre-coeur";
  Catalogue catalogue(work + "/catalogue.sqlite");
  const SceneRecord scene = OnlyScene(&catalogue, "sacre-coeur");
  CheckSelectedPairsYieldCrops(&catalogue, scene);
  // The listing names every extracted crop pair (naver/croco's PairsDataset reads it).
  std::ifstream listing(work + "/crops/listing.txt");
  int lines = 0;
  for (std::string line; std::getline(listing, line);) lines += !line.empty() && line[0] != '#';
  EXPECT_EQ(lines, static_cast<int>(catalogue.Crops(scene.scene_id).size()));
  EXPECT_GT(lines, 0);

  // What users get: the selected pairs' crops. None may be wrong on the held-out tracks (no crop
  // is better than a wrong one).
  std::map<int64_t, PairRecord> selected_pairs;
  for (const PairRecord& p : catalogue.Pairs(scene.scene_id))
    if (p.selected) selected_pairs[p.pair_id] = p;
  int selected_crops = 0;
  for (const CropRecord& c : catalogue.Crops(scene.scene_id)) {
    ASSERT_TRUE(selected_pairs.count(c.pair_id));
    ++selected_crops;
    std::printf(
        "[figures] sacre-coeur selected pair %lld crop %dx%d: held-out precision %s on %d, "
        "projected %s on %d\n",
        static_cast<long long>(c.pair_id), c.rect1.width(), c.rect1.height(),
        c.track_precision ? std::to_string(*c.track_precision).c_str() : "none", c.track_count,
        c.projected_precision ? std::to_string(*c.projected_precision).c_str() : "none",
        c.projected_count);
    if (c.track_precision) {
      EXPECT_GE(*c.track_precision, 0.5) << "pair " << c.pair_id;
    }
    // The model's geometry judges the same held-out points, co-visible or not: more of them, and
    // no kept crop is wrong by it either.
    ASSERT_TRUE(c.projected_precision.has_value());
    EXPECT_GE(c.projected_count, c.track_count);
    EXPECT_GE(*c.projected_precision, 0.5) << "pair " << c.pair_id;
  }
  // The two-dome crop: with neither the vetoes nor the twin weights, the best-scoring selected
  // pair keeps a crop whose image-1 region holds SfM observations none of which image 2 observes
  // (it pairs one dome with another). With the twin weights alone it is no longer kept (more
  // candidates fall short of the weighted support); the SfM veto drops it too (and other crops for
  // the same reason); the shipped crop stage has both and keeps other crops.
  const auto best = std::max_element(
      selected_pairs.begin(), selected_pairs.end(),
      [](const auto& a, const auto& b) { return a.second.score < b.second.score; });
  ASSERT_NE(best, selected_pairs.end());
  CropsStageOptions options;
  CropsStageOptions unguarded = options;
  unguarded.track_veto.enabled = false;
  unguarded.content.enabled = false;
  unguarded.matching.twin_ratio = 0;
  CropsStageOptions twins_only = unguarded;
  twins_only.matching.twin_ratio = options.matching.twin_ratio;
  CropsStageOptions veto_only = options;
  veto_only.matching.twin_ratio = 0;
  for (const CropsStageOptions* o : {&unguarded, &twins_only, &veto_only, &options}) {
    const char* label = o == &unguarded    ? "neither vetoes nor twin weights"
                        : o == &twins_only ? "twin weights only"
                        : o == &veto_only  ? "vetoes only"
                                           : "shipped (both)";
    SCOPED_TRACE(label);
    const SceneCropEvaluation top =
        EvaluateSceneCrops(&catalogue, scene, *o, best->second.score * (1 - 1e-9));
    const auto outcome =
        std::find_if(top.outcomes.begin(), top.outcomes.end(),
                     [&](const PairCropOutcome& r) { return r.record.pair_id == best->first; });
    ASSERT_NE(outcome, top.outcomes.end());
    int unseen = 0;
    for (const CropDiagnostics& d : outcome->diagnostics)
      unseen += d.fit_tracks.in_crop1 >= 10 && d.fit_tracks.covisible == 0;
    std::printf(
        "[figures] sacre-coeur pair %lld, %s: %zu crops kept, %d of them unseen by image 2 "
        "(the two-dome crop); %s\n",
        static_cast<long long>(best->first), label, outcome->crops.size(), unseen,
        outcome->detail.c_str());
    if (o == &unguarded) {
      EXPECT_GE(unseen, 1) << "the two-dome crop is no longer cut without the guards";
    } else {
      EXPECT_EQ(unseen, 0);
    }
    if (o == &veto_only || o == &options) {
      EXPECT_GE(outcome->vetoed.count("tracks not seen in image 2"), 1u);
    }
    if (o == &options) {
      EXPECT_GE(outcome->crops.size(), 1u);
    }
  }

  // With DeepMatching (xvc-crops --deep-matching), and with it aligned and checked against the
  // model's epipolar geometry (--deep-align --deep-model-epipolar), the selected pairs' crops stay
  // right by both judges.
  for (const bool aligned : {false, true}) {
    CropsStageOptions deep = options;
    deep.matching.deep_matching = true;
    deep.matching.deep_align = aligned;
    deep.matching.deep_model_epipolar = aligned;
    double lowest = 1;
    for (const auto& [id, p] : selected_pairs) lowest = std::min(lowest, p.score);
    const SceneCropEvaluation evaluation =
        EvaluateSceneCrops(&catalogue, scene, deep, lowest * (1 - 1e-9));
    int kept = 0, pairs = 0;
    for (const PairCropOutcome& outcome : evaluation.outcomes) {
      if (!selected_pairs.count(outcome.record.pair_id)) continue;
      ++pairs;
      for (const CropRecord& c : outcome.crops) {
        ++kept;
        if (c.track_precision) {
          EXPECT_GE(*c.track_precision, 0.5) << "pair " << c.pair_id;
        }
        ASSERT_TRUE(c.projected_precision.has_value());
        EXPECT_GE(*c.projected_precision, 0.5) << "pair " << c.pair_id;
      }
    }
    std::printf("[figures] sacre-coeur with DeepMatching%s: %d selected pairs, %d crops kept\n",
                aligned ? " aligned, model's epipolar geometry" : "", pairs, kept);
    EXPECT_EQ(pairs, static_cast<int>(selected_pairs.size()));
    EXPECT_GE(kept, aligned ? 4 : 1);
  }

  const SceneCropEvaluation all = EvaluateSceneCrops(&catalogue, scene, options, 0.05);
  EXPECT_EQ(all.source, "tracks+matching");
  // 3.03 per pair before the vetoes; the 3 % they remove are crops of something image 2 does not
  // show and mostly-sky crops (2.97); the twin weights take 3 more, the one under 0.5 among them
  // (2.87).
  CheckEvaluation("sacre-coeur", all, 2.8);

  // The shipped workflow's track gate (--min-shared-tracks 30): every selected pair shares at
  // least 30 tracks and yields crops. The paper's rule (no gate) selects a pair the ball model
  // overrates (about a dozen shared tracks), which yields none; the gate's crops are at least as
  // many.
  int gated_selected = 0;
  for (const CropPairRecord& cp : catalogue.CropPairs(scene.scene_id)) {
    ++gated_selected;
    EXPECT_GE(cp.shared_tracks, 30);
    EXPECT_EQ(cp.status, "ok") << cp.reason;
  }
  EXPECT_GE(gated_selected, 2);
  for (const auto& [stage, args] : std::vector<std::pair<std::string, std::vector<std::string>>>{
           {"select", {"--min-score", "0.1", "--min-shared-tracks", "0"}}, {"crops", {}}}) {
    std::vector<std::string> full = args;
    full.insert(full.begin(), {"--catalogue", work + "/catalogue.sqlite"});
    const test::CommandResult r = test::RunStage(stage, full);
    ASSERT_EQ(r.exit_code, 0) << r.output;
  }
  Catalogue ungated(work + "/catalogue.sqlite");
  int thin = 0, thin_with_crops = 0;
  for (const CropPairRecord& cp : ungated.CropPairs(scene.scene_id)) {
    if (cp.shared_tracks >= 30) continue;
    ++thin;
    thin_with_crops += cp.status == "ok";
  }
  const size_t ungated_crops = ungated.Crops(scene.scene_id).size();
  std::printf(
      "[figures] sacre-coeur selection: with the track gate %d pairs, %d crops; paper's rule %zu "
      "crops, %d selected pairs under 30 shared tracks (%d with crops)\n",
      gated_selected, selected_crops, ungated_crops, thin, thin_with_crops);
  EXPECT_GE(thin, 1);
  EXPECT_GE(static_cast<size_t>(selected_crops), ungated_crops);

  // The pre-training ablation's control: as many pairs as the greedy rule, drawn at random among
  // the candidates; the same draw on a rerun with the same seed.
  auto selected_set = [&]() {
    Catalogue c(work + "/catalogue.sqlite");
    std::set<int64_t> ids;
    for (const PairRecord& p : c.Pairs(scene.scene_id))
      if (p.selected) ids.insert(p.pair_id);
    return ids;
  };
  const std::set<int64_t> greedy = selected_set();
  std::set<int64_t> drawn;
  for (int run = 0; run < 2; ++run) {
    const test::CommandResult r =
        test::RunStage("select", {"--catalogue", work + "/catalogue.sqlite", "--min-score", "0.1",
                                  "--strategy", "random", "--random-seed", "7", "--force"});
    ASSERT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find("drawn at random, as many as the greedy rule"), std::string::npos)
        << r.output;
    if (run == 0) drawn = selected_set();
    EXPECT_EQ(selected_set(), drawn);
  }
  EXPECT_EQ(drawn.size(), greedy.size());
  EXPECT_NE(drawn, greedy);
}

// Densified matches must be about as right as the verified ones, judged on the SfM tracks.
// Large frames of real photo texture with exact ground truth (bench/photo-rooms.yaml as shipped):
// two rooms tiled with distinct tiles of the 17 bundled real photos, rendered at 1920x1440, their
// selected pairs cut from SIFT matches alone and scored on the mesh. The figures asked of web
// photos at MegaDepth's sizes: at least 8 crop pairs per selected pair, median true share >= 0.9,
// at most 2 % below 0.5. (2026-12-24: 13.3 per pair, median 0.945, 0.9 % below 0.5.)
TEST(RealPhotos, PhotoTexturedRoomsAtLargeSize) {
  test::TempDir dir;
  const test::CommandResult run = test::RunCommand(
      "XVC_WORK='" + dir.path().string() + "' XVC_SOURCE_DIR='" + test::SourceDir() + "' '" +
      test::BinDir() + "/xvc-run' '" + test::SourceDir() + "/bench/photo-rooms.yaml' 2>&1");
  ASSERT_EQ(run.exit_code, 0) << run.output;
  Catalogue catalogue(dir.path().string() + "/photo-rooms/catalogue.sqlite");
  const std::vector<SceneRecord> scenes = catalogue.Scenes("photo-rooms");
  ASSERT_EQ(scenes.size(), 2u);
  int selected = 0, crops = 0;
  std::vector<double> shares;
  for (const SceneRecord& scene : scenes) {
    std::set<int64_t> selected_ids;
    for (const PairRecord& p : catalogue.Pairs(scene.scene_id))
      if (p.selected) selected_ids.insert(p.pair_id);
    selected += static_cast<int>(selected_ids.size());
    for (const CropRecord& c : catalogue.Crops(scene.scene_id)) {
      ASSERT_TRUE(selected_ids.count(c.pair_id));
      ASSERT_TRUE(c.true_share.has_value()) << "the rooms have a mesh: every crop has its truth";
      EXPECT_GE(c.rect1.width(), 256);
      ++crops;
      shares.push_back(*c.true_share);
    }
  }
  ASSERT_GT(selected, 10);
  const double per_pair = static_cast<double>(crops) / selected;
  std::printf(
      "[figures] photo-textured rooms 1920x1440, matching: %d selected pairs, %d crop pairs (%.2f "
      "per selected pair), true share median %.3f, below 0.5 %.2f %%\n",
      selected, crops, per_pair, Median(shares), 100 * ShareBelow(shares, 0.5));
  EXPECT_GE(per_pair, 8.0);
  EXPECT_GE(Median(shares), 0.9);
  EXPECT_LE(ShareBelow(shares, 0.5), 0.02);
}

// The true share of a crop pair on a rectified stereo pair with dense ground truth: of crop 1's
// pixels with a known disparity (every 2nd in each direction), the share whose match (x - d, y)
// is non-occluded and lies inside crop 2 (as TrueCropShare counts occluded pixels unmatched).
double StereoTrueCropShare(const benchmarks::GroundTruth& truth, const CropRect& rect1,
                           const CropRect& rect2) {
  int known = 0, inside = 0;
  for (int y = rect1.top; y < rect1.bottom; y += 2) {
    for (int x = rect1.left; x < rect1.right; x += 2) {
      const float d = truth.values.at<float>(y, x);
      if (!std::isfinite(d)) continue;
      ++known;
      const Eigen::Vector2f pixel2(x + 0.5f - d, y + 0.5f);
      inside += truth.nonoccluded.at<uchar>(y, x) && rect2.Contains(pixel2);
    }
  }
  return known ? static_cast<double>(inside) / known : -1;
}

// The best share any crop 2 of the same size could reach (shifted over image 2 in whole pixels):
// parallax inside crop 1 bounds what one square can hold, so this is the share to compare with.
double BestStereoCropShare(const benchmarks::GroundTruth& truth, const CropRect& rect1,
                           const CropRect& rect2, int width2, int height2) {
  double best = 0;
  for (int dy = -8; dy <= 8; dy += 2) {
    for (int left = 0; left + rect2.width() <= width2; ++left) {
      CropRect moved{left, rect1.top + dy, left + rect2.width(), rect1.top + dy + rect2.height()};
      if (!moved.InsideImage(width2, height2)) continue;
      best = std::max(best, StereoTrueCropShare(truth, rect1, moved));
    }
  }
  return best;
}

// Real photographs with a dense truth: the seven bundled Middlebury v3 (quarter size) and ETH3D
// (low resolution) rectified pairs, cut as the crops stage cuts a web-photo pair (SIFT matching,
// densification, twin weights, the crop fit with its ambiguity test and the content veto, every
// option at its default) and every crop pair scored on the benchmark's disparity. The pairs are
// near-parallel views (the score would not select them); what they test is the crop
// correspondence on real image content. Parallax inside crop 1 bounds the share one square crop 2
// can hold, so each share is also compared with the best placement of a crop 2 of its size.
// (2026-12-24: 7 pairs, 38 crop pairs, median share 0.941, none below 0.5; of the best placement's
// median 0.998, min 0.948.)
TEST(RealPhotos, MatchedCropsAgreeWithStereoGroundTruth) {
  std::vector<benchmarks::BenchmarkPair> pairs = benchmarks::ListBenchmark(
      "middlebury", benchmarks::Task::kStereo, test::FixturesDir() + "/stereo/Middlebury");
  const auto eth3d = benchmarks::ListBenchmark("eth3d", benchmarks::Task::kStereo,
                                               test::FixturesDir() + "/stereo/ETH3D");
  pairs.insert(pairs.end(), eth3d.begin(), eth3d.end());
  ASSERT_EQ(pairs.size(), 7u);
  const ImageMatchingOptions matching;
  const CropOptions crop_options;
  const ContentOptions content;
  std::vector<double> shares, efficiencies;
  int with_crops = 0;
  for (const benchmarks::BenchmarkPair& pair : pairs) {
    SCOPED_TRACE(pair.name);
    cv::Mat grey1, grey2;
    cv::cvtColor(benchmarks::ReadImage(pair.image1), grey1, cv::COLOR_BGR2GRAY);
    cv::cvtColor(benchmarks::ReadImage(pair.image2), grey2, cv::COLOR_BGR2GRAY);
    const benchmarks::GroundTruth truth = benchmarks::LoadGroundTruth(pair, grey1.size());
    ASSERT_FALSE(truth.nonoccluded.empty());
    ImageMatchingStats stats;
    const std::vector<Correspondence> matches = MatchImages(grey1, grey2, matching, &stats);
    const PairCrops result =
        GenerateCrops(matches, grey1.cols, grey1.rows, grey2.cols, grey2.rows, crop_options,
                      [&](const CropPair& c) {
                        return ContentVeto(MeasureContent(grey1, c.rect1, content), content);
                      });
    std::vector<double> pair_shares, pair_efficiencies;
    for (const CropPair& c : result.crops) {
      EXPECT_EQ(c.rotation_deg, 0);
      pair_shares.push_back(StereoTrueCropShare(truth, c.rect1, c.rect2));
      EXPECT_GE(pair_shares.back(), 0.0) << "every crop 1 holds pixels with a known disparity";
      // Placement: the share against the best any crop 2 of that size reaches.
      const double best = BestStereoCropShare(truth, c.rect1, c.rect2, grey2.cols, grey2.rows);
      ASSERT_GT(best, 0.0);
      pair_efficiencies.push_back(pair_shares.back() / best);
    }
    std::printf(
        "[figures] %s %dx%d: %d verified + %d densified matches, %zu crop pairs, true share "
        "median %.3f min %.3f, of the best placement's median %.3f min %.3f; %s\n",
        pair.name.c_str(), grey1.cols, grey1.rows, stats.verified, stats.densified,
        pair_shares.size(), Median(pair_shares), Min(pair_shares), Median(pair_efficiencies),
        Min(pair_efficiencies), result.CandidateCounts().c_str());
    efficiencies.insert(efficiencies.end(), pair_efficiencies.begin(), pair_efficiencies.end());
    with_crops += !pair_shares.empty();
    shares.insert(shares.end(), pair_shares.begin(), pair_shares.end());
  }
  std::printf(
      "[figures] real stereo pairs: %d of %zu pairs with crops, %zu crop pairs (%.2f per "
      "pair), true share median %.3f, below 0.5 %.1f %%; of the best placement's median "
      "%.3f, min %.3f\n",
      with_crops, pairs.size(), shares.size(), static_cast<double>(shares.size()) / pairs.size(),
      Median(shares), 100 * ShareBelow(shares, 0.5), Median(efficiencies), Min(efficiencies));
  EXPECT_EQ(with_crops, 7);
  EXPECT_GE(Median(shares), 0.9);
  EXPECT_LE(ShareBelow(shares, 0.5), 0.02);
  // What a share lacks is parallax inside crop 1, not a misplaced crop 2.
  EXPECT_GE(Median(efficiencies), 0.97);
  EXPECT_GE(Min(efficiencies), 0.9);
}

TEST(RealPhotos, DensifiedMatchesAgreeWithSfmTracks) {
  test::TempDir dir;
  const test::CommandResult run =
      RunWorkflow(dir.path().string(), "fixtures-sacre-coeur", "--until overlap");
  ASSERT_EQ(run.exit_code, 0) << run.output;
  Catalogue catalogue(dir.path().string() + "/fixtures-sacre-coeur/catalogue.sqlite");
  const SceneRecord scene = OnlyScene(&catalogue, "sacre-coeur");
  DatasetRecord dataset = catalogue.Datasets()[0];
  const std::vector<ImageRecord> images = catalogue.Images(scene.scene_id);
  std::map<int64_t, ImageRecord> image_of;
  for (const ImageRecord& image : images) image_of[image.image_id] = image;
  const SceneTracks tracks = LoadSceneTracks(dataset, scene, images);
  MatchAgreement verified, densified, unique, twinned;
  int pairs = 0;
  for (const PairRecord& p : catalogue.Pairs(scene.scene_id)) {
    if (p.score < 0.05) continue;
    const ImageRecord& a = image_of.at(p.image1_id);
    const ImageRecord& b = image_of.at(p.image2_id);
    const cv::Mat grey1 = cv::imread(dataset.root + "/" + a.path, cv::IMREAD_GRAYSCALE);
    const cv::Mat grey2 = cv::imread(dataset.root + "/" + b.path, cv::IMREAD_GRAYSCALE);
    ImageMatchingStats stats;
    const std::vector<Correspondence> matches = MatchImages(grey1, grey2, {}, &stats);
    const SharedTracks shared =
        ShareTracks(tracks.observations.at(a.image_id), tracks.observations.at(b.image_id), 0);
    std::vector<Correspondence> v, d, d_unique, d_twinned;
    for (const Correspondence& c : matches) {
      (c.kind == MatchKind::kDensified ? d : v).push_back(c);
      if (c.kind == MatchKind::kDensified) (c.weight < 1 ? d_twinned : d_unique).push_back(c);
      // Lowe's ratio test leaves a verified match no twin.
      if (c.kind == MatchKind::kVerified) {
        EXPECT_EQ(c.weight, 1.0f);
      }
    }
    // A match is checked where an SfM observation lies within 3 px; right within 1 % of the side.
    const double tolerance = 0.01 * std::max(b.width, b.height);
    const MatchAgreement av = AgreeWithTracks(v, shared.fit, 3.0, tolerance);
    const MatchAgreement ad = AgreeWithTracks(d, shared.fit, 3.0, tolerance);
    verified.checkable += av.checkable;
    verified.correct += av.correct;
    densified.checkable += ad.checkable;
    densified.correct += ad.correct;
    for (auto [group, agreement] :
         {std::pair{&d_unique, &unique}, std::pair{&d_twinned, &twinned}}) {
      const MatchAgreement a = AgreeWithTracks(*group, shared.fit, 3.0, tolerance);
      agreement->checkable += a.checkable;
      agreement->correct += a.correct;
    }
    ++pairs;
  }
  std::printf(
      "[figures] sacre-coeur, %d pairs: verified matches %d checkable, %.3f right; "
      "densified %d checkable, %.3f right (without twins in image 2 %d, %.3f right; with twins, "
      "weighted down, %d, %.3f right)\n",
      pairs, verified.checkable, verified.share(), densified.checkable, densified.share(),
      unique.checkable, unique.share(), twinned.checkable, twinned.share());
  ASSERT_GT(pairs, 10);
  EXPECT_GT(verified.checkable, 100);
  EXPECT_GT(densified.checkable, 20);
  EXPECT_GE(verified.share(), 0.9);
  EXPECT_GE(densified.share(), 0.85);
}

// Inserts an EXIF APP1 segment with the given Orientation right after a JPEG's SOI marker.
void AddExifOrientation(const std::string& path, int orientation) {
  std::ifstream in(path, std::ios::binary);
  std::string jpeg((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_GE(jpeg.size(), 2u);
  // "Exif\0\0", little-endian TIFF header, IFD0 with one entry: tag 0x0112 SHORT 1 = orientation.
  const std::string tiff = std::string("II*\0\x08\0\0\0", 8) + std::string("\x01\0", 2) +
                           std::string("\x12\x01\x03\0\x01\0\0\0", 8) +
                           std::string(1, static_cast<char>(orientation)) +
                           std::string("\0\0\0\0\0\0\0", 7);
  const std::string payload = std::string("Exif\0\0", 6) + tiff;
  const size_t length = payload.size() + 2;
  const std::string segment = std::string("\xFF\xE1", 2) + static_cast<char>(length >> 8) +
                              static_cast<char>(length & 0xFF) + payload;
  jpeg.insert(2, segment);
  std::ofstream(path, std::ios::binary | std::ios::trunc) << jpeg;
}

// An EXIF-rotated photo is read as its raw pixels everywhere (as COLMAP and naver/croco's
// extractor read it): its pairs are cut, and the crops equal those of the untagged photo.
TEST(RealPhotos, ExifOrientationIsIgnoredLikeColmap) {
  test::TempDir dir;
  const fs::path root = dir.path() / "photos";
  fs::copy(test::SourceDir() + "/tests/fixtures/real-photos/megadepth-layout", root,
           fs::copy_options::recursive);
  for (const auto& entry : fs::recursive_directory_iterator(root))
    fs::permissions(entry.path(), fs::perms::owner_write, fs::perm_options::add);
  const std::string tagged = (root / "0001/images/60584745_2207571072.jpg").string();
  AddExifOrientation(tagged, 6);
  // OpenCV's default read applies the tag (the photo turns a quarter); the raw read does not.
  const cv::Mat applied = cv::imread(tagged, cv::IMREAD_GRAYSCALE);
  const cv::Mat raw = cv::imread(tagged, cv::IMREAD_GRAYSCALE | cv::IMREAD_IGNORE_ORIENTATION);
  ASSERT_FALSE(raw.empty());
  ASSERT_NE(applied.cols, raw.cols) << "the EXIF tag was not written";

  const std::string manifest = (dir.path() / "manifest.yaml").string();
  std::ofstream(manifest) << "name: exif\nkind: megadepth\nroot: " << root.string()
                          << "\nscenes: [\"0001\"]\n";
  const std::string catalogue_path = (dir.path() / "catalogue.sqlite").string();
  for (const auto& [stage, args] : std::vector<std::pair<std::string, std::vector<std::string>>>{
           {"ingest", {"--manifest", manifest}},
           {"visibility", {"--model", "balls"}},
           {"overlap", {"--min-iou", "0.05"}},
           {"select", {"--min-score", "0.1"}},
           {"crops", {}},
           {"extract", {"--out", (dir.path() / "crops").string()}}}) {
    std::vector<std::string> full = args;
    full.insert(full.begin(), {"--catalogue", catalogue_path});
    const test::CommandResult result = test::RunStage(stage, full);
    ASSERT_EQ(result.exit_code, 0) << stage << ": " << result.output;
    EXPECT_EQ(result.output.find("disagrees"), std::string::npos) << stage << ": " << result.output;
  }
  Catalogue catalogue(catalogue_path);
  const SceneRecord scene = OnlyScene(&catalogue, "exif");
  int tagged_pairs = 0;
  std::map<int64_t, std::string> path_of;
  for (const ImageRecord& image : catalogue.Images(scene.scene_id))
    path_of[image.image_id] = image.path;
  std::map<int64_t, PairRecord> pairs;
  for (const PairRecord& p : catalogue.Pairs(scene.scene_id)) pairs[p.pair_id] = p;
  for (const CropPairRecord& cp : catalogue.CropPairs(scene.scene_id)) {
    const PairRecord& p = pairs.at(cp.pair_id);
    if (path_of[p.image1_id].find("60584745") == std::string::npos &&
        path_of[p.image2_id].find("60584745") == std::string::npos)
      continue;
    ++tagged_pairs;
    EXPECT_NE(cp.reason, "image size disagrees with the catalogue");
  }
  EXPECT_GE(tagged_pairs, 1) << "the tagged photo is in no selected pair";
}

// naver/croco's extractor decodes with PIL and resizes with PIL's filters. On the real photos,
// xvc's crops cut from full-size pixels equal PIL's crop + resize of the same file to within one
// grey level (written losslessly here; in practice bit for bit), those cut from a half-size decode
// (libjpeg's scaled DCT) stay within about a grey level on average, and the JPEGs xvc-extract
// writes stay within JPEG noise.
const char* kPilComparison = R"py(
import sys, numpy as np
from PIL import Image
from bench_extract_peer import reference_crop
exact, reduced = [], []
for line in open(sys.argv[1]).read().splitlines():
    png, photo, l, t, r, b, rot, scale = line.split('|')
    ref = np.asarray(reference_crop(Image.open(photo).convert('RGB'), tuple(map(int, (l, t, r, b))), int(rot)), np.int16)
    ours = np.asarray(Image.open(png).convert('RGB'), np.int16)
    (exact if scale == '1' else reduced).append(np.abs(ours - ref))
d = np.stack(exact)
print('full-size decode: %d crops, max |diff| %d, equal %.4f, mean %.4f' % (len(exact), d.max(), (d == 0).mean(), d.mean()))
print('half-size decode: %d crops, mean |diff| %.3f, worst crop mean %.3f' % (len(reduced), np.mean([x.mean() for x in reduced]), max(x.mean() for x in reduced)))
assert d.max() <= 1 and (d == 0).mean() >= 0.99, 'full-size crops differ from PIL'
# libjpeg's scaled DCT is a different low-pass from PIL's Lanczos on the full pixels: about one
# grey level on native-resolution photos (see docs/benchmarks.md; --full-decode avoids it).
assert np.mean([x.mean() for x in reduced]) <= 1.5 and max(x.mean() for x in reduced) <= 2.5, 'half-size decode drifts from PIL'
)py";

TEST(RealPhotos, CropsEqualNaverCrocosPilResizeAndExtractionStaysWithinJpegNoise) {
  test::TempDir dir;
  const std::string root =
      test::SourceDir() + "/tests/fixtures/real-photos/megadepth-layout/0001/images";
  std::string listing;
  int k = 0;
  for (const auto& entry : fs::directory_iterator(root)) {
    const std::string photo = entry.path().string();
    for (int scale : {1, 2}) {
      const DecodedSource source = DecodeForCrops(photo, scale);
      ASSERT_EQ(source.scale, scale) << photo;
      const int side_short = std::min(source.full_width, source.full_height);
      // Small (bicubic), large (Lanczos) and rotated crops; the half-size ones at least 512 px.
      for (const auto& [share, rotation] :
           std::vector<std::pair<double, int>>{{0.3, 0}, {0.6, 0}, {0.75, 90}, {0.9, 180}}) {
        const int side = static_cast<int>(share * side_short);
        if (scale == 2 && side < 512) continue;
        const CropRect rect{k % 37, k % 23, k % 37 + side, k % 23 + side};
        const std::string png = dir.File("crop" + std::to_string(k++) + ".png");
        ASSERT_TRUE(cv::imwrite(png, PrepareCrop(source, rect, rotation, 256)));
        listing += png + "|" + photo + "|" + std::to_string(rect.left) + "|" +
                   std::to_string(rect.top) + "|" + std::to_string(rect.right) + "|" +
                   std::to_string(rect.bottom) + "|" + std::to_string(rotation) + "|" +
                   std::to_string(scale) + "\n";
      }
    }
  }
  test::WriteText(dir.File("crops.txt"), listing);
  test::WriteText(dir.File("compare.py"), kPilComparison);
  const std::string python = "PYTHONPATH='" + test::SourceDir() + "/bench' /usr/bin/python3 ";
  test::CommandResult r = test::RunCommand(python + "'" + dir.File("compare.py") + "' '" +
                                           dir.File("crops.txt") + "' 2>&1");
  std::printf("[figures] against PIL on the real photos: %s", r.output.c_str());
  EXPECT_EQ(r.exit_code, 0) << r.output;

  // The stage: every pair of the ten photos, 8 crops each, half the photos with crops large
  // enough to decode at half size; JPEG quality 95 against PIL's unencoded crops.
  const std::string crops_file = dir.File("crops_release.txt");
  const std::string script = test::SourceDir() + "/bench/bench_extract_peer.py";
  r = test::RunCommand("/usr/bin/python3 '" + script + "' make-crops --root '" + root +
                       "' --out '" + crops_file + "' --large-share 0.5 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string catalogue = dir.File("catalogue.sqlite");
  r = test::RunStage("import-crops", {"--catalogue", catalogue, "--crops", crops_file, "--dataset",
                                      "photos", "--root", root});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::RunStage("extract", {"--catalogue", catalogue, "--out", dir.File("crops")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("360 crop pairs written of 360 crops"), std::string::npos) << r.output;
  r = test::RunCommand("/usr/bin/python3 '" + script + "' compare --catalogue '" + catalogue +
                       "' --root '" + root + "' --max-mean 1.5 2>&1");
  std::printf("[figures] xvc-extract JPEGs against PIL's crops: %s", r.output.c_str());
  EXPECT_EQ(r.exit_code, 0) << r.output;
}

}  // namespace
}  // namespace xvc
