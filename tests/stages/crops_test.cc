// The crop stages end to end on the bundled rendered scenes (the demo's three rooms, rendered as
// the demo renders them), where every pixel's true correspondence is known.
#include "cropping/crops.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>
#include <tuple>

#include "cropping/extract.h"
#include "cropping/tracks.h"
#include "geometry/file_util.h"
#include "stages/catalogue/catalogue.h"
#include "stages/mining/crops_stage.h"
#include "stages/mining/scene_tracks.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

// The projected judge's input on a known camera: image 2 is a 100x80 pinhole (f 100, centre (50,
// 40)) at the world origin, so a point (x, y, z) lands at (50 + 100 x / z, 40 + 100 y / z). Points
// behind the camera, outside the image or missing from the model give no correspondence; the
// image-1 pixel is kept as observed.
// The crops configuration (what resumability keys on) names the DeepMatching settings only where
// DeepMatching runs, and its alignment settings only where those are used: catalogues cut without
// them keep their crops.
TEST(CropsConfiguration, DeepMatchingKeysOnlyWhereUsed) {
  CropsStageOptions options;
  EXPECT_FALSE(options.ToJson()["matching"].contains("deep"));
  options.matching.deep_matching = true;
  nlohmann::json json = options.ToJson();
  ASSERT_TRUE(json["matching"].contains("deep"));
  EXPECT_FALSE(json["matching"]["deep"].contains("align"));
  options.matching.deep_model_epipolar = true;
  json = options.ToJson();
  EXPECT_EQ(json["matching"]["deep"]["model_epipolar"], true);
  EXPECT_EQ(json["matching"]["deep"]["align"], false);
  options.matching.deep_align = true;
  options.matching.deep_align_min_rotation_deg = 30;
  json = options.ToJson();
  EXPECT_EQ(json["matching"]["deep"]["align"], true);
  EXPECT_EQ(json["matching"]["deep"]["align_min_rotation_deg"], 30.0);
  EXPECT_NE(options.ToJson().dump(), CropsStageOptions().ToJson().dump());
}

TEST(ProjectedJudge, ProjectsEvaluationPointsIntoImage2) {
  ImageRecord image2;
  image2.camera_model = "PINHOLE";
  image2.width = 100;
  image2.height = 80;
  image2.params = {100, 100, 50, 40};
  const std::unordered_map<int64_t, Eigen::Vector3d> points = {
      {1, {0.1, -0.2, 2.0}},   // (55, 30)
      {2, {0.0, 0.0, -1.0}},   // behind
      {3, {2.0, 0.0, 1.0}},    // (250, 40): outside
      {5, {-0.4, 0.3, 1.0}}};  // (10, 70)
  const std::vector<Observation> evaluation1 = {
      {{5.5f, 6.5f}, 1}, {{7.5f, 8.5f}, 2}, {{9.5f, 1.5f}, 3}, {{3.5f, 3.5f}, 4}, {{20, 21}, 5}};
  const std::vector<Correspondence> projected = ProjectIntoImage(evaluation1, points, image2);
  ASSERT_EQ(projected.size(), 2u);
  EXPECT_EQ(projected[0].pixel1, Eigen::Vector2f(5.5f, 6.5f));
  EXPECT_NEAR(projected[0].pixel2.x(), 55, 1e-4);
  EXPECT_NEAR(projected[0].pixel2.y(), 30, 1e-4);
  EXPECT_NEAR(projected[1].pixel2.x(), 10, 1e-4);
  EXPECT_NEAR(projected[1].pixel2.y(), 70, 1e-4);
  // Scored as the held-out tracks are: of crop 1's points in view of image 2, the share in crop 2.
  const CropRect rect1{0, 0, 30, 30};
  const CropTrackScore both =
      ScoreCropWithTracks(evaluation1, projected, rect1, CropRect{0, 0, 100, 80});
  EXPECT_EQ(both.in_crop1, 5);
  EXPECT_EQ(both.covisible, 2);
  EXPECT_EQ(both.precision(), 1.0);
  const CropTrackScore one =
      ScoreCropWithTracks(evaluation1, projected, rect1, CropRect{40, 20, 70, 50});
  EXPECT_EQ(one.precision(), 0.5);
}

