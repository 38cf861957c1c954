// Stereo and flow end to end, as a user runs them: xvc-render's rectified stereo pairs and
// two-frame flow sequences with exact ground truth (checked photometrically: a visible pixel
// matches its correspondence in the other image, an occluded one does not), xvc-finetune on them
// (exact resume after kill -9, bad input named), and xvc-evaluate on the real Middlebury and ETH3D
// pairs: a short fine-tune on rendered stereo lowers the error of the untrained model there.

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "geometry/file_util.h"
#include "stages/catalogue/catalogue.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"
#include "training/benchmarks/formats.h"
#include "training/benchmarks/layouts.h"

namespace xvc {
namespace {

namespace fs = std::filesystem;
using test::RunStage;

const std::vector<std::string> kSmallHead = {
    "--head-features", "32", "--head-layers", "16", "32", "64", "128"};

std::vector<std::string> Joined(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

// Mean absolute grey difference between image 1 and image 2 sampled at the correspondence, over
// the pixels whose mask value is `value`.
double PhotometricError(const cv::Mat& image1, const cv::Mat& image2, const cv::Mat& flow,
                        const cv::Mat& mask, uchar value, int64_t* count) {
  cv::Mat grey1, grey2;
  cv::cvtColor(image1, grey1, cv::COLOR_BGR2GRAY);
  cv::cvtColor(image2, grey2, cv::COLOR_BGR2GRAY);
  cv::Mat map_x(flow.size(), CV_32FC1), map_y(flow.size(), CV_32FC1);
  for (int y = 0; y < flow.rows; ++y)
    for (int x = 0; x < flow.cols; ++x) {
      const cv::Vec2f f = flow.at<cv::Vec2f>(y, x);
      map_x.at<float>(y, x) = std::isfinite(f[0]) ? x + f[0] : -1;
      map_y.at<float>(y, x) = std::isfinite(f[1]) ? y + f[1] : -1;
    }
  cv::Mat warped;
  cv::remap(grey2, warped, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  double sum = 0;
  *count = 0;
  for (int y = 2; y < flow.rows - 2; ++y)
    for (int x = 2; x < flow.cols - 2; ++x) {
      const float mx = map_x.at<float>(y, x), my = map_y.at<float>(y, x);
      if (mask.at<uchar>(y, x) != value || mx < 1 || my < 1 || mx > flow.cols - 2 ||
          my > flow.rows - 2)
        continue;
      sum += std::abs(static_cast<double>(grey1.at<uchar>(y, x)) - warped.at<uchar>(y, x));
      ++*count;
    }
  return *count ? sum / *count : 0.0;
}

TEST(RenderedPairs, StereoAndFlowGroundTruthMatchTheImages) {
  test::TempDir dir;
  for (const std::string layout : {"stereo", "flow"}) {
    SCOPED_TRACE(layout);
    const std::string root = dir.File(layout);
    const std::vector<std::string> args = {
        "--layout",        layout, "--root",       root,  "--scenes",      "7",
        "--frames",        "3",    "--width",      "320", "--height",      "224",
        "--texture-scale", "0.5",  "--baseline-m", "0.2", "--flow-step-s", "0.05"};
    test::CommandResult run = RunStage("render", args);
    ASSERT_EQ(run.exit_code, 0) << run.output;
    const auto task = layout == "stereo" ? benchmarks::Task::kStereo : benchmarks::Task::kFlow;
    const auto pairs = benchmarks::ListBenchmark("rendered", task, root);
    ASSERT_EQ(pairs.size(), 3u);
    EXPECT_EQ(pairs[0].name, "7/000");
    for (const auto& pair : pairs) {
      const cv::Mat image1 = benchmarks::ReadImage(pair.image1),
                    image2 = benchmarks::ReadImage(pair.image2);
      const benchmarks::GroundTruth truth = benchmarks::LoadGroundTruth(pair, image1.size());
      const cv::Mat mask = benchmarks::ReadMask(pair.nonoccluded, image1.size());
      cv::Mat flow;
      if (task == benchmarks::Task::kStereo) {
        flow = cv::Mat(truth.values.size(), CV_32FC2);
        double largest = 0;
        for (int y = 0; y < flow.rows; ++y)
          for (int x = 0; x < flow.cols; ++x) {
            const float d = truth.values.at<float>(y, x);
            flow.at<cv::Vec2f>(y, x) = {-d, 0.0f};
            if (std::isfinite(d)) largest = std::max<double>(largest, d);
          }
        const benchmarks::StereoCalibration calibration = benchmarks::ReadStereoCalibration(
            (fs::path(pair.image1).parent_path() / "calib.txt").string());
        EXPECT_GE(calibration.ndisp, largest);
        EXPECT_DOUBLE_EQ(calibration.baseline, 200.0) << "mm, as Middlebury's";
        EXPECT_GT(largest, 5.0);
      } else {
        flow = truth.values;
      }
      int64_t visible = 0, occluded = 0;
      const double visible_error = PhotometricError(image1, image2, flow, mask, 255, &visible);
      const double occluded_error = PhotometricError(image1, image2, flow, mask, 128, &occluded);
      std::printf(
          "[ figures ] %s %s: |I1 - I2(x + gt)| %.2f grey levels on %lld visible pixels, %.2f on "
          "%lld "
          "occluded\n",
          layout.c_str(), pair.name.c_str(), visible_error, static_cast<long long>(visible),
          occluded_error, static_cast<long long>(occluded));
      EXPECT_GT(visible, image1.total() / 2);
      EXPECT_LT(visible_error, 2.0);
      if (occluded > 200) {
        EXPECT_GT(occluded_error, 3 * visible_error);
      }
    }
    // A rerun of the same configuration skips the scene.
    run = RunStage("render", args);
    ASSERT_EQ(run.exit_code, 0) << run.output;
    EXPECT_NE(run.output.find("1 skipped"), std::string::npos) << run.output;
  }
}

double OverallAvgerr(const std::string& metrics) {
  return nlohmann::json::parse(ReadFileToString(metrics))["overall"]["all"]["avgerr"].get<double>();
}

std::string StereoFixtures() { return test::FixturesDir() + "/stereo"; }

TEST(Finetune, ShortStereoFinetuneOnRenderedPairsLowersTheErrorOnRealPairs) {
  test::TempDir dir;
  const std::string rendered = dir.File("rendered");
  test::CommandResult run =
      RunStage("render", {"--layout", "stereo", "--root", rendered, "--scenes", "1", "2", "3", "4",
                          "--frames", "12", "--width", "448", "--height", "320", "--baseline-m",
                          "0.15", "--texture-scale", "0.5"});
  ASSERT_EQ(run.exit_code, 0) << run.output;
  run = RunStage("finetune",
                 Joined({"--data", "rendered:" + rendered, "--tile", "128x256", "--batch-size", "4",
                         "--steps", "150", "--lr", "3e-4", "--threads", "2", "--run-dir",
                         dir.File("run"), "--log-every", "50"},
                        kSmallHead));
  ASSERT_EQ(run.exit_code, 0) << run.output;
  const std::string weights = dir.File("run/croco-stereo-tiny-state_dict.pt");
  ASSERT_TRUE(fs::exists(weights) && fs::exists(weights + ".json")) << run.output;
  // Python reads the state dict with naver/croco's names.
  test::WriteText(dir.File("read.py"),
                  "import sys, torch\nsd = torch.load(sys.argv[1])\n"
                  "assert sd['head.dpt.head.4.weight'].shape == (2, 32, 1, 1), "
                  "sd['head.dpt.head.4.weight'].shape\n"
                  "assert 'head.dpt.act_postprocess.3.1.weight' in sd\nprint(len(sd))\n");
  const test::CommandResult python =
      test::RunCommand("/usr/bin/python3 " + dir.File("read.py") + " " + weights);
  EXPECT_EQ(python.exit_code, 0) << python.output;

  for (const auto& [benchmark, folder] : std::vector<std::pair<std::string, std::string>>{
           {"middlebury", "Middlebury"}, {"eth3d", "ETH3D"}}) {
    const std::string root = StereoFixtures() + "/" + folder;
    const std::vector<std::string> common = {"--benchmark", benchmark,   "--root",
                                             root,          "--overlap", "0.5"};
    run = RunStage(
        "evaluate",
        Joined(Joined(common, {"--tile", "128x256", "--out", dir.File(benchmark + "-untrained")}),
               kSmallHead));
    ASSERT_EQ(run.exit_code, 0) << run.output;
    // The fine-tuned model's description (its .json) gives the head and the tile.
    run = RunStage("evaluate", Joined(common, {"--weights", weights, "--out",
                                               dir.File(benchmark + "-finetuned")}));
    ASSERT_EQ(run.exit_code, 0) << run.output;
    const double untrained = OverallAvgerr(dir.File(benchmark + "-untrained/metrics.json"));
    const double finetuned = OverallAvgerr(dir.File(benchmark + "-finetuned/metrics.json"));
    // For scale: the best constant disparity (the median of the ground truth) on the same pixels.
    std::vector<float> values;
    for (const auto& pair : benchmarks::ListBenchmark(benchmark, benchmarks::Task::kStereo, root)) {
      const cv::Mat image = benchmarks::ReadImage(pair.image1);
      const cv::Mat truth = benchmarks::LoadGroundTruth(pair, image.size()).values;
      for (int y = 0; y < truth.rows; ++y)
        for (int x = 0; x < truth.cols; ++x)
          if (std::isfinite(truth.at<float>(y, x))) values.push_back(truth.at<float>(y, x));
    }
    std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
    const float median = values[values.size() / 2];
    double constant = 0;
    for (float v : values) constant += std::abs(v - median);
    constant /= values.size();
    std::printf(
        "[ figures ] %s (real pairs): avgerr untrained %.2f px, after 150 steps on 48 rendered "
        "pairs "
        "%.2f px (%.0f %% lower); the oracle constant (median truth) gives %.2f px\n",
        benchmark.c_str(), untrained, finetuned, 100 * (1 - finetuned / untrained), constant);
    EXPECT_LT(finetuned, 0.8 * untrained) << benchmark;
  }
  // The report shows both evaluations (figures and a gallery of five panels per pair) and the
  // fine-tuning run's loss curve.
  { Catalogue create(dir.File("catalogue.sqlite")); }
  run = RunStage("report",
                 {"--catalogue", dir.File("catalogue.sqlite"), "--out", dir.File("report.html"),
                  "--train-run", dir.File("run"), "--evaluation", dir.File("middlebury-finetuned"),
                  "--evaluation", dir.File("eth3d-finetuned")});
  ASSERT_EQ(run.exit_code, 0) << run.output;
  const std::string html = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(html.find("<h2>Stereo and flow evaluation</h2>"), std::string::npos);
  EXPECT_NE(html.find("<h3>middlebury (stereo)</h3>"), std::string::npos);
  EXPECT_NE(html.find("<h3>eth3d (stereo)</h3>"), std::string::npos);
  size_t panels = 0;
  for (const char* alt : {"image 1", "ground truth", "prediction", "error", "scale"})
    for (size_t at = html.find(std::string("alt='") + alt + "'"); at != std::string::npos;
         at = html.find(std::string("alt='") + alt + "'", at + 1))
      ++panels;
  EXPECT_EQ(panels, 5u * (3 + 4)) << "five panels for each of the 3 + 4 pairs";
  const nlohmann::json report = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
  ASSERT_EQ(report["evaluations"].size(), 2u);
  EXPECT_DOUBLE_EQ(report["evaluations"][0]["overall"]["all"]["avgerr"].get<double>(),
                   OverallAvgerr(dir.File("middlebury-finetuned/metrics.json")));
  run = RunStage("report", {"--catalogue", dir.File("catalogue.sqlite"), "--out",
                            dir.File("r2.html"), "--evaluation", dir.File("run")});
  EXPECT_EQ(run.exit_code, 2) << run.output;
  EXPECT_NE(run.output.find(dir.File("run/metrics.json") + ": no metrics.json"), std::string::npos)
      << run.output;
}

std::vector<std::string> LossColumn(const std::string& run_dir) {
  std::vector<std::string> losses;
  const auto lines = ReadLines(run_dir + "/losses.csv");
  for (size_t k = 1; k < lines.size(); ++k)
    losses.push_back(lines[k].substr(0, lines[k].find(',', lines[k].find(',') + 1)));
  return losses;
}

// One rendered stereo room of 4 frames at 320x224 (the fine-tuning runs below train on it); the
// render stage's exit code.
int RenderSmallStereoRoom(const std::string& root) {
  return RunStage("render", {"--layout", "stereo", "--root", root, "--scenes", "1", "--frames", "4",
                             "--width", "320", "--height", "224"})
      .exit_code;
}

TEST(Finetune, KillNineThenRerunRepeatsTheUninterruptedLosses) {
  test::TempDir dir;
  const std::string rendered = dir.File("rendered");
  ASSERT_EQ(RenderSmallStereoRoom(rendered), 0);
  const std::vector<std::string> common =
      Joined({"--data", "rendered:" + rendered, "--tile", "128x256", "--batch-size", "2", "--steps",
              "24", "--checkpoint-every", "6", "--lr", "1e-4", "--threads", "2", "--seed", "5",
              "--log-level", "warn"},
             kSmallHead);
  test::CommandResult r =
      RunStage("finetune", Joined(common, {"--run-dir", dir.File("reference")}));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto reference = LossColumn(dir.File("reference"));
  ASSERT_EQ(reference.size(), 24u);
  const std::string run = dir.File("killed");
  EXPECT_TRUE(test::KillNineWhenFileAppears(
      Joined({test::BinDir() + "/xvc-finetune", "--run-dir", run}, common),
      run + "/checkpoint-00000012.pt"))
      << "the kill should land while training runs";
  r = RunStage("finetune", Joined(common, {"--run-dir", run}));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(LossColumn(run), reference);
  EXPECT_TRUE(fs::exists(run + "/loss.png"));
  // Another model in the same run folder is refused, naming both.
  r = RunStage("finetune", Joined(Joined(common, {"--run-dir", run}), {"--loss", "l1"}));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("not resuming it"), std::string::npos) << r.output;
}

// Two ranks over Gloo train the model one process trains: each draws half of every step's samples,
// the gradients are averaged; every pixel of a rendered room has ground truth, so the mean of the
// ranks' losses is the loss of the whole batch.
TEST(Finetune, TwoRanksTrainWhatOneProcessTrains) {
  test::TempDir dir;
  const std::string rendered = dir.File("rendered");
  ASSERT_EQ(RenderSmallStereoRoom(rendered), 0);
  const std::vector<std::string> common =
      Joined({"--data", "rendered:" + rendered, "--tile", "128x256", "--batch-size", "2", "--steps",
              "6", "--checkpoint-every", "3", "--lr", "1e-4", "--threads", "1", "--seed", "3",
              "--log-level", "warn"},
             kSmallHead);
  test::CommandResult r = RunStage("finetune", Joined(common, {"--run-dir", dir.File("one")}));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  // Both ranks as torchrun would start them (its variables), from a script.
  std::string script = "set -u\n";
  const std::string port = std::to_string(test::FreePort());
  for (int rank = 0; rank < 2; ++rank) {
    script += "RANK=" + std::to_string(rank) +
              " WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=" + port + " '" + test::BinDir() +
              "/xvc-finetune'";
    for (const std::string& a : Joined(common, {"--run-dir", dir.File("two")}))
      script += " '" + a + "'";
    script += " > '" + dir.File("rank" + std::to_string(rank) + ".log") + "' 2>&1 &\npid" +
              std::to_string(rank) + "=$!\n";
  }
  script += "wait $pid0; a=$?\nwait $pid1; b=$?\nexit $((a + b))\n";
  test::WriteText(dir.File("ranks.sh"), script);
  r = test::RunCommand("bash '" + dir.File("ranks.sh") + "'");
  EXPECT_EQ(r.exit_code, 0) << ReadFileToString(dir.File("rank0.log"))
                            << ReadFileToString(dir.File("rank1.log"));
  const auto one = LossColumn(dir.File("one")), two = LossColumn(dir.File("two"));
  ASSERT_EQ(one.size(), 6u);
  ASSERT_EQ(two.size(), 6u);
  for (size_t k = 0; k < one.size(); ++k) {
    const double a = std::stod(one[k].substr(one[k].find(',') + 1));
    const double b = std::stod(two[k].substr(two[k].find(',') + 1));
    EXPECT_NEAR(a, b, 1e-4 * std::abs(a)) << "step " << k + 1;
  }
  EXPECT_TRUE(fs::exists(dir.File("two/croco-stereo-tiny-state_dict.pt")));
}

TEST(Finetune, BadInputIsNamedAndADamagedPairIsSkipped) {
  test::TempDir dir;
  test::CommandResult r =
      RunStage("finetune", {"--data", "rendered:" + dir.File("none"), "--run-dir", dir.File("a")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(dir.File("none") + ": benchmark folder not found"), std::string::npos)
      << r.output;
  r = RunStage("finetune", {"--data", "rendered", "--run-dir", dir.File("a")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("expected benchmark:root[:weight]"), std::string::npos) << r.output;
  // Flow: a pair whose flow file is cut short is named and replaced by another draw.
  const std::string rendered = dir.File("flow");
  ASSERT_EQ(RunStage("render", {"--layout", "flow", "--root", rendered, "--scenes", "3", "--frames",
                                "3", "--width", "320", "--height", "224"})
                .exit_code,
            0);
  const std::string damaged = rendered + "/3/001/flow.flo";
  const std::string bytes = ReadFileToString(damaged);
  test::WriteText(damaged, bytes.substr(0, 100));
  r = RunStage("finetune", Joined({"--task", "flow", "--data", "rendered:" + rendered + ":1",
                                   "--tile", "128x256", "--batch-size", "2", "--steps", "6", "--lr",
                                   "1e-4", "--run-dir", dir.File("b")},
                                  kSmallHead));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("skipping 3/001: " + damaged + ": truncated"), std::string::npos)
      << r.output;
  // The flow model evaluates on the rendered flow benchmark: EPE and the flow figures.
  r = RunStage("evaluate",
               {"--benchmark", "rendered", "--task", "flow", "--root", rendered, "--weights",
                dir.File("b/croco-flow-tiny-state_dict.pt"), "--out", dir.File("eval")});
  EXPECT_EQ(r.exit_code, 3) << "the damaged pair fails, the others are evaluated: " << r.output;
  const nlohmann::json metrics =
      nlohmann::json::parse(ReadFileToString(dir.File("eval/metrics.json")));
  EXPECT_EQ(metrics["counts"]["evaluated"], 2);
  for (const char* key : {"EPE", "bad@1.0", "F1-all", "s0-10"})
    EXPECT_TRUE(metrics["overall"]["all"].contains(key)) << key;
  EXPECT_TRUE(fs::exists(dir.File("eval/3/000.flo")));
  // The report draws the flow pairs it evaluated (colour wheel) and names the failed one.
  { Catalogue create(dir.File("catalogue.sqlite")); }
  r = RunStage("report", {"--catalogue", dir.File("catalogue.sqlite"), "--out",
                          dir.File("report.html"), "--evaluation", dir.File("eval")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string html = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(html.find("<h3>rendered (flow)</h3>"), std::string::npos);
  size_t drawn = 0;
  for (size_t at = html.find("alt='prediction'"); at != std::string::npos;
       at = html.find("alt='prediction'", at + 1))
    ++drawn;
  EXPECT_EQ(drawn, 2u);
  EXPECT_NE(html.find("3/001</td><td class='l' colspan="), std::string::npos)
      << "the failed pair's row";
}

}  // namespace
}  // namespace xvc
