#include "geometry/ball_visibility.h"

#include <gtest/gtest.h>

#include <random>

#include "geometry/embree_scene.h"
#include "geometry/synthetic_room.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

// Points sampled uniformly (by area) on a mesh's triangles.
std::vector<Eigen::Vector3f> SampleSurface(const TriangleMesh& mesh, int count) {
  std::vector<double> cumulative;
  double total = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector3f a = mesh.vertices_in_world[f[0]], b = mesh.vertices_in_world[f[1]],
                          c = mesh.vertices_in_world[f[2]];
    total += 0.5 * (b - a).cross(c - a).norm();
    cumulative.push_back(total);
  }
  std::uniform_real_distribution<double> uniform(0, 1);
  std::vector<Eigen::Vector3f> points;
  for (int i = 0; i < count; ++i) {
    const size_t f =
        std::lower_bound(cumulative.begin(), cumulative.end(), uniform(test::Rng()) * total) -
        cumulative.begin();
    double u = uniform(test::Rng()), v = uniform(test::Rng());
    if (u + v > 1) {
      u = 1 - u;
      v = 1 - v;
    }
    const auto& face = mesh.faces[std::min(f, mesh.faces.size() - 1)];
    const Eigen::Vector3f a = mesh.vertices_in_world[face[0]], b = mesh.vertices_in_world[face[1]],
                          c = mesh.vertices_in_world[face[2]];
    points.push_back(a + static_cast<float>(u) * (b - a) + static_cast<float>(v) * (c - a));
  }
  return points;
}

TEST(BallVisibility, MedianNearestNeighbourOfAGrid) {
  std::vector<Eigen::Vector3f> grid;
  for (int x = 0; x < 30; ++x)
    for (int y = 0; y < 30; ++y) grid.emplace_back(0.1f * x, 0.1f * y, 0.0f);
  EXPECT_NEAR(MedianNearestNeighbourDistance(grid), 0.1, 1e-5);
  BallVisibilityOptions options;
  options.radius_nn = 2;
  EXPECT_NEAR(BallRadius(grid, options), 0.2, 1e-5);
  options.radius_m = 0.05;
  EXPECT_EQ(BallRadius(grid, options), 0.05);
}

// A point behind another point's ball is hidden; beside it, it is visible; a point outside the
// image is not.
TEST(BallVisibility, BallsOccludeWhatLiesBehind) {
  const std::vector<Eigen::Vector3f> points = {{0, 0, 2}, {0.02f, 0, 4}, {0.5f, 0, 4}, {5, 0, 4}};
  const BallScene balls(points, 0.1);
  const CameraView view{{"PINHOLE", 200, 200, {100, 100, 100, 100}}, Rigid3d()};
  BallVisibilityOptions options;
  options.margin_radii = 0;
  const auto visible = VisiblePointsPerView(balls, points, {view}, options);
  EXPECT_EQ(visible[0], (std::vector<uint32_t>{0, 2}));
}

// Ground truth: points sampled on a rendered room's surfaces; ball-occlusion visibility of those
// points alone agrees with exact mesh-ray visibility of the same points on >= 90 % of (point, view)
// pairs inside the images with the default radius and margin. The agreement for other settings is
// printed (docs/benchmarks.md).
TEST(BallVisibility, AgreesWithMeshVisibility) {
  SyntheticRoomOptions room_options;
  room_options.cell_m = 0.1;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  const EmbreeScene mesh_scene(room.mesh);
  const std::vector<Eigen::Vector3f> points = SampleSurface(room.mesh, 30000);
  CameraIntrinsics camera{"PINHOLE", 320, 240, {294, 294, 160, 120}};
  CameraPathOptions path;
  std::vector<CameraView> views;
  for (int i = 0; i < 24; ++i) views.push_back({camera, CameraPoseAt(room, path, 0.5 * i)});

  // Exact visibility of every point: in the image, and the mesh ray to it unoccluded (2 cm / 0.5 %
  // tolerance).
  std::vector<std::vector<char>> truth(views.size(), std::vector<char>(points.size(), 0));
  std::vector<std::vector<char>> inside(views.size(), std::vector<char>(points.size(), 0));
  for (size_t v = 0; v < views.size(); ++v) {
    const Eigen::Vector3d c = CameraCenterInWorld(views[v].cam_from_world);
    for (size_t i = 0; i < points.size(); ++i) {
      const Eigen::Vector3d p_cam = views[v].cam_from_world * points[i].cast<double>();
      const auto pixel = camera.Project(p_cam);
      if (!pixel || p_cam.z() < 1e-3 || pixel->x() < 0 || pixel->y() < 0 || pixel->x() >= 320 ||
          pixel->y() >= 240)
        continue;
      inside[v][i] = 1;
      const Eigen::Vector3d d = points[i].cast<double>() - c;
      RTCRay ray{};
      ray.org_x = c.x();
      ray.org_y = c.y();
      ray.org_z = c.z();
      ray.dir_x = d.x();
      ray.dir_y = d.y();
      ray.dir_z = d.z();
      ray.tfar = 1.0 - std::max(0.02, 0.005 * d.norm()) / d.norm();
      ray.mask = 0xFFFFFFFFu;
      truth[v][i] = !mesh_scene.Occluded1(&ray);
    }
  }
  const double nn = MedianNearestNeighbourDistance(points);
  double default_agreement = 0;
  for (const auto& [factor, margin] : std::vector<std::pair<double, double>>{{0.5, 0.0},
                                                                             {1.0, 0.0},
                                                                             {2.0, 0.0},
                                                                             {1.0, 2.0},
                                                                             {2.0, 1.0},
                                                                             {2.0, 2.0},
                                                                             {3.0, 2.0},
                                                                             {4.0, 2.0},
                                                                             {6.0, 2.0}}) {
    BallVisibilityOptions options;
    options.radius_nn = factor;
    options.margin_radii = margin;
    const BallScene balls(points, BallRadius(points, options));
    const auto visible = VisiblePointsPerView(balls, points, views, options);
    int64_t agree = 0, total = 0, true_visible = 0, ball_visible = 0;
    for (size_t v = 0; v < views.size(); ++v) {
      std::vector<char> seen(points.size(), 0);
      for (uint32_t i : visible[v]) seen[i] = 1;
      for (size_t i = 0; i < points.size(); ++i) {
        if (!inside[v][i]) continue;
        ++total;
        agree += seen[i] == truth[v][i];
        true_visible += truth[v][i];
        ball_visible += seen[i];
      }
    }
    const double agreement = static_cast<double>(agree) / total;
    std::printf(
        "margin %.0f radii, ball radius %.2f x median NN (%.4f m): agreement %.3f over %lld pairs "
        "(visible: truth %lld, balls %lld)\n",
        margin, factor, factor * nn, agreement, static_cast<long long>(total),
        static_cast<long long>(true_visible), static_cast<long long>(ball_visible));
    if (factor == BallVisibilityOptions().radius_nn &&
        margin == BallVisibilityOptions().margin_radii)
      default_agreement = agreement;
  }
  EXPECT_GE(default_agreement, 0.9);
}

}  // namespace
}  // namespace xvc