class CropStages : public ::testing::Test {
 protected:
  // Renders the demo scenes once and mines their pairs up to selection.
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    const std::string root = dir_->File("raw");
    test::CommandResult r =
        RunStage("render", {"--root", root, "--frames", "120", "--fps", "10", "--cell-m", "0.05",
                            "--log-level", "warn", "--no-progress", "--scenes", "42000001",
                            "42000002", "42000003"});
    ASSERT_EQ(r.exit_code, 0) << r.output;
    test::WriteText(dir_->File("manifest.yaml"),
                    "name: demo\nkind: arkitscenes\nroot: raw\nscenes: [\"42000001\", "
                    "\"42000002\", \"42000003\"]\n");
    const std::string catalogue = dir_->File("base.sqlite");
    for (const std::vector<std::string>& step : std::vector<std::vector<std::string>>{
             {"ingest", "--manifest", dir_->File("manifest.yaml"), "--frames-asset", "vga_wide",
              "--subsampling", "motion"},
             {"visibility"},
             {"overlap", "--min-iou", "0.05"},
             {"select"}}) {
      std::vector<std::string> args(step.begin() + 1, step.end());
      args.insert(args.end(), {"--catalogue", catalogue, "--no-progress", "--log-level", "warn"});
      r = RunStage(step[0], args);
      ASSERT_EQ(r.exit_code, 0) << step[0] << ": " << r.output;
    }
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  // A fresh copy of the mined catalogue for one test.
  static std::string CopyOfBase(const test::TempDir& into) {
    const std::string path = into.File("c.sqlite");
    fs::copy_file(dir_->File("base.sqlite"), path);
    return path;
  }
  static std::vector<double> TrueShares(const std::string& catalogue) {
    Catalogue c(catalogue);
    Statement s = c.db().Prepare("SELECT true_share FROM crops ORDER BY true_share");
    std::vector<double> shares;
    while (s.Step()) shares.push_back(s.ColumnIsNull(0) ? -1 : s.ColumnDouble(0));
    return shares;
  }
  static test::TempDir* dir_;
};
test::TempDir* CropStages::dir_ = nullptr;

double Median(const std::vector<double>& sorted) { return sorted[sorted.size() / 2]; }

