// End-to-end tests through the stage binaries, as a user runs them: a batch with broken scenes,
// resume after kill -9, shards merged, workflow validation.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "geometry/colmap.h"
#include "geometry/file_util.h"
#include "pairing/overlap.h"
#include "stages/catalogue/catalogue.h"
#include "stages/workflow/workflow.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

// Empty when equal, else the first line that differs (dumps are long).
std::string FirstDifference(const std::string& a, const std::string& b) {
  std::istringstream sa(a), sb(b);
  std::string la, lb;
  for (int line = 1;; ++line) {
    const bool more_a = static_cast<bool>(std::getline(sa, la));
    const bool more_b = static_cast<bool>(std::getline(sb, lb));
    if (!more_a && !more_b) return "";
    if (la != lb || more_a != more_b)
      return "line " + std::to_string(line) + ":\n  got      " + la + "\n  expected " + lb;
  }
}

std::string Manifest(const test::TempDir& dir, const std::vector<std::string>& scenes) {
  std::string list;
  for (const auto& s : scenes) list += (list.empty() ? "\"" : ", \"") + s + "\"";
  test::WriteText(dir.File("manifest.yaml"),
                  "name: synth\nkind: arkitscenes\nroot: raw\nscenes: [" + list + "]\n");
  return dir.File("manifest.yaml");
}

std::string FirstFile(const fs::path& folder) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(folder)) names.push_back(e.path().string());
  std::sort(names.begin(), names.end());
  return names.front();
}

// Broken scenes in a batch: each fails alone with a message naming the file and the problem; the
// others go through every stage; the report lists the failures; the exit codes say "some units
// failed" (3).
TEST(Pipeline, BrokenScenesFailAloneWithClearReasons) {
  test::TempDir dir;
  const fs::path raw = dir.path() / "raw";
  const std::vector<std::string> ids = {"1001", "1002", "1003", "1004", "1005", "1006", "1007"};
  test::RenderSmallScenes(raw.string(), ids);
  fs::remove(raw / "1002" / "1002_3dod_mesh.ply");  // no mesh
  std::ofstream(raw / "1003" / "lowres_wide.traj", std::ios::app)
      << "1010.5 nan 0 0 0 0 0\n";                               // NaN pose
  const std::string png = FirstFile(raw / "1004" / "vga_wide");  // truncated PNG
  fs::resize_file(png, fs::file_size(png) / 2);
  const std::string pincam = FirstFile(raw / "1005" / "vga_wide_intrinsics");  // 5 numbers
  test::WriteText(pincam, "160 120 147.2 147.2 80\n");
  const std::string mesh = (raw / "1006" / "1006_3dod_mesh.ply").string();  // corrupt PLY
  fs::resize_file(mesh, fs::file_size(mesh) - 100);
  fs::remove_all(raw / "1007");  // missing scene folder

  const std::string catalogue = dir.File("c.sqlite");
  const std::string manifest =
      Manifest(dir, {"1001", "1002", "1003", "1004", "1005", "1006", "1007"});
  test::CommandResult r = RunStage("ingest", {"--catalogue", catalogue, "--manifest", manifest});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("2 done, 0 skipped, 5 failed"), std::string::npos) << r.output;
  r = RunStage("visibility", {"--catalogue", catalogue});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_EQ(RunStage("overlap", {"--catalogue", catalogue}).exit_code, 0);
  EXPECT_EQ(RunStage("select", {"--catalogue", catalogue}).exit_code, 0);
  r = RunStage("report", {"--catalogue", catalogue, "--out", dir.File("report.html")});
  EXPECT_EQ(r.exit_code, 0) << r.output;

  Catalogue c(catalogue);
  std::map<std::string, SceneRecord> scenes;
  for (const auto& s : c.Scenes()) scenes[s.name] = s;
  auto expect_failed = [&](const std::string& id, const std::string& stage,
                           const std::vector<std::string>& words) {
    const SceneRecord& s = scenes.at(id);
    EXPECT_EQ(s.status, "failed") << id;
    EXPECT_EQ(s.failed_stage, stage) << id;
    for (const auto& w : words)
      EXPECT_NE(s.failure_reason.find(w), std::string::npos) << id << ": " << s.failure_reason;
  };
  expect_failed("1002", "ingest", {"1002_3dod_mesh.ply", "no mesh"});
  expect_failed("1003", "ingest", {"lowres_wide.traj:line ", "not finite"});
  expect_failed("1004", "ingest", {png, "truncated"});
  expect_failed("1005", "ingest", {pincam + ":line 1", "expected 6 numbers"});
  expect_failed("1006", "visibility", {mesh + ":byte ", "truncated"});
  expect_failed("1007", "ingest", {"scene folder does not exist"});
  EXPECT_EQ(scenes.at("1001").status, "ok");
  EXPECT_GT(c.Pairs(scenes.at("1001").scene_id).size(), 10u);
  const auto pairs = c.Pairs(scenes.at("1001").scene_id);
  EXPECT_GT(
      std::count_if(pairs.begin(), pairs.end(), [](const PairRecord& p) { return p.selected; }), 0);

  const auto report = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
  EXPECT_EQ(report["datasets"][0]["failed_scenes"], 6);  // five at ingest, one at visibility
  EXPECT_NE(ReadFileToString(dir.File("report.html")).find("<svg"), std::string::npos);
}

