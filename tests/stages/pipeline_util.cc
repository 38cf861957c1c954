#include "tests/stages/pipeline_util.h"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdio>
#include <sstream>
#include <stdexcept>

#include "stages/runtime/catalogue.h"
#include "tests/test_util.h"

namespace xvc::test {

CommandResult RunCommand(const std::string& command) {
  CommandResult result;
  FILE* pipe = popen((command + " 2>&1").c_str(), "r");
  if (!pipe) throw std::runtime_error("popen failed");
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) result.output.append(buffer, n);
  const int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return result;
}

CommandResult RunStage(const std::string& stage, const std::vector<std::string>& args) {
  // Built by appending (`"'" + std::string` trips GCC 12's false -Wrestrict, PR 105651).
  std::string command = "'";
  command += BinDir();
  command += "/xvc-";
  command += stage;
  command += "'";
  if (!(stage == "run" || stage == "merge" || stage == "report" || stage == "export" ||
        stage == "import-crops" || stage == "train" || stage == "infer" || stage == "sfm"))
    command += " --no-progress";
  for (const std::string& a : args) {
    command += " '";
    command += a;
    command += "'";
  }
  return RunCommand(command);
}

std::string DumpCatalogue(const std::string& path) {
  Catalogue catalogue(path);
  std::ostringstream out;
  out.precision(12);
  auto dump = [&](const std::string& sql) {
    Statement s = catalogue.db().Prepare(sql);
    while (s.Step()) {
      out << s.ColumnText(0) << "\n";
    }
  };
  // The root is absolute and differs between test folders: only its last component is compared.
  dump(
      "SELECT 'dataset|' || name || '|' || kind || '|' || replace(root, rtrim(root, replace(root, "
      "'/', '')), '') FROM datasets ORDER BY name");
  dump(
      "SELECT 'scene|' || d.name || '|' || s.name || '|' || s.path || '|' || s.geometry_path || "
      "'|' || s.status || '|' || "
      "s.failed_stage || '|' || s.failure_reason || '|' || s.info FROM scenes s JOIN datasets d "
      "USING (dataset_id) "
      "ORDER BY d.name, s.name");
  dump(
      "SELECT 'image|' || s.name || '|' || i.path || '|' || i.width || 'x' || i.height || '|' || "
      "i.params || '|' || "
      "printf('%.12f %.12f %.12f %.12f %.12f %.12f %.12f %.6f', i.qw, i.qx, i.qy, i.qz, i.tx, "
      "i.ty, i.tz, i.timestamp) "
      "FROM images i JOIN scenes s USING (scene_id) ORDER BY s.name, i.path");
  dump(
      "SELECT 'visibility|' || s.name || '|' || i.path || '|' || v.num_visible || '|' || "
      "hex(v.point_ids) FROM visibility v "
      "JOIN images i USING (image_id) JOIN scenes s USING (scene_id) ORDER BY s.name, i.path");
  dump(
      "SELECT 'pair|' || s.name || '|' || a.path || '|' || b.path || '|' || printf('%.9f %.6f "
      "%.9f', p.iou, p.angle_deg, p.score) "
      "|| '|' || p.selected FROM pairs p JOIN scenes s USING (scene_id) JOIN images a ON "
      "a.image_id = p.image1_id "
      "JOIN images b ON b.image_id = p.image2_id ORDER BY s.name, a.path, b.path");
  dump(
      "SELECT 'crop_pair|' || s.name || '|' || a.path || '|' || b.path || '|' || c.status || '|' "
      "|| c.reason || '|' || c.source || '|' || c.rotation || '|' || c.num_correspondences || '|' "
      "|| c.reversed FROM crop_pairs c JOIN pairs p USING (pair_id) JOIN scenes s ON s.scene_id = "
      "p.scene_id JOIN images a ON a.image_id = p.image1_id JOIN images b ON b.image_id = "
      "p.image2_id ORDER BY s.name, a.path, b.path");
  // Extracted files by their name in the output folder (the folder differs between test runs).
  dump(
      "SELECT 'crop|' || s.name || '|' || a.path || '|' || b.path || '|' || printf('%d %d %d %d "
      "%d %d %d %d %d %.9f %d', l1, t1, r1, b1, l2, t2, r2, b2, rotation, quality, support) || "
      "'|' || COALESCE(printf('%.9f', true_share), '') || '|' || COALESCE(replace(path1, "
      "rtrim(path1, replace(path1, '/', '')), ''), '') || '|' || COALESCE(replace(path2, "
      "rtrim(path2, replace(path2, '/', '')), ''), '') FROM crops c JOIN pairs p USING (pair_id) "
      "JOIN scenes s ON s.scene_id = p.scene_id JOIN images a ON a.image_id = p.image1_id JOIN "
      "images b ON b.image_id = p.image2_id ORDER BY s.name, a.path, b.path, l1, t1");
  // The hash covers the upstream run's finish time and messages carry timings, so both differ
  // between two runs of the same work: left out.
  dump(
      "SELECT 'run|' || stage || '|' || unit || '|' || status FROM stage_runs ORDER BY stage, "
      "unit");
  return out.str();
}

void RenderSmallScenes(const std::string& root, const std::vector<std::string>& ids, int frames) {
  std::vector<std::string> args = {"--root",   root,          "--frames",    std::to_string(frames),
                                   "--fps",    "2",           "--width",     "160",
                                   "--height", "120",         "--no-lowres", "--cell-m",
                                   "0.1",      "--log-level", "warn",        "--scenes"};
  args.insert(args.end(), ids.begin(), ids.end());
  const CommandResult r = RunStage("render", args);
  if (r.exit_code != 0) throw std::runtime_error("xvc-render failed: " + r.output);
}

void RunStagesOn(const std::string& catalogue,
                 const std::vector<std::pair<std::string, std::vector<std::string>>>& stages) {
  for (const auto& [stage, args] : stages) {
    std::vector<std::string> full = {"--catalogue", catalogue};
    full.insert(full.end(), args.begin(), args.end());
    const CommandResult r = RunStage(stage, full);
    ASSERT_EQ(r.exit_code, 0) << stage << ": " << r.output;
  }
}

}  // namespace xvc::test
