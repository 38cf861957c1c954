#include "pairing/overlap.h"

#include <gtest/gtest.h>

#include <random>

#include "geometry/render.h"
#include "geometry/synthetic_room.h"
#include "geometry/visibility.h"
#include "pairing/stats.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

// The score is IoU * 4 cos(a)(1 - cos(a)): 0 for identical viewpoints, the IoU itself at 60
// degrees, 0 at 90.
TEST(CrocoScore, MatchesThePaperFormula) {
  EXPECT_NEAR(CrocoScore(0.8, 0.0), 0.0, 1e-12);
  EXPECT_NEAR(CrocoScore(0.8, 60.0), 0.8, 1e-12);
  EXPECT_NEAR(CrocoScore(0.8, 90.0), 0.0, 1e-12);
  EXPECT_LT(CrocoScore(0.8, 120.0), 0.0);
  EXPECT_NEAR(CrocoScore(0.5, 30.0), 0.5 * 4 * std::cos(M_PI / 6) * (1 - std::cos(M_PI / 6)),
              1e-12);
}

// The inverted index gives exactly the pairs, IoUs and scores of the all-pairs intersection.
TEST(CandidatePairs, InvertedIndexEqualsNaive) {
  std::mt19937_64& rng = test::Rng();
  for (int trial = 0; trial < 20; ++trial) {
    const int num_images = 5 + static_cast<int>(rng() % 40);
    const uint32_t num_points = 50 + static_cast<uint32_t>(rng() % 500);
    std::vector<VisibleSet> sets(num_images);
    std::vector<Eigen::Vector3d> axes;
    for (int i = 0; i < num_images; ++i) {
      // Points in a random window, so that images overlap in structured ways.
      const uint32_t begin = rng() % num_points, length = rng() % (num_points / 2 + 1);
      for (uint32_t p = begin; p < std::min(num_points, begin + length); ++p)
        if (rng() % 3) sets[i].push_back(p);
      axes.push_back(Eigen::Vector3d::Random().normalized());
    }
    OverlapOptions options;
    options.min_iou = (trial % 3) * 0.1;
    const auto fast = ComputeCandidatePairs(sets, axes, options);
    const auto naive = ComputeCandidatePairsNaive(sets, axes, options);
    ASSERT_EQ(fast.size(), naive.size());
    for (size_t k = 0; k < fast.size(); ++k) {
      EXPECT_EQ(fast[k].image1, naive[k].image1);
      EXPECT_EQ(fast[k].image2, naive[k].image2);
      EXPECT_FLOAT_EQ(fast[k].iou, naive[k].iou);
      EXPECT_FLOAT_EQ(fast[k].score, naive[k].score);
      EXPECT_GE(fast[k].iou, options.min_iou);
    }
  }
}

// The kd-tree neighbours are exactly the pairs within the radius (brute force), including pairs
// at large absolute coordinates (float kd-tree, double confirmation).
TEST(NearbyCameras, EqualsBruteForce) {
  std::mt19937_64& rng = test::Rng();
  std::uniform_real_distribution<double> uniform(-30, 30);
  for (const double offset : {0.0, 4.2e6}) {
    std::vector<Eigen::Vector3d> centres;
    for (int i = 0; i < 400; ++i)
      centres.emplace_back(offset + uniform(rng), uniform(rng), 0.1 * uniform(rng));
    centres.push_back(centres[3]);  // a duplicate position
    for (const double radius : {0.5, 4.0, 25.0}) {
      const auto neighbours = NearbyCameras(centres, radius, 2);
      ASSERT_EQ(neighbours.size(), centres.size());
      size_t total = 0;
      for (size_t i = 0; i < centres.size(); ++i) {
        std::vector<uint32_t> expected;
        for (size_t j = i + 1; j < centres.size(); ++j)
          if ((centres[j] - centres[i]).norm() <= radius) expected.push_back(uint32_t(j));
        EXPECT_EQ(neighbours[i], expected) << "image " << i << " radius " << radius;
        total += expected.size();
      }
      EXPECT_GT(total, 0u);
    }
  }
}

