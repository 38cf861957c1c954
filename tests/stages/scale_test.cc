// Beyond one machine, tested for real on this one: the bundled fixture workflow
// (workflows/fixtures-maupertuis.yaml: a COLMAP model and its kapture twin, ingest to extracted
// crops, export and report) run by xvc-run, by Snakemake locally with shards (workflows/Snakefile),
// by Snakemake submitting every job to a throw-away single-node Slurm
// (workflows/profiles/slurm), and by scripts/xvc-slurm's native job arrays. Each must give the
// same merged catalogue (by natural keys), the same listing.txt and crops_release.txt and
// byte-identical crop files. Skips with the reason where Snakemake or Slurm is not installed
// (./scripts/setup installs them).
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <map>
#include <regex>

#include "geometry/file_util.h"
#include "stages/framework/stage.h"
#include "stages/workflow/workflow.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

const char* kUnits[] = {"maupertuis-colmap/colmap", "maupertuis-kapture/kapture"};

// Absolute paths: the engines run in other folders.
std::string Source() { return fs::absolute(test::SourceDir()).lexically_normal().string(); }
std::string Bin() { return fs::absolute(test::BinDir()).lexically_normal().string(); }
std::string Workflow() { return Source() + "/workflows/fixtures-maupertuis.yaml"; }

// The fewest shards (>= 2) that put the two scenes in different shards.
int ShardCount() {
  for (int n = 2; n < 16; ++n) {
    const std::string spec = "0/" + std::to_string(n);
    if (ShardSpec::Parse(spec).Contains(kUnits[0]) != ShardSpec::Parse(spec).Contains(kUnits[1]))
      return n;
  }
  return 2;
}

bool Have(const std::string& program) {
  return test::RunCommand("command -v " + program + " >/dev/null").exit_code == 0;
}

std::string Snakemake(const std::string& work, int shards, const std::string& extra) {
  return "cd '" + work + "' && XVC_WORK='" + work + "' snakemake -s '" + Source() +
         "/workflows/Snakefile' --cores 2 --keep-going --config workflow='" + Workflow() +
         "' shards=" + std::to_string(shards) + " bin_dir='" + Bin() + "' " + extra;
}

// The run's outputs: catalogue dump, listing, release file, crop files by pair path.
struct Outputs {
  std::string catalogue, listing, release;
  std::map<std::string, std::string> files;
};
Outputs Collect(const std::string& work) {
  const std::string dir = work + "/fixtures-maupertuis";
  Outputs out;
  out.catalogue = test::DumpCatalogue(dir + "/catalogue.sqlite");
  out.listing = ReadFileToString(dir + "/crops/listing.txt");
  out.release = ReadFileToString(dir + "/crops_release.txt");
  for (const std::string& line : ReadLines(dir + "/crops/listing.txt")) {
    if (line.empty() || line[0] == '#') continue;
    for (const char* suffix : {"_1.jpg", "_2.jpg"})
      out.files[line + suffix] = ReadFileToString(dir + "/crops/" + line + suffix);
  }
  return out;
}

void ExpectSame(const Outputs& got, const Outputs& want, const std::string& engine) {
  EXPECT_EQ(got.catalogue, want.catalogue) << engine << ": merged catalogue differs";
  EXPECT_EQ(got.listing, want.listing) << engine;
  EXPECT_EQ(got.release, want.release) << engine;
  EXPECT_EQ(got.files.size(), want.files.size()) << engine;
  EXPECT_TRUE(got.files == want.files) << engine << ": crop files differ";
}

class ScaleOut : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    work_ = new test::TempDir();
    const test::CommandResult r = test::RunCommand("XVC_WORK='" + work_->path().string() + "' '" +
                                                   Bin() + "/xvc-run' '" + Workflow() + "'");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    reference_ = new Outputs(Collect(work_->path().string()));
    ASSERT_GE(reference_->files.size(), 10u);
  }
  static void TearDownTestSuite() {
    delete reference_;
    delete work_;
  }
  static test::TempDir* work_;
  static Outputs* reference_;
};
test::TempDir* ScaleOut::work_ = nullptr;
Outputs* ScaleOut::reference_ = nullptr;

