// The crop stages end to end on the bundled rendered scenes (the demo's three rooms, rendered as
// the demo renders them), where every pixel's true correspondence is known.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "cropping/extract.h"
#include "geometry/file_util.h"
#include "stages/runtime/catalogue.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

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
  test::WriteText(out + "/stray_1.jpg", "x");
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check"});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("missing: " + out + "/" + listing[1] + "_2.jpg"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("orphaned: " + out + "/stray_1.jpg"), std::string::npos) << r.output;
  r = RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check", "--prune"});
  EXPECT_FALSE(fs::exists(out + "/stray_1.jpg"));
  ASSERT_EQ(
      RunStage("extract", {"--catalogue", catalogue, "--out", out, "--force", "--no-progress"})
          .exit_code,
      0);
  EXPECT_EQ(RunStage("extract", {"--catalogue", catalogue, "--out", out, "--check"}).exit_code, 0);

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
  // Both listings are in crop id order, which is the export's order in both catalogues.
  for (size_t k = 1; k < listing.size(); ++k) {
    for (const char* suffix : {"_1.jpg", "_2.jpg"}) {
      EXPECT_EQ(ReadFileToString(out + "/" + listing[k] + suffix),
                ReadFileToString(out2 + "/" + listing2[k] + suffix))
          << listing[k] << suffix;
    }
  }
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
