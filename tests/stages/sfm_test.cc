// xvc-sfm: COLMAP on rendered frames of a finely textured room; the model lands in the MegaDepth
// layout, its relative rotations agree with the renderer's ground truth, the MegaDepth path mines
// pairs from it, a rerun skips the finished steps, and a folder without photos fails clearly.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <map>

#include "stages/runtime/catalogue.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

TEST(Sfm, ColmapOnRenderedFramesMatchesGroundTruthAndFeedsTheMegaDepthPath) {
  test::TempDir dir;
  test::CommandResult r =
      RunStage("render", {"--root", dir.File("raw"), "--scenes", "42000009", "--frames", "14",
                          "--fps", "4", "--cell-m", "0.05", "--texture-scale", "0.15",
                          "--log-level", "warn", "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<std::string> sfm = {"--images", dir.File("raw/42000009/vga_wide"), "--root",
                                        dir.File("mega"), "--scene", "0001", "--single-camera",
                                        "--camera-model", "PINHOLE", "--matcher", "sequential",
                                        // COLMAP's multi-threaded mapper sometimes splits the
                                        // sequence (seen under load: 5 + 5 + 3 frames) and a
                                        // 3-frame fragment can be mirrored: keep >= 5 frames.
                                        "--min-model-size", "5"};
  r = RunStage("sfm", sfm);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 steps run, 0 skipped"), std::string::npos) << r.output;
  ASSERT_TRUE(fs::exists(dir.File("mega/0001/sparse/manhattan/0")));
  r = RunStage("sfm", sfm);
  EXPECT_NE(r.output.find("0 steps run, 3 skipped"), std::string::npos) << r.output;

  // Ground truth from the ARKitScenes ingest of the same frames; the model through the MegaDepth
  // path.
  test::WriteText(dir.File("truth.yaml"),
                  "name: truth\nkind: arkitscenes\nroot: raw\nscenes: [\"42000009\"]\n");
  test::WriteText(dir.File("mega.yaml"),
                  "name: mega\nkind: megadepth\nroot: mega\nscenes: [\"0001\"]\n");
  r = RunStage("ingest",
               {"--catalogue", dir.File("truth.sqlite"), "--manifest", dir.File("truth.yaml"),
                "--frames-asset", "vga_wide", "--subsampling", "none", "--log-level", "warn"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const std::vector<std::string>& step :
       std::vector<std::vector<std::string>>{{"ingest", "--manifest", dir.File("mega.yaml")},
                                             {"visibility"},
                                             {"overlap"},
                                             {"select"}}) {
    std::vector<std::string> args(step.begin() + 1, step.end());
    args.insert(args.end(), {"--catalogue", dir.File("mega.sqlite"), "--log-level", "warn"});
    r = RunStage(step[0], args);
    ASSERT_EQ(r.exit_code, 0) << step[0] << ": " << r.output;
  }
  std::map<std::string, Rigid3d> truth;
  {
    Catalogue c(dir.File("truth.sqlite"));
    for (const SceneRecord& s : c.Scenes())
      for (const ImageRecord& image : c.Images(s.scene_id))
        truth[fs::path(image.path).filename().string()] = image.cam_from_world;
  }
  Catalogue c(dir.File("mega.sqlite"));
  int compared = 0, pairs = 0;
  for (const SceneRecord& s : c.Scenes()) {
    const std::vector<ImageRecord> images = c.Images(s.scene_id);
    for (size_t i = 0; i < images.size(); ++i) {
      for (size_t j = i + 1; j < images.size(); ++j) {
        const std::string a = fs::path(images[i].path).filename().string();
        const std::string b = fs::path(images[j].path).filename().string();
        ASSERT_TRUE(truth.count(a) && truth.count(b)) << a << " " << b;
        // Relative rotations are gauge-free: compare them.
        const Eigen::Quaterniond model =
            images[j].cam_from_world.rotation * images[i].cam_from_world.rotation.conjugate();
        const Eigen::Quaterniond real = truth[b].rotation * truth[a].rotation.conjugate();
        EXPECT_LT(model.angularDistance(real) * 180 / M_PI, 2.0) << a << " -> " << b;
        ++compared;
      }
    }
    pairs += static_cast<int>(c.Pairs(s.scene_id).size());
  }
  EXPECT_GE(compared, 6);
  EXPECT_GT(pairs, 0) << "the MegaDepth path mines pairs from the new model";
  std::printf("sfm: %zu scenes (sub-models), %d relative rotations checked, %d candidate pairs\n",
              c.Scenes().size(), compared, pairs);
}

TEST(Sfm, FolderWithoutPhotosFailsClearly) {
  test::TempDir dir;
  fs::create_directories(dir.File("empty"));
  test::WriteText(dir.File("empty/notes.txt"), "no photos here");
  const test::CommandResult r =
      RunStage("sfm", {"--images", dir.File("empty"), "--root", dir.File("out"), "--scene", "x"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(dir.File("empty") + ": needs at least two readable photos"),
            std::string::npos)
      << r.output;
}

// The four maupertuis photos (walked forward through a room): COLMAP's mapper finds no initial pair
// with its defaults. The error says what to try; the options it names, passed through, give models
// (only the mapper reruns) that the MegaDepth path ingests.
TEST(Sfm, MapperFailureSaysWhatToTryAndThePassedOptionsWork) {
  test::TempDir dir;
  const std::string photos =
      test::FixturesDir() + "/kapture/samples/maupertuis/kapture/sensors/records_data";
  const std::vector<std::string> base = {"--images",       photos,    "--root",
                                         dir.File("root"), "--scene", "0001"};
  test::CommandResult r = RunStage("sfm", base);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("No good initial image pair"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--colmap-option mapper:--Mapper.init_max_forward_motion=1"),
            std::string::npos)
      << r.output;
  std::vector<std::string> args = base;
  args.insert(args.end(), {"--colmap-option", "mapper:Mapper.init_min_tri_angle"});
  r = RunStage("sfm", args);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("is not STEP:--Name=value"), std::string::npos) << r.output;
  args = base;
  args.insert(args.end(), {"--min-model-size", "2", "--colmap-option",
                           "mapper:--Mapper.init_max_forward_motion=1", "--colmap-option",
                           "mapper:--Mapper.init_min_tri_angle=2", "--colmap-option",
                           "mapper:--Mapper.init_min_num_inliers=30"});
  r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("1 steps run, 2 skipped"), std::string::npos) << r.output;
  test::WriteText(dir.File("m.yaml"),
                  "name: walk\nkind: megadepth\nroot: root\nscenes: [\"0001\"]\n");
  r = RunStage("ingest", {"--catalogue", dir.File("c.sqlite"), "--manifest", dir.File("m.yaml")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  Catalogue c(dir.File("c.sqlite"));
  int images = 0;
  for (const SceneRecord& scene : c.Scenes())
    images += static_cast<int>(c.Images(scene.scene_id).size());
  std::printf(
      "[figures] maupertuis through xvc-sfm with the hinted options: %zu sub-models, %d "
      "images registered of 4\n",
      c.Scenes().size(), images);
  EXPECT_GE(c.Scenes().size(), 1u);
  EXPECT_GE(images, 2);
}

// One command from a folder of real photos (the ten Sacre-Coeur photos, without their model) to
// crops, a report and a short training: workflows/photos.yaml, as its header tells a user to run
// it.
TEST(Sfm, OneCommandFromRealPhotosToCropsReportAndTraining) {
  test::TempDir dir;
  const std::string photos = test::FixturesDir() + "/real-photos/megadepth-layout/0001/images";
  const test::CommandResult r = test::RunCommand(
      "PHOTOS='" + photos + "' XVC_WORK='" + dir.path().string() + "' '" + test::BinDir() +
      "/xvc-run' '" + test::SourceDir() + "/workflows/photos.yaml' 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string work = dir.File("photos");
  Catalogue c(work + "/catalogue.sqlite");
  int images = 0, selected = 0, crops = 0;
  for (const SceneRecord& scene : c.Scenes()) {
    images += static_cast<int>(c.Images(scene.scene_id).size());
    for (const PairRecord& p : c.Pairs(scene.scene_id)) selected += p.selected;
    crops += static_cast<int>(c.Crops(scene.scene_id).size());
  }
  std::printf(
      "[figures] photos workflow on the 10 Sacre-Coeur photos: %zu sub-models, %d images "
      "registered, %d selected pairs, %d crop pairs\n",
      c.Scenes().size(), images, selected, crops);
  // COLMAP's result on these wide-baseline web photos varies from run to run (its RANSAC and
  // threads): 10 and 3 of the 10 photos registered in two runs here. The chain must still go
  // through to crops and a trained model.
  EXPECT_GE(images, 3);
  EXPECT_GE(selected, 1);
  EXPECT_GE(crops, 1);
  EXPECT_TRUE(fs::exists(work + "/report.html"));
  EXPECT_TRUE(fs::exists(work + "/crops/listing.txt"));
  EXPECT_TRUE(fs::exists(work + "/train/losses.csv"));
}

}  // namespace
}  // namespace xvc
