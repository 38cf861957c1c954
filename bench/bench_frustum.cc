// Frustum overlap (IndoorVL model) on a large synthetic building with kd-tree candidates.
//
//   build/bench/bench_frustum [--images 100000] [--floors 5] [--size-m 300] [--corridor-m 30]
//       [--rig 6] [--sessions 2] [--far-m 50] [--samples 2000] [--max-camera-distance-m 25]
//       [--compare-images 10000] [--threads 0]
//
// The building: `floors` square floors of size x size metres, 5 m apart, with corridors every
// `corridor` metres in both directions. Each capture session walks every corridor at a constant
// step (chosen so the building holds `images` images) with a rig of `rig` cameras (60 x 45 degree
// field of view, yaws k * 360 / rig, level); sessions are offset sideways by 0.3 m, like repeated
// mapping runs. Measured: the frustum sample sets (time, points, mean set size), the kd-tree
// neighbour search, the kd-tree candidate pairs, and the peak memory after each. On the first
// `compare-images` images (contiguous trajectories) the inverted index over the same sets runs in
// the same process for the ratio, and the kd-tree bound is compared with the complete bound
// (2 x the frustum reach, which cannot miss a pair): the pairs the bound loses.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <random>

#include "bench/bench_util.h"
#include "geometry/frustum.h"
#include "geometry/pose.h"
#include "pairing/overlap.h"

using namespace xvc;

