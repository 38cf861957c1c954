// The example workflows on the bundled kapture fixtures, run with xvc-run as a user would:
// workflows/fixtures-maupertuis.yaml (the same four photos as a COLMAP model and as kapture) and
// workflows/fixtures-kapture-layouts.yaml (berlin's ids with spaces, m1x's rig). Checks what the
// readers and overlap models must agree on, and that a second run skips every unit and leaves the
// catalogue unchanged.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>

#include "geometry/file_util.h"
#include "geometry/pose.h"
#include "pairing/overlap.h"
#include "stages/catalogue/catalogue.h"
#include "stages/catalogue/version.h"
#include "stages/mining/crops_stage.h"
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
  // The report's Scenes table: a crop count per scene, no ARKitScenes frame columns for SfM data.
  const std::string page = ReadFileToString(work + "/report.html");
  EXPECT_NE(page.find("<th>selected</th><th>crop pairs</th><th class='l'>failure</th>"),
            std::string::npos);
  EXPECT_EQ(page.find("<th>frames listed</th>"), std::string::npos);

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

// Names and models a user's disk may hold: a scene folder whose name is not UTF-8 (Latin-1 "café")
// goes through every stage and the report (JSON dumping refused it: type_error.316); a model that
// names an image outside the dataset root fails that scene, naming the path; xvc-sfm refuses a
// --scene that leaves the root; a catalogue nobody may write is still reported.
TEST(FixtureWorkflows, HostileNamesAndPathsAndReadOnlyCatalogue) {
  test::TempDir dir;
  const std::string latin1 = "caf\xe9";
  fs::create_directories(dir.File("raw"));
  fs::copy(test::FixturesDir() + "/kapture/samples/maupertuis/colmap", dir.File("raw/" + latin1),
           fs::copy_options::recursive);
  fs::copy(test::FixturesDir() + "/kapture/samples/maupertuis/colmap", dir.File("raw/escape"),
           fs::copy_options::recursive);
  {
    const std::string images = dir.File("raw/escape/reconstruction/images.txt");
    std::string text = ReadFileToString(images);
    text.replace(text.find(" 1 03.jpg"), 9, " 1 ../../outside.jpg");
    test::WriteText(images, text);
  }
  test::WriteText(dir.File("manifest.yaml"),
                  "name: names\nkind: colmap\nroot: raw\nscene_glob: \"*\"\n");
  const std::string catalogue = dir.File("db/c.sqlite");
  test::CommandResult r =
      test::RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("manifest.yaml")});
  EXPECT_EQ(r.exit_code, 3) << r.output;  // the escaping scene fails, the other goes on
  EXPECT_NE(r.output.find("images/../../outside.jpg' of the model leaves the dataset root"),
            std::string::npos)
      << r.output;
  for (const char* stage : {"visibility", "overlap", "select", "crops"}) {
    r = test::RunStage(stage, {"--catalogue", catalogue, "--no-progress"});
    EXPECT_EQ(r.exit_code, 0) << stage << ": " << r.output;
  }
  {
    Catalogue c(catalogue);
    std::set<std::string> ok;
    for (const SceneRecord& scene : c.Scenes())
      if (scene.status == "ok") ok.insert(scene.name);
    EXPECT_EQ(ok, std::set<std::string>{latin1});
  }
  // The report, run by an unprivileged user on a catalogue in a folder only root may write.
  fs::permissions(dir.path(), fs::perms::all & ~fs::perms::group_write & ~fs::perms::others_write);
  fs::permissions(dir.File("db"), fs::perms::owner_all | fs::perms::group_read |
                                      fs::perms::group_exec | fs::perms::others_read |
                                      fs::perms::others_exec);
  for (const auto& entry : fs::directory_iterator(dir.File("db")))
    fs::permissions(entry.path(), fs::perms::owner_read | fs::perms::owner_write |
                                      fs::perms::group_read | fs::perms::others_read);
  fs::create_directories(dir.File("out"));
  fs::permissions(dir.File("out"), fs::perms::all);
  const std::string as_nobody =
      ::geteuid() == 0 ? "setpriv --reuid=65534 --regid=65534 --clear-groups " : "";
  r = test::RunCommand(as_nobody + "'" + test::BinDir() + "/xvc-report' --catalogue '" + catalogue +
                       "' --out '" + dir.File("out/report.html") + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json report =
      nlohmann::json::parse(ReadFileToString(dir.File("out/report.json")));
  EXPECT_EQ(report["datasets"].size(), 1u);
  EXPECT_NE(ReadFileToString(dir.File("out/report.html")).find("caf"), std::string::npos);
  fs::permissions(dir.File("db"), fs::perms::owner_all);

  // xvc-sfm --scene .. once wrote into the root's parent (and deleted a database.db there).
  r = test::RunStage("sfm", {"--images", dir.File("raw/escape/images"), "--root", dir.File("raw"),
                             "--scene", ".."});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("scene must be one folder name below the root (not '..')"),
            std::string::npos)
      << r.output;
}

