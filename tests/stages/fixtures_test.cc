// The example workflows on the bundled kapture fixtures, run with xvc-run as a user would:
// workflows/fixtures-maupertuis.yaml (the same four photos as a COLMAP model and as kapture) and
// workflows/fixtures-kapture-layouts.yaml (berlin's ids with spaces, m1x's rig). Checks what the
// readers and overlap models must agree on, and that a second run skips every unit and leaves the
// catalogue unchanged.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>

#include "geometry/pose.h"
#include "pairing/overlap.h"
#include "stages/runtime/catalogue.h"
#include "stages/runtime/crops_stages.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

test::CommandResult RunWorkflow(const std::string& work, const std::string& name) {
  return test::RunCommand("XVC_WORK='" + work + "' '" + test::BinDir() + "/xvc-run' '" +
                          test::SourceDir() + "/workflows/" + name + ".yaml'");
}

std::map<std::string, Eigen::Vector3d> CentresByFileName(Catalogue* catalogue,
                                                         const std::string& dataset,
                                                         std::vector<ImageRecord>* images_out,
                                                         int64_t* scene_id) {
  const std::vector<SceneRecord> scenes = catalogue->Scenes(dataset);
  EXPECT_EQ(scenes.size(), 1u) << dataset;
  if (scenes.empty()) return {};
  EXPECT_EQ(scenes[0].status, "ok") << scenes[0].failure_reason;
  *scene_id = scenes[0].scene_id;
  *images_out = catalogue->Images(scenes[0].scene_id);
  std::map<std::string, Eigen::Vector3d> centres;
  for (const ImageRecord& image : *images_out)
    centres[fs::path(image.path).filename().string()] = CameraCenterInWorld(image.cam_from_world);
  return centres;
}