// A manifest pointing nowhere: the stage cannot run (exit 2) and says which file, line and key.
TEST(Pipeline, ManifestPointingNowhereIsAnError) {
  test::TempDir dir;
  test::WriteText(dir.File("m.yaml"), "name: x\nkind: arkitscenes\nroot: /nonexistent/raw\n");
  const test::CommandResult r =
      RunStage("ingest", {"--catalogue", dir.File("c.sqlite"), "--manifest", dir.File("m.yaml")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(dir.File("m.yaml") + ":line 3: key 'root'"), std::string::npos)
      << r.output;
  EXPECT_EQ(RunStage("overlap", {"--catalogue", dir.File("c.sqlite"), "--min-iou", "3"}).exit_code,
            2);
  EXPECT_EQ(RunStage("overlap", {"--bogus"}).exit_code, 2);
  EXPECT_EQ(RunStage("overlap", {"--help"}).exit_code, 0);
}

std::string WriteWorkflow(const test::TempDir& dir, const std::vector<std::string>& ids,
                          const std::string& extra = "") {
  std::string list;
  for (const auto& s : ids) list += (list.empty() ? "\"" : ", \"") + s + "\"";
  Manifest(dir, ids);
  test::WriteText(
      dir.File("wf.yaml"),
      "workflow: test\nworkdir: work\ncatalogue: c.sqlite\ndatasets: [manifest.yaml]\nsteps:\n"
      "  - stage: render\n    args: {root: ../raw, frames: 24, fps: 2, width: 160, height: 120, "
      "no-lowres: true,"
      " cell-m: 0.08, no-progress: true, scenes: [" +
          list +
          "]}\n"
          "  - stage: ingest\n    args: {no-progress: true}\n  - stage: visibility\n    args: "
          "{no-progress: true}\n"
          "  - stage: overlap\n    args: {no-progress: true, min-iou: 0.05}\n"
          "  - stage: select\n    args: {no-progress: true}\n"
          "  - stage: crops\n    args: {no-progress: true}\n"
          "  - stage: extract\n    args: {no-progress: true, out: crops}\n" +
          extra);
  return dir.File("wf.yaml");
}

// Rows of `stage` in a catalogue's stage_runs, read through a read-only connection while another
// process writes it (WAL); -1 while the file or table does not exist yet.
int StageRows(const std::string& catalogue, const std::string& stage) {
  if (!fs::exists(catalogue)) return -1;
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(catalogue.c_str(), &db, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    sqlite3_close(db);
    return -1;
  }
  sqlite3_busy_timeout(db, 100);
  sqlite3_stmt* statement = nullptr;
  int rows = -1;
  if (sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM stage_runs WHERE stage = ?1", -1, &statement,
                         nullptr) == SQLITE_OK) {
    sqlite3_bind_text(statement, 1, stage.c_str(), -1, SQLITE_TRANSIENT);
    if (sqlite3_step(statement) == SQLITE_ROW) rows = sqlite3_column_int(statement, 0);
  }
  sqlite3_finalize(statement);
  sqlite3_close(db);
  return rows;
}