// A building captured in several sessions months apart is one scene made of several kapture roots
// (scene_groups): its images carry their root's sessions, so pairs across roots are scored without
// the same-session factor (x0.8) that pairs within a root get, as the paper intends; the IoU itself
// is the same either way. Here the maupertuis photos as two roots ("mapping" and "query").
TEST(FixtureWorkflows, KaptureRootsGroupedIntoOneSceneArePairedAcrossSessions) {
  test::TempDir dir;
  for (const char* name : {"mapping", "query"}) {
    fs::create_directories(dir.File("raw/bldg"));
    fs::copy(test::FixturesDir() + "/kapture/samples/maupertuis/kapture",
             dir.File(std::string("raw/bldg/") + name), fs::copy_options::recursive);
  }
  test::WriteText(dir.File("manifest.yaml"),
                  "name: grouped\nkind: kapture\nroot: raw\nscene_groups:\n  bldg: [bldg/mapping, "
                  "bldg/query]\n");
  const std::string catalogue = dir.File("c.sqlite");
  test::CommandResult r =
      test::RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("manifest.yaml")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("8 images from 2 kapture roots"), std::string::npos) << r.output;
  for (const std::vector<std::string>& step : std::vector<std::vector<std::string>>{
           {"visibility", "--frustum-far-m", "20"}, {"overlap", "--min-iou", "0.05"}}) {
    std::vector<std::string> args(step.begin() + 1, step.end());
    args.insert(args.end(), {"--catalogue", catalogue, "--no-progress"});
    r = test::RunStage(step[0], args);
    ASSERT_EQ(r.exit_code, 0) << step[0] << ": " << r.output;
  }
  Catalogue c(catalogue);
  const std::vector<SceneRecord> scenes = c.Scenes("grouped");
  ASSERT_EQ(scenes.size(), 1u);
  EXPECT_EQ(scenes[0].geometry_path, "");
  std::map<int64_t, ImageRecord> images;
  std::set<std::string> sessions;
  for (const ImageRecord& image : c.Images(scenes[0].scene_id)) {
    images[image.image_id] = image;
    sessions.insert(image.session);
  }
  EXPECT_EQ(sessions, (std::set<std::string>{"bldg/mapping#0", "bldg/query#0"}));
  // Pair (photo a, photo b) within one root and across roots: same IoU, score / 0.8 across.
  std::map<std::pair<std::string, std::string>, std::vector<PairRecord>> by_photos;
  for (const PairRecord& pair : c.Pairs(scenes[0].scene_id)) {
    const std::string a = fs::path(images.at(pair.image1_id).path).filename().string();
    const std::string b = fs::path(images.at(pair.image2_id).path).filename().string();
    if (a == b) continue;
    by_photos[std::minmax(a, b)].push_back(pair);
  }
  int compared = 0;
  for (const auto& [photos, pairs] : by_photos) {
    std::vector<double> within, across;
    for (const PairRecord& pair : pairs) {
      const bool same = images.at(pair.image1_id).session == images.at(pair.image2_id).session;
      (same ? within : across).push_back(pair.score);
      for (const PairRecord& other : pairs) EXPECT_NEAR(pair.iou, other.iou, 1e-6);
    }
    if (within.empty() || across.empty()) continue;
    for (double w : within)
      for (double a : across) EXPECT_NEAR(a * 0.8, w, 1e-6) << photos.first << " " << photos.second;
    ++compared;
  }
  EXPECT_GE(compared, 3);
  // A group root that is not a kapture root fails that scene, naming it.
  test::WriteText(dir.File("bad.yaml"),
                  "name: bad\nkind: kapture\nroot: raw\nscene_groups:\n  bldg: [bldg/mapping, "
                  "bldg/nosuch]\n");
  r = test::RunStage("ingest",
                     {"--catalogue", dir.File("bad.sqlite"), "--manifest", dir.File("bad.yaml")});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("bldg/nosuch: not a kapture root"), std::string::npos) << r.output;
}

