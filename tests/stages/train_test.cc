// xvc-train end to end on real crop pairs of a rendered room: the tiny preset overfits a handful of
// pairs, a kill -9 then rerun repeats the uninterrupted run's losses exactly, bad input fails
// clearly.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <thread>

#include "geometry/file_util.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

class Train : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    test::CommandResult r = RunStage(
        "render", {"--root", dir_->File("raw"), "--frames", "60", "--fps", "10", "--cell-m", "0.05",
                   "--log-level", "warn", "--no-progress", "--scenes", "42000001"});
    ASSERT_EQ(r.exit_code, 0) << r.output;
    test::WriteText(dir_->File("manifest.yaml"),
                    "name: room\nkind: arkitscenes\nroot: raw\nscenes: [\"42000001\"]\n");
    catalogue_ = dir_->File("c.sqlite");
    for (const std::vector<std::string>& step : std::vector<std::vector<std::string>>{
             {"ingest", "--manifest", dir_->File("manifest.yaml"), "--frames-asset", "vga_wide"},
             {"visibility"},
             {"overlap"},
             {"select"},
             {"crops"},
             {"extract", "--out", dir_->File("crops")}}) {
      std::vector<std::string> args(step.begin() + 1, step.end());
      args.insert(args.end(), {"--catalogue", catalogue_, "--log-level", "warn"});
      r = RunStage(step[0], args);
      ASSERT_EQ(r.exit_code, 0) << step[0] << ": " << r.output;
    }
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  // step -> the CSV row without the timing columns (step, loss, lr, grad norm).
  static std::map<int, std::string> Losses(const std::string& run_dir) {
    std::map<int, std::string> rows;
    const auto lines = ReadLines(run_dir + "/losses.csv");
    for (size_t k = 1; k < lines.size(); ++k) {
      const auto fields = SplitTokens(lines[k], ",");
      if (fields.size() < 4) continue;
      rows[std::stoi(fields[0])] = fields[1] + "," + fields[2] + "," + fields[3];
    }
    return rows;
  }
  static test::TempDir* dir_;
  static std::string catalogue_;
};
test::TempDir* Train::dir_ = nullptr;
std::string Train::catalogue_;