// kill -9 of the workflow runner and the stage it is running, at six moments of the chain
// (mid-render, mid-ingest, mid-visibility, mid-overlap, mid-select, and as soon as the catalogue
// exists), then a rerun: the catalogue ends up exactly as after an uninterrupted run. The moments
// are detected by watching the render markers and the catalogue, so the test does not depend on how
// fast the machine is.
TEST(Pipeline, KillNineThenRerunGivesTheSameCatalogue) {
  const std::vector<std::string> ids = {"2001", "2002", "2003", "2004"};
  test::TempDir reference_dir;
  const std::string workflow = WriteWorkflow(reference_dir, ids);
  test::CommandResult r = RunStage("run", {workflow, "--log-level", "warn"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string reference = test::DumpCatalogue(reference_dir.File("work/c.sqlite"));
  ASSERT_NE(reference.find("pair|"), std::string::npos);
  ASSERT_NE(reference.find("crop|"), std::string::npos) << "the reference run should yield crops";

  struct Moment {
    const char* what;
    std::function<bool(const test::TempDir&)> reached;
  };
  const std::vector<Moment> moments = {
      {"mid-render",
       [](const test::TempDir& d) { return fs::exists(d.File("raw/2002/.xvc-render.json")); }},
      {"catalogue created",
       [](const test::TempDir& d) { return StageRows(d.File("work/c.sqlite"), "ingest") >= 0; }},
      {"mid-ingest",
       [](const test::TempDir& d) { return StageRows(d.File("work/c.sqlite"), "ingest") >= 2; }},
      {"mid-visibility",
       [](const test::TempDir& d) {
         return StageRows(d.File("work/c.sqlite"), "visibility") >= 1;
       }},
      {"mid-overlap",
       [](const test::TempDir& d) { return StageRows(d.File("work/c.sqlite"), "overlap") >= 2; }},
      {"mid-select",
       [](const test::TempDir& d) { return StageRows(d.File("work/c.sqlite"), "select") >= 1; }},
      {"mid-crops",
       [](const test::TempDir& d) { return StageRows(d.File("work/c.sqlite"), "crops") >= 1; }},
      {"mid-extract", [](const test::TempDir& d) {
         // Files are being written: the first crop folder exists.
         return fs::exists(d.File("work/crops/0"));
       }}};
  int interrupted = 0;
  for (const Moment& moment : moments) {
    test::TempDir dir;
    const std::string wf = WriteWorkflow(dir, ids);
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      setpgid(0, 0);
      const std::string binary = test::BinDir() + "/xvc-run";
      execl(binary.c_str(), binary.c_str(), wf.c_str(), "--log-level", "off",
            static_cast<char*>(nullptr));
      _exit(127);
    }
    setpgid(pid, pid);
    int status = 0;
    bool exited = false;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
    while (!moment.reached(dir) && std::chrono::steady_clock::now() < deadline) {
      if (waitpid(pid, &status, WNOHANG) == pid) {
        exited = true;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    if (!exited) {
      kill(-pid, SIGKILL);  // the runner and the stage it is running
      waitpid(pid, &status, 0);
      interrupted += WIFSIGNALED(status);
    }
    std::this_thread::sleep_for(
        std::chrono::milliseconds(50));  // let the killed stage child vanish
    r = RunStage("run", {wf, "--log-level", "warn"});
    ASSERT_EQ(r.exit_code, 0) << "after a kill " << moment.what << ": " << r.output;
    EXPECT_EQ(FirstDifference(test::DumpCatalogue(dir.File("work/c.sqlite")), reference), "")
        << "kill " << moment.what;
    // The files agree with the catalogue: none missing, none orphaned (no stray temporaries).
    r = RunStage("extract", {"--catalogue", dir.File("work/c.sqlite"), "--out",
                             dir.File("work/crops"), "--check"});
    EXPECT_EQ(r.exit_code, 0) << "kill " << moment.what << ": " << r.output;
  }
  EXPECT_GE(interrupted, 6) << "the kills should land while the workflow runs";
}

// Shards run into their own catalogues and merged give the single-run catalogue; merging again
// changes nothing.
TEST(Pipeline, ShardsMergeIntoTheSingleRunCatalogue) {
  const std::vector<std::string> ids = {"3001", "3002", "3003", "3004", "3005"};
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), ids, 16);
  const std::string manifest = Manifest(dir, ids);
  auto run_all = [&](const std::string& catalogue, const std::vector<std::string>& extra) {
    for (const char* stage : {"ingest", "visibility", "overlap", "select"}) {
      std::vector<std::string> args = {"--catalogue", catalogue};
      if (std::string(stage) == "ingest") args.insert(args.end(), {"--manifest", manifest});
      args.insert(args.end(), extra.begin(), extra.end());
      const auto r = RunStage(stage, args);
      ASSERT_EQ(r.exit_code, 0) << stage << ": " << r.output;
    }
  };
  run_all(dir.File("single.sqlite"), {});
  run_all(dir.File("shard0.sqlite"), {"--shard", "0/2"});
  run_all(dir.File("shard1.sqlite"), {"--shard", "1/2"});
  Catalogue shard0(dir.File("shard0.sqlite"));
  EXPECT_LT(shard0.Scenes().size(), ids.size());
  EXPECT_GT(shard0.Scenes().size(), 0u);
  auto r = RunStage("merge", {"--into", dir.File("merged.sqlite"), dir.File("shard0.sqlite"),
                              dir.File("shard1.sqlite")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string single = test::DumpCatalogue(dir.File("single.sqlite"));
  EXPECT_EQ(FirstDifference(test::DumpCatalogue(dir.File("merged.sqlite")), single), "");
  {
    // The manifest each dataset came from travels with the merge (the report's provenance).
    Catalogue merged(dir.File("merged.sqlite"));
    Statement s = merged.db().Prepare("SELECT value FROM meta WHERE key LIKE 'manifest:%'");
    ASSERT_TRUE(s.Step());
    EXPECT_NE(s.ColumnText(0).find(fs::absolute(manifest).lexically_normal().string()),
              std::string::npos)
        << s.ColumnText(0);
    EXPECT_FALSE(s.Step()) << "one dataset, one manifest entry";
  }
  r = RunStage("merge", {"--into", dir.File("merged.sqlite"), dir.File("shard1.sqlite")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(FirstDifference(test::DumpCatalogue(dir.File("merged.sqlite")), single), "");
  // The merged catalogue is complete: rerunning the stages on it skips everything.
  r = RunStage("select", {"--catalogue", dir.File("merged.sqlite")});
  EXPECT_NE(r.output.find("0 done, 5 skipped"), std::string::npos) << r.output;
}

// A shard that ran fewer stages of a scene (here only ingest) never replaces the target's more
// complete copy: merging it keeps the target's pairs and says so. Inputs are only read (their
// xvc_version and bytes stay as they were), and a dataset root that differs only by a trailing
// slash is the same root.
TEST(Pipeline, MergeKeepsTheMoreCompleteSceneAndNeverWritesItsInputs) {
  const std::vector<std::string> ids = {"3101", "3102"};
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), ids, 16);
  const std::string manifest = Manifest(dir, ids);
  const std::string complete = dir.File("complete.sqlite"), partial = dir.File("partial.sqlite");
  test::RunStagesOn(
      complete,
      {{"ingest", {"--manifest", manifest}}, {"visibility", {}}, {"overlap", {}}, {"select", {}}});
  test::RunStagesOn(partial, {{"ingest", {"--manifest", manifest}}});
  auto count_pairs = [](const std::string& path) {
    Catalogue c(path, Catalogue::OpenMode::kReadOnly);
    Statement s = c.db().Prepare("SELECT COUNT(*) FROM pairs");
    s.Step();
    return s.ColumnInt(0);
  };
  const int64_t pairs = count_pairs(complete);
  ASSERT_GT(pairs, 0);
  {
    Database db(partial, false);
    db.Execute("UPDATE meta SET value = 'an older xvc' WHERE key = 'xvc_version'");
  }
  fs::copy_file(partial, dir.File("slash.sqlite"));
  {
    Database db(dir.File("slash.sqlite"), false);
    db.Execute("UPDATE datasets SET root = root || '/'");
  }
  const std::string bytes_before = ReadFileToString(partial);
  test::CommandResult r = RunStage("merge", {"--into", complete, partial});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("synth/3101 (the input lacks overlap, select, visibility): the target's "
                          "copy completed more stages and is kept"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(count_pairs(complete), pairs) << "the merge wiped computed pairs";
  EXPECT_EQ(ReadFileToString(partial), bytes_before) << "the input was written";
  {
    Catalogue input(partial, Catalogue::OpenMode::kReadOnly);
    Statement s = input.db().Prepare("SELECT value FROM meta WHERE key = 'xvc_version'");
    ASSERT_TRUE(s.Step());
    EXPECT_EQ(s.ColumnText(0), "an older xvc");
  }
  r = RunStage("merge", {"--into", complete, dir.File("slash.sqlite")});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("share its root"), std::string::npos) << r.output;
  EXPECT_EQ(count_pairs(complete), pairs);
  // The complete copy merged into a fresh target, then the partial one: still complete.
  r = RunStage("merge", {"--into", dir.File("fresh.sqlite"), complete, partial});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(count_pairs(dir.File("fresh.sqlite")), pairs);
  // A 0-byte file is not a catalogue: not as an input, nor for a later stage.
  test::WriteText(dir.File("empty.sqlite"), "");
  r = RunStage("merge", {"--into", dir.File("fresh.sqlite"), dir.File("empty.sqlite")});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("empty.sqlite: not an xvc catalogue"), std::string::npos) << r.output;
  r = RunStage("overlap", {"--catalogue", dir.File("empty.sqlite")});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("empty.sqlite: not an xvc catalogue (an empty file"), std::string::npos)
      << r.output;
  EXPECT_EQ(fs::file_size(dir.File("empty.sqlite")), 0u);
}

// Every workflow shipped in workflows/ validates against the stages (keys, types) and plans.
TEST(Workflow, ShippedWorkflowsValidate) {
  test::TempDir dir;
  setenv("XVC_WORK", dir.path().c_str(), 1);
  setenv("PHOTOS", dir.path().c_str(), 1);
  setenv("XVC_SELECTION", "greedy", 1);  // workflows/pretraining-ablation.yaml
  setenv("XVC_ABLATION_FRAMES", "12", 1);
  // Each dataset's variable at a folder in its manifest's layout, with one scene.
  for (const auto& [variable, scene] : std::vector<std::pair<std::string, std::string>>{
           {"ARKITSCENES", "arkitscenes/raw/Training/41069021"},
           {"MEGADEPTH", "megadepth/MegaDepth_v1_SfM/0001"},
           {"STREETVIEW", "streetview/dataset_aligned/0001"},
           {"INDOORVL", "indoorvl/1F"}}) {
    fs::create_directories(dir.path() / scene);
    setenv(variable.c_str(), (dir.path() / scene.substr(0, scene.find('/'))).c_str(), 1);
  }
  int checked = 0;
  for (const auto& entry : fs::directory_iterator(fs::path(test::SourceDir()) / "workflows")) {
    if (entry.path().extension() != ".yaml") continue;
    const test::CommandResult r = RunStage("run", {entry.path().string(), "--dry-run"});
    EXPECT_EQ(r.exit_code, 0) << entry.path() << ": " << r.output;
    // Out of date from ingest on in a fresh XVC_WORK; the demo's own folder may be done already,
    // or partly (a stage whose configuration changed since the demo ran).
    EXPECT_TRUE(
        r.output.find(" ingest (no catalogue yet):") != std::string::npos ||
        r.output.find("every step tracked per unit is up to date") != std::string::npos ||
        (entry.path().stem() == "demo" && r.output.find(" units pending):") != std::string::npos))
        << r.output;
    ++checked;
  }
  EXPECT_GE(checked, 4);
}

// The dry run checks what the real run's ingest would stop at: every unset variable at once (of the
// workflow and of its manifests), a root that does not exist, a glob that matches nothing (with
// what the folder holds); a root that a step before ingest writes (xvc-sfm here) is not checked.
TEST(Workflow, DryRunChecksVariablesRootsAndGlobs) {
  test::TempDir dir;
  const std::string workflows = test::SourceDir() + "/workflows/";
  for (const char* variable : {"XVC_WORK", "PHOTOS", "MEGADEPTH"}) unsetenv(variable);
  test::CommandResult r = RunStage("run", {workflows + "photos.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("environment variables XVC_WORK (" + workflows + "photos.yaml:line "),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("data-manifests/photos.yaml:line 6), PHOTOS (" + workflows +
                          "photos.yaml:line "),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find(" are not set; set them on the command line"), std::string::npos)
      << r.output;
  setenv("XVC_WORK", dir.File("work").c_str(), 1);
  setenv("PHOTOS", dir.File("photos").c_str(), 1);
  r = RunStage("run", {workflows + "photos.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 0) << r.output;

  r = RunStage("run", {workflows + "megadepth.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("environment variable MEGADEPTH ("), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(" is not set; set it on the command line, e.g. MEGADEPTH="),
            std::string::npos)
      << r.output;
  setenv("MEGADEPTH", dir.File("nowhere").c_str(), 1);
  r = RunStage("run", {workflows + "megadepth.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("the run would stop at ingest: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("key 'root': folder '" + dir.File("nowhere/MegaDepth_v1_SfM") +
                          "' does not exist"),
            std::string::npos)
      << r.output;
  const std::string root = dir.File("md/MegaDepth_v1_SfM");
  fs::create_directories(root + "/scene-a");
  test::WriteText(root + "/notes.txt", "not a scene\n");
  setenv("MEGADEPTH", dir.File("md").c_str(), 1);
  r = RunStage("run", {workflows + "megadepth.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("scene_glob '[0-9][0-9][0-9][0-9]' matches no folder in " + root +
                          " (it holds notes.txt, scene-a/; the glob picks which of its sub-folders "
                          "are scenes)"),
            std::string::npos)
      << r.output;
  fs::create_directories(root + "/0001");
  r = RunStage("run", {workflows + "megadepth.yaml", "--dry-run"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find(" ingest (no catalogue yet):"), std::string::npos) << r.output;
  unsetenv("MEGADEPTH");
}

// Workflow files: unknown keys and wrong types name file, line and key before anything runs;
// --dry-run prints the plan; --only runs one step.
TEST(Workflow, ValidatesAndPlans) {
  test::TempDir dir;
  std::string wf =
      WriteWorkflow(dir, {"4001"}, "  - stage: report\n    args: {out: r.html, min-iuo: 3}\n");
  test::CommandResult r = RunStage("run", {wf});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(wf + ":line 21: unknown key 'min-iuo' for stage report"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.File("work")));
  wf = WriteWorkflow(dir, {"4001"}, "  - stage: report\n    args: {bins: many}\n");
  r = RunStage("run", {wf});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(":line 21: key 'bins': expected an integer, got 'many'"),
            std::string::npos)
      << r.output;
  wf = WriteWorkflow(dir, {"4001"}, "  - stage: reprot\n");
  r = RunStage("run", {wf});
  EXPECT_NE(r.output.find("unknown stage 'reprot'"), std::string::npos) << r.output;
  test::WriteText(dir.File("bad.yaml"), "workflow: x\nworkdir: w\nstepz: []\n");
  r = RunStage("run", {dir.File("bad.yaml")});
  EXPECT_NE(r.output.find("bad.yaml:line 3: unknown key 'stepz'"), std::string::npos) << r.output;

  wf = WriteWorkflow(dir, {"4001"}, "  - stage: report\n    args: {out: r.html}\n");
  r = RunStage("run", {wf, "--dry-run"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("step 8/8 report"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("xvc-overlap --catalogue " +
                          (fs::path(dir.path()) / "work" / "c.sqlite").string() +
                          " --no-progress --min-iou 0.05"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.File("work/c.sqlite")));
  r = RunStage("run", {wf, "--only", "render"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(fs::exists(dir.File("raw/4001/.xvc-render.json")));
  EXPECT_FALSE(fs::exists(dir.File("work/c.sqlite")));
  // Nothing ingested yet: a stage after ingest refuses to create the catalogue (a mistyped
  // --catalogue must not become an empty file and "0 units").
  r = RunStage("run", {wf, "--from", "overlap"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("no such catalogue"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir.File("work/c.sqlite")));
  r = RunStage("run", {wf});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(fs::exists(dir.File("work/r.html")));
  // The run ends with a summary: steps, no failed scenes, where the results are.
  EXPECT_NE(r.output.find("xvc-run test: 8 of 8 steps run in "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(" s (8 done)\nresults:\n"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("failed scenes"), std::string::npos) << r.output;
  for (const std::string& result :
       {"  catalogue  " + dir.File("work/c.sqlite"), "  render     " + dir.File("raw"),
        "  extract    " + dir.File("work/crops"), "  report     " + dir.File("work/r.html")})
    EXPECT_NE(r.output.find(result + "\n"), std::string::npos) << result << "\n" << r.output;
  // Done: the dry run lists no step tracked per unit, and names the others.
  r = RunStage("run", {wf, "--dry-run"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("every step tracked per unit is up to date"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("not tracked per unit, so run on every xvc-run: render, report"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("/8 "), std::string::npos) << r.output;
  // One unit of overlap to redo: overlap and every step after it are out of date, not before.
  {
    Catalogue c(dir.File("work/c.sqlite"));
    c.db().Execute("DELETE FROM stage_runs WHERE stage = 'overlap'");
  }
  r = RunStage("run", {wf, "--dry-run", "--units", "synth/4001", "--threads", "1"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("step 3/8 visibility"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("step 4/8 overlap (1 unit pending)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("step 5/8 select (after overlap)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("step 8/8 report (after overlap)"), std::string::npos) << r.output;
  // Passed through to the steps that take them, replacing a step's own value.
  EXPECT_NE(r.output.find("--min-iou 0.05 --units synth/4001 --threads 1"), std::string::npos)
      << r.output;
  EXPECT_EQ(ShellQuoted("a b'c"), "'a b'\\''c'");
  EXPECT_EQ(ShellQuoted("--min-iou"), "--min-iou");
  r = RunStage("run", {wf, "--units", "synth/4001", "--threads", "1"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  r = RunStage("run", {wf, "--dry-run"});
  EXPECT_NE(r.output.find("every step tracked per unit is up to date"), std::string::npos)
      << r.output;
  // A scene that fails: the run goes on (exit 3) and its summary names the scene, the stage and
  // the reason.
  Manifest(dir, {"4001", "4999"});
  r = RunStage("run", {wf});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("(7 done, 1 with failed units)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("failed scenes: 1 of 2 "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\n  synth/4999 at ingest: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("scene folder does not exist"), std::string::npos) << r.output;
  // A failing step stops the chain with exit 2, says to fix what it names (a rerun alone would
  // fail the same way) and still summarises.
  wf = WriteWorkflow(dir, {"4001"}, "  - stage: report\n    args: {out: r.html, bins: 1}\n");
  r = RunStage("run", {wf});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("step report failed (exit code 2)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("Fix what xvc-report names above, then rerun"), std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("Rerun to resume"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("xvc-run test: 8 of 8 steps run in "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("(7 done, 1 could not run)"), std::string::npos) << r.output;
}

// Hostile or careless workflow files: a step name that would run a command where an engine puts
// it into a shell, duplicate keys (yaml-cpp keeps the first silently), deep nesting, and a value
// from ${ENV} that looks like an option. Each is a named error, or stays a value.
TEST(Workflow, RefusesUnsafeNamesDuplicateKeysAndKeepsDashedValuesValues) {
  test::TempDir dir;
  const std::string pwned = dir.File("PWNED");
  std::string wf =
      WriteWorkflow(dir, {"4101"}, "  - stage: report\n    name: 'report$(touch " + pwned + ")'\n");
  test::CommandResult r = RunStage("run", {wf, "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(":line 21: key 'name': step name 'report$(touch"), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("may hold only letters, digits"), std::string::npos) << r.output;
  r = RunStage("run", {wf, "--plan-json"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_FALSE(fs::exists(pwned));

  test::WriteText(dir.File("dup.yaml"),
                  "workflow: x\nworkdir: a\nworkdir: b\nsteps:\n  - stage: report\n");
  r = RunStage("run", {dir.File("dup.yaml"), "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("dup.yaml:line 3: key 'workdir' is given twice in a workflow (first on "
                          "line 2)"),
            std::string::npos)
      << r.output;
  wf = WriteWorkflow(dir, {"4101"}, "  - stage: report\n    args: {out: a.html, out: b.html}\n");
  r = RunStage("run", {wf, "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("key 'out' is given twice in this step's args"), std::string::npos)
      << r.output;
  // 5,000 levels of nesting: named as the file's problem, not "bad file" or a crash.
  test::WriteText(
      dir.File("deep.yaml"),
      "workflow: x\nworkdir: w\nsteps: " + std::string(5000, '[') + std::string(5000, ']') + "\n");
  r = RunStage("run", {dir.File("deep.yaml"), "--dry-run"});
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(dir.File("deep.yaml") + ":line 3: nested more than"), std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("bad file"), std::string::npos) << r.output;

  // An option-like value from the environment stays the value of its option, also when the
  // command line's --units replaces that option.
  setenv("XVC_TEST_UNIT", "--force", 1);
  wf = WriteWorkflow(
      dir, {"4101"},
      "  - stage: report\n    args: {out: r.html}\n"
      "  - stage: visibility\n    name: again\n    args: {units: [\"${XVC_TEST_UNIT}\"]}\n");
  r = RunStage("run", {wf, "--plan-json"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json plan = nlohmann::json::parse(r.output.substr(r.output.find('{')));
  const std::vector<std::string> words = plan["steps"][8]["arguments"];
  EXPECT_NE(std::find(words.begin(), words.end(), "--units=--force"), words.end())
      << plan["steps"][8].dump();
  EXPECT_EQ(std::find(words.begin(), words.end(), "--force"), words.end());
  r = RunStage("run", {wf, "--dry-run", "--units", "synth/4101"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  const size_t again = r.output.find("step 9/9 again");
  ASSERT_NE(again, std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("--force", again), std::string::npos) << r.output.substr(again);
  EXPECT_NE(r.output.find("--units synth/4101", again), std::string::npos)
      << r.output.substr(again);
  unsetenv("XVC_TEST_UNIT");
}

// xvc-render --mesh renders any coloured PLY (here the mesh of a rendered room) into the same
// layout, and the result ingests.
TEST(Pipeline, RendersAGivenMesh) {
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), {"5001"}, 4);
  const test::CommandResult r =
      RunStage("render", {"--root", dir.File("raw"), "--scenes", "5002", "--mesh",
                          dir.File("raw/5001/5001_3dod_mesh.ply"), "--frames", "6", "--fps", "2",
                          "--width", "96", "--height", "72", "--no-lowres"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.File("raw/5002/vga_wide")),
                          fs::directory_iterator()),
            6);
  const std::string manifest = Manifest(dir, {"5002"});
  EXPECT_EQ(RunStage("ingest", {"--catalogue", dir.File("c.sqlite"), "--manifest", manifest,
                                "--subsampling", "none"})
                .exit_code,
            0);
  Catalogue c(dir.File("c.sqlite"));
  EXPECT_EQ(c.Images(c.Scenes()[0].scene_id).size(), 6u);
}

// A scene already rendered with the same options is kept when the command lists more scenes
// (found when the pre-training ablation's room list grew from 24 to 48 and every room was
// rendered again); other options render it again.
TEST(Pipeline, RenderKeepsScenesAlreadyRenderedWhenTheListGrows) {
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), {"5101"}, 3);
  const fs::path frame = *fs::directory_iterator(dir.File("raw/5101/vga_wide"));
  const auto written = fs::last_write_time(frame);
  const auto marker = fs::last_write_time(dir.File("raw/5101/.xvc-render.json"));
  test::RenderSmallScenes(dir.File("raw"), {"5101", "5102"}, 3);
  EXPECT_TRUE(fs::exists(dir.File("raw/5102/.xvc-render.json")));
  EXPECT_EQ(fs::last_write_time(frame), written);
  EXPECT_EQ(fs::last_write_time(dir.File("raw/5101/.xvc-render.json")), marker);
  test::RenderSmallScenes(dir.File("raw"), {"5101"}, 4);
  EXPECT_NE(fs::last_write_time(dir.File("raw/5101/.xvc-render.json")), marker)
      << "4 frames instead of 3: rendered again";
}

}  // namespace
}  // namespace xvc

namespace xvc {
namespace {

// SfM kinds through xvc-ingest on the real kapture samples: maupertuis laid out as MegaDepth (a
// text sub-model and a binary copy written by xvc), as kapture, plus berlin and m1x; the two
// maupertuis forms give the same camera centres; a scene folder without a model fails alone.
TEST(Pipeline, IngestsMegaDepthColmapAndKaptureLayouts) {
  test::TempDir dir;
  const fs::path samples = fs::path(test::FixturesDir()) / "kapture" / "samples";
  const fs::path mega = dir.path() / "MegaDepth_v1_SfM";
  fs::create_directories(mega / "0000" / "sparse" / "manhattan");
  fs::copy(samples / "maupertuis" / "colmap" / "images", mega / "0000" / "images",
           fs::copy_options::recursive);
  fs::copy(samples / "maupertuis" / "colmap" / "reconstruction",
           mega / "0000" / "sparse" / "manhattan" / "0", fs::copy_options::recursive);
  WriteColmapBinary((mega / "0000" / "sparse" / "manhattan" / "1").string(),
                    ReadColmapText((mega / "0000" / "sparse" / "manhattan" / "0").string()));
  fs::create_directories(mega / "0001" / "images");  // no model
  test::WriteText(dir.File("mega.yaml"),
                  "name: megadepth\nkind: megadepth\nroot: MegaDepth_v1_SfM\n");
  const fs::path kap = dir.path() / "kapture";
  fs::create_directories(kap);
  for (const char* s : {"maupertuis", "berlin"})
    fs::copy(samples / s / "kapture", kap / s, fs::copy_options::recursive);
  test::WriteText(dir.File("kapture.yaml"), "name: indoor\nkind: kapture\nroot: kapture\n");
  fs::create_directories(dir.path() / "m1x");
  fs::copy(samples / "m1x", dir.path() / "m1x" / "m1x", fs::copy_options::recursive);
  test::WriteText(dir.File("m1x.yaml"), "name: m1x\nkind: kapture\nroot: m1x\n");

  const std::string catalogue = dir.File("c.sqlite");
  test::CommandResult r =
      RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("mega.yaml"),
                          "--manifest", dir.File("kapture.yaml")});
  EXPECT_EQ(r.exit_code, 3) << r.output;  // 0001 has no model
  // m1x ships 0-byte placeholder images: they are read only without image checks.
  r = RunStage("ingest", {"--catalogue", catalogue, "--manifest", dir.File("m1x.yaml")});
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("neither a PNG nor a JPEG"), std::string::npos) << r.output;
  r = RunStage("ingest",
               {"--catalogue", catalogue, "--manifest", dir.File("m1x.yaml"), "--no-check-images"});
  EXPECT_EQ(r.exit_code, 0) << r.output;

  Catalogue c(catalogue);
  std::map<std::string, SceneRecord> scenes;
  for (const SceneRecord& s : c.Scenes()) scenes[s.dataset + "/" + s.name] = s;
  ASSERT_TRUE(scenes.count("megadepth/0000/0") && scenes.count("megadepth/0000/1") &&
              scenes.count("megadepth/0001"));
  EXPECT_EQ(scenes.at("megadepth/0001").status, "failed");
  EXPECT_NE(scenes.at("megadepth/0001").failure_reason.find("no megadepth model"),
            std::string::npos);
  EXPECT_EQ(scenes.at("megadepth/0000/0").geometry_path, "0000/sparse/manhattan/0");
  auto centres = [&](const std::string& key) {
    std::map<std::string, Eigen::Vector3d> by_name;
    for (const ImageRecord& image : c.Images(scenes.at(key).scene_id))
      by_name[fs::path(image.path).filename().string()] = CameraCenterInWorld(image.cam_from_world);
    return by_name;
  };
  const auto text = centres("megadepth/0000/0"), binary = centres("megadepth/0000/1"),
             kapture = centres("indoor/maupertuis");
  ASSERT_EQ(text.size(), 4u);
  ASSERT_EQ(kapture.size(), 4u);
  for (const auto& [name, centre] : text) {
    EXPECT_LT((centre - binary.at(name)).norm(), 1e-9) << name;
    EXPECT_LT((centre - kapture.at(name)).norm(), 1e-6) << name;
  }
  const auto images = c.Images(scenes.at("megadepth/0000/0").scene_id);
  EXPECT_EQ(images[0].camera_model, "SIMPLE_PINHOLE");
  EXPECT_EQ(images[0].path.rfind("0000/images/", 0), 0u);
  EXPECT_EQ(c.Images(scenes.at("indoor/berlin").scene_id).size(), 3u);
  EXPECT_EQ(c.Images(scenes.at("indoor/berlin").scene_id)[0].camera_model, "RADIAL");
  // m1x: the rig-posed cameras with a rig row at their timestamp; NAVER's microsecond timestamps
  // become seconds.
  const auto m1x = c.Images(scenes.at("m1x/m1x").scene_id);
  EXPECT_GT(m1x.size(), 2u);
  EXPECT_NEAR(m1x[0].timestamp_s, 1555399760.151, 1.0);
  EXPECT_EQ(m1x[0].session, "m1x#0");

  // The paper's model per kind (auto): balls for MegaDepth, frustums for kapture; then pairs.
  r = RunStage("visibility", {"--catalogue", catalogue});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("frustum model"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("balls model"), std::string::npos) << r.output;
  EXPECT_EQ(RunStage("overlap", {"--catalogue", catalogue}).exit_code, 0);
  EXPECT_EQ(RunStage("select", {"--catalogue", catalogue}).exit_code, 0);
  {
    // kapture: images of one capture session (maupertuis' timestamps 1..4 s) score x0.8 (paper,
    // IndoorVL); the stored IoU is the true overlap, which the selection's suppression uses.
    Catalogue check(catalogue);
    const int64_t indoor = scenes.at("indoor/maupertuis").scene_id;
    const auto sets = check.Visibility(indoor);
    const auto pairs = check.Pairs(indoor);
    ASSERT_FALSE(pairs.empty());
    for (const PairRecord& p : pairs) {
      const VisibleSet& a = sets.at(p.image1_id);
      const VisibleSet& b = sets.at(p.image2_id);
      std::vector<uint32_t> both;
      std::set_intersection(a.begin(), a.end(), b.begin(), b.end(), std::back_inserter(both));
      const double raw = static_cast<double>(both.size()) / (a.size() + b.size() - both.size());
      EXPECT_NEAR(p.iou, raw, 1e-6);
      EXPECT_NEAR(p.score, 0.8 * CrocoScore(raw, p.angle_deg), 1e-6);
    }
  }
  r = RunStage("visibility", {"--catalogue", catalogue, "--dataset", "indoor", "--model", "balls"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  Catalogue after(catalogue);
  const int64_t scene0 = scenes.at("megadepth/0000/0").scene_id;
  const auto visibility = after.Visibility(scene0);
  ASSERT_EQ(visibility.size(), 4u);
  // Real-data sanity check: most points an image observed in SfM are ball-visible in it.
  const ColmapModel model = ReadColmapText((mega / "0000" / "sparse" / "manhattan" / "0").string());
  std::map<int64_t, uint32_t> index_of_point;
  for (const auto& [id, p] : model.points)
    index_of_point.emplace(static_cast<int64_t>(id), index_of_point.size());
  for (const ImageRecord& image : after.Images(scene0)) {
    const std::string name = fs::path(image.path).filename().string();
    for (const auto& [id, colmap_image] : model.images) {
      if (colmap_image.name != name) continue;
      const VisibleSet& visible = visibility.at(image.image_id);
      int observed = 0, seen = 0;
      for (int64_t point : colmap_image.point3d_ids) {
        if (point < 0) continue;
        ++observed;
        seen += std::binary_search(visible.begin(), visible.end(), index_of_point.at(point));
      }
      std::printf("%s: %d of %d SfM-observed points ball-visible\n", name.c_str(), seen, observed);
      EXPECT_GT(observed, 100);
      EXPECT_GE(seen, 0.8 * observed)
          << name << ": " << seen << " of " << observed << " observed points ball-visible";
    }
  }
  EXPECT_GT(after.Pairs(scene0).size(), 0u);
}

}  // namespace
}  // namespace xvc