namespace {

struct Building {
  std::vector<CameraView> views;
  std::vector<int> session;
};

Building MakeBuilding(int images, int floors, double size, double corridor, int rig, int sessions) {
  const int lines = static_cast<int>(size / corridor) + 1;
  const double walk_per_session = floors * 2.0 * lines * size;
  const double step = walk_per_session * rig * sessions / images;
  const CameraIntrinsics camera{"PINHOLE", 640, 480, {554.3, 579.4, 320, 240}};  // 60 x 45 deg
  Building b;
  for (int s = 0; s < sessions && static_cast<int>(b.views.size()) < images; ++s) {
    const double offset = 0.3 * s;
    for (int f = 0; f < floors; ++f)
      for (int direction = 0; direction < 2; ++direction)
        for (int l = 0; l < lines; ++l)
          for (double t = 0; t < size; t += step) {
            const double across = l * corridor + offset;
            const Eigen::Vector3d centre = direction == 0
                                               ? Eigen::Vector3d(t, across, 5.0 * f + 1.6)
                                               : Eigen::Vector3d(across, t, 5.0 * f + 1.6);
            const double heading = direction == 0 ? 0 : M_PI / 2;
            for (int k = 0; k < rig; ++k) {
              if (static_cast<int>(b.views.size()) >= images) break;
              const double yaw = heading + 2 * M_PI * k / rig;
              const Eigen::Vector3d target =
                  centre + Eigen::Vector3d(std::cos(yaw), std::sin(yaw), 0);
              b.views.push_back({camera, LookAt(centre, target, Eigen::Vector3d::UnitZ())});
              b.session.push_back(s);
            }
          }
  }
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  int images = 100000, floors = 5, rig = 6, sessions = 2, compare_images = 10000, threads = 0;
  double size = 300, corridor = 30, far = 50, samples = 2000, bound = 25;
  CLI::App app("Frustum overlap benchmark");
  app.add_option("--images", images);
  app.add_option("--floors", floors);
  app.add_option("--size-m", size);
  app.add_option("--corridor-m", corridor);
  app.add_option("--rig", rig);
  app.add_option("--sessions", sessions);
  app.add_option("--far-m", far);
  app.add_option("--samples", samples);
  app.add_option("--max-camera-distance-m", bound);
  app.add_option("--compare-images", compare_images);
  app.add_option("--threads", threads);
  CLI11_PARSE(app, argc, argv);

  const Building building = MakeBuilding(images, floors, size, corridor, rig, sessions);
  const int n = static_cast<int>(building.views.size());
  compare_images = std::min(compare_images, n);
  FrustumOptions frustum;
  frustum.far_m = far;
  frustum.samples_per_frustum = samples;
  std::vector<Eigen::Vector3d> axes, centres;
  for (const CameraView& v : building.views) {
    axes.push_back(OpticalAxisInWorld(v.cam_from_world));
    centres.push_back(CameraCenterInWorld(v.cam_from_world));
  }
  // The farthest frustum point from its apex: a far-plane corner.
  const double reach = far * std::sqrt(1 + std::pow(320 / 554.3, 2) + std::pow(240 / 579.4, 2));

  size_t num_samples = 0;
  std::vector<std::vector<uint32_t>> sets;
  const double sets_s =
      bench::Seconds([&] { sets = FrustumSampleSets(building.views, frustum, &num_samples); });
  size_t total = 0;
  for (const auto& s : sets) total += s.size();
  const double rss_sets = bench::PeakRssMiB();

  OverlapOptions options;
  options.num_threads = threads;
  options.max_camera_distance = bound;
  std::vector<std::vector<uint32_t>> neighbours;
  const double neighbours_s =
      bench::Seconds([&] { neighbours = NearbyCameras(centres, bound, threads); });
  size_t num_neighbours = 0;
  for (const auto& list : neighbours) num_neighbours += list.size();
  neighbours.clear();
  neighbours.shrink_to_fit();
  std::vector<PairCandidate> pairs;
  const double pairs_s =
      bench::Seconds([&] { pairs = ComputeCandidatePairsNearby(sets, axes, centres, options); });
  const double rss_pairs = bench::PeakRssMiB();

  // Same run, first compare_images images: inverted index vs kd-tree (bound and complete bound).
  const std::vector<VisibleSet> sub_sets(sets.begin(), sets.begin() + compare_images);
  const std::vector<Eigen::Vector3d> sub_axes(axes.begin(), axes.begin() + compare_images);
  const std::vector<Eigen::Vector3d> sub_centres(centres.begin(), centres.begin() + compare_images);
  OverlapOptions unbounded = options;
  unbounded.max_camera_distance = 0;
  std::vector<PairCandidate> inverted, sub_bounded, sub_complete;
  const double inverted_s =
      bench::Seconds([&] { inverted = ComputeCandidatePairs(sub_sets, sub_axes, unbounded); });
  const double sub_bounded_s = bench::Seconds(
      [&] { sub_bounded = ComputeCandidatePairsNearby(sub_sets, sub_axes, sub_centres, options); });
  OverlapOptions complete = options;
  complete.max_camera_distance = 2 * reach;
  const double sub_complete_s = bench::Seconds([&] {
    sub_complete = ComputeCandidatePairsNearby(sub_sets, sub_axes, sub_centres, complete);
  });
  size_t positive_complete = 0, positive_bounded = 0;
  for (const PairCandidate& c : sub_complete) positive_complete += c.score > 0.1;
  for (const PairCandidate& c : sub_bounded) positive_bounded += c.score > 0.1;

  std::printf(
      "{\"bench\": \"frustum\", \"images\": %d, \"far_m\": %.0f, \"samples_per_frustum\": %.0f,\n"
      " \"sample_points\": %zu, \"mean_set\": %.0f, \"sets_s\": %.2f, \"peak_rss_after_sets_mib\": "
      "%.0f,\n"
      " \"max_camera_distance_m\": %.1f, \"mean_neighbours\": %.1f, \"neighbours_s\": %.2f,\n"
      " \"pairs\": %zu, \"pairs_s\": %.2f, \"peak_rss_after_pairs_mib\": %.0f,\n"
      " \"compare_images\": %d, \"inverted_index_s\": %.2f, \"kdtree_s\": %.2f, "
      "\"inverted_over_kdtree\": %.2f,\n"
      " \"complete_bound_m\": %.1f, \"complete_s\": %.2f, \"pairs_complete\": %zu, "
      "\"pairs_inverted\": %zu, \"pairs_bounded\": %zu,\n"
      " \"score_above_0.1_complete\": %zu, \"score_above_0.1_bounded\": %zu}\n",
      n, far, samples, num_samples, static_cast<double>(total) / n, sets_s, rss_sets, bound,
      2.0 * num_neighbours / n, neighbours_s, pairs.size(), pairs_s, rss_pairs, compare_images,
      inverted_s, sub_bounded_s, inverted_s / sub_bounded_s, 2 * reach, sub_complete_s,
      sub_complete.size(), inverted.size(), sub_bounded.size(), positive_complete,
      positive_bounded);
  return 0;
}
