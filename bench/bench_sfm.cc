// Scale figures for the SfM path: the COLMAP reader (binary and text) on a model with 1M points,
// and ball-occlusion visibility of 1M points in 1,000 images; wall time and peak memory of each.
//
//   build/bench/bench_sfm [--points 1000000] [--images 1000] [--skip-text] [--peer]
//   [--no-visibility]
// --peer: in the same run, COLMAP's own programs on the same binary model, each a fresh process
// timed from outside like xvc's reader: `colmap model_analyzer` (reads the model, prints its
// statistics) against xvc's read, and `colmap model_converter --output_type BIN` (reads and writes
// it) against xvc's read + WriteColmapBinary.
// Points lie on the surfaces of a synthetic room (so that occlusion is real); cameras follow the
// room's camera loop; each point is observed by 3 images in the model (tracks), as an SfM model
// would.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>

#include "bench/bench_util.h"
#include "geometry/ball_visibility.h"
#include "geometry/colmap.h"
#include "geometry/synthetic_room.h"

using namespace xvc;
namespace fs = std::filesystem;

int main(int argc, char** argv) {
  int64_t num_points = 1000000;
  int num_images = 1000;
  bool skip_text = false;
  std::string dir = "/tmp/xvc-bench-sfm";
  CLI::App app("SfM reader and ball visibility at scale");
  app.add_option("--points", num_points);
  app.add_option("--images", num_images);
  app.add_option("--dir", dir, "Scratch folder for the model files");
  app.add_flag("--skip-text", skip_text, "Only the binary model");
  bool peer = false, no_visibility = false;
  app.add_flag("--peer", peer,
               "Also time COLMAP's model_analyzer and model_converter on the model");
  app.add_flag("--no-visibility", no_visibility, "Skip the ball-visibility part");
  std::string read_only, convert_to;
  app.add_option("--read", read_only,
                 "Internal: read this model folder in a fresh process and report");
  app.add_option("--convert-to", convert_to,
                 "Internal: with --read, also write the model as binary here");
  CLI11_PARSE(app, argc, argv);
  if (!read_only.empty()) {
    ColmapModel model;
    const bool binary = fs::exists(read_only + "/points3D.bin");
    const double seconds = bench::Seconds([&] { model = ReadColmapModel(read_only); });
    std::printf(
        "%s: %.2f s (%.2f M points/s), %zu points, %zu images, peak RSS of the reading process "
        "%.0f MiB\n",
        binary ? "ReadColmapBinary" : "ReadColmapText", seconds,
        model.points.size() / seconds / 1e6, model.points.size(), model.images.size(),
        bench::PeakRssMiB());
    if (!convert_to.empty()) {
      fs::create_directories(convert_to);
      std::printf("WriteColmapBinary: %.2f s\n",
                  bench::Seconds([&] { WriteColmapBinary(convert_to, model); }));
    }
    return 0;
  }

  SyntheticRoomOptions room_options;
  room_options.cell_m = 0.05;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  // Points: uniformly on the mesh's triangles (area-weighted).
  const TriangleMesh& mesh = room.mesh;
  std::vector<double> area(mesh.faces.size());
  double total = 0;
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const auto& t = mesh.faces[f];
    const Eigen::Vector3f a = mesh.vertices_in_world[t[0]], b = mesh.vertices_in_world[t[1]],
                          c = mesh.vertices_in_world[t[2]];
    total += 0.5 * (b - a).cross(c - a).norm();
    area[f] = total;
  }
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  ColmapModel model;
  CameraIntrinsics camera{"PINHOLE", 640, 480, {589, 589, 320, 240}};
  model.cameras[1] = {1, camera};
  CameraPathOptions path;
  for (int i = 0; i < num_images; ++i) {
    ColmapImage image;
    image.image_id = i + 1;
    image.camera_id = 1;
    image.name = "img" + std::to_string(i) + ".jpg";
    image.cam_from_world = CameraPoseAt(room, path, path.duration_s * i / num_images);
    model.images[image.image_id] = image;
  }
  for (int64_t p = 0; p < num_points; ++p) {
    const size_t f = std::lower_bound(area.begin(), area.end(), u(rng) * total) - area.begin();
    const auto& t = mesh.faces[std::min(f, mesh.faces.size() - 1)];
    double r1 = u(rng), r2 = u(rng);
    if (r1 + r2 > 1) {
      r1 = 1 - r1;
      r2 = 1 - r2;
    }
    ColmapPoint3D point;
    point.point3d_id = p + 1;
    point.xyz = (mesh.vertices_in_world[t[0]].cast<double>() * (1 - r1 - r2) +
                 mesh.vertices_in_world[t[1]].cast<double>() * r1 +
                 mesh.vertices_in_world[t[2]].cast<double>() * r2);
    for (int k = 0; k < 3; ++k) {
      ColmapImage& image = model.images[1 + (p * 7 + k * 131) % num_images];
      point.track.emplace_back(image.image_id, static_cast<uint32_t>(image.points2d.size()));
      image.points2d.emplace_back(u(rng) * 640, u(rng) * 480);
      image.point3d_ids.push_back(static_cast<int64_t>(point.point3d_id));
    }
    model.points[point.point3d_id] = point;
  }
  fs::remove_all(dir);
  fs::create_directories(dir + "/bin");
  fs::create_directories(dir + "/txt");
  const double write_bin = bench::Seconds([&] { WriteColmapBinary(dir + "/bin", model); });
  std::printf(
      "model: %lld points, %d images, %.1f M observations; written (binary) in %.1f s; peak RSS "
      "%.0f MiB\n",
      static_cast<long long>(num_points), num_images, 3.0 * num_points / 1e6, write_bin,
      bench::PeakRssMiB());
  std::vector<Eigen::Vector3f> points;
  points.reserve(model.points.size());
  for (const auto& [id, p] : model.points) points.push_back(p.xyz.cast<float>());
  std::vector<CameraView> views;
  for (const auto& [id, image] : model.images) views.push_back({camera, image.cam_from_world});
  model =
      ColmapModel();  // the readers below start from an empty process state (RSS is a peak, though)

  // Each reader in a fresh process, so that its peak memory is its own.
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  std::fflush(stdout);
  auto run = [](const std::string& command) {
    std::fflush(stdout);
    const double seconds = bench::Seconds([&] {
      if (std::system(command.c_str()) != 0) {
        std::fprintf(stderr, "failed: %s\n", command.c_str());
        std::exit(1);
      }
    });
    return seconds;
  };
  const double xvc_read = run(self + " --read " + dir + "/bin");
  std::printf("  xvc read, whole process: %.2f s\n", xvc_read);
  if (peer) {
    const std::string colmap = "colmap";
    const double analyzer = run(colmap + " model_analyzer --path " + dir + "/bin > /dev/null 2>&1");
    std::printf("  colmap model_analyzer, whole process: %.2f s -> xvc read is %.2fx as fast\n",
                analyzer, analyzer / xvc_read);
    const double xvc_convert =
        run(self + " --read " + dir + "/bin --convert-to " + dir + "/xvc-out");
    fs::create_directories(dir + "/colmap-out");
    const double converter =
        run(colmap + " model_converter --input_path " + dir + "/bin --output_path " + dir +
            "/colmap-out --output_type BIN > /dev/null 2>&1");
    std::printf(
        "  read + write binary, whole process: xvc %.2f s, colmap model_converter %.2f s -> "
        "%.2fx\n",
        xvc_convert, converter, converter / xvc_convert);
    const ColmapModel ours = ReadColmapBinary(dir + "/xvc-out"),
                      theirs = ReadColmapBinary(dir + "/colmap-out");
    std::printf(
        "  converted models agree: %s (%zu and %zu points)\n",
        ours.points.size() == theirs.points.size() && ours.images.size() == theirs.images.size()
            ? "same counts"
            : "COUNTS DIFFER",
        ours.points.size(), theirs.points.size());
  }
  ColmapModel read;
  if (!skip_text) {
    read = ReadColmapBinary(dir + "/bin");
    WriteColmapText(dir + "/txt", read);
    std::fflush(stdout);
    if (std::system((self + " --read " + dir + "/txt").c_str()) != 0) return 1;
  }
  read = ColmapModel();
  fs::remove_all(dir);
  if (no_visibility) return 0;

  BallVisibilityOptions options;
  double radius = 0;
  const double nn = bench::Seconds([&] { radius = BallRadius(points, options); });
  std::unique_ptr<BallScene> balls;
  const double build = bench::Seconds([&] { balls = std::make_unique<BallScene>(points, radius); });
  std::vector<std::vector<uint32_t>> sets;
  const double visibility =
      bench::Seconds([&] { sets = VisiblePointsPerView(*balls, points, views, options); });
  size_t visible = 0;
  for (const auto& s : sets) visible += s.size();
  std::printf(
      "ball visibility: %zu points x %zu images: radius %.4g (median NN x 2, %.1f s), BVH %.1f s, "
      "visibility %.1f s "
      "(%.1f ms per image, %.0f visible per image); peak RSS %.0f MiB\n",
      points.size(), views.size(), radius, nn, build, visibility, 1000 * visibility / views.size(),
      static_cast<double>(visible) / views.size(), bench::PeakRssMiB());
  return 0;
}