// The issue's bar: on 2 cores, the masked loss falls by at least half in a few hundred steps.
TEST_F(Train, TinyPresetOverfitsAHandfulOfRealCropPairs) {
  test::TempDir dir;
  const std::string run = dir.File("run");
  test::CommandResult r = RunStage("train", {"--catalogue",
                                             catalogue_,
                                             "--run-dir",
                                             run,
                                             "--preset",
                                             "tiny",
                                             "--steps",
                                             "200",
                                             "--batch-size",
                                             "4",
                                             "--max-pairs",
                                             "4",
                                             "--no-augment",
                                             "--base-lr",
                                             "0.064",
                                             "--warmup-steps",
                                             "20",
                                             "--checkpoint-every",
                                             "100",
                                             "--log-every",
                                             "50"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto rows = Losses(run);
  ASSERT_EQ(rows.size(), 200u);
  auto mean_loss = [&](int from, int to) {
    double sum = 0;
    for (int s = from; s <= to; ++s) sum += std::stod(rows.at(s).substr(0, rows.at(s).find(',')));
    return sum / (to - from + 1);
  };
  const double first = mean_loss(1, 10), last = mean_loss(191, 200);
  EXPECT_LT(last, 0.5 * first) << "first 10 steps " << first << ", last 10 " << last;
  std::printf("overfit 4 real crop pairs: mean masked loss %.4f (steps 1-10) -> %.4f (191-200)\n",
              first, last);
  for (const char* file : {"completion.png", "loss.png", "croco-tiny-state_dict.pt"})
    EXPECT_TRUE(fs::exists(run + "/" + file)) << file;
  EXPECT_EQ(ReadFileToString(run + "/completion.png").substr(1, 3), "PNG");
  EXPECT_NE(r.output.find("images/s"), std::string::npos);
  EXPECT_NE(r.output.find("data wait"), std::string::npos);
  EXPECT_NE(r.output.find("ETA"), std::string::npos);

  // Inference with the export on a training pair and a given mask: the tensors Python reads.
  const auto listing = ReadLines(dir_->File("crops") + "/listing.txt");
  ASSERT_GE(listing.size(), 2u);
  std::string mask;
  for (int k = 0; k < 196; k += 2) mask += std::to_string(k) + " ";  // 98 tokens
  test::WriteText(dir.File("mask.txt"), mask);
  const std::string stem = dir_->File("crops") + "/" + listing[1];
  r = RunStage("infer", {"--preset", "tiny", "--weights", run + "/croco-tiny-state_dict.pt",
                         "--image1", stem + "_1.jpg", "--image2", stem + "_2.jpg", "--mask",
                         dir.File("mask.txt"), "--out", dir.File("infer")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("98 tokens masked"), std::string::npos) << r.output;
  test::WriteText(dir.File("read.py"), R"py(
import sys, torch
d = torch.load(sys.argv[1])
assert tuple(d["prediction"].shape) == (1, 196, 768), d["prediction"].shape
assert tuple(d["img1"].shape) == (1, 3, 224, 224)
assert int(d["mask"].sum()) == 98 and bool(d["mask"][0, 0]) and not bool(d["mask"][0, 1])
print("ok")
)py");
  r = test::RunCommand("/usr/bin/python3 " + dir.File("read.py") + " " +
                       dir.File("infer/prediction.pt") + " 2>&1");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(fs::exists(dir.File("infer/completion.png")));
  test::WriteText(dir.File("bad-mask.txt"), "3 400");
  r = RunStage("infer", {"--preset", "tiny", "--weights", run + "/croco-tiny-state_dict.pt",
                         "--image1", stem + "_1.jpg", "--image2", stem + "_2.jpg", "--mask",
                         dir.File("bad-mask.txt"), "--out", dir.File("infer2")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("bad-mask.txt: '400' is not a token index"), std::string::npos)
      << r.output;
}

TEST_F(Train, KillNineThenRerunRepeatsTheUninterruptedLosses) {
  const std::vector<std::string> common = {"--catalogue",
                                           catalogue_,
                                           "--preset",
                                           "tiny",
                                           "--steps",
                                           "24",
                                           "--batch-size",
                                           "2",
                                           "--accumulation",
                                           "2",
                                           "--warmup-steps",
                                           "4",
                                           "--checkpoint-every",
                                           "6",
                                           "--log-level",
                                           "warn",
                                           "--threads",
                                           "2",
                                           "--seed",
                                           "11"};
  test::TempDir dir;
  std::vector<std::string> args = common;
  args.insert(args.end(), {"--run-dir", dir.File("reference")});
  test::CommandResult r = RunStage("train", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto reference = Losses(dir.File("reference"));
  ASSERT_EQ(reference.size(), 24u);

  const std::string run = dir.File("killed");
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    std::vector<std::string> child = {test::BinDir() + "/xvc-train", "--run-dir", run};
    child.insert(child.end(), common.begin(), common.end());
    std::vector<char*> argv;
    for (auto& a : child) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  int status = 0;
  bool exited = false;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  while (!fs::exists(run + "/checkpoint-00000012.pt") &&
         std::chrono::steady_clock::now() < deadline) {
    if (waitpid(pid, &status, WNOHANG) == pid) {
      exited = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  if (!exited) {
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
  }
  EXPECT_TRUE(WIFSIGNALED(status)) << "the kill should land while training runs";
  args = common;
  args.insert(args.end(), {"--run-dir", run});
  r = RunStage("train", args);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(Losses(run), reference);
  // The last three checkpoints are kept.
  int checkpoints = 0;
  for (const auto& entry : fs::directory_iterator(run))
    checkpoints += entry.path().filename().string().rfind("checkpoint-", 0) == 0;
  EXPECT_EQ(checkpoints, 3);
  EXPECT_TRUE(fs::exists(run + "/checkpoint-00000024.pt"));
}

TEST_F(Train, BadInputFailsClearlyOrSkipsTheSample) {
  test::TempDir dir;
  test::CommandResult r = RunStage("train", {"--catalogue", dir.File("none.sqlite"), "--run-dir",
                                             dir.File("a"), "--steps", "2"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(dir.File("none.sqlite") + ": catalogue does not exist"),
            std::string::npos)
      << r.output;
  // A listing whose first pair has lost a file: that sample is replaced and counted, training goes
  // on.
  const std::string listing_dir = dir.File("listed");
  fs::copy(dir_->File("crops"), listing_dir, fs::copy_options::recursive);
  const auto lines = ReadLines(listing_dir + "/listing.txt");
  ASSERT_GE(lines.size(), 3u);
  fs::remove(listing_dir + "/" + lines[1] + "_2.jpg");
  r = RunStage("train", {"--listing", listing_dir, "--run-dir", dir.File("b"), "--steps", "3",
                         "--batch-size", "8", "--max-pairs", "2"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("training sample skipped: " + listing_dir + "/" + lines[1] + "_2.jpg"),
            std::string::npos)
      << r.output;
  // A learning rate that blows up stops with the step and the advice.
  r = RunStage("train", {"--catalogue", catalogue_, "--run-dir", dir.File("c"), "--steps", "30",
                         "--batch-size", "2", "--base-lr", "1e12", "--log-level", "warn"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("non-finite loss"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("at step"), std::string::npos) << r.output;
}

// A run knows the data it was started on: other data (here fewer pairs, as after a select rerun
// with another min-score) is refused with both fingerprints, or, asked for, starts anew. A damaged
// newest checkpoint is set aside and the one before it resumes; a temporary left by a kill during a
// save is removed.
TEST_F(Train, ResumesOnlyOnItsOwnDataAndFromAnIntactCheckpoint) {
  test::TempDir dir;
  const std::string run = dir.File("run");
  const std::vector<std::string> base = {"--catalogue",        catalogue_, "--run-dir",    run,
                                         "--preset",           "tiny",     "--batch-size", "2",
                                         "--checkpoint-every", "2",        "--threads",    "2",
                                         "--log-level",        "info"};
  auto train = [&](const std::vector<std::string>& extra) {
    std::vector<std::string> args = base;
    args.insert(args.end(), extra.begin(), extra.end());
    return RunStage("train", args);
  };
  test::CommandResult r = train({"--steps", "4", "--max-pairs", "6"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ASSERT_TRUE(fs::exists(run + "/data.json"));
  r = train({"--steps", "6", "--max-pairs", "5"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("was started on 6 pairs"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("the data now gives 5 pairs"), std::string::npos) << r.output;
  EXPECT_TRUE(fs::exists(run + "/checkpoint-00000004.pt"));
  // The same data resumes; a damaged newest checkpoint falls back to the one before.
  {
    const std::string bytes = ReadFileToString(run + "/checkpoint-00000004.pt");
    test::WriteText(run + "/checkpoint-00000004.pt", bytes.substr(0, bytes.size() / 3));
  }
  test::WriteText(run + "/checkpoint-00000006.pt.tmp.999999999", "half a checkpoint");
  r = train({"--steps", "6", "--max-pairs", "6"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("resuming from " + run + "/checkpoint-00000002.pt (step 2)"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(fs::exists(run + "/checkpoint-00000004.pt.damaged"));
  EXPECT_FALSE(fs::exists(run + "/checkpoint-00000006.pt.tmp.999999999"));
  EXPECT_TRUE(fs::exists(run + "/checkpoint-00000006.pt"));
  EXPECT_EQ(Losses(run).size(), 6u);
  // Asked to, a run on other data starts anew.
  r = train({"--steps", "2", "--max-pairs", "5", "--on-data-change", "restart"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("starting anew"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(run + "/checkpoint-00000006.pt"));
  EXPECT_EQ(Losses(run).size(), 2u);
}

}  // namespace
}  // namespace xvc