// Snakemake on this machine, 2 cores, the scenes in different shards. A shard that fails (its
// catalogue path is taken by a folder) does not stop the other; the rerun redoes that shard, the
// merge and what follows, and nothing of the shard that had finished.
TEST_F(ScaleOut, SnakemakeLocallyWithShardsEqualsXvcRun) {
  if (!Have("snakemake")) GTEST_SKIP() << "snakemake is not installed (apt-get install snakemake)";
  const int shards = ShardCount();
  test::TempDir work;
  const std::string dir = work.path().string() + "/fixtures-maupertuis";
  const std::string blocked = dir + "/shards/1-of-" + std::to_string(shards) + ".sqlite";
  fs::create_directories(blocked);
  test::CommandResult r = test::RunCommand(Snakemake(work.path().string(), shards, ""));
  EXPECT_NE(r.exit_code, 0) << "the blocked shard should fail: " << r.output;
  const std::string shard0 = dir + "/.xvc-shards/shard-0-of-" + std::to_string(shards);
  ASSERT_TRUE(fs::exists(shard0 + "/05-extract.done")) << "shard 0 must finish: " << r.output;
  EXPECT_FALSE(fs::exists(dir + "/catalogue.sqlite"));
  const auto finished = fs::last_write_time(shard0 + "/05-extract.done");
  fs::remove_all(blocked);
  r = test::RunCommand(Snakemake(work.path().string(), shards, ""));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(fs::last_write_time(shard0 + "/05-extract.done"), finished) << "shard 0 was redone";
  ExpectSame(Collect(work.path().string()), *reference_, "snakemake --cores 2");
  // Nothing is left to do.
  r = test::RunCommand(Snakemake(work.path().string(), shards, "--dry-run"));
  EXPECT_NE(r.output.find("Nothing to be done"), std::string::npos) << r.output;
}