// The benchmark leakage guard on real photos: the bundled Sacré-Cœur scene copied to the folder
// names of MegaDepth-1500's test scenes (0015, 0022) is never mined under kind megadepth, a
// manifest's exclude_scenes adds its own, exclude_benchmarks: false mines them, and the report's
// leakage table names each; crops imported from a release file whose scenes are benchmark test
// scenes (as users found in CroCo v2's released MegaDepth crops) are shown as a leak.
TEST(FixtureWorkflows, BenchmarkTestScenesAreNeverMined) {
  test::TempDir dir;
  fs::create_directories(dir.File("raw"));
  for (const char* scene : {"0015", "0022", "0100", "0200"})
    fs::copy(test::FixturesDir() + "/real-photos/megadepth-layout/0001",
             dir.File(std::string("raw/") + scene), fs::copy_options::recursive);
  test::WriteText(dir.File("m.yaml"),
                  "name: md\nkind: megadepth\nroot: raw\nscene_glob: \"*\"\n"
                  "exclude_scenes: [\"0200\"]\n");
  const std::string catalogue = dir.File("c.sqlite");
  test::CommandResult r =
      test::RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("m.yaml")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("md/0015: not mined: test scene of MegaDepth-1500"), std::string::npos)
      << r.output;
  {
    Catalogue c(catalogue);
    std::set<std::string> ingested;
    for (const SceneRecord& scene : c.Scenes()) ingested.insert(scene.name.substr(0, 4));
    EXPECT_EQ(ingested, std::set<std::string>{"0100"});
    const auto excluded = c.ExcludedScenes("md");
    ASSERT_EQ(excluded.size(), 3u);
    EXPECT_EQ(excluded.at("0200"), "excluded by the manifest");
    EXPECT_NE(excluded.at("0022").find("MegaDepth-1500"), std::string::npos);
  }
  // Mined anyway (exclude_benchmarks: false), then excluded again: the scene and everything
  // computed from it leave the catalogue.
  test::WriteText(dir.File("all.yaml"),
                  "name: md\nkind: megadepth\nroot: raw\nscene_glob: \"*\"\n"
                  "exclude_benchmarks: false\n");
  r = test::RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("all.yaml")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(Catalogue(catalogue).Scenes().size(), 4u);
  r = test::RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("m.yaml")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("md/0015/0: now excluded"), std::string::npos) << r.output;
  EXPECT_EQ(Catalogue(catalogue).Scenes().size(), 1u);

  // Imported crops whose scenes are MegaDepth-1500's: the report flags them.
  test::WriteText(dir.File("release.txt"),
                  "0015/images/a.jpg, 0015/images/b.jpg, 0\n1, 101, 2, 102, 3, 103, 4, 104\n"
                  "0100/images/a.jpg, 0100/images/b.jpg, 0\n1, 101, 2, 102, 3, 103, 4, 104\n");
  r = test::RunStage("import-crops", {"--catalogue", catalogue, "--crops", dir.File("release.txt"),
                                      "--dataset", "naver-megadepth", "--root", dir.File("raw")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::RunStage("report", {"--catalogue", catalogue, "--out", dir.File("report.html")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json report = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
  std::map<std::string, nlohmann::json> leakage;
  for (const auto& d : report["datasets"]) leakage[d["name"]] = d["leakage"];
  EXPECT_EQ(leakage["md"]["excluded"].size(), 3u);
  EXPECT_EQ(leakage["md"]["present"].size(), 0u);
  ASSERT_EQ(leakage["naver-megadepth"]["present"].size(), 1u);
  EXPECT_EQ(leakage["naver-megadepth"]["present"][0]["scene"], "0015");
  EXPECT_EQ(report["xvc_version"], XvcVersion());
  EXPECT_EQ(report["catalogue_written_by"], XvcVersion());
  const std::string html = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(html.find("<h2>Benchmark leakage</h2>"), std::string::npos);
  EXPECT_NE(html.find("<b>in the catalogue</b>"), std::string::npos);
}

// xvc-import-crops tells an image that is not there from one that is there but unreadable.
TEST(FixtureWorkflows, ImportCropsTellsMissingFromUnreadableImages) {
  test::TempDir dir;
  fs::create_directories(dir.File("root/s"));
  test::WriteText(dir.File("root/s/bad.jpg"), "not a JPEG at all");
  test::WriteText(dir.File("release.txt"),
                  "s/bad.jpg, s/none.jpg, 0\n1, 101, 2, 102, 3, 103, 4, 104\n");
  const test::CommandResult r = test::RunStage(
      "import-crops", {"--catalogue", dir.File("c.sqlite"), "--crops", dir.File("release.txt"),
                       "--dataset", "d", "--root", dir.File("root")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("(1 not found and 1 unreadable under"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(dir.File("root/s/bad.jpg") + ":byte 0: neither a PNG nor a JPEG"),
            std::string::npos)
      << r.output;
}

// Every binary answers --version with its name and xvc's version, and exits 0.
TEST(FixtureWorkflows, EveryBinaryPrintsItsVersion) {
  int checked = 0;
  for (const auto& entry : fs::directory_iterator(test::BinDir())) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("xvc-", 0) != 0) continue;
    const test::CommandResult r = test::RunCommand("'" + entry.path().string() + "' --version");
    EXPECT_EQ(r.exit_code, 0) << name << ": " << r.output;
    EXPECT_NE(r.output.find(name + " (xvc " + XvcVersion() + ")"), std::string::npos)
        << name << ": " << r.output;
    ++checked;
  }
  EXPECT_GE(checked, 15);
}

}  // namespace
}  // namespace xvc

namespace xvc {
namespace {

// Command-line conventions on every binary: --help shows the program's name in its usage line,
// each option's default, examples and the program's own exit codes (3 only where units can fail),
// flags print as flags; a mistyped option gets the closest one suggested, also when a required
// option is missing because of it; an error is printed once, naming the option as the user typed
// it.
TEST(CommandLine, HelpDefaultsExitCodesSuggestionsAndErrorsInTheUsersWords) {
  const std::set<std::string> per_unit = {"xvc-crops",   "xvc-extract",    "xvc-ingest",
                                          "xvc-overlap", "xvc-render",     "xvc-run",
                                          "xvc-select",  "xvc-visibility", "xvc-evaluate"};
  int checked = 0;
  for (const auto& entry : fs::directory_iterator(test::BinDir())) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("xvc-", 0) != 0) continue;
    const test::CommandResult r = test::RunCommand("'" + entry.path().string() + "' --help");
    EXPECT_EQ(r.exit_code, 0) << name << ": " << r.output;
    EXPECT_NE(r.output.find("Usage: " + name + " "), std::string::npos) << name << ": " << r.output;
    EXPECT_NE(r.output.find("Example"), std::string::npos) << name << ": " << r.output;
    EXPECT_NE(r.output.find(":\n  " + name + " "), std::string::npos) << name << ": " << r.output;
    EXPECT_NE(r.output.find("Exit codes: 0 done"), std::string::npos) << name;
    EXPECT_EQ(r.output.find("3 ran, but some units failed") != std::string::npos,
              per_unit.count(name) == 1)
        << name << ": " << r.output;
    EXPECT_EQ(r.output.find("{false}"), std::string::npos) << name << ": " << r.output;
    EXPECT_EQ(r.output.find("{true}"), std::string::npos) << name << ": " << r.output;
    ++checked;
  }
  EXPECT_GE(checked, 15);
  const test::CommandResult help = test::RunStage("select", {"--help"});
  for (const char* shown : {"--min-score FLOAT=0.1", "--threads INT=0", "--log-level TEXT=info"})
    EXPECT_NE(help.output.find(shown), std::string::npos) << shown << "\n" << help.output;

  test::TempDir dir;
  test::CommandResult r =
      test::RunStage("select", {"--catalogue", dir.File("c.sqlite"), "--min-scor", "0.2"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown option --min-scor; did you mean --min-score?"),
            std::string::npos)
      << r.output;
  r = test::RunStage("crops", {"--catalogue", dir.File("c.sqlite"), "--densfy"});
  EXPECT_NE(r.output.find("did you mean --densify?"), std::string::npos) << r.output;
  // CLI11 finds the missing --catalogue first; the typo that caused it is what the user needs.
  r = test::RunStage("overlap", {"--catalog", dir.File("c.sqlite")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown option --catalog; did you mean --catalogue?"), std::string::npos)
      << r.output;

  // A value an options struct refuses: named as the option, printed once.
  const std::string catalogue = dir.File("m.sqlite");
  r = test::RunStage("ingest",
                     {"--catalogue", catalogue, "--manifest",
                      test::SourceDir() + "/data-manifests/fixture-maupertuis-colmap.yaml"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::RunStage("select", {"--catalogue", catalogue, "--suppress-iou", "1.5"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--suppress-iou must be in [0, 1]"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("suppress_iou"), std::string::npos) << r.output;
  size_t errors = 0;
  for (size_t at = r.output.find("error"); at != std::string::npos;
       at = r.output.find("error", at + 1))
    ++errors;
  EXPECT_EQ(errors, 1u) << r.output;
}

}  // namespace
}  // namespace xvc