TEST(FixtureWorkflows, MaupertuisAsColmapAndAsKaptureGoFromIngestToCrops) {
  test::TempDir dir;
  const test::CommandResult first = RunWorkflow(dir.path().string(), "fixtures-maupertuis");
  ASSERT_EQ(first.exit_code, 0) << first.output;
  const std::string work = dir.path().string() + "/fixtures-maupertuis";
  Catalogue catalogue(work + "/catalogue.sqlite");

  std::vector<ImageRecord> colmap_images, kapture_images;
  int64_t colmap_scene = 0, kapture_scene = 0;
  const auto colmap =
      CentresByFileName(&catalogue, "maupertuis-colmap", &colmap_images, &colmap_scene);
  const auto kapture =
      CentresByFileName(&catalogue, "maupertuis-kapture", &kapture_images, &kapture_scene);
  ASSERT_EQ(colmap.size(), 4u);
  ASSERT_EQ(kapture.size(), 4u);
  // The two readers agree on every camera centre (the same scene in two formats).
  for (const auto& [name, centre] : colmap) {
    ASSERT_TRUE(kapture.count(name)) << name;
    EXPECT_LT((centre - kapture.at(name)).norm(), 1e-6) << name;
  }

  // Both overlap models produce scored pairs and a selection; the kapture pairs are of one session,
  // so their score carries the x0.8 factor while their IoU stays the true overlap (suppression).
  const std::vector<PairRecord> colmap_pairs = catalogue.Pairs(colmap_scene);
  const std::vector<PairRecord> kapture_pairs = catalogue.Pairs(kapture_scene);
  ASSERT_FALSE(colmap_pairs.empty());
  ASSERT_FALSE(kapture_pairs.empty());
  int selected = 0;
  for (const PairRecord& p : colmap_pairs) {
    selected += p.selected;
    EXPECT_NEAR(p.score, CrocoScore(p.iou, p.angle_deg), 1e-6);
  }
  for (const PairRecord& p : kapture_pairs) {
    selected += p.selected;
    EXPECT_NEAR(p.score, 0.8 * CrocoScore(p.iou, p.angle_deg), 1e-6);
  }
  EXPECT_GE(selected, 1);

  // Every selected pair went through the crop stage on the real photos and yielded crops: the SfM
  // tracks (COLMAP's 2D points; kapture's observations, projected as it has no keypoint files) and
  // SIFT matches, fitted with free rotation (the selected pair 00-03 is turned about 40 degrees in
  // the image plane), extracted as JPEG files and listed.
  for (const int64_t scene : {colmap_scene, kapture_scene}) {
    std::set<int64_t> selected_ids, cropped_ids;
    for (const PairRecord& p : catalogue.Pairs(scene))
      if (p.selected) selected_ids.insert(p.pair_id);
    EXPECT_FALSE(selected_ids.empty());
    for (const CropPairRecord& cp : catalogue.CropPairs(scene)) {
      cropped_ids.insert(cp.pair_id);
      EXPECT_EQ(cp.source, "tracks+matching");
      EXPECT_EQ(cp.status, "ok") << cp.reason;
      EXPECT_GT(cp.shared_tracks, 100);
    }
    EXPECT_EQ(cropped_ids, selected_ids);
    const std::vector<CropRecord> crops = catalogue.Crops(scene);
    EXPECT_GE(crops.size(), selected_ids.size());
    for (const CropRecord& c : crops) {
      EXPECT_TRUE(fs::exists(c.path1)) << c.path1;
      EXPECT_TRUE(fs::exists(c.path2)) << c.path2;
    }
  }
  {
    std::ifstream listing(work + "/crops/listing.txt");
    int lines = 0;
    for (std::string line; std::getline(listing, line);) lines += !line.empty() && line[0] != '#';
    EXPECT_EQ(lines, static_cast<int>(catalogue.Crops(colmap_scene).size() +
                                      catalogue.Crops(kapture_scene).size()));
  }
  // Every candidate pair scoring >= 0.05, selected or not, scored on held-out SfM observations.
  for (const std::string dataset : {"maupertuis-colmap", "maupertuis-kapture"}) {
    const SceneRecord scene = catalogue.Scenes(dataset)[0];
    const SceneCropEvaluation e = EvaluateSceneCrops(&catalogue, scene, CropsStageOptions(), 0.05);
    std::vector<double> p = e.precisions;
    std::sort(p.begin(), p.end());
    const double median = p.empty() ? 0 : p[p.size() / 2];
    const double below = p.empty() ? 1 : std::count_if(p.begin(), p.end(), [](double x) {
                                           return x < 0.5;
                                         }) / static_cast<double>(p.size());
    std::printf(
        "[figures] %s: %d pairs, %d crops (%.2f per pair), median precision %.3f, %.1f %% "
        "below 0.5 (%zu scored)\n",
        dataset.c_str(), e.pairs, e.crops, e.pairs ? double(e.crops) / e.pairs : 0.0, median,
        100 * below, p.size());
    ASSERT_GT(e.pairs, 0) << dataset;
    EXPECT_GE(static_cast<double>(e.crops) / e.pairs, 3.0) << dataset;
    EXPECT_GE(median, 0.85) << dataset;
    EXPECT_LE(below, 0.05) << dataset;
  }
  EXPECT_TRUE(fs::exists(work + "/crops_release.txt"));
  EXPECT_TRUE(fs::exists(work + "/report.html"));

  // A second run finds everything done and leaves the catalogue as it was.
  const std::string before = test::DumpCatalogue(work + "/catalogue.sqlite");
  const test::CommandResult second = RunWorkflow(dir.path().string(), "fixtures-maupertuis");
  ASSERT_EQ(second.exit_code, 0) << second.output;
  EXPECT_FALSE(std::regex_search(second.output, std::regex(" [1-9][0-9]* done,"))) << second.output;
  EXPECT_EQ(test::DumpCatalogue(work + "/catalogue.sqlite"), before);
}

TEST(FixtureWorkflows, KaptureLayoutsBerlinAndM1x) {
  test::TempDir dir;
  const test::CommandResult run = RunWorkflow(dir.path().string(), "fixtures-kapture-layouts");
  ASSERT_EQ(run.exit_code, 0) << run.output;
  Catalogue catalogue(dir.path().string() + "/fixtures-kapture-layouts/catalogue.sqlite");
  std::map<std::string, SceneRecord> scenes;
  for (const SceneRecord& s : catalogue.Scenes("kapture-layouts")) scenes[s.name] = s;
  ASSERT_EQ(scenes.size(), 2u);
  for (const auto& [name, scene] : scenes) {
    EXPECT_EQ(scene.status, "ok") << name << ": " << scene.failure_reason;
    const std::vector<ImageRecord> images = catalogue.Images(scene.scene_id);
    EXPECT_GE(images.size(), 3u) << name;
    for (const ImageRecord& image : images) {
      EXPECT_TRUE(image.cam_from_world.rotation.coeffs().allFinite()) << image.path;
      EXPECT_FALSE(image.session.empty()) << image.path;
    }
    EXPECT_FALSE(catalogue.Visibility(scene.scene_id).empty()) << name;
  }
  EXPECT_TRUE(fs::exists(dir.path().string() + "/fixtures-kapture-layouts/report.html"));
}

}  // namespace
}  // namespace xvc
