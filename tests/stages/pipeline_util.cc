#include "tests/stages/pipeline_util.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "stages/catalogue/catalogue.h"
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

bool KillNineWhenFileAppears(const std::vector<std::string>& arguments, const std::string& path,
                             int timeout_s) {
  const pid_t pid = fork();
  if (pid < 0) return false;
  if (pid == 0) {
    std::vector<std::string> copy = arguments;
    std::vector<char*> argv;
    for (auto& a : copy) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  int status = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(timeout_s);
  while (!std::filesystem::exists(path) && std::chrono::steady_clock::now() < deadline) {
    if (waitpid(pid, &status, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
  return WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL;
}

int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address));
  socklen_t length = sizeof(address);
  getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length);
  close(fd);
  return ntohs(address.sin_port);
}

CommandResult RunStage(const std::string& stage, const std::vector<std::string>& args) {
  // Built by appending (`"'" + std::string` trips GCC 12's false -Wrestrict, PR 105651).
  std::string command = "'";
  command += BinDir();
  command += "/xvc-";
  command += stage;
  command += "'";
  if (!(stage == "run" || stage == "merge" || stage == "report" || stage == "export" ||
        stage == "import-crops" || stage == "train" || stage == "infer" || stage == "sfm" ||
        stage == "finetune"))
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

ColmapModel RingModel(int images, int points, int collapsed_points) {
  ColmapModel model;
  ColmapCamera camera;
  camera.camera_id = 1;
  camera.intrinsics.model = "PINHOLE";
  camera.intrinsics.width = 640;
  camera.intrinsics.height = 480;
  camera.intrinsics.params = {500, 500, 320, 240};
  model.cameras[1] = camera;
  for (int i = 0; i < images; ++i) {
    const double angle = 2 * M_PI * i / images;
    const Eigen::Vector3d centre_world(5 * std::cos(angle), 0, 5 * std::sin(angle));
    const Eigen::Vector3d z = -centre_world.normalized();
    const Eigen::Vector3d x = Eigen::Vector3d::UnitY().cross(z).normalized();
    Eigen::Matrix3d cam_from_world_rotation;
    cam_from_world_rotation << x.transpose(), z.cross(x).transpose(), z.transpose();
    ColmapImage image;
    image.image_id = static_cast<uint32_t>(i + 1);
    image.camera_id = 1;
    image.name = "ring_" + std::to_string(i + 1) + ".jpg";
    image.cam_from_world = Rigid3d(Eigen::Quaterniond(cam_from_world_rotation),
                                   -(cam_from_world_rotation * centre_world));
    model.images[image.image_id] = image;
  }
  std::mt19937 random(7);
  std::uniform_real_distribution<double> cube(-1, 1);
  const ColmapImage& first = model.images.at(1);
  const Eigen::Vector3d first_centre = CameraCenterInWorld(first.cam_from_world);
  const Eigen::Vector3d first_axis = OpticalAxisInWorld(first.cam_from_world);
  for (int p = 0; p < points + collapsed_points; ++p) {
    ColmapPoint3D point;
    point.point3d_id = static_cast<uint64_t>(p + 1);
    point.xyz = p < points ? Eigen::Vector3d(cube(random), cube(random), cube(random))
                           : Eigen::Vector3d(first_centre + 1e-5 * first_axis +
                                             1e-6 * Eigen::Vector3d(cube(random), cube(random), 0));
    for (auto& [id, image] : model.images) {
      const auto pixel = camera.intrinsics.Project(image.cam_from_world * point.xyz);
      point.track.emplace_back(id, static_cast<uint32_t>(image.points2d.size()));
      image.points2d.push_back(pixel ? *pixel : Eigen::Vector2d(320, 240));
      image.point3d_ids.push_back(static_cast<int64_t>(point.point3d_id));
    }
    model.points[point.point3d_id] = point;
  }
  return model;
}

}  // namespace xvc::test
