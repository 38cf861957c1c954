// xvc-sfm: COLMAP on rendered frames of a finely textured room; the model lands in the MegaDepth
// layout, its relative rotations agree with the renderer's ground truth, the MegaDepth path mines
// pairs from it, a rerun skips the finished steps, and a folder without photos fails clearly. The
// mapper attempts (collapsed models rejected, another seed, another matching round) run against a
// stand-in colmap that replays prepared models; the photos workflow runs the real one.
#include <gtest/gtest.h>
#include <signal.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <thread>

#include "geometry/colmap.h"
#include "geometry/file_util.h"
#include "stages/catalogue/catalogue.h"
#include "stages/catalogue/sqlite.h"
#include "stages/mining/sfm_stage.h"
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
                                        "--min-model-size", "5",
                                        // One mapper run: the ground truth is the subject here,
                                        // the attempts are tested below.
                                        "--mapper-attempts", "1"};
  r = RunStage("sfm", sfm);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 steps run, 0 skipped"), std::string::npos) << r.output;
  ASSERT_TRUE(fs::exists(dir.File("mega/0001/sparse/manhattan/0")));
  const nlohmann::json first_run =
      nlohmann::json::parse(ReadFileToString(dir.File("mega/0001/.xvc-sfm/summary.json")))["run"];
  r = RunStage("sfm", sfm);
  EXPECT_NE(r.output.find("0 steps run, 3 skipped"), std::string::npos) << r.output;
  // Another thread count changes no result: the finished steps stay done.
  std::vector<std::string> one_thread = sfm;
  one_thread.insert(one_thread.end(), {"--threads", "1"});
  r = RunStage("sfm", one_thread);
  EXPECT_NE(r.output.find("0 steps run, 3 skipped"), std::string::npos) << r.output;
  // A rerun that skips every step keeps the times of the run that did them.
  const nlohmann::json rerun =
      nlohmann::json::parse(ReadFileToString(dir.File("mega/0001/.xvc-sfm/summary.json")))["run"];
  EXPECT_EQ(rerun["steps"], first_run["steps"]);
  EXPECT_EQ(rerun["steps"].size(), 3u) << rerun.dump();
  EXPECT_EQ(rerun["started"], first_run["started"]);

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
  // xvc-sfm ran before the catalogue existed; ingest records its run as each unit's "sfm" stage
  // run, with its configuration and times (the report's stage-runs table and provenance).
  {
    Catalogue c(dir.File("mega.sqlite"));
    for (const SceneRecord& s : c.Scenes()) {
      const std::optional<StageRunRecord> run = c.FindStageRun("sfm", s.Unit());
      ASSERT_TRUE(run.has_value()) << s.Unit();
      EXPECT_EQ(run->status, "done");
      EXPECT_EQ(run->started, first_run["started"].get<std::string>());
      EXPECT_LE(run->started, run->finished);
      const nlohmann::json config = nlohmann::json::parse(run->config);
      EXPECT_EQ(config["matcher"], "sequential");
      EXPECT_EQ(config["min_model_size"], 5);
      EXPECT_EQ(config["colmap_version"].get<std::string>().rfind("COLMAP 3.", 0), 0u)
          << config.dump();
      EXPECT_EQ(config["step_times"].size(), 3u);
      EXPECT_NE(run->message.find("14 photos given to COLMAP"), std::string::npos) << run->message;
    }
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

// The COLMAP steps' markers: chained (a change of a step's arguments changes its marker and every
// later one), blind to the thread counts (any *.num_threads value gives the same markers), and
// the legacy markers are the earlier format, the hash of the previous marker and every argument,
// thread counts included, which a finished run of an earlier version holds.
TEST(Sfm, ColmapStepMarkersIgnoreThreadCountsAndAcceptTheEarlierFormat) {
  auto steps = [](const std::string& threads, const std::string& model) {
    return std::vector<std::vector<std::string>>{
        {"feature_extractor", "--ImageReader.camera_model", model, "--SiftExtraction.num_threads",
         threads},
        {"exhaustive_matcher", "--SiftMatching.num_threads", threads},
        {"mapper", "--Mapper.num_threads", threads, "--Mapper.num_threads", "3"}};
  };
  const std::vector<std::string> extras = {"", "", " attempts=3"};
  const ColmapStepMarkers two =
      ComputeColmapStepMarkers("a.jpg\nb.jpg\n", steps("2", "SIMPLE_RADIAL"), extras);
  const ColmapStepMarkers eight =
      ComputeColmapStepMarkers("a.jpg\nb.jpg\n", steps("8", "SIMPLE_RADIAL"), extras);
  ASSERT_EQ(two.current.size(), 3u);
  EXPECT_EQ(two.current, eight.current);
  EXPECT_NE(two.legacy, eight.legacy);
  // Another camera model changes every marker; another listing too.
  const ColmapStepMarkers pinhole =
      ComputeColmapStepMarkers("a.jpg\nb.jpg\n", steps("2", "PINHOLE"), extras);
  for (size_t k = 0; k < 3; ++k) EXPECT_NE(pinhole.current[k], two.current[k]) << k;
  EXPECT_NE(ComputeColmapStepMarkers("a.jpg\n", steps("2", "SIMPLE_RADIAL"), extras).current[0],
            two.current[0]);
  // Only the mapper's extras changed: the first two markers stay.
  const ColmapStepMarkers more_attempts = ComputeColmapStepMarkers(
      "a.jpg\nb.jpg\n", steps("2", "SIMPLE_RADIAL"), {"", "", " attempts=4"});
  EXPECT_EQ(more_attempts.current[1], two.current[1]);
  EXPECT_NE(more_attempts.current[2], two.current[2]);
  // The earlier format, spelled out.
  std::string chain = HashHex("a.jpg\nb.jpg\n");
  const std::vector<std::vector<std::string>> arguments = steps("2", "SIMPLE_RADIAL");
  for (size_t k = 0; k < 3; ++k) {
    std::string text = chain;
    for (const std::string& a : arguments[k]) text += " " + a;
    chain = HashHex(text + extras[k]);
    EXPECT_EQ(two.legacy[k], chain) << k;
  }
  EXPECT_NE(two.current[0], two.legacy[0]);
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

// The mapper attempts, with a stand-in for the colmap program that replays prepared models by
// seed: attempt 1 gives a collapsed model and a model of 2 of the 5 photos, attempt 2 the small
// one again, attempt 3 all five. The collapsed one is rejected, each later attempt asks COLMAP for
// larger models only, and the full model is what stays.
TEST(Sfm, MapperRejectsCollapsedModelsAndRetriesWithAnotherSeed) {
  test::TempDir dir;
  const fs::path photos = dir.File("photos");
  fs::create_directories(photos);
  int copied = 0;
  for (const auto& entry :
       fs::directory_iterator(test::FixturesDir() + "/real-photos/megadepth-layout/0001/images"))
    if (copied < 5 && entry.path().extension() == ".jpg") {
      fs::copy_file(entry.path(), photos / entry.path().filename());
      ++copied;
    }
  ASSERT_EQ(copied, 5);
  WriteColmapBinary(dir.File("models/full"), test::RingModel(5, 100));
  WriteColmapBinary(dir.File("models/small"), test::RingModel(2, 50));
  WriteColmapBinary(dir.File("models/collapsed"), test::RingModel(5, 0, 60));
  auto count_matches = [](const std::string& path) {
    Database db(path, false);
    Statement count = db.Prepare(
        "SELECT (SELECT COUNT(*) FROM matches) + "
        "(SELECT COUNT(*) FROM two_view_geometries)");
    count.Step();
    return count.ColumnInt(0);
  };
  {
    Database db(dir.File("models/features.db"), true);
    db.Execute(
        "CREATE TABLE matches (pair_id INTEGER, rows INTEGER); CREATE TABLE two_view_geometries "
        "(pair_id INTEGER, rows INTEGER); INSERT INTO matches VALUES (1, 40); INSERT INTO "
        "two_view_geometries VALUES (1, 30);");
  }
  auto fake_colmap = [&](const std::string& name, const std::string& mapper) {
    test::WriteText(
        dir.File(name),
        "#!/bin/bash\n"
        "echo \"$*\" >> '" +
            dir.File(name + ".calls") +
            "'\n"
            "step=$1; shift; out=; seed=0; db=\n"
            "while [ $# -gt 0 ]; do case $1 in --output_path) out=$2; shift;;\n"
            "  --random_seed) seed=$2; shift;; --database_path) db=$2; shift;; esac; shift; "
            "done\n"
            "M='" +
            dir.File("models") +
            "'\n"
            "case $step in feature_extractor) cp $M/features.db \"$db\";;\n"
            "  *_matcher) echo matched >> '" +
            dir.File(name + ".matched") +
            "';;\n"
            "  mapper) " +
            mapper + ";;\nesac\n");
    fs::permissions(dir.File(name), fs::perms::owner_all);
    return dir.File(name);
  };
  const std::string replay =
      fake_colmap("colmap",
                  "case $seed in 0) cp -r $M/collapsed $out/0; cp -r $M/small $out/1;;\n"
                  "    1) cp -r $M/small $out/0;; *) cp -r $M/full $out/0;; esac");
  const std::vector<std::string> args = {
      "--images", photos.string(), "--root", dir.File("root"),   "--scene",
      "0001",     "--colmap",      replay,   "--min-model-size", "2"};
  test::CommandResult r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 mapper attempts in 1 matching rounds, 1 collapsed sub-models "
                          "rejected, 0 thin; 1 sub-models, largest 5 images"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("sub-model 0 (5 images, 60 points) rejected: 100 % of its points"),
            std::string::npos)
      << r.output;
  const std::vector<std::string> calls = ReadLines(dir.File("colmap.calls"));
  std::vector<std::string> mapper_calls;
  for (const std::string& call : calls)
    if (call.rfind("mapper ", 0) == 0) mapper_calls.push_back(call);
  ASSERT_EQ(mapper_calls.size(), 3u);
  const char* expected[3][2] = {{"--random_seed 0", "--Mapper.min_model_size 2"},
                                {"--random_seed 1", "--Mapper.min_model_size 3"},
                                {"--random_seed 2", "--Mapper.min_model_size 3"}};
  EXPECT_EQ(mapper_calls[0].find("--Mapper.init_num_trials"), std::string::npos);
  EXPECT_NE(mapper_calls[1].find("--Mapper.init_num_trials 3"), std::string::npos);
  for (int k = 0; k < 3; ++k)
    for (const char* part : expected[k])
      EXPECT_NE(mapper_calls[k].find(part), std::string::npos) << mapper_calls[k];
  const fs::path models = dir.File("root/0001/sparse/manhattan");
  std::vector<std::string> kept;
  for (const auto& entry : fs::directory_iterator(models))
    kept.push_back(entry.path().filename().string());
  ASSERT_EQ(kept, std::vector<std::string>{"0"});
  EXPECT_EQ(ReadColmapModel((models / "0").string()).images.size(), 5u);
  EXPECT_FALSE(fs::exists(dir.File("root/0001/.xvc-sfm/mapper-attempts")));
  r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("0 steps run, 3 skipped; 0 mapper attempts in 0 matching rounds"),
            std::string::npos)
      << r.output;

  EXPECT_EQ(count_matches(dir.File("root/0001/database.db")), 2) << "one matching round";

  // Matches that lead every seed to a collapsed model: the matcher runs again (on a database
  // without the old matches) and the next round's mapper gives the model.
  const std::string rounds =
      fake_colmap("colmap-rounds",
                  "if [ $(wc -l < '" + dir.File("colmap-rounds.matched") +
                      "') -ge 2 ]; then cp -r $M/full $out/0; else cp -r $M/collapsed $out/0; fi");
  r = RunStage("sfm", {"--images", photos.string(), "--root", dir.File("root3"), "--scene", "0001",
                       "--colmap", rounds, "--mapper-attempts", "2"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 mapper attempts in 2 matching rounds, 2 collapsed sub-models "
                          "rejected, 0 thin; 1 sub-models, largest 5 images"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(ReadLines(dir.File("colmap-rounds.matched")).size(), 2u);
  EXPECT_EQ(count_matches(dir.File("root3/0001/database.db")), 0)
      << "the second round matched a database cleared of the first round's matches";
  r = RunStage("sfm", {"--images", photos.string(), "--root", dir.File("root3"), "--scene", "0001",
                       "--colmap", rounds, "--mapper-attempts", "2"});
  EXPECT_NE(r.output.find("0 steps run, 3 skipped"), std::string::npos) << r.output;

  // Nothing but collapsed models: a clear failure, and no model left behind.
  const std::string collapsed = fake_colmap("colmap-collapsed", "cp -r $M/collapsed $out/0");
  r = RunStage("sfm", {"--images", photos.string(), "--root", dir.File("root2"), "--scene", "0001",
                       "--colmap", collapsed, "--mapper-attempts", "2", "--matching-rounds", "1"});
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("colmap mapper gave no usable model for " + dir.File("root2/0001") +
                          " in 2 attempts (2 collapsed sub-models rejected"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(!fs::exists(dir.File("root2/0001/sparse/manhattan")) ||
              fs::is_empty(dir.File("root2/0001/sparse/manhattan")));
}

// A stand-in colmap (bash) for the tests below: it logs its calls, copies the prepared database
// on feature extraction (and the image list it was given), and runs `mapper` for the mapper.
std::string FakeColmap(const test::TempDir& dir, const std::string& name, const std::string& mapper,
                       const std::string& extractor_extra = "", const std::string& matcher = "") {
  test::WriteText(dir.File(name),
                  "#!/bin/bash\n"
                  "echo \"$*\" >> '" +
                      dir.File(name + ".calls") +
                      "'\n"
                      "step=$1; shift; out=; seed=0; db=; list=\n"
                      "while [ $# -gt 0 ]; do case $1 in --output_path) out=$2; shift;;\n"
                      "  --random_seed) seed=$2; shift;; --database_path) db=$2; shift;;\n"
                      "  --image_list_path) list=$2; shift;; esac; shift; done\n"
                      "M='" +
                      dir.File("models") +
                      "'\n"
                      "case $step in feature_extractor) " +
                      extractor_extra + " cp $M/features.db \"$db\"; cp \"$list\" '" +
                      dir.File(name + ".list") +
                      "';;\n"
                      "  *_matcher) " +
                      matcher +
                      ";;\n"
                      "  mapper) " +
                      mapper + ";;\nesac\n");
  fs::permissions(dir.File(name), fs::perms::owner_all);
  return dir.File(name);
}

// Copies `count` of the Sacre-Coeur photos into `folder`.
void CopyPhotos(const fs::path& folder, int count) {
  fs::create_directories(folder);
  int copied = 0;
  std::vector<fs::path> all;
  for (const auto& entry :
       fs::directory_iterator(test::FixturesDir() + "/real-photos/megadepth-layout/0001/images"))
    if (entry.path().extension() == ".jpg") all.push_back(entry.path());
  std::sort(all.begin(), all.end());
  for (const fs::path& photo : all)
    if (copied++ < count) fs::copy_file(photo, folder / photo.filename());
}

void WriteFakeDatabase(const test::TempDir& dir) {
  Database db(dir.File("models/features.db"), true);
  db.Execute(
      "CREATE TABLE matches (pair_id INTEGER, rows INTEGER); CREATE TABLE two_view_geometries "
      "(pair_id INTEGER, rows INTEGER);");
}

// The scene's images folder follows the photo folder: a photo removed leaves it (and COLMAP's
// image list) and every step reruns; a photo replaced by another of the same size is taken anew;
// a file xvc-sfm did not put there stays but is not given to COLMAP; a symbolic link loop named
// .jpg is left out with a warning. Photos are hard links where the file system allows.
TEST(Sfm, ImagesFollowThePhotoFolder) {
  test::TempDir dir;
  const fs::path photos = dir.File("photos");
  CopyPhotos(photos, 5);
  WriteColmapBinary(dir.File("models/full"), test::RingModel(5, 100));
  WriteFakeDatabase(dir);
  const std::string colmap = FakeColmap(dir, "colmap", "cp -r $M/full $out/0");
  const std::vector<std::string> args = {"--images", photos.string(), "--root",   dir.File("root"),
                                         "--scene",  "0001",          "--colmap", colmap};
  test::CommandResult r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const fs::path images = dir.File("root/0001/images");
  std::vector<fs::path> names;
  for (const auto& entry : fs::directory_iterator(photos)) names.push_back(entry.path().filename());
  std::sort(names.begin(), names.end());
  ASSERT_EQ(names.size(), 5u);
  for (const fs::path& name : names)
    EXPECT_TRUE(fs::equivalent(images / name, photos / name)) << name << " is not a hard link";
  EXPECT_EQ(ReadLines(dir.File("colmap.list")).size(), 5u);

  fs::remove(photos / names[1]);
  test::WriteText((images / "stray.jpg").string(), ReadFileToString((photos / names[0]).string()));
  r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("4 photos (0 left out, 1 removed since the last run), 3 steps run"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(images / names[1]));
  EXPECT_TRUE(fs::exists(images / "stray.jpg")) << "a file xvc-sfm did not put there was removed";
  std::vector<std::string> listed = ReadLines(dir.File("colmap.list"));
  EXPECT_EQ(listed.size(), 4u);
  EXPECT_EQ(std::find(listed.begin(), listed.end(), "stray.jpg"), listed.end());
  EXPECT_EQ(std::find(listed.begin(), listed.end(), names[1].string()), listed.end());

  // Same size, other bytes (a photo replaced by another): taken anew, everything reruns.
  std::string bytes = ReadFileToString((photos / names[2]).string());
  bytes[bytes.size() / 2] = static_cast<char>(bytes[bytes.size() / 2] ^ 0x10);
  fs::remove(photos / names[2]);
  test::WriteText((photos / names[2]).string(), bytes);
  fs::last_write_time(photos / names[2],
                      fs::last_write_time(photos / names[0]) + std::chrono::hours(1));
  r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 steps run, 0 skipped"), std::string::npos) << r.output;
  EXPECT_EQ(ReadFileToString((images / names[2]).string()), bytes);

  fs::create_symlink("loop.jpg", photos / "loop.jpg");
  r = RunStage("sfm", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("photo left out: " + (photos / "loop.jpg").string()), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("0 steps run, 3 skipped"), std::string::npos) << r.output;
}

// A mapper attempt whose largest model is thin (4 images, 6 points) loses to a smaller one with
// points (3 images, 169); the summary says the target share of the photos was missed and names
// the two photos no model registered.
TEST(Sfm, ThinModelsAreRejectedAndAMissedTargetShareIsSaid) {
  test::TempDir dir;
  CopyPhotos(dir.File("photos"), 5);
  WriteColmapBinary(dir.File("models/thin"), test::RingModel(4, 6));
  ColmapModel three = test::RingModel(3, 169);
  const std::vector<std::string> registered = {"02928139_3448003521.jpg", "03903474_1471484089.jpg",
                                               "10265353_3838484249.jpg"};
  for (auto& [id, image] : three.images) image.name = registered.at(id - 1);
  WriteColmapBinary(dir.File("models/three"), three);
  WriteFakeDatabase(dir);
  const std::string colmap = FakeColmap(
      dir, "colmap", "case $seed in 0) cp -r $M/thin $out/0;; *) cp -r $M/three $out/0;; esac");
  const test::CommandResult r = RunStage(
      "sfm", {"--images", dir.File("photos"), "--root", dir.File("root"), "--scene", "0001",
              "--colmap", colmap, "--min-model-size", "2", "--good-model-share", "0.8"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(
      r.output.find("sub-model 0 (4 images, 6 points) rejected: fewer than 10 points per image"),
      std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("the largest model registers 3 of 5 photos, under the target share 0.8"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("0 collapsed sub-models rejected, 1 thin; 1 sub-models, largest 3 images "
                          "and 169 points (under the target share of the photos)"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("photo not registered by COLMAP (not mined): " +
                          dir.File("root/0001/images/17295357_9106075285.jpg")),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("xvc-sfm: 2 of 5 photos not registered in any model, so not mined: "
                          "17295357_9106075285.jpg, 32809961_8274055477.jpg"),
            std::string::npos)
      << r.output;
}

// Each COLMAP step names its log and says, while it runs, how long it has taken and how far its log
// is: files counted with an estimate of what is left during feature extraction, images registered
// during mapping.
TEST(Sfm, ColmapStepsReportProgressAndTheirLogs) {
  test::TempDir dir;
  CopyPhotos(dir.File("photos"), 5);
  WriteColmapBinary(dir.File("models/five"), test::RingModel(5, 100));
  WriteFakeDatabase(dir);
  const std::string colmap = FakeColmap(
      dir, "colmap",
      "for i in 1 2 3; do echo \"Registering image #$i ($i)\"; sleep 0.5; done; cp -r "
      "$M/five $out/0",
      "for i in 1 2 3 4; do echo \"Processed file [$i/5]\"; sleep 0.5; done;",
      "for j in 1 2; do echo \"Matching block [1/2, $j/2]\"; sleep 0.5; done; echo \"Matching "
      "block [2/2, 1/2]\"; sleep 0.5");
  const test::CommandResult r =
      RunStage("sfm", {"--images", dir.File("photos"), "--root", dir.File("root"), "--scene",
                       "0001", "--colmap", colmap, "--progress-seconds", "0.3"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string work = dir.File("root/0001/.xvc-sfm");
  EXPECT_NE(r.output.find("colmap feature_extractor (5 photos) ...; log " + work +
                          "/feature_extractor.log"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(std::regex_search(
      r.output,
      std::regex("colmap feature_extractor: \\d+ s so far, [1-4] of 5 \\(ETA \\d+ s\\); log " +
                 work + "/feature_extractor.log")))
      << r.output;
  // The exhaustive matcher's blocks, row by row: [2/2, 1/2] is the third of four.
  EXPECT_TRUE(std::regex_search(
      r.output,
      std::regex("colmap exhaustive_matcher: \\d+ s so far, [1-3] of 4 \\(ETA \\d+ s\\)")))
      << r.output;
  EXPECT_TRUE(std::regex_search(
      r.output, std::regex("colmap mapper: \\d+ s so far, [1-3] images registered; log " + work +
                           "/mapper.log")))
      << r.output;
}

// kill -9 of xvc-sfm takes COLMAP with it; a COLMAP left over from an interrupted run (its pid
// file says which) is stopped before a rerun starts, which then completes.
TEST(Sfm, KilledRunLeavesNoColmapRunningAndARerunStopsALeftover) {
  test::TempDir dir;
  CopyPhotos(dir.File("photos"), 3);
  WriteColmapBinary(dir.File("models/full"), test::RingModel(3, 100));
  WriteFakeDatabase(dir);
  const std::string slow =
      FakeColmap(dir, "colmap-slow", "cp -r $M/full $out/0",
                 "echo $$ > '" + dir.File("colmap.running") + "'; exec sleep 60;");
  const std::string args = " --images '" + dir.File("photos") + "' --root '" + dir.File("root") +
                           "' --scene 0001 --colmap ";
  test::RunCommand("'" + test::BinDir() + "/xvc-sfm'" + args + "'" + slow + "' > '" +
                   dir.File("sfm.log") + "' 2>&1 & echo $! > '" + dir.File("sfm.pid") + "'");
  long colmap_pid = 0;
  for (int k = 0; k < 400 && colmap_pid == 0; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    if (fs::exists(dir.File("colmap.running")))
      colmap_pid = std::atol(ReadFileToString(dir.File("colmap.running")).c_str());
  }
  ASSERT_GT(colmap_pid, 0) << ReadFileToString(dir.File("sfm.log"));
  const long sfm_pid = std::atol(ReadFileToString(dir.File("sfm.pid")).c_str());
  ASSERT_EQ(::kill(static_cast<pid_t>(sfm_pid), SIGKILL), 0);
  bool gone = false;
  for (int k = 0; k < 100 && !gone; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    gone = ProcessStartTicks(colmap_pid).empty();
  }
  EXPECT_TRUE(gone) << "COLMAP (pid " << colmap_pid << ") outlived the killed xvc-sfm";

  // A leftover that did survive (simulated: a process named in the pid file).
  test::RunCommand("sleep 60 > /dev/null 2>&1 & echo $! > '" + dir.File("leftover.pid") + "'");
  const long leftover = std::atol(ReadFileToString(dir.File("leftover.pid")).c_str());
  ASSERT_FALSE(ProcessStartTicks(leftover).empty());
  test::WriteText(dir.File("root/0001/.xvc-sfm/colmap.pid"),
                  std::to_string(leftover) + " " + ProcessStartTicks(leftover) + "\n");
  const std::string quick = FakeColmap(dir, "colmap", "cp -r $M/full $out/0");
  const test::CommandResult r =
      test::RunCommand("'" + test::BinDir() + "/xvc-sfm'" + args + "'" + quick + "' 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("a COLMAP process (pid " + std::to_string(leftover) +
                          ") of an interrupted run is still running; stopping it"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(ProcessStartTicks(leftover).empty());
  EXPECT_FALSE(fs::exists(dir.File("root/0001/.xvc-sfm/colmap.pid")));
}

// One command from a folder of real photos (the ten Sacre-Coeur photos, without their model) to
// crops, a report and a short training: workflows/photos.yaml, as its header tells a user to run
// it.
TEST(Sfm, OneCommandFromRealPhotosToCropsReportAndTraining) {
  test::TempDir dir;
  const std::string photos = test::FixturesDir() + "/real-photos/megadepth-layout/0001/images";
  // The workflow's folder is where bench/photo-folders puts a folder named 0001/images (below).
  const test::CommandResult r = test::RunCommand(
      "PHOTOS='" + photos + "' XVC_WORK='" + dir.File("0001") + "' '" + test::BinDir() +
      "/xvc-run' '" + test::SourceDir() + "/workflows/photos.yaml' 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string work = dir.File("0001/photos");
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
  // threads): a single mapper run registered 10, 3 or 4 of the 10 photos, or collapsed; xvc-sfm's
  // checked mapper attempts (the test above) give the chain a usable model to go through to crops
  // and a trained model.
  EXPECT_GE(images, 3);
  EXPECT_GE(selected, 1);
  EXPECT_GE(crops, 1);
  // The report's funnel starts at the photos xvc-sfm gave COLMAP; those it did not register are
  // the drop (COLMAP's sub-models hold disjoint images), named below the funnel.
  const nlohmann::json report = nlohmann::json::parse(ReadFileToString(work + "/report.json"));
  const nlohmann::json& funnel = report["datasets"][0]["funnel"];
  ASSERT_TRUE(funnel.is_array() && !funnel.empty()) << report.dump();
  EXPECT_EQ(funnel[0]["step"], "photos given to COLMAP (xvc-sfm)");
  EXPECT_EQ(funnel[0]["count"], 10);
  int64_t unregistered = 0;
  for (const auto& [why, n] : funnel[0]["dropped"].items()) unregistered += n.get<int64_t>();
  EXPECT_EQ(unregistered, 10 - images);
  EXPECT_EQ(report["datasets"][0]["unregistered_photos"].size(), static_cast<size_t>(10 - images));
  // The SfM step is in the stage-runs table (first: it ran first) and in the provenance.
  ASSERT_FALSE(report["stage_runs"].empty());
  EXPECT_EQ(report["stage_runs"][0]["stage"], "sfm") << report["stage_runs"].dump();
  EXPECT_GT(report["stage_runs"][0]["unit_seconds"].get<double>(), 0);
  ASSERT_TRUE(report["datasets"][0]["configuration"].contains("sfm"));
  EXPECT_EQ(report["datasets"][0]["configuration"]["sfm"][0]["config"]["matcher"], "exhaustive");
  const std::string page = ReadFileToString(work + "/report.html");
  EXPECT_NE(page.find("<tr><td class='l'>sfm</td>"), std::string::npos);
  EXPECT_NE(page.find(": sfm ("), std::string::npos);
  EXPECT_TRUE(fs::exists(work + "/crops/listing.txt"));
  EXPECT_TRUE(fs::exists(work + "/train/losses.csv"));

  // bench/photo-folders on the same folder resumes that workflow (its steps are done) and reports
  // the selected pairs' crops under both judges, as the catalogue holds them.
  const test::CommandResult bench =
      test::RunCommand("'" + test::SourceDir() + "/bench/photo-folders' --work '" +
                       dir.path().string() + "' --bin-dir '" + test::BinDir() + "' --out '" +
                       dir.File("folders.json") + "' '" + photos + "' 2>&1");
  ASSERT_EQ(bench.exit_code, 0) << bench.output;
  EXPECT_NE(bench.output.find("| 0001 | " + std::to_string(selected) + " | "), std::string::npos)
      << bench.output;
  const nlohmann::json folders = nlohmann::json::parse(ReadFileToString(dir.File("folders.json")));
  int projected = 0, projected_below = 0;
  for (const SceneRecord& scene : c.Scenes()) {
    for (const CropRecord& crop : c.Crops(scene.scene_id)) {
      projected += crop.projected_precision.has_value();
      if (crop.projected_precision) {
        EXPECT_GE(crop.projected_count, 1);
        projected_below += *crop.projected_precision < 0.5;
      }
    }
  }
  EXPECT_EQ(folders["0001"]["crop_pairs"], crops);
  EXPECT_EQ(folders["all"]["selected_pairs"], selected);
  EXPECT_EQ(folders["0001"]["projected"]["scored"], projected);
  EXPECT_GE(projected, 1) << "crops of an SfM scene are judged by the projection";
  // The share below 0.5 with its 95 % Wilson interval: it holds the share, and with none below
  // 0.5 it runs from 0 to z^2 / (n + z^2).
  const nlohmann::json& judged = folders["0001"]["projected"];
  EXPECT_EQ(judged["below_half_count"], projected_below);
  ASSERT_TRUE(judged["below_half_interval"].is_array()) << judged.dump();
  const double low = judged["below_half_interval"][0], high = judged["below_half_interval"][1];
  const double share = static_cast<double>(projected_below) / projected;
  EXPECT_LE(low, share);
  EXPECT_GE(high, share);
  EXPECT_GT(high, low);
  if (projected_below == 0) {
    const double z2 = 1.959964 * 1.959964;
    EXPECT_DOUBLE_EQ(low, 0.0);
    EXPECT_NEAR(high, z2 / (projected + z2), 1e-9);
  }
  EXPECT_NE(bench.output.find(std::to_string(projected_below) + " of " + std::to_string(projected) +
                              " ("),
            std::string::npos)
      << bench.output;

  // --crops-args re-cuts a copy of the catalogue with other crop options and reports the copy; the
  // workflow's catalogue keeps its crops. One crop per selected pair at most, here.
  const test::CommandResult recut = test::RunCommand(
      "'" + test::SourceDir() + "/bench/photo-folders' --work '" + dir.path().string() +
      "' --bin-dir '" + test::BinDir() + "' --out '" + dir.File("recut.json") +
      "' --tag one --crops-args='--max-crops-per-pair 1' '" + photos + "' 2>&1");
  ASSERT_EQ(recut.exit_code, 0) << recut.output;
  const nlohmann::json recut_json = nlohmann::json::parse(ReadFileToString(dir.File("recut.json")));
  EXPECT_EQ(recut_json["all"]["selected_pairs"], selected);
  EXPECT_LE(recut_json["all"]["crop_pairs"].get<int>(), selected) << recut.output;
  EXPECT_GE(recut_json["all"]["crop_pairs"].get<int>(), 1) << recut.output;
  ASSERT_TRUE(fs::exists(work + "/catalogue-one.sqlite"));
  {
    // The options reached xvc-crops: the copy's crop runs were configured with them.
    Catalogue copy(work + "/catalogue-one.sqlite");
    for (const SceneRecord& scene : copy.Scenes()) {
      const auto run = copy.FindStageRun("crops", scene.Unit());
      ASSERT_TRUE(run.has_value()) << scene.Unit();
      EXPECT_EQ(nlohmann::json::parse(run->config)["crop"]["max_crops_per_pair"], 1) << run->config;
    }
  }
  int crops_after = 0;
  for (const SceneRecord& scene : c.Scenes())
    crops_after += static_cast<int>(c.Crops(scene.scene_id).size());
  EXPECT_EQ(crops_after, crops) << "the workflow's own catalogue was changed";
  const test::CommandResult bad = test::RunCommand(
      "'" + test::SourceDir() + "/bench/photo-folders' --work '" + dir.path().string() +
      "' --bin-dir '" + test::BinDir() + "' --crops-args=--no-such-option '" + photos + "' 2>&1");
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.output.find("xvc-crops failed"), std::string::npos) << bad.output;
  const test::CommandResult lone_tag = test::RunCommand(
      "'" + test::SourceDir() + "/bench/photo-folders' --work '" + dir.path().string() +
      "' --bin-dir '" + test::BinDir() + "' --tag one '" + photos + "' 2>&1");
  EXPECT_NE(lone_tag.exit_code, 0);
  EXPECT_NE(lone_tag.output.find("needs --crops-args"), std::string::npos) << lone_tag.output;
}

}  // namespace
}  // namespace xvc
