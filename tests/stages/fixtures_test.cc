// The example workflows on the bundled kapture fixtures, run with xvc-run as a user would:
// workflows/fixtures-maupertuis.yaml (the same four photos as a COLMAP model and as kapture) and
// workflows/fixtures-kapture-layouts.yaml (berlin's ids with spaces, m1x's rig). Checks what the
// readers and overlap models must agree on, and that a second run skips every unit and leaves the
// catalogue unchanged.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <map>
#include <regex>
#include <set>

#include "geometry/pose.h"
#include "pairing/overlap.h"
#include "stages/runtime/catalogue.h"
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
  // so their IoU carries the x0.8 factor (never above 0.8).
  const std::vector<PairRecord> colmap_pairs = catalogue.Pairs(colmap_scene);
  const std::vector<PairRecord> kapture_pairs = catalogue.Pairs(kapture_scene);
  ASSERT_FALSE(colmap_pairs.empty());
  ASSERT_FALSE(kapture_pairs.empty());
  for (const PairRecord& p : kapture_pairs) EXPECT_LE(p.iou, 0.8 + 1e-9);
  int selected = 0;
  for (const auto* pairs : {&colmap_pairs, &kapture_pairs}) {
    for (const PairRecord& p : *pairs) {
      selected += p.selected;
      EXPECT_NEAR(p.score, CrocoScore(p.iou, p.angle_deg), 1e-6);
    }
  }
  EXPECT_GE(selected, 1);

  // Every selected pair went through the crop stage with real SIFT matches on the photos: it has
  // crops, extracted as JPEG files, or a recorded reason. (On maupertuis the one selected pair,
  // 00-03, is turned about 40 degrees in the image plane, which no axis-aligned crop pair fits, so
  // it is skipped with "no consistent crop" after ~1,800 matches.)
  for (const int64_t scene : {colmap_scene, kapture_scene}) {
    std::set<int64_t> selected_ids, cropped_ids;
    for (const PairRecord& p : catalogue.Pairs(scene))
      if (p.selected) selected_ids.insert(p.pair_id);
    for (const CropPairRecord& cp : catalogue.CropPairs(scene)) {
      cropped_ids.insert(cp.pair_id);
      EXPECT_EQ(cp.source, "matching");
      if (cp.status == "skipped") {
        EXPECT_FALSE(cp.reason.empty());
        EXPECT_GT(cp.num_correspondences, 100) << "SIFT matches on the real photos";
      }
    }
    EXPECT_EQ(cropped_ids, selected_ids);
    for (const CropRecord& c : catalogue.Crops(scene)) {
      EXPECT_TRUE(fs::exists(c.path1)) << c.path1;
      EXPECT_TRUE(fs::exists(c.path2)) << c.path2;
    }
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