// The bar: median true share >= 0.6 and none below 0.25 with geometry; >= 0.5 median with
// image matching alone. Also: every crop inside its image, kept crops disjoint in image 1, one
// crop_pairs row per selected pair.
TEST_F(CropStages, GroundTruthShareOnTheRenderedScenes) {
  test::TempDir dir;
  const std::string catalogue = CopyOfBase(dir);
  test::CommandResult r = RunStage("crops", {"--catalogue", catalogue, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<double> geometry = TrueShares(catalogue);
  ASSERT_GE(geometry.size(), 30u);
  EXPECT_GE(geometry.front(), 0.25);
  EXPECT_GE(Median(geometry), 0.9);
  std::printf("geometry: %zu crops, true share min %.3f median %.3f\n", geometry.size(),
              geometry.front(), Median(geometry));
  {
    Catalogue c(catalogue);
    Statement pairs = c.db().Prepare(
        "SELECT (SELECT COUNT(*) FROM pairs WHERE selected), (SELECT COUNT(*) FROM crop_pairs), "
        "(SELECT COUNT(*) FROM crop_pairs WHERE source = 'geometry')");
    pairs.Step();
    EXPECT_EQ(pairs.ColumnInt(0), pairs.ColumnInt(1));
    EXPECT_EQ(pairs.ColumnInt(1), pairs.ColumnInt(2));
    for (const SceneRecord& scene : c.Scenes()) {
      std::map<int64_t, ImageRecord> images;
      for (const ImageRecord& image : c.Images(scene.scene_id)) images[image.image_id] = image;
      std::map<int64_t, PairRecord> pair_of;
      for (const PairRecord& p : c.Pairs(scene.scene_id)) pair_of[p.pair_id] = p;
      std::map<int64_t, std::vector<CropRect>> kept;
      for (const CropRecord& crop : c.Crops(scene.scene_id)) {
        const PairRecord& p = pair_of.at(crop.pair_id);
        EXPECT_TRUE(p.selected);
        const ImageRecord& a = images.at(p.image1_id);
        const ImageRecord& b = images.at(p.image2_id);
        EXPECT_TRUE(crop.rect1.InsideImage(a.width, a.height));
        EXPECT_TRUE(crop.rect2.InsideImage(b.width, b.height));
        EXPECT_EQ(crop.rect2.width(), crop.rect2.height());
        for (const CropRect& other : kept[crop.pair_id]) EXPECT_FALSE(other.Overlaps(crop.rect1));
        kept[crop.pair_id].push_back(crop.rect1);
      }
    }
  }
  r = RunStage("crops",
               {"--catalogue", catalogue, "--no-progress", "--source", "matching", "--force"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<double> matching = TrueShares(catalogue);
  ASSERT_GE(matching.size(), 15u);
  EXPECT_GE(Median(matching), 0.5);
  std::printf("matching: %zu crops, true share min %.3f median %.3f\n", matching.size(),
              matching.front(), Median(matching));
}

// Extraction writes CroCo's layout; the check command finds missing and orphaned files; export then
// import then extract reproduces the same crops, byte for byte.
// At ARKitScenes' lowres_wide size (256x192) the crops are small (96 px at half the short side)
// and the ground truth must hold as well.
TEST(CropStagesLowRes, GroundTruthShareAt256x192) {
  test::TempDir dir;
  test::CommandResult r =
      RunStage("render", {"--root", dir.File("raw"), "--frames", "80", "--fps", "10", "--cell-m",
                          "0.05", "--width", "256", "--height", "192", "--no-lowres", "--log-level",
                          "warn", "--no-progress", "--scenes", "42000001", "42000002"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  test::WriteText(dir.File("manifest.yaml"),
                  "name: lowres\nkind: arkitscenes\nroot: raw\nscenes: [\"42000001\", "
                  "\"42000002\"]\n");
  const std::string catalogue = dir.File("c.sqlite");
  for (const std::vector<std::string>& step : std::vector<std::vector<std::string>>{
           {"ingest", "--manifest", dir.File("manifest.yaml"), "--frames-asset", "vga_wide",
            "--subsampling", "motion"},
           {"visibility"},
           {"overlap", "--min-iou", "0.05"},
           {"select"},
           {"crops"}}) {
    std::vector<std::string> args(step.begin() + 1, step.end());
    args.insert(args.end(), {"--catalogue", catalogue, "--no-progress", "--log-level", "warn"});
    r = RunStage(step[0], args);
    ASSERT_EQ(r.exit_code, 0) << step[0] << ": " << r.output;
  }
  Catalogue c(catalogue);
  Statement s = c.db().Prepare(
      "SELECT true_share FROM crops WHERE true_share IS NOT NULL "
      "ORDER BY true_share");
  std::vector<double> shares;
  while (s.Step()) shares.push_back(s.ColumnDouble(0));
  ASSERT_GE(shares.size(), 20u);
  std::printf("[figures] 256x192: %zu crops, true share min %.3f median %.3f\n", shares.size(),
              shares.front(), Median(shares));
  EXPECT_GE(Median(shares), 0.7);
}

TEST_F(CropStages, ExtractCheckExportImportRoundTrip) {
  test::TempDir dir;
  const std::string catalogue = CopyOfBase(dir);
  ASSERT_EQ(RunStage("crops", {"--catalogue", catalogue, "--no-progress"}).exit_code, 0);
  const std::string out = dir.File("crops");
  test::CommandResult r =
      RunStage("extract", {"--catalogue", catalogue, "--out", out, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<std::string> listing = ReadLines(out + "/listing.txt");
  ASSERT_GE(listing.size(), 31u);
  EXPECT_EQ(listing[0], "# pair_path");
  for (size_t k = 1; k < listing.size(); ++k) {
    for (const char* suffix : {"_1.jpg", "_2.jpg"}) {
      const cv::Mat image = cv::imread(out + "/" + listing[k] + suffix);
      ASSERT_FALSE(image.empty()) << listing[k] << suffix;
      EXPECT_EQ(image.size(), cv::Size(256, 256));
    }
  }
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  // A rerun with the same configuration skips every unit and leaves the files as they are.
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--no-progress"});
  EXPECT_NE(r.output.find("0 done, 3 skipped"), std::string::npos) << r.output;

  fs::remove(out + "/" + listing[1] + "_2.jpg");
  // Files xvc did not write are reported, never removed (prune once deleted a dataset's photos
  // when --out was the dataset root); nor are temporaries that are not xvc's.
  test::WriteText(out + "/stray_1.jpg", "x");
  test::WriteText(out + "/notes.txt.tmp.12345", "someone else's");
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check"});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("missing: " + out + "/" + listing[1] + "_2.jpg"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("not written by xvc (left alone): " + out + "/stray_1.jpg"),
            std::string::npos)
      << r.output;
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check", "--prune"});
  EXPECT_TRUE(fs::exists(out + "/stray_1.jpg"));
  // A temporary of a file xvc records, left by a killed run, is removed by the next run: one of
  // this host and PID namespace whose writer (pid and start time) is gone, or one in the format
  // of earlier versions. Another host's (or container's) is left alone while it is recent: its
  // writer may be running there; after a day untouched it goes.
  const std::string tag = TemporaryOwnerTag();  // <pid>.<start>.<host>.<namespace>
  const std::string here = tag.substr(tag.find('.', tag.find('.') + 1) + 1);
  const std::string base = out + "/" + listing[2] + "_1.jpg";
  const std::string dead = base + ".tmp.999999999.12345." + here;
  const std::string legacy = base + ".tmp.999999999";
  const std::string elsewhere = base + ".tmp.4242.777.another-host.4026531836";
  const std::string old_elsewhere = out + "/" + listing[3] + "_2.jpg.tmp.4243.778.another-host.1";
  for (const std::string& path : {dead, legacy, elsewhere, old_elsewhere})
    test::WriteText(path, "half a JPEG");
  fs::last_write_time(old_elsewhere, fs::file_time_type::clock::now() - std::chrono::hours(30));
  ASSERT_EQ(
      RunStage("extract", {"--catalogue", catalogue, "--out", out, "--force", "--no-progress"})
          .exit_code,
      0);
  EXPECT_FALSE(fs::exists(dead));
  EXPECT_FALSE(fs::exists(legacy));
  EXPECT_FALSE(fs::exists(old_elsewhere));
  EXPECT_TRUE(fs::exists(elsewhere)) << "another host's writer may still be writing it";
  fs::remove(elsewhere);
  EXPECT_EQ(RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check"}).exit_code, 0);
  EXPECT_TRUE(fs::exists(out + "/notes.txt.tmp.12345"));
  EXPECT_TRUE(fs::exists(out + "/stray_1.jpg"));
  fs::remove(out + "/stray_1.jpg");
  fs::remove(out + "/notes.txt.tmp.12345");

  // The report's crop section: counts, ground truth and a gallery of extracted pairs.
  r = RunStage("report", {"--catalogue", catalogue, "--out", dir.File("report.html")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  {
    const nlohmann::json report = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
    const auto& crops = report["datasets"][0]["crops"];
    EXPECT_EQ(crops["extracted"].get<size_t>(), listing.size() - 1);
    EXPECT_GE(crops["true_share"]["median"].get<double>(), 0.6);
    EXPECT_EQ(crops["gallery"].size(), 12u);
    const std::string html = ReadFileToString(dir.File("report.html"));
    EXPECT_NE(html.find("data:image/jpeg;base64,/9j/"), std::string::npos);
  }

  // Export, import into a new catalogue, extract from there, export again.
  const std::string release = dir.File("crops_release.txt");
  r = RunStage("export", {"--catalogue", catalogue, "--out", release});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string imported = dir.File("imported.sqlite");
  r = RunStage("import-crops", {"--catalogue", imported, "--crops", release, "--dataset", "again",
                                "--root", dir_->File("raw")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 scenes"), std::string::npos) << r.output;
  const std::string release2 = dir.File("crops_release2.txt");
  ASSERT_EQ(RunStage("export", {"--catalogue", imported, "--out", release2}).exit_code, 0);
  std::vector<std::string> a = ReadLines(release), b = ReadLines(release2);
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 1; k < a.size(); ++k)
    EXPECT_EQ(a[k], b[k]) << "line " << k + 1;  // line 1 names the dataset
  // Other stages leave imported scenes alone; extraction cuts the same pixels.
  r = RunStage("overlap", {"--catalogue", imported, "--no-progress"});
  EXPECT_NE(r.output.find("3 not eligible"), std::string::npos) << r.output;
  const std::string out2 = dir.File("crops2");
  r = RunStage("extract", {"--catalogue", imported, "--out", out2, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<std::string> listing2 = ReadLines(out2 + "/listing.txt");
  ASSERT_EQ(listing2.size(), listing.size());
  // The two datasets' crops have other names (the dataset is part of a crop's name) but the same
  // pixels.
  std::multiset<std::string> pixels, pixels2;
  for (size_t k = 1; k < listing.size(); ++k) {
    pixels.insert(ReadFileToString(out + "/" + listing[k] + "_1.jpg") +
                  ReadFileToString(out + "/" + listing[k] + "_2.jpg"));
    pixels2.insert(ReadFileToString(out2 + "/" + listing2[k] + "_1.jpg") +
                   ReadFileToString(out2 + "/" + listing2[k] + "_2.jpg"));
  }
  EXPECT_TRUE(pixels == pixels2);
}

// One crop line in a canonical orientation: the pair's images in name order, the rectangles and
// rotation to match. (img1, img2, rotation, "l1, r1, t1, b1, l2, r2, t2, b2").
using CanonicalCrop = std::tuple<std::string, std::string, int, std::string>;
std::multiset<CanonicalCrop> CanonicalCrops(const std::vector<ReleaseCropPair>& pairs) {
  std::multiset<CanonicalCrop> crops;
  auto text = [](const CropRect& a, const CropRect& b) {
    std::ostringstream out;
    out << a.left << ", " << a.right << ", " << a.top << ", " << a.bottom << ", " << b.left << ", "
        << b.right << ", " << b.top << ", " << b.bottom;
    return out.str();
  };
  for (const ReleaseCropPair& pair : pairs) {
    for (const auto& [rect1, rect2] : pair.crops) {
      if (pair.image1 < pair.image2)
        crops.insert(
            {pair.image1, pair.image2, SnapRotationDeg(pair.rotation_deg), text(rect1, rect2)});
      else
        crops.insert(
            {pair.image2, pair.image1, InverseQuarterTurn(pair.rotation_deg), text(rect2, rect1)});
    }
  }
  return crops;
}

// A crops_release.txt that lists each pair in both orders (and once more with another rotation)
// imports with every crop on its own images and with its own rotation: exporting gives the same
// crops, and extraction cuts what the lines say. (Before, the pair's single 'reversed' flag was
// applied to all its crops: half of them landed on the wrong image.)
TEST_F(CropStages, ImportKeepsEachHeadersOrientationAndRotation) {
  test::TempDir dir;
  const std::string catalogue = CopyOfBase(dir);
  ASSERT_EQ(RunStage("crops", {"--catalogue", catalogue, "--no-progress"}).exit_code, 0);
  const std::string release = dir.File("release.txt");
  ASSERT_EQ(RunStage("export", {"--catalogue", catalogue, "--out", release}).exit_code, 0);
  const std::vector<ReleaseCropPair> mined = ReadCropsRelease(release);
  ASSERT_GE(mined.size(), 10u);
  // Each pair: its first crops as mined, the others under a header naming the images the other
  // way round (rectangles swapped, rotation inverted), then one more crop turned by 90 degrees.
  std::vector<ReleaseCropPair> doubled;
  int flipped = 0;
  for (const ReleaseCropPair& pair : mined) {
    if (pair.crops.size() < 2) continue;
    ReleaseCropPair first = pair, second;
    first.crops.resize(pair.crops.size() / 2);
    second.image1 = pair.image2;
    second.image2 = pair.image1;
    second.rotation_deg = InverseQuarterTurn(pair.rotation_deg);
    for (size_t k = pair.crops.size() / 2; k < pair.crops.size(); ++k)
      second.crops.emplace_back(pair.crops[k].second, pair.crops[k].first);
    flipped += static_cast<int>(second.crops.size());
    ReleaseCropPair turned = pair;
    turned.rotation_deg = (SnapRotationDeg(pair.rotation_deg) + 90) % 360;
    turned.crops.resize(1);
    doubled.push_back(first);
    doubled.push_back(second);
    doubled.push_back(turned);
  }
  ASSERT_GE(flipped, 10);
  const std::string input = dir.File("doubled.txt");
  WriteCropsRelease(input, doubled);
  const std::string imported = dir.File("imported.sqlite");
  test::CommandResult r =
      RunStage("import-crops", {"--catalogue", imported, "--crops", input, "--dataset", "again",
                                "--root", dir_->File("raw")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("other order than its first header"), std::string::npos) << r.output;
  const std::string exported = dir.File("exported.txt");
  ASSERT_EQ(RunStage("export", {"--catalogue", imported, "--out", exported}).exit_code, 0);
  EXPECT_TRUE(CanonicalCrops(ReadCropsRelease(exported)) == CanonicalCrops(doubled));

  // Extraction: no crop falls outside its image, and each pair of files is what its line cuts
  // (canonical orientation: crop 1 from the first image unturned, crop 2 turned).
  const std::string out = dir.File("crops");
  r = RunStage("extract", {"--catalogue", imported, "--out", out, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("crop outside the image"), std::string::npos) << r.output;
  Catalogue c(imported);
  Statement s = c.db().Prepare(
      "SELECT i1.path, i2.path, cp.reversed, c.rotation, l1, t1, r1, b1, l2, t2, r2, b2, "
      "xvc_resolve(c.path1), xvc_resolve(c.path2) FROM crops c JOIN pairs p USING (pair_id) "
      "JOIN crop_pairs cp USING "
      "(pair_id) JOIN images i1 ON i1.image_id = p.image1_id JOIN images i2 ON i2.image_id = "
      "p.image2_id");
  int checked = 0;
  std::map<std::string, cv::Mat> decoded;
  auto image = [&](const std::string& path) -> const cv::Mat& {
    auto it = decoded.find(path);
    if (it == decoded.end())
      it = decoded.emplace(path, cv::imread(dir_->File("raw/" + path), cv::IMREAD_COLOR)).first;
    return it->second;
  };
  while (s.Step()) {
    const bool swap = s.ColumnInt(2) != 0;
    const std::string first = s.ColumnText(swap ? 1 : 0), second = s.ColumnText(swap ? 0 : 1);
    auto v = [&](int column) { return static_cast<int>(s.ColumnInt(column)); };
    const CropRect rect1{v(4), v(5), v(6), v(7)}, rect2{v(8), v(9), v(10), v(11)};
    const cv::Mat expected1 = PrepareCrop(image(first), rect1, 0, 256);
    const cv::Mat expected2 = PrepareCrop(image(second), rect2, v(3), 256);
    const cv::Mat got1 = cv::imread(s.ColumnText(12)), got2 = cv::imread(s.ColumnText(13));
    ASSERT_FALSE(got1.empty() || got2.empty());
    // JPEG noise only: a crop from the wrong image or turned wrongly differs by tens of levels.
    EXPECT_LT(cv::norm(got1, expected1, cv::NORM_L1) / got1.total() / 3, 3.0);
    EXPECT_LT(cv::norm(got2, expected2, cv::NORM_L1) / got2.total() / 3, 3.0);
    ++checked;
  }
  EXPECT_EQ(checked, static_cast<int>(CanonicalCrops(doubled).size()));
}

// Shards extracting into one folder: crop files are named after what the crops are, so nothing
// collides; listing.txt is the union of the shards' parts and equals a single run's; a shard's
// prune leaves the other shard's files alone. A crops rerun leaves no stale files behind.
TEST_F(CropStages, ShardsShareAnExtractFolderAndRerunsLeaveNoStaleFiles) {
  test::TempDir dir;
  const std::string single = CopyOfBase(dir);
  ASSERT_EQ(RunStage("crops", {"--catalogue", single, "--no-progress"}).exit_code, 0);
  const std::string shard0 = dir.File("shard0.sqlite"), shard1 = dir.File("shard1.sqlite");
  fs::copy_file(single, shard0);
  fs::copy_file(single, shard1);
  const std::string out = dir.File("shared"), out_single = dir.File("single");
  for (const auto& [catalogue, shard] :
       std::vector<std::pair<std::string, std::string>>{{shard0, "0/2"}, {shard1, "1/2"}}) {
    const test::CommandResult r = RunStage(
        "extract", {"--catalogue", catalogue, "--out", out, "--shard", shard, "--no-progress"});
    ASSERT_EQ(r.exit_code, 0) << r.output;
  }
  test::CommandResult r =
      RunStage("extract", {"--catalogue", single, "--out", out_single, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<std::string> listing = ReadLines(out_single + "/listing.txt");
  ASSERT_GE(listing.size(), 31u);
  EXPECT_EQ(ReadLines(out + "/listing.txt"), listing);
  for (size_t k = 1; k < listing.size(); ++k)
    for (const char* suffix : {"_1.jpg", "_2.jpg"})
      EXPECT_EQ(ReadFileToString(out + "/" + listing[k] + suffix),
                ReadFileToString(out_single + "/" + listing[k] + suffix));
  // Shard 0's check sees shard 1's files as not its own and leaves them.
  r = RunStage("extract", {"--catalogue", shard0, "--out", out, "--check", "--prune"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  for (size_t k = 1; k < listing.size(); ++k)
    EXPECT_TRUE(fs::exists(out + "/" + listing[k] + "_1.jpg")) << listing[k];

  // Crops redone with other settings: extraction removes the files of the crops that are gone
  // (recorded as its own) and the check finds nothing orphaned.
  r = RunStage("crops", {"--catalogue", single, "--no-progress", "--crop-shares", "0.5"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = RunStage("extract", {"--catalogue", single, "--out", out_single, "--no-progress"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("stale files of earlier runs removed"), std::string::npos) << r.output;
  r = RunStage("extract", {"--catalogue", single, "--out", out_single, "--check"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("0 orphaned"), std::string::npos) << r.output;
  size_t files = 0;
  for (const auto& entry : fs::recursive_directory_iterator(out_single))
    if (entry.path().extension() == ".jpg") ++files;
  EXPECT_EQ(files, 2 * (ReadLines(out_single + "/listing.txt").size() - 1));
}

// xvc-merge: a dataset of the same name at another root is refused; a failed copy of a scene
// does not replace a good one; merging the same input twice changes nothing, crop ids included.
TEST_F(CropStages, MergeRefusesConflictsKeepsGoodScenesAndIsIdempotent) {
  test::TempDir dir;
  const std::string good = CopyOfBase(dir);
  ASSERT_EQ(RunStage("crops", {"--catalogue", good, "--no-progress"}).exit_code, 0);
  const std::string merged = dir.File("merged.sqlite");
  ASSERT_EQ(RunStage("merge", {"--into", merged, good}).exit_code, 0);
  auto crop_ids = [&](const std::string& path) {
    Catalogue c(path);
    Statement s = c.db().Prepare(
        "SELECT s.name, c.crop_id, c.l1, c.t1 FROM crops c JOIN pairs p USING (pair_id) JOIN "
        "scenes s ON s.scene_id = p.scene_id ORDER BY c.crop_id");
    std::vector<std::string> rows;
    while (s.Step())
      rows.push_back(s.ColumnText(0) + " " + std::to_string(s.ColumnInt(1)) + " " +
                     std::to_string(s.ColumnInt(2)) + " " + std::to_string(s.ColumnInt(3)));
    return rows;
  };
  const std::vector<std::string> before = crop_ids(merged);
  ASSERT_GE(before.size(), 30u);
  test::CommandResult r = RunStage("merge", {"--into", merged, good});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("3 scenes left as they were"), std::string::npos) << r.output;
  EXPECT_EQ(crop_ids(merged), before);

  // A shard where one scene failed (its crops rerun failed): the good copy stays.
  const std::string failed = dir.File("failed.sqlite");
  fs::copy_file(good, failed);
  std::string scene;
  {
    Catalogue c(failed);
    scene = c.Scenes()[0].name;
    c.db()
        .Prepare(
            "DELETE FROM crops WHERE pair_id IN (SELECT pair_id FROM pairs p JOIN scenes s "
            "USING (scene_id) WHERE s.name = ?1)")
        .Bind(1, scene)
        .Run();
    c.db()
        .Prepare("UPDATE scenes SET status = 'failed', failed_stage = 'crops' WHERE name = ?1")
        .Bind(1, scene)
        .Run();
    c.db()
        .Prepare(
            "UPDATE stage_runs SET status = 'failed', run_token = 'x' WHERE stage = 'crops' "
            "AND unit = 'demo/' || ?1")
        .Bind(1, scene)
        .Run();
  }
  r = RunStage("merge", {"--into", merged, failed});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("demo/" + scene + ": failed in an input, the target's good copy is kept"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(crop_ids(merged), before);

  // The same dataset name at another root is another dataset, not a shard.
  const std::string elsewhere = dir.File("elsewhere.sqlite");
  fs::copy_file(good, elsewhere);
  {
    Catalogue c(elsewhere);
    c.db().Execute("UPDATE datasets SET root = '/somewhere/else'");
  }
  r = RunStage("merge", {"--into", merged, elsewhere});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("dataset 'demo' is arkitscenes at /somewhere/else there but"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(crop_ids(merged), before);
}

// Bad input inside a batch: the pair is skipped with a counted reason, the rest goes on.
TEST_F(CropStages, BadImagesSkipPairsWithCountedReasons) {
  test::TempDir dir;
  const std::string catalogue = CopyOfBase(dir);
  // Copy the frames so that this test may damage them.
  fs::copy(dir_->File("raw"), dir.File("raw"), fs::copy_options::recursive);
  std::string truncated, resized;
  {
    Catalogue c(catalogue);
    c.db().Prepare("UPDATE datasets SET root = ?1").Bind(1, dir.File("raw")).Run();
    Statement s = c.db().Prepare(
        "SELECT a.path, b.path FROM pairs p JOIN images a ON a.image_id = p.image1_id JOIN images "
        "b ON b.image_id = p.image2_id WHERE p.selected ORDER BY p.pair_id LIMIT 2");
    ASSERT_TRUE(s.Step());
    truncated = s.ColumnText(0);
    ASSERT_TRUE(s.Step());
    resized = s.ColumnText(1);
  }
  // Crops of the intact frames first, to see extraction meet the damage too.
  ASSERT_EQ(RunStage("crops", {"--catalogue", catalogue, "--no-progress"}).exit_code, 0);
  const std::string bytes = ReadFileToString(dir.File("raw/" + truncated));
  test::WriteText(dir.File("raw/" + truncated), bytes.substr(0, bytes.size() / 2));
  cv::imwrite(dir.File("raw/" + resized), cv::Mat(100, 100, CV_8UC3, cv::Scalar(1, 2, 3)));
  {
    test::CommandResult r =
        RunStage("extract", {"--catalogue", catalogue, "--out", dir.File("out"), "--no-progress"});
    EXPECT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find(": unreadable image"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(": image size disagrees with the catalogue"), std::string::npos)
        << r.output;
    EXPECT_EQ(RunStage("extract", {"--catalogue", catalogue, "--out", dir.File("out"), "--check"})
                  .exit_code,
              0);
  }
  for (const char* source : {"geometry", "matching"}) {
    test::CommandResult r = RunStage(
        "crops", {"--catalogue", catalogue, "--no-progress", "--source", source, "--force"});
    EXPECT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find("pairs skipped x1: unreadable image"), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("pairs skipped x1: image size disagrees with the catalogue"),
              std::string::npos)
        << r.output;
    EXPECT_NE(r.output.find(truncated), std::string::npos)
        << "the log names the file: " << r.output;
    Catalogue c(catalogue);
    Statement s = c.db().Prepare("SELECT COUNT(*) FROM crop_pairs WHERE status = 'ok'");
    s.Step();
    EXPECT_GT(s.ColumnInt(0), 20) << "the other pairs still yield crops";
  }
}

}  // namespace
}  // namespace xvc
