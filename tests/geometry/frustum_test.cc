#include "geometry/frustum.h"

#include <gtest/gtest.h>

#include <random>

#include "tests/test_util.h"

namespace xvc {
namespace {

CameraView RandomView(std::mt19937_64* rng) {
  std::uniform_real_distribution<double> position(-3, 3), angle(-M_PI, M_PI);
  const Eigen::Vector3d center(position(*rng), position(*rng), 0.3 * position(*rng));
  const Eigen::Vector3d target =
      center +
      4 * Eigen::Vector3d(std::cos(angle(*rng)), std::sin(angle(*rng)), 0.2 * position(*rng) / 3);
  return {{"PINHOLE", 640, 480, {500, 500, 320, 240}},
          LookAt(center, target, Eigen::Vector3d::UnitZ())};
}

// The shared-sample estimate agrees with brute-force Monte Carlo in the joint bounding box within
// the stated error (4 standard errors of both estimates) on random pairs.
TEST(Frustum, SampleSetIouMatchesBruteForce) {
  std::mt19937_64& rng = test::Rng();
  FrustumOptions options;
  options.far_m = 8;
  options.samples_per_frustum = 20000;
  int overlapping = 0;
  for (int trial = 0; trial < 30; ++trial) {
    const std::vector<CameraView> views = {RandomView(&rng), RandomView(&rng)};
    options.seed = trial + 1;
    const auto sets = FrustumSampleSets(views, options);
    std::vector<uint32_t> both;
    std::set_intersection(sets[0].begin(), sets[0].end(), sets[1].begin(), sets[1].end(),
                          std::back_inserter(both));
    const double n_union = sets[0].size() + sets[1].size() - both.size();
    const double estimate = both.size() / n_union;
    const Frustum a(views[0], options.far_m), b(views[1], options.far_m);
    const int reference_samples = 400000;
    const double reference = FrustumIouMonteCarlo(a, b, reference_samples, 7 + trial);
    const double p = std::max(reference, 1e-3);
    // The brute-force estimate's own error: its union holds about (union volume / box volume) of
    // its samples.
    Eigen::AlignedBox3d box = a.Box();
    box.extend(b.Box());
    const double union_share = (a.Volume() + b.Volume()) / (1 + p) / box.volume();
    const double sigma = std::sqrt(p * (1 - p) / n_union) +
                         std::sqrt(p * (1 - p) / (reference_samples * union_share));
    EXPECT_NEAR(estimate, reference, 4 * sigma + 1e-3) << "trial " << trial;
    overlapping += reference > 0.05;
  }
  EXPECT_GT(overlapping, 5);  // the random pairs include real overlaps
}

// Frustums that do not meet share no sample point: IoU exactly 0. A frustum with itself: IoU 1.
TEST(Frustum, DisjointIsZeroAndIdenticalIsOne) {
  const CameraIntrinsics camera{"PINHOLE", 640, 480, {500, 500, 320, 240}};
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  const CameraView left{camera, LookAt({0, 0, 0}, {-1, 0, 0}, up)};
  const CameraView right{camera, LookAt({1, 0, 0}, {2, 0, 0}, up)};
  FrustumOptions options;
  options.far_m = 5;
  auto sets = FrustumSampleSets({left, right}, options);
  std::vector<uint32_t> both;
  std::set_intersection(sets[0].begin(), sets[0].end(), sets[1].begin(), sets[1].end(),
                        std::back_inserter(both));
  EXPECT_TRUE(both.empty());
  EXPECT_GT(sets[0].size(), 1000u);
  sets = FrustumSampleSets({left, left}, options);
  EXPECT_EQ(sets[0], sets[1]);
  // Uniform density over the union: an identical second frustum adds no point of its own.
  EXPECT_NEAR(static_cast<double>(sets[0].size()), options.samples_per_frustum,
              0.05 * options.samples_per_frustum);
}

// The sample is a Poisson process drawn cell by cell: the same for any thread count, with the
// expected number of points per frustum, and a far distance that would need an absurd grid is a
// clear error rather than silent hash collisions.
TEST(Frustum, SampleIsThreadIndependentAndChecksTheGrid) {
  std::mt19937_64& rng = test::Rng();
  std::vector<CameraView> views;
  for (int i = 0; i < 40; ++i) views.push_back(RandomView(&rng));
  FrustumOptions options;
  options.far_m = 4;
  options.num_threads = 1;
  size_t n1 = 0, n2 = 0;
  const auto one = FrustumSampleSets(views, options, &n1);
  options.num_threads = 2;
  const auto two = FrustumSampleSets(views, options, &n2);
  EXPECT_EQ(n1, n2);
  EXPECT_EQ(one, two);
  double mean = 0;
  for (const auto& set : one) mean += static_cast<double>(set.size()) / one.size();
  // Every frustum here has the same volume (the median), so about samples_per_frustum points each.
  EXPECT_NEAR(mean, options.samples_per_frustum, 0.05 * options.samples_per_frustum);
  options.far_m = 1e-6;
  EXPECT_THROW(FrustumSampleSets(views, options), std::runtime_error);
}

}  // namespace
}  // namespace xvc
