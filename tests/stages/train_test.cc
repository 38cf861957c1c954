// xvc-train end to end on real crop pairs of a rendered room: the tiny preset overfits a handful of
// pairs, a kill -9 then rerun repeats the uninterrupted run's losses exactly, bad input fails
// clearly; data-parallel ranks over Gloo train the model one process would, resume exactly after a
// rank is killed, and run under srun.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <thread>

#include "geometry/file_util.h"
#include "stages/catalogue/sqlite.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::FreePort;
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
  std::vector<std::string> child = {test::BinDir() + "/xvc-train", "--run-dir", run};
  child.insert(child.end(), common.begin(), common.end());
  EXPECT_TRUE(test::KillNineWhenFileAppears(child, run + "/checkpoint-00000012.pt"))
      << "the kill should land while training runs";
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
  // A catalogue whose selection kept no pair: the error says where the funnel stopped and why.
  {
    Database db(catalogue_, false, true);
    db.Execute("VACUUM INTO '" + dir.File("unselected.sqlite") + "'");
  }
  {
    Database db(dir.File("unselected.sqlite"), false);
    db.Execute("DELETE FROM crops; DELETE FROM crop_pairs; UPDATE pairs SET selected = 0;");
  }
  r = RunStage("train", {"--catalogue", dir.File("unselected.sqlite"), "--run-dir", dir.File("u"),
                         "--steps", "2"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("no extracted crop pairs to train on; the catalogue has"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find(" 0 selected, 0 crop pairs: no candidate pair scores above "
                          "xvc-select's --min-score (the best: "),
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

// ---- Data-parallel training ----

// Starts xvc-train as rank `rank` of `world` (torchrun's variables), output to `log`.
pid_t SpawnRank(const std::vector<std::string>& args, int rank, int world, int port,
                const std::string& log) {
  std::fflush(stdout);  // or the child's freopen writes the parent's buffered output again
  std::fflush(stderr);
  const pid_t pid = fork();
  if (pid != 0) return pid;
  setenv("RANK", std::to_string(rank).c_str(), 1);
  setenv("WORLD_SIZE", std::to_string(world).c_str(), 1);
  setenv("MASTER_ADDR", "127.0.0.1", 1);
  setenv("MASTER_PORT", std::to_string(port).c_str(), 1);
  if (!freopen(log.c_str(), "w", stdout) || dup2(fileno(stdout), 2) < 0) _exit(126);
  std::vector<std::string> child = {test::BinDir() + "/xvc-train"};
  child.insert(child.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : child) argv.push_back(a.data());
  argv.push_back(nullptr);
  execv(argv[0], argv.data());
  _exit(127);
}

// Runs `world` ranks to the end; their exit codes, and their logs appended to *output.
std::vector<int> RunRanks(const std::vector<std::string>& args, int world, const std::string& dir,
                          std::string* output) {
  const int port = FreePort();
  std::vector<pid_t> pids;
  for (int rank = 0; rank < world; ++rank)
    pids.push_back(
        SpawnRank(args, rank, world, port, dir + "/rank" + std::to_string(rank) + ".log"));
  std::vector<int> codes;
  for (int rank = 0; rank < world; ++rank) {
    int status = 0;
    waitpid(pids[rank], &status, 0);
    codes.push_back(WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status));
    *output += "--- rank " + std::to_string(rank) + " ---\n" +
               ReadFileToString(dir + "/rank" + std::to_string(rank) + ".log");
  }
  return codes;
}

// The largest absolute difference between two exported state dicts' tensors (Python's torch).
double MaxParameterDifference(const std::string& a, const std::string& b, const std::string& dir) {
  test::WriteText(dir + "/diff.py", R"py(
import sys, torch
a, b = torch.load(sys.argv[1]), torch.load(sys.argv[2])
assert a.keys() == b.keys(), (set(a) ^ set(b))
print(max(float((a[k].double() - b[k].double()).abs().max()) for k in a))
)py");
  const test::CommandResult r =
      test::RunCommand("/usr/bin/python3 " + dir + "/diff.py " + a + " " + b + " 2>&1");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  return r.exit_code == 0 ? std::stod(r.output) : 1e30;
}

std::map<int, double> LossColumn(const std::string& run_dir) {
  std::map<int, double> losses;
  const auto lines = ReadLines(run_dir + "/losses.csv");
  for (size_t k = 1; k < lines.size(); ++k) {
    const auto fields = SplitTokens(lines[k], ",");
    if (fields.size() >= 2) losses[std::stoi(fields[0])] = std::stod(fields[1]);
  }
  return losses;
}

std::vector<std::string> DataParallelArgs(const std::string& catalogue, const std::string& run,
                                          const std::string& steps, const std::string& threads) {
  return {"--catalogue",    catalogue, "--run-dir",    run,     "--preset",           "tiny",
          "--steps",        steps,     "--batch-size", "4",     "--accumulation",     "2",
          "--warmup-steps", "2",       "--base-lr",    "0.002", "--checkpoint-every", "4",
          "--threads",      threads,   "--seed",       "5",     "--dist-timeout",     "60",
          "--log-every",    "1"};
}

// Two ranks on 127.0.0.1, each drawing 2 of the 4 pairs of every forward, train the model one
// process trains on the same global batches: the same losses at every step and the same weights
// after 8 steps, up to float summation order. A rank reading a wrong slice (the same pairs as the
// other rank, say) gives another loss from step 1 on.
TEST_F(Train, TwoRanksTrainTheModelOneProcessTrains) {
  test::TempDir dir;
  test::CommandResult r =
      RunStage("train", DataParallelArgs(catalogue_, dir.File("one"), "8", "2"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::string output;
  const std::vector<int> codes = RunRanks(DataParallelArgs(catalogue_, dir.File("two"), "8", "1"),
                                          2, dir.path().string(), &output);
  ASSERT_EQ(codes, (std::vector<int>{0, 0})) << output;
  EXPECT_NE(output.find("rank 1 of 2 joined (RANK/WORLD_SIZE"), std::string::npos) << output;
  EXPECT_NE(output.find("over 2 ranks"), std::string::npos) << output;
  EXPECT_NE(output.find("all-reduce"), std::string::npos) << output;

  const auto one = LossColumn(dir.File("one")), two = LossColumn(dir.File("two"));
  ASSERT_EQ(one.size(), 8u);
  ASSERT_EQ(two.size(), 8u);
  double worst = 0;
  for (const auto& [step, loss] : one)
    worst = std::max(worst, std::abs(two.at(step) - loss) / loss);
  EXPECT_LT(worst, 1e-4) << "largest relative loss difference over 8 steps";
  const std::string export_name = "/croco-tiny-state_dict.pt";
  const double difference = MaxParameterDifference(
      dir.File("one") + export_name, dir.File("two") + export_name, dir.path().string());
  // The learning rate peaks at 0.002 * 8 / 256 = 6.25e-5; Adam moves a weight by about that much a
  // step, so after 8 steps a wrong gradient shows as differences of 1e-4 and more.
  EXPECT_LT(difference, 2e-6);
  std::printf(
      "1 rank x 2 threads vs 2 ranks x 1 thread, 8 steps: loss rel. diff <= %.2g, weights "
      "max |diff| %.2g\n",
      worst, difference);
  // Rank 0 alone writes: one CSV with the all-reduce column filled, no files of rank 1.
  const auto rows = ReadLines(dir.File("two") + "/losses.csv");
  ASSERT_EQ(rows.size(), 9u);
  EXPECT_EQ(rows[0], "step,loss,lr,grad_norm,images_per_second,data_wait_share,allreduce_seconds");
  EXPECT_NE(rows[1].back(), ',') << rows[1];
  // A slice check that can fail: one rank alone with half the batch is another model.
  r = RunStage("train", {"--catalogue",    catalogue_, "--run-dir",      dir.File("half"),
                         "--preset",       "tiny",     "--steps",        "8",
                         "--batch-size",   "2",        "--accumulation", "2",
                         "--warmup-steps", "2",        "--base-lr",      "0.004",
                         "--seed",         "5",        "--threads",      "2",
                         "--log-level",    "warn"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const double half = MaxParameterDifference(dir.File("one") + export_name,
                                             dir.File("half") + export_name, dir.path().string());
  EXPECT_GT(half, 100 * difference + 1e-5);
  std::printf("1 process on half of each batch: weights max |diff| %.2g\n", half);
}

// kill -9 of rank 1 after the checkpoint of step 4: rank 0 stops with an error naming the lost
// peer instead of hanging, and a restart of both ranks resumes from step 4 and ends exactly as
// the uninterrupted 2-rank run.
TEST_F(Train, KillNineOfARankThenRestartResumesExactly) {
  test::TempDir dir;
  std::string output;
  ASSERT_EQ(RunRanks(DataParallelArgs(catalogue_, dir.File("reference"), "12", "1"), 2,
                     dir.path().string(), &output),
            (std::vector<int>{0, 0}))
      << output;
  const std::string run = dir.File("killed");
  const std::vector<std::string> args = DataParallelArgs(catalogue_, run, "12", "1");
  const int port = FreePort();
  const pid_t rank0 = SpawnRank(args, 0, 2, port, dir.File("k0.log"));
  const pid_t rank1 = SpawnRank(args, 1, 2, port, dir.File("k1.log"));
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  while (!fs::exists(run + "/checkpoint-00000004.pt") &&
         std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  kill(rank1, SIGKILL);
  int status1 = 0, status0 = 0;
  waitpid(rank1, &status1, 0);
  const auto killed_at = std::chrono::steady_clock::now();
  waitpid(rank0, &status0, 0);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed_at).count();
  ASSERT_TRUE(WIFSIGNALED(status1)) << "rank 1 should be killed while training";
  ASSERT_TRUE(WIFEXITED(status0));
  const std::string log0 = ReadFileToString(dir.File("k0.log"));
  EXPECT_NE(WEXITSTATUS(status0), 0) << log0;
  EXPECT_NE(log0.find("rank 0 of 2: "), std::string::npos) << log0;
  EXPECT_NE(log0.find("failed (another rank stopped"), std::string::npos) << log0;
  std::printf("rank 1 killed: rank 0 stopped %.1f s later: %s\n", seconds,
              log0.substr(log0.find("rank 0 of 2: "), 160).c_str());
  EXPECT_LT(seconds, 50) << "rank 0 should notice the lost rank before the 60 s timeout";
  EXPECT_FALSE(fs::exists(run + "/checkpoint-00000012.pt"));

  output.clear();
  ASSERT_EQ(RunRanks(args, 2, dir.path().string(), &output), (std::vector<int>{0, 0})) << output;
  EXPECT_NE(output.find("resuming from " + run + "/checkpoint-0000000"), std::string::npos)
      << output;
  EXPECT_EQ(Losses(run), Losses(dir.File("reference")));
  EXPECT_EQ(MaxParameterDifference(run + "/croco-tiny-state_dict.pt",
                                   dir.File("reference") + "/croco-tiny-state_dict.pt",
                                   dir.path().string()),
            0.0);
}

// Launch mistakes fail at once and say what is wrong.
TEST_F(Train, DataParallelLaunchMistakesFailClearly) {
  test::TempDir dir;
  const std::string bin = test::BinDir() + "/xvc-train --catalogue " + catalogue_ + " --run-dir " +
                          dir.File("run") + " --steps 2 --batch-size 3";
  test::CommandResult r = test::RunCommand(
      "RANK=0 WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 "
      "MASTER_PORT=1 " +
      bin + " 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("must be a multiple of the world size (2)"), std::string::npos)
      << r.output;
  r = test::RunCommand("RANK=2 WORLD_SIZE=2 " + bin + " 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("RANK='2' is not an integer in [0, 1]"), std::string::npos) << r.output;
  r = test::RunCommand("RANK=0 WORLD_SIZE=2 " + bin + " 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("needs MASTER_ADDR and MASTER_PORT"), std::string::npos) << r.output;
  r = test::RunCommand("WORLD_SIZE=2 " + bin + " 2>&1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("WORLD_SIZE is set but RANK is not"), std::string::npos) << r.output;
  // A rank whose partner never comes gives up after the timeout, naming the rendezvous.
  const int port = FreePort();
  r = test::RunCommand(
      "RANK=1 WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=" + std::to_string(port) + " " +
      test::BinDir() + "/xvc-train --catalogue " + catalogue_ + " --run-dir " + dir.File("run") +
      " --steps 2 --batch-size 2 --dist-timeout 3 2>&1");
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("no rendezvous at 127.0.0.1:" + std::to_string(port)), std::string::npos)
      << r.output;
  // --distributed off trains alone whatever the environment says.
  r = test::RunCommand("RANK=1 WORLD_SIZE=2 " + bin.substr(0, bin.size() - 1) +
                       "2 --distributed off --log-level warn 2>&1");
  EXPECT_EQ(r.exit_code, 0) << r.output;
}

// Ranks started with different training settings stop at once, every one of them, naming each
// difference (another preset failed deep in Gloo; another seed trained silently on other samples
// than one process would).
TEST_F(Train, RanksWithDifferentSettingsStopNamingTheDifference) {
  test::TempDir dir;
  const int port = FreePort();
  std::vector<std::string> args0 = DataParallelArgs(catalogue_, dir.File("run"), "4", "1");
  std::vector<std::string> args1 = args0;
  for (size_t k = 0; k + 1 < args1.size(); ++k) {
    if (args1[k] == "--preset") args1[k + 1] = "croco_v1";
    if (args1[k] == "--seed") args1[k + 1] = "6";
  }
  const pid_t rank0 = SpawnRank(args0, 0, 2, port, dir.File("r0.log"));
  const pid_t rank1 = SpawnRank(args1, 1, 2, port, dir.File("r1.log"));
  for (const auto& [pid, log] :
       {std::pair{rank0, dir.File("r0.log")}, {rank1, dir.File("r1.log")}}) {
    int status = 0;
    waitpid(pid, &status, 0);
    const std::string text = ReadFileToString(log);
    ASSERT_TRUE(WIFEXITED(status)) << "killed by a signal: " << text;
    EXPECT_EQ(WEXITSTATUS(status), 2) << text;
    EXPECT_NE(text.find("the ranks' training settings differ"), std::string::npos) << text;
    EXPECT_NE(text.find("rank 1 has --preset \"croco_v1\", rank 0 \"tiny\""), std::string::npos)
        << text;
    EXPECT_NE(text.find("rank 1 has --seed 6, rank 0 5"), std::string::npos) << text;
    EXPECT_EQ(text.find("terminate"), std::string::npos) << text;
  }
}

// Rank 0 alone (its partner never starts) gives up after one timeout, with a message and no
// backtrace.
TEST_F(Train, RankZeroAloneGivesUpAfterOneTimeout) {
  test::TempDir dir;
  const auto start = std::chrono::steady_clock::now();
  const test::CommandResult r = test::RunCommand(
      "RANK=0 WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=" + std::to_string(FreePort()) + " " +
      test::BinDir() + "/xvc-train --catalogue " + catalogue_ + " --run-dir " + dir.File("run") +
      " --steps 2 --batch-size 2 --dist-timeout 8 2>&1");
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("rank 0 of 2: no rendezvous at 127.0.0.1:"), std::string::npos)
      << r.output;
  // One 8 s timeout plus start-up (2-3 s here); twice the timeout would be over 16 s.
  EXPECT_LT(seconds, 14) << "waited more than one 8 s timeout: " << r.output;
  EXPECT_EQ(r.output.find("Exception raised from"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("frame #"), std::string::npos) << r.output;
}

// The same 2-rank run launched by srun -n2 on a throw-away single-node Slurm (ranks from
// SLURM_PROCID/SLURM_STEP_NUM_TASKS, the rendezvous from the node list) gives the same run.
TEST_F(Train, TwoRanksUnderSrunGiveTheSameRun) {
  test::TempDir slurm;
  const std::string slurm_dir = slurm.path().string() + "/slurm";
  test::CommandResult r =
      test::RunCommand(test::SourceDir() + "/scripts/slurm-single-node start '" + slurm_dir + "'");
  if (r.exit_code == 3) GTEST_SKIP() << "no single-node Slurm here: " << r.output;
  ASSERT_EQ(r.exit_code, 0) << r.output;
  struct Stop {
    std::string dir;
    ~Stop() {
      test::RunCommand(test::SourceDir() + "/scripts/slurm-single-node stop '" + dir + "'");
    }
  } stop{slurm_dir};
  test::TempDir dir;
  std::string output;
  ASSERT_EQ(RunRanks(DataParallelArgs(catalogue_, dir.File("direct"), "6", "1"), 2,
                     dir.path().string(), &output),
            (std::vector<int>{0, 0}))
      << output;
  std::string command = "export SLURM_CONF='" + slurm_dir +
                        "/slurm.conf'; env -u RANK -u "
                        "WORLD_SIZE -u MASTER_ADDR -u MASTER_PORT srun -n2 --cpus-per-task=1 "
                        "--mem=1000 --kill-on-bad-exit=1 --time=10 " +
                        test::BinDir() + "/xvc-train";
  for (const std::string& a : DataParallelArgs(catalogue_, dir.File("srun"), "6", "1"))
    command += " '" + a + "'";
  r = test::RunCommand(command + " 2>&1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("Slurm (SLURM_PROCID/SLURM_STEP_NUM_TASKS)"), std::string::npos)
      << r.output;
  EXPECT_EQ(Losses(dir.File("srun")), Losses(dir.File("direct")));
}

}  // namespace
}  // namespace xvc