// xvc-slurm with a stand-in sbatch that runs each job's script at once (array tasks one by one):
// a workdir holding quotes, '$(...)' and spaces ends up quoted in every job script (nothing runs
// that the workflow did not name), the markers land in that folder, and a step name that is a
// command is refused before anything is submitted.
TEST(XvcSlurm, InterpolatedValuesAreQuotedAndUnsafeStepNamesRefused) {
  test::TempDir dir;
  const std::string fake = dir.File("bin");
  fs::create_directories(fake);
  test::WriteText(
      fake + "/sbatch",
      "#!/bin/sh\n"
      "array=; script=\n"
      "while [ $# -gt 0 ]; do case \"$1\" in --array=*) array=\"${1#--array=}\";;\n"
      "  --wrap) shift; script=\"$1\";; esac; shift; done\n"
      "n=$(cat \"$FAKE_STATE/n\" 2>/dev/null || echo 100); n=$((n + 1)); "
      "echo $n > \"$FAKE_STATE/n\"\n"
      "printf '%s\\n' \"$script\" >> \"$FAKE_STATE/scripts\"\n"
      "if [ -n \"$array\" ]; then\n"
      "  for id in $(echo \"$array\" | sed 's/%.*//' | tr ',' ' '); do\n"
      "    (cd \"$FAKE_STATE\" && SLURM_ARRAY_TASK_ID=$id sh -c \"$script\") "
      ">> \"$FAKE_STATE/jobs.log\" 2>&1\n"
      "  done\n"
      "else (cd \"$FAKE_STATE\" && sh -c \"$script\") >> \"$FAKE_STATE/jobs.log\" 2>&1; fi\n"
      "echo $n\n");
  fs::permissions(fake + "/sbatch", fs::perms::owner_all);
  const std::string state = dir.File("state");
  fs::create_directories(state);
  // The fixture workflow, with a hostile workdir (and the same steps).
  const std::string hostile = dir.File("odd \"dir\" $(touch PWNED) `touch PWNED2` 'q'");
  std::string text = ReadFileToString(Workflow());
  const size_t at = text.find("workdir: ");
  text.replace(at, text.find('\n', at) - at, "workdir: '${XVC_HOSTILE}'");
  text =
      std::regex_replace(text, std::regex("\\.\\./data-manifests/"), Source() + "/data-manifests/");
  test::WriteText(dir.File("hostile.yaml"), text);
  const std::string env = "export PATH='" + fake + "':\"$PATH\" FAKE_STATE='" + state +
                          "' XVC_HOSTILE=" + ShellQuoted(hostile) + "; cd '" + state + "' && ";
  test::CommandResult r =
      test::RunCommand(env + "'" + Source() + "/scripts/xvc-slurm' submit '" +
                       dir.File("hostile.yaml") + "' --shards 2 --bin-dir '" + Bin() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.output << ReadFileToString(state + "/jobs.log");
  for (const std::string& where : {state, dir.path().string(), hostile}) {
    EXPECT_FALSE(fs::exists(where + "/PWNED")) << where;
    EXPECT_FALSE(fs::exists(where + "/PWNED2")) << where;
  }
  for (int k = 0; k < 2; ++k)
    EXPECT_TRUE(
        fs::exists(hostile + "/.xvc-shards/shard-" + std::to_string(k) + "-of-2/05-extract.done"))
        << k << ": " << ReadFileToString(state + "/jobs.log");
  EXPECT_TRUE(fs::exists(hostile + "/catalogue.sqlite"));
  EXPECT_TRUE(fs::exists(hostile + "/crops/listing.txt"));

  // A step name that is a command: refused by the plan, nothing submitted.
  std::string named = ReadFileToString(dir.File("hostile.yaml"));
  named.replace(named.find("  - stage: visibility\n"), 22,
                "  - stage: visibility\n    name: 'v$(touch${IFS}PWNED)'\n");
  test::WriteText(dir.File("named.yaml"), named);
  fs::remove(state + "/n");
  r = test::RunCommand(env + "'" + Source() + "/scripts/xvc-slurm' submit '" +
                       dir.File("named.yaml") + "' --shards 2 --bin-dir '" + Bin() + "'");
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("key 'name': step name 'v$(touch${IFS}PWNED)' may hold only"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(state + "/n")) << "a job was submitted";
  EXPECT_FALSE(fs::exists(state + "/PWNED"));
}

// A single-node Slurm of Debian's packages, state in a temporary folder: Snakemake's own Slurm
// executor with the shipped profile, then scripts/xvc-slurm's job arrays (aftercorr between
// stages, afterok for the merge).
TEST_F(ScaleOut, SnakemakeOnSlurmAndNativeJobArraysEqualXvcRun) {
  if (!Have("snakemake")) GTEST_SKIP() << "snakemake is not installed (apt-get install snakemake)";
  test::TempDir slurm;
  const std::string start =
      Source() + "/scripts/slurm-single-node start '" + slurm.path().string() + "/slurm'";
  test::CommandResult r = test::RunCommand(start);
  if (r.exit_code == 3) GTEST_SKIP() << "no single-node Slurm here: " << r.output;
  ASSERT_EQ(r.exit_code, 0) << r.output;
  struct Stop {
    std::string dir;
    ~Stop() { test::RunCommand(Source() + "/scripts/slurm-single-node stop '" + dir + "'"); }
  } stop{slurm.path().string() + "/slurm"};
  const std::string env =
      "export SLURM_CONF='" + slurm.path().string() + "/slurm/slurm.conf' USER=$(id -un); ";
  const int shards = ShardCount();

  test::TempDir with_snakemake;
  r = test::RunCommand(env + Snakemake(with_snakemake.path().string(), shards,
                                       "--profile '" + Source() +
                                           "/workflows/profiles/slurm' --jobs 4 "
                                           "--default-resources mem_mb=200 runtime=30"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("submitted with SLURM jobid"), std::string::npos)
      << "no job went to Slurm: " << r.output;
  ExpectSame(Collect(with_snakemake.path().string()), *reference_, "snakemake --slurm");

  // Job arrays, with shard 1 failing at first (its catalogue path is taken by a folder): aftercorr
  // stops only shard 1's chain; submitting again resubmits only task 1 and what follows.
  test::TempDir with_arrays;
  const std::string arrays_dir = with_arrays.path().string() + "/fixtures-maupertuis";
  const std::string blocked = arrays_dir + "/shards/1-of-" + std::to_string(shards) + ".sqlite";
  fs::create_directories(blocked);
  const std::string submit = env + "cd '" + with_arrays.path().string() + "' && XVC_WORK='" +
                             with_arrays.path().string() + "' '" + Source() +
                             "/scripts/xvc-slurm' submit '" + Workflow() + "' --shards " +
                             std::to_string(shards) + " --max-parallel 2 --bin-dir '" + Bin() +
                             "' --sbatch-args=--mem=200 --wait";
  r = test::RunCommand(submit);
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("tasks 0,1,2,3%2, after aftercorr:"), std::string::npos) << r.output;
  const std::string marks = arrays_dir + "/.xvc-shards/shard-";
  const std::string of = "-of-" + std::to_string(shards) + "/05-extract.done";
  EXPECT_TRUE(fs::exists(marks + "0" + of)) << r.output;
  EXPECT_FALSE(fs::exists(marks + "1" + of));
  fs::remove_all(blocked);
  r = test::RunCommand(submit);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("xvc-00-ingest: job"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(", tasks 1%2"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("tasks 0,"), std::string::npos) << r.output;
  ExpectSame(Collect(with_arrays.path().string()), *reference_, "xvc-slurm job arrays");
  r = test::RunCommand(env + "XVC_WORK='" + with_arrays.path().string() + "' '" + Source() +
                       "/scripts/xvc-slurm' status '" + Workflow() + "' --shards " +
                       std::to_string(shards) + " --bin-dir '" + Bin() + "'");
  EXPECT_NE(r.output.find("extract: " + std::to_string(shards) + "/" + std::to_string(shards) +
                          " shards done"),
            std::string::npos)
      << r.output;
}

}  // namespace
}  // namespace xvc