// Kd-tree candidates give the inverted index's pairs, IoUs and scores restricted to cameras within
// the bound; with a bound wider than the scene they give exactly the same pairs.
TEST(CandidatePairs, NearbyEqualsInvertedIndexWithinTheBound) {
  std::mt19937_64& rng = test::Rng();
  for (int trial = 0; trial < 10; ++trial) {
    const int num_images = 20 + static_cast<int>(rng() % 60);
    std::vector<VisibleSet> sets(num_images);
    std::vector<Eigen::Vector3d> axes, centres;
    for (int i = 0; i < num_images; ++i) {
      // Cameras on a line looking at a strip of points: nearby cameras share points.
      const double x = 0.5 * i + 0.3 * (rng() % 5);
      centres.emplace_back(x, 0, 0);
      axes.push_back(Eigen::Vector3d::Random().normalized());
      const uint32_t begin = static_cast<uint32_t>(10 * x);
      for (uint32_t p = begin; p < begin + 40 + rng() % 40; ++p)
        if (rng() % 4) sets[i].push_back(p);
    }
    OverlapOptions all;
    all.min_iou = (trial % 2) * 0.1;
    const auto reference = ComputeCandidatePairs(sets, axes, all);
    for (const double bound : {1.5, 3.0, 1000.0}) {
      OverlapOptions options = all;
      options.max_camera_distance = bound;
      const auto nearby = ComputeCandidatePairsNearby(sets, axes, centres, options);
      std::vector<PairCandidate> expected;
      for (const PairCandidate& c : reference)
        if ((centres[c.image1] - centres[c.image2]).norm() <= bound) expected.push_back(c);
      ASSERT_EQ(nearby.size(), expected.size()) << "bound " << bound;
      for (size_t k = 0; k < nearby.size(); ++k) {
        EXPECT_EQ(nearby[k].image1, expected[k].image1);
        EXPECT_EQ(nearby[k].image2, expected[k].image2);
        EXPECT_FLOAT_EQ(nearby[k].iou, expected[k].iou);
        EXPECT_FLOAT_EQ(nearby[k].score, expected[k].score);
      }
      if (bound == 1000.0) {
        EXPECT_EQ(nearby.size(), reference.size());
      }
      if (bound == 1.5) {
        EXPECT_LT(nearby.size(), reference.size());
      }
    }
  }
  OverlapOptions bounded;
  bounded.max_camera_distance = 2;
  EXPECT_THROW(ComputeCandidatePairs({}, {}, bounded), std::logic_error);
  bounded.max_camera_distance = -1;
  EXPECT_NE(bounded.Check(), "");
}

// Ground truth: on a rendered room, the mesh-vertex IoU of every candidate pair ranks pairs like
// the true overlap does (share of pixels of one frame that reproject into the other with consistent
// depth, averaged over both directions): Spearman >= 0.9.
TEST(CandidatePairs, MeshIouRanksLikeTrueOverlap) {
  SyntheticRoomOptions room_options;
  room_options.cell_m = 0.05;
  room_options.seed = 7;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  const EmbreeScene scene(room.mesh);
  PinholeCamera camera;
  camera.width = 160;
  camera.height = 120;
  camera.fx = camera.fy = 0.92 * 160;
  camera.cx = 80;
  camera.cy = 60;
  CameraPathOptions path;
  path.duration_s = 12;
  std::vector<FrameView> views;
  std::vector<RenderedFrame> frames;
  RenderOptions render_options;
  render_options.light_in_world = room.light_in_world;
  for (int i = 0; i < 60; ++i) {
    views.push_back({camera, CameraPoseAt(room, path, 0.2 * i)});
    frames.push_back(
        RenderFrame(scene, room.Shader(), camera, views.back().cam_from_world, render_options));
  }
  const auto sets =
      VisibleVerticesPerFrame(scene, room.mesh.vertices_in_world, views, MeshVisibilityOptions());
  std::vector<Eigen::Vector3d> axes;
  for (const auto& v : views) axes.push_back(OpticalAxisInWorld(v.cam_from_world));
  const auto pairs = ComputeCandidatePairs(sets, axes, OverlapOptions());
  ASSERT_GT(pairs.size(), 100u);
  std::vector<double> iou, truth;
  for (const PairCandidate& p : pairs) {
    const double o12 =
        TrueOverlap(frames[p.image1].depth_m, camera, views[p.image1].cam_from_world,
                    frames[p.image2].depth_m, camera, views[p.image2].cam_from_world);
    const double o21 =
        TrueOverlap(frames[p.image2].depth_m, camera, views[p.image2].cam_from_world,
                    frames[p.image1].depth_m, camera, views[p.image1].cam_from_world);
    iou.push_back(p.iou);
    truth.push_back(0.5 * (o12 + o21));
  }
  const double rho = SpearmanCorrelation(iou, truth);
  std::printf("mesh IoU vs true overlap over %zu candidate pairs: Spearman %.3f\n", pairs.size(),
              rho);
  EXPECT_GE(rho, 0.9);
}

TEST(Spearman, KnownValues) {
  EXPECT_NEAR(SpearmanCorrelation({1, 2, 3, 4}, {10, 20, 30, 40}), 1.0, 1e-12);
  EXPECT_NEAR(SpearmanCorrelation({1, 2, 3, 4}, {4, 3, 2, 1}), -1.0, 1e-12);
  EXPECT_NEAR(SpearmanCorrelation({1, 2, 3, 4, 5}, {2, 1, 4, 3, 5}), 0.8, 1e-12);
  EXPECT_EQ(AverageRanks({3, 1, 3}), (std::vector<double>{2.5, 1, 2.5}));
}

}  // namespace
}  // namespace xvc
