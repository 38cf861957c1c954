// Crop generation, extraction and the crops_release.txt format on inputs with known answers.
#include "cropping/crops.h"

#include <gtest/gtest.h>
#include <png.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>

#include "cropping/content.h"
#include "cropping/correspondence.h"
#include "cropping/deep_matching.h"
#include "cropping/extract.h"
#include "cropping/image_codec.h"
#include "cropping/resample.h"
#include "cropping/tracks.h"
#include "geometry/colmap.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "tests/test_util.h"

// jpeglib.h needs <cstdio> before it.
#include <jpeglib.h>

namespace xvc {
namespace {

TEST(SnapRotation, FollowsCrocosRule) {
  EXPECT_EQ(SnapRotationDeg(0), 0);
  EXPECT_EQ(SnapRotationDeg(45), 0);
  EXPECT_EQ(SnapRotationDeg(60), 0);
  EXPECT_EQ(SnapRotationDeg(-60), 0);
  EXPECT_EQ(SnapRotationDeg(61), 90);
  EXPECT_EQ(SnapRotationDeg(-61), 270);
  EXPECT_EQ(SnapRotationDeg(-170), 180);
  EXPECT_EQ(SnapRotationDeg(180), 180);
  EXPECT_EQ(SnapRotationDeg(275), 270);
  EXPECT_EQ(SnapRotationDeg(std::nan("")), 0);
}

// pixel2 = centre2 + scale * R(rotation) (pixel1 - centre1), y down, plus `outlier_share` random
// matches.
std::vector<Correspondence> SimilarityMatches(const Eigen::Vector2f& centre1,
                                              const Eigen::Vector2f& centre2, float scale,
                                              int rotation_deg, int width1, int height1, int width2,
                                              int height2, double outlier_share, int n,
                                              uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> x1(0, width1), y1(0, height1), x2(0, width2),
      y2(0, height2), unit(0, 1);
  const float a = rotation_deg * static_cast<float>(M_PI) / 180;
  Eigen::Matrix2f r;
  r << std::cos(a), -std::sin(a), std::sin(a), std::cos(a);
  std::vector<Correspondence> result;
  while (static_cast<int>(result.size()) < n) {
    const Eigen::Vector2f p1(x1(rng), y1(rng));
    Eigen::Vector2f p2 = centre2 + scale * r * (p1 - centre1);
    if (unit(rng) < outlier_share) p2 = Eigen::Vector2f(x2(rng), y2(rng));
    if (p2.x() < 0 || p2.y() < 0 || p2.x() >= width2 || p2.y() >= height2) continue;
    result.push_back({p1, p2});
  }
  return result;
}

TEST(FitMatchingCrop, RecoversSimilarityUnderOutliersForEveryQuarterTurn) {
  for (int rotation : {0, 90, 180, 270}) {
    SCOPED_TRACE("rotation " + std::to_string(rotation));
    const CropRect rect1{100, 80, 300, 280};
    const Eigen::Vector2f centre1(200, 180), centre2(420, 300);
    const float scale = 1.3f;
    const auto matches = SimilarityMatches(centre1, centre2, scale, rotation, 640, 480, 800, 600,
                                           0.3, 3000, 11 + rotation);
    std::vector<Correspondence> inside;
    for (const auto& c : matches)
      if (rect1.Contains(c.pixel1)) inside.push_back(c);
    CropOptions options;
    CropPair crop;
    std::string reason;
    ASSERT_TRUE(FitMatchingCrop(inside, rect1, rotation, 800, 600, options, &crop, &reason))
        << reason;
    EXPECT_NEAR(crop.scale, scale, 0.01);
    const int side2 = static_cast<int>(std::lround(200 * scale));
    EXPECT_EQ(crop.rect2.width(), side2);
    EXPECT_EQ(crop.rect2.height(), side2);
    EXPECT_NEAR(0.5 * (crop.rect2.left + crop.rect2.right), centre2.x(), 1.0);
    EXPECT_NEAR(0.5 * (crop.rect2.top + crop.rect2.bottom), centre2.y(), 1.0);
    // About 70% inliers (outliers that land near their true position count as inliers).
    EXPECT_GT(crop.quality, 0.65);
    EXPECT_LT(crop.quality, 0.8);
    // The whole-pair rotation estimate recovers the quarter turn.
    EXPECT_EQ(SnapRotationDeg(EstimateInPlaneRotationDeg(matches)), rotation);
  }
}

TEST(FitMatchingCrop, RejectsWithReasons) {
  const CropRect rect1{0, 0, 100, 100};
  CropOptions options;
  CropPair crop;
  std::string reason;
  // Too few.
  std::vector<Correspondence> few = {{{10, 10}, {10, 10}}, {{20, 20}, {20, 20}}};
  EXPECT_FALSE(FitMatchingCrop(few, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_EQ(reason, "support");
  // Pure noise: no consistent square.
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0, 100), v(0, 480);
  std::vector<Correspondence> noise;
  for (int i = 0; i < 200; ++i) noise.push_back({{u(rng), u(rng)}, {v(rng) * 1.3f, v(rng)}});
  EXPECT_FALSE(FitMatchingCrop(noise, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_TRUE(reason == "inliers" || reason == "scale" || reason == "outside") << reason;
  // A match that would leave image 2.
  const auto shifted =
      SimilarityMatches({50, 50}, {620, 240}, 1.0f, 0, 100, 100, 2000, 480, 0, 500, 5);
  EXPECT_FALSE(FitMatchingCrop(shifted, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_EQ(reason, "outside");
}

// Repeated structure: crop 1's matches split between two placements 200 px apart in image 2 (a
// dome and its twin), 62 % and 38 %. The fit takes the larger group and would pass the inlier
// share; the second placement holds 0.6 of its inliers, so the crop is ambiguous. With a third
// of that (a few stray matches) it is kept; with the test off it is kept too.
TEST(FitMatchingCrop, TwoPlacementsMakeACropAmbiguous) {
  const CropRect rect1{0, 0, 100, 100};
  std::vector<Correspondence> split;
  for (int k = 0; k < 80; ++k) {
    const Eigen::Vector2f p1(5 + (k % 10) * 10.0f, 5 + (k / 10) * 12.0f);
    const bool twin = k % 8 < 3;  // 30 of 80
    split.push_back({p1, p1 + Eigen::Vector2f(twin ? 400.0f : 200.0f, 100.0f)});
  }
  CropOptions options;
  CropPair crop;
  std::string reason;
  EXPECT_FALSE(FitMatchingCrop(split, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_EQ(reason, "ambiguous");
  options.max_second_placement_share = 0;
  reason.clear();
  EXPECT_TRUE(FitMatchingCrop(split, rect1, 0, 640, 480, options, &crop, &reason)) << reason;
  EXPECT_NEAR(crop.rect2.left, 200, 2);
  // A few stray matches to the twin: not a second placement worth the name.
  std::vector<Correspondence> stray;
  for (int k = 0; k < 80; ++k) {
    const Eigen::Vector2f p1(5 + (k % 10) * 10.0f, 5 + (k / 10) * 12.0f);
    stray.push_back({p1, p1 + Eigen::Vector2f(k % 8 == 0 ? 400.0f : 200.0f, 100.0f)});
  }
  options = CropOptions();
  reason.clear();
  EXPECT_TRUE(FitMatchingCrop(stray, rect1, 0, 640, 480, options, &crop, &reason)) << reason;
}

// A texture SIFT matches well: `count` discs of random colour and radius on a plain background,
// lightly blurred (the same image for the same arguments).
cv::Mat RandomDiscs(int rows, int cols, const cv::Scalar& background, int count, int min_radius,
                    int max_radius, uint64_t seed) {
  cv::Mat image(rows, cols, CV_8UC3);
  cv::RNG rng(seed);
  image.setTo(background);
  for (int i = 0; i < count; ++i) {
    const cv::Point centre(rng.uniform(0, image.cols), rng.uniform(0, image.rows));
    cv::circle(image, centre, rng.uniform(min_radius, max_radius),
               cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)),
               cv::FILLED);
  }
  cv::GaussianBlur(image, image, cv::Size(3, 3), 0);
  return image;
}

// Repeated patterns count less: crop 1's matches split 50/50 between the right placement and a
// twin's, but the twin's are weighted down (as MatchImages weighs a match with twins): the fit
// follows the unique matches, the inlier share is weighted (40 / (40 + 8) > 0.6) and the twin's
// weight (8) is short of a second placement, so the crop is kept where the unique matches put
// it. Unweighted, the same matches are ambiguous. Weights also count in the support.
TEST(FitMatchingCrop, RepeatedPatternMatchesCountLess) {
  const CropRect rect1{0, 0, 100, 100};
  std::vector<Correspondence> split;
  for (int k = 0; k < 80; ++k) {
    const Eigen::Vector2f p1(5 + (k % 10) * 10.0f, 5 + (k / 10) * 12.0f);
    const bool twin = k % 2 == 1;
    split.push_back({p1, p1 + Eigen::Vector2f(twin ? 400.0f : 200.0f, 100.0f),
                     MatchKind::kDensified, twin ? 0.2f : 1.0f});
  }
  CropOptions options;
  CropPair crop;
  std::string reason;
  ASSERT_TRUE(FitMatchingCrop(split, rect1, 0, 640, 480, options, &crop, &reason)) << reason;
  EXPECT_NEAR(crop.rect2.left, 200, 2);
  EXPECT_NEAR(crop.rect2.top, 100, 2);
  EXPECT_NEAR(crop.quality, 40.0 / 48.0, 1e-6);
  EXPECT_EQ(crop.support, 80);
  EXPECT_NEAR(crop.weighted_support, 48.0, 1e-4);
  std::vector<Correspondence> unweighted = split;
  for (Correspondence& c : unweighted) c.weight = 1.0f;
  reason.clear();
  EXPECT_FALSE(FitMatchingCrop(unweighted, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_TRUE(reason == "ambiguous" || reason == "inliers") << reason;
  // 20 matches that each have a twin (weight 1/2) are 10 of support: short of the 12 needed.
  std::vector<Correspondence> few;
  for (int k = 0; k < 20; ++k) {
    const Eigen::Vector2f p1(5 + (k % 5) * 20.0f, 5 + (k / 5) * 24.0f);
    few.push_back({p1, p1 + Eigen::Vector2f(200.0f, 100.0f), MatchKind::kDensified, 0.5f});
  }
  reason.clear();
  EXPECT_FALSE(FitMatchingCrop(few, rect1, 0, 640, 480, options, &crop, &reason));
  EXPECT_EQ(reason, "support");
  for (Correspondence& c : few) c.weight = 1.0f;
  reason.clear();
  EXPECT_TRUE(FitMatchingCrop(few, rect1, 0, 640, 480, options, &crop, &reason)) << reason;
}

// A textured scene seen twice (image 2 shifted by (-40, 30)) where image 2 also shows a second
// copy of one patch far away (a repeated window): image-1 keypoints in that patch whose twin is
// among image 2's keypoints fail Lowe's ratio test, densification matches them to the right copy
// and they are weighted down; the patch's verified matches (their twin was not kept, or differs at
// the keypoint's scale, which sees past the patch) and the matches elsewhere keep weight 1.
TEST(MatchImages, MatchesWithATwinElsewhereInImage2AreWeightedDown) {
  const cv::Mat scene = RandomDiscs(420, 560, cv::Scalar(100, 120, 140), 700, 2, 12, 11);
  const cv::Rect patch1(120, 120, 90, 90);  // in image 1
  const cv::Point shift(-40, 30);           // image 2 = image 1 moved by this
  cv::Mat image1 = scene.clone();
  cv::Mat image2(scene.size(), scene.type(), cv::Scalar(100, 120, 140));
  const cv::Rect source(40, 0, scene.cols - 40, scene.rows - 30);
  scene(source).copyTo(image2(cv::Rect(0, 30, source.width, source.height)));
  // The twin: the patch's content once more, far from where it appears in image 2.
  image1(patch1).copyTo(image2(cv::Rect(400, 40, patch1.width, patch1.height)));
  ImageMatchingStats stats;
  const auto matches = MatchImages(image1, image2, ImageMatchingOptions(), &stats);
  ASSERT_GT(stats.verified, 100) << stats.keypoints1 << " keypoints";
  int in_patch = 0, in_patch_densified = 0, in_patch_weighted = 0, elsewhere = 0,
      elsewhere_weighted = 0, right = 0;
  for (const Correspondence& c : matches) {
    if (c.kind == MatchKind::kVerified) {
      EXPECT_EQ(c.weight, 1.0f);
    }
    const cv::Point2f p1(c.pixel1.x(), c.pixel1.y());
    // Inner part of the patch (its border's keypoints see the surroundings too).
    const bool inside =
        cv::Rect(patch1.x + 12, patch1.y + 12, patch1.width - 24, patch1.height - 24)
            .contains(cv::Point(static_cast<int>(p1.x), static_cast<int>(p1.y)));
    (inside ? in_patch : elsewhere) += 1;
    in_patch_densified += inside && c.kind == MatchKind::kDensified;
    (inside ? in_patch_weighted : elsewhere_weighted) += c.weight < 1.0f;
    right += (c.pixel2 - c.pixel1 - Eigen::Vector2f(shift.x, shift.y)).norm() < 2.0f;
  }
  std::printf(
      "[figures] twin patch: %d matches inside it, %d densified, %d weighted down; %d "
      "elsewhere, %d weighted down; %d of %zu right\n",
      in_patch, in_patch_densified, in_patch_weighted, elsewhere, elsewhere_weighted, right,
      matches.size());
  ASSERT_GT(in_patch_densified, 10);
  EXPECT_GE(in_patch_weighted, 0.9 * in_patch_densified);
  EXPECT_LE(elsewhere_weighted, 0.05 * elsewhere);
  EXPECT_EQ(stats.with_twins, in_patch_weighted + elsewhere_weighted);
  // Off: every weight is 1.
  ImageMatchingOptions off;
  off.twin_ratio = 0;
  for (const Correspondence& c : MatchImages(image1, image2, off)) EXPECT_EQ(c.weight, 1.0f);
}

// Image 2 = image 1 squeezed horizontally to `squeeze` and turned by `angle_deg`, then moved by t:
// pixel2 = a * pixel1 + t in continuous coordinates (pixel centres at +0.5); `a` is returned.
cv::Mat SqueezeAndTurn(const cv::Mat& image1, double squeeze, double angle_deg,
                       const Eigen::Vector2d& t, cv::Size size, int interpolation,
                       Eigen::Matrix2d* a) {
  const double angle = angle_deg * M_PI / 180;
  *a << std::cos(angle) * squeeze, -std::sin(angle), std::sin(angle) * squeeze, std::cos(angle);
  const Eigen::Matrix2d& m = *a;
  // OpenCV's warp works on integer pixel centres: shift by half a pixel on both sides.
  const cv::Mat warp =
      (cv::Mat_<double>(2, 3) << m(0, 0), m(0, 1), t.x() + 0.5 * (m(0, 0) + m(0, 1)) - 0.5, m(1, 0),
       m(1, 1), t.y() + 0.5 * (m(1, 0) + m(1, 1)) - 0.5);
  cv::Mat image2;
  cv::warpAffine(image1, image2, warp, size, interpolation, cv::BORDER_CONSTANT,
                 cv::Scalar(100, 120, 140));
  return image2;
}

// A view seen obliquely (image 2 = image 1 squeezed to 0.3 of its width and turned by 30 degrees, a
// tilt of about 73 degrees): affine simulations (ASIFT) find more right matches than plain SIFT,
// and a point seen in several simulated views still gives one correspondence.
TEST(MatchImages, AffineSimulationsMatchAnObliqueView) {
  const cv::Mat image1 = RandomDiscs(480, 640, cv::Scalar(100, 120, 140), 900, 2, 10, 21);
  const Eigen::Vector2d t(360, 20);
  Eigen::Matrix2d a;  // pixel2 = a * pixel1 + t (continuous coordinates)
  const cv::Mat image2 = SqueezeAndTurn(image1, 0.3, 30, t, cv::Size(640, 600), cv::INTER_AREA, &a);
  auto count = [&](int max_tilt, int* right, int* distinct_spots) {
    ImageMatchingOptions options;
    options.affine_max_tilt = max_tilt;
    const auto matches = MatchImages(image1, image2, options);
    *right = 0;
    std::vector<Eigen::Vector2f> seen;
    *distinct_spots = 0;
    for (const Correspondence& c : matches) {
      const Eigen::Vector2d predicted = a * c.pixel1.cast<double>() + t;
      *right += (predicted - c.pixel2.cast<double>()).norm() < 3.0;
      bool near = false;
      for (const Eigen::Vector2f& s : seen) near = near || (s - c.pixel1).norm() < 1.0f;
      *distinct_spots += !near;
      seen.push_back(c.pixel1);
    }
    return static_cast<int>(matches.size());
  };
  int right0 = 0, spots0 = 0, right2 = 0, spots2 = 0;
  const int all0 = count(0, &right0, &spots0);
  const int all2 = count(2, &right2, &spots2);
  std::printf(
      "[figures] oblique view: plain SIFT %d matches (%d right), ASIFT (10 views) %d (%d right, %d "
      "distinct spots)\n",
      all0, right0, all2, right2, spots2);
  EXPECT_GT(right2, 2 * right0 + 20);
  EXPECT_GT(right2, 0.9 * all2);
  // (Spots are clusters around the strongest keypoint: two neighbouring clusters may leave a
  // pair of keypoints closer than a pixel, rarely.)
  EXPECT_GT(spots2, 0.98 * all2) << "about one correspondence per point";
  ImageMatchingOptions bad;
  bad.affine_max_tilt = 6;
  EXPECT_NE(bad.Check().find("affine_max_tilt"), std::string::npos);
}

// Quasi-dense propagation on a known affine pair: points between the SIFT matches are predicted by
// their verified neighbours and placed by patch correlation along the epipolar line; nearly all of
// them land where the true map puts them, and none lies in a cell that already had a match.
TEST(MatchImages, QuasiDensePropagationAddsRightMatchesBetweenKeypoints) {
  const cv::Mat image1 = RandomDiscs(480, 640, cv::Scalar(100, 120, 140), 500, 2, 14, 33);
  const Eigen::Vector2d t(120, 10);
  Eigen::Matrix2d a;
  const cv::Mat image2 =
      SqueezeAndTurn(image1, 0.75, 12, t, cv::Size(640, 560), cv::INTER_LINEAR, &a);
  ImageMatchingOptions options;
  ImageMatchingStats plain_stats, stats;
  const auto plain = MatchImages(image1, image2, options, &plain_stats);
  options.quasi_dense_stride_px = 8;
  const auto matches = MatchImages(image1, image2, options, &stats);
  EXPECT_EQ(plain_stats.propagated, 0);
  ASSERT_GT(stats.propagated, 200) << stats.verified << " verified";
  EXPECT_EQ(matches.size(), plain.size() + stats.propagated);
  std::set<std::pair<int, int>> cells_with_matches;  // 8-px cells of image 1
  for (const Correspondence& c : plain)
    cells_with_matches.insert(
        {static_cast<int>(c.pixel1.x() - 0.5f) / 8, static_cast<int>(c.pixel1.y() - 0.5f) / 8});
  int right = 0;
  for (size_t k = plain.size(); k < matches.size(); ++k) {
    const Correspondence& c = matches[k];
    EXPECT_EQ(c.kind, MatchKind::kDensified);
    EXPECT_FALSE(cells_with_matches.count(
        {static_cast<int>(c.pixel1.x() - 0.5f) / 8, static_cast<int>(c.pixel1.y() - 0.5f) / 8}));
    right += (a * c.pixel1.cast<double>() + t - c.pixel2.cast<double>()).norm() < 2.0;
  }
  std::printf(
      "[figures] quasi-dense: %d SIFT matches (%d verified), %d propagated, %d of them right "
      "(within 2 px)\n",
      static_cast<int>(plain.size()), plain_stats.verified, stats.propagated, right);
  EXPECT_GT(right, 0.95 * stats.propagated);
  options.quasi_dense_min_zncc = 1.5;
  EXPECT_NE(options.Check().find("quasi_dense_min_zncc"), std::string::npos);
}

// DeepMatching on a known deformation (image 2 = image 1 squeezed to 0.75, turned by 12 degrees and
// moved): its matches where image 1 is seen in image 2 lie at the true map, within a cell of the
// matching size.
TEST(DeepMatch, MatchesFollowAKnownDeformation) {
  const cv::Mat image1 = RandomDiscs(480, 640, cv::Scalar(100, 120, 140), 900, 2, 14, 41);
  const Eigen::Vector2d t(110, 20);
  Eigen::Matrix2d a;
  cv::Mat image2 = SqueezeAndTurn(image1, 0.75, 12, t, cv::Size(640, 560), cv::INTER_LINEAR, &a);
  cv::Mat grey1, grey2;
  cv::cvtColor(image1, grey1, cv::COLOR_BGR2GRAY);
  cv::cvtColor(image2, grey2, cv::COLOR_BGR2GRAY);
  DeepMatchingOptions options;
  const std::vector<DenseMatch> matches = DeepMatch(grey1, grey2, options);
  int inside = 0, right = 0;
  for (const DenseMatch& m : matches) {
    const Eigen::Vector2d truth =
        a * (m.pixel1.cast<double>().array() + 0.5).matrix() + t - Eigen::Vector2d(0.5, 0.5);
    if (truth.x() < 16 || truth.y() < 16 || truth.x() > 640 - 16 || truth.y() > 560 - 16) continue;
    ++inside;
    right += (truth - m.pixel2.cast<double>()).norm() < 12;
  }
  std::vector<float> scores;
  for (const DenseMatch& m : matches) scores.push_back(m.score);
  std::sort(scores.begin(), scores.end());
  std::printf(
      "[figures] DeepMatch: %zu matches, %d where image 1 is seen in image 2, %d right; scores "
      "%.3f %.3f %.3f (10, 50, 90 %%)\n",
      matches.size(), inside, right, scores[scores.size() / 10], scores[scores.size() / 2],
      scores[scores.size() * 9 / 10]);
  EXPECT_GT(inside, 2000);
  EXPECT_GT(right, 0.97 * inside);

  // In MatchImages: the matches near their epipolar line join the SIFT ones, and are right.
  ImageMatchingOptions matching;
  ImageMatchingStats plain_stats, stats;
  const auto plain = MatchImages(image1, image2, matching, &plain_stats);
  matching.deep_matching = true;
  const auto with_deep = MatchImages(image1, image2, matching, &stats);
  EXPECT_EQ(plain_stats.deep, 0);
  ASSERT_GT(stats.deep, 1000);
  EXPECT_EQ(with_deep.size(), plain.size() + stats.deep);
  int deep_right = 0;
  for (size_t k = plain.size(); k < with_deep.size(); ++k) {
    const Correspondence& c = with_deep[k];
    EXPECT_EQ(c.kind, MatchKind::kDensified);
    deep_right += (a * c.pixel1.cast<double>() + t - c.pixel2.cast<double>()).norm() < 12;
  }
  EXPECT_GT(deep_right, 0.95 * stats.deep);
  options.max_side_px = 512;
  EXPECT_NE(options.Check().find("max_side_px"), std::string::npos);
  options.max_side_px = 256;
  EXPECT_THROW(DeepMatch(image1, image2, options), std::invalid_argument);  // colour images
  options.levels = 9;
  EXPECT_NE(options.Check().find("levels"), std::string::npos);
  matching.deep = options;
  EXPECT_NE(matching.Check().find("deep: levels"), std::string::npos);
}

// DeepMatching does not follow a turned view (image 2 = image 1 turned by 100 degrees): warped by
// the similarity, it does (DeepMatchWarped), and in MatchImages deep_align finds that similarity
// from the SIFT matches; deep_model_epipolar checks the matches against the caller's matrix.
TEST(DeepMatch, WarpedByTheSimilarityFollowsATurnedView) {
  const cv::Mat image1 = RandomDiscs(480, 640, cv::Scalar(100, 120, 140), 900, 2, 14, 43);
  const double angle = 100 * M_PI / 180;
  Eigen::Matrix2d a;
  a << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  const Eigen::Vector2d t = Eigen::Vector2d(360, 360) - a * Eigen::Vector2d(320, 240);
  Eigen::Matrix2d unused;
  const cv::Mat image2 =
      SqueezeAndTurn(image1, 1.0, 100, t, cv::Size(720, 720), cv::INTER_LINEAR, &unused);
  cv::Mat grey1, grey2;
  cv::cvtColor(image1, grey1, cv::COLOR_BGR2GRAY);
  cv::cvtColor(image2, grey2, cv::COLOR_BGR2GRAY);
  // DeepMatch's pixels have their centres at integers: pixel2 = a (pixel1 + 0.5) + t - 0.5.
  Eigen::Matrix<double, 2, 3> warp;
  warp.leftCols<2>() = a;
  warp.col(2) = a * Eigen::Vector2d(0.5, 0.5) + t - Eigen::Vector2d(0.5, 0.5);
  auto right_share = [&](const std::vector<DenseMatch>& matches, int* judged) {
    int right = 0;
    *judged = 0;
    for (const DenseMatch& m : matches) {
      const Eigen::Vector2d truth = warp.leftCols<2>() * m.pixel1.cast<double>() + warp.col(2);
      ++*judged;
      right += (truth - m.pixel2.cast<double>()).norm() < 12;
    }
    return *judged ? static_cast<double>(right) / *judged : 0.0;
  };
  DeepMatchingOptions options;
  int plain_judged = 0, warped_judged = 0;
  const std::vector<DenseMatch> plain = DeepMatch(grey1, grey2, options);
  const double plain_share = right_share(plain, &plain_judged);
  const Eigen::Matrix<double, 2, 3> identity = Eigen::Matrix<double, 2, 3>::Identity();
  const std::vector<DenseMatch> warped = DeepMatchWarped(grey1, grey2, {identity, warp}, options);
  const double warped_share = right_share(warped, &warped_judged);
  std::printf(
      "[figures] DeepMatch on a view turned by 100 degrees: %d matches, %.1f %% right; warped by "
      "the similarity too: %d, %.1f %% right\n",
      plain_judged, 100 * plain_share, warped_judged, 100 * warped_share);
  EXPECT_LT(plain_share, 0.3);
  EXPECT_GT(warped_judged, 2000);
  EXPECT_GT(warped_share, 0.98);
  // The identity alone is DeepMatch itself.
  const std::vector<DenseMatch> same = DeepMatchWarped(grey1, grey2, {identity}, options);
  ASSERT_EQ(same.size(), plain.size());
  for (size_t k = 0; k < same.size(); ++k) {
    EXPECT_EQ(same[k].pixel1, plain[k].pixel1);
    EXPECT_EQ(same[k].pixel2, plain[k].pixel2);
  }
  EXPECT_THROW(DeepMatchWarped(grey1, grey2, {}, options), std::invalid_argument);
  EXPECT_THROW(DeepMatchWarped(grey1, grey2, {Eigen::Matrix<double, 2, 3>::Zero()}, options),
               std::invalid_argument);

  // MatchImages: SIFT follows the turn, so deep_align finds the similarity; more DeepMatching
  // matches survive the epipolar check, and they are right.
  ImageMatchingOptions matching;
  matching.deep_matching = true;
  ImageMatchingStats unaligned_stats, aligned_stats;
  const auto unaligned = MatchImages(image1, image2, matching, &unaligned_stats);
  matching.deep_align = true;
  const auto aligned = MatchImages(image1, image2, matching, &aligned_stats);
  int aligned_right = 0, aligned_deep = 0;
  for (const Correspondence& c : aligned) {
    if (c.kind != MatchKind::kDensified) continue;
    ++aligned_deep;
    aligned_right += (a * c.pixel1.cast<double>() + t - c.pixel2.cast<double>()).norm() < 12;
  }
  std::printf(
      "[figures] MatchImages with DeepMatching on the turned view: %d deep matches; "
      "aligned %d, %d right\n",
      unaligned_stats.deep, aligned_stats.deep, aligned_right);
  EXPECT_GT(aligned_stats.deep, 2 * unaligned_stats.deep + 500);
  EXPECT_GT(aligned_right, 0.95 * aligned_deep);
  // Under the rotation and scale thresholds, no second run: the same as without alignment.
  matching.deep_align_min_rotation_deg = 120;
  ImageMatchingStats below_stats;
  MatchImages(image1, image2, matching, &below_stats);
  EXPECT_EQ(below_stats.deep, unaligned_stats.deep);
  matching.deep_align_min_rotation_deg = 20;
  // The caller's matrix replaces the SIFT matches' only with deep_model_epipolar: a wrong one
  // (horizontal lines, y2 = y1) leaves almost no DeepMatching match standing.
  Eigen::Matrix3d horizontal;
  horizontal << 0, 0, 0, 0, 0, -1, 0, 1, 0;
  ImageMatchingStats ignored_stats, model_stats;
  MatchImages(image1, image2, matching, &ignored_stats, nullptr, &horizontal);
  EXPECT_EQ(ignored_stats.deep, aligned_stats.deep);
  matching.deep_model_epipolar = true;
  MatchImages(image1, image2, matching, &model_stats, nullptr, &horizontal);
  EXPECT_LT(model_stats.deep, aligned_stats.deep / 10);
  matching.deep_align_min_scale_change = 0.5;
  EXPECT_NE(matching.Check().find("deep_align_min_scale_change"), std::string::npos);
  // Without DeepMatching the two refinements would do nothing: a configuration error, not ignored.
  ImageMatchingOptions without;
  EXPECT_EQ(without.Check(), "");
  without.deep_align = true;
  EXPECT_NE(without.Check().find("need deep_matching"), std::string::npos);
  without.deep_align = false;
  without.deep_model_epipolar = true;
  EXPECT_NE(without.Check().find("need deep_matching"), std::string::npos);
}

// DeepMatching on real photos (the bundled Sacre-Coeur web photos and the maupertuis photos with
// their COLMAP models): the 6 pairs of each sharing the most SfM tracks (50 or more); a match is
// judged where its
// image-1 end lies within 6 px of a shared observation, right when it ends within 3 % of image 2's
// longer side of that track's image-2 observation.
TEST(DeepMatch, RealPhotosAgreeWithTheirSfmTracks) {
  const std::vector<std::pair<std::string, std::string>> scenes = {
      {"tests/fixtures/real-photos/megadepth-layout/0001/sparse/manhattan/0",
       "tests/fixtures/real-photos/megadepth-layout/0001/images"},
      {"tests/fixtures/kapture/samples/maupertuis/colmap/reconstruction",
       "tests/fixtures/kapture/samples/maupertuis/colmap/images"}};
  int pairs = 0, judged = 0, right = 0;
  // Sacre-Coeur's first 3 pairs again with image 2 turned a quarter: plain and warped by the
  // similarity of the shared observations (DeepMatchWarped).
  int turned_pairs = 0, turned_judged = 0, turned_right = 0, warped_judged = 0, warped_right = 0;
  for (const auto& [model_dir, image_dir] : scenes) {
    const ColmapModel model = ReadColmapModel(test::SourceDir() + "/" + model_dir);
    struct Pair {
      const ColmapImage *i1, *i2;
      std::vector<std::pair<Eigen::Vector2d, Eigen::Vector2d>> shared;  // observations 1, 2
    };
    std::vector<Pair> candidates;
    for (auto a = model.images.begin(); a != model.images.end(); ++a)
      for (auto b = std::next(a); b != model.images.end(); ++b) {
        Pair pair{&a->second, &b->second, {}};
        std::map<int64_t, Eigen::Vector2d> seen2;
        for (size_t k = 0; k < pair.i2->points2d.size(); ++k)
          if (pair.i2->point3d_ids[k] >= 0) seen2[pair.i2->point3d_ids[k]] = pair.i2->points2d[k];
        for (size_t k = 0; k < pair.i1->points2d.size(); ++k)
          if (pair.i1->point3d_ids[k] >= 0 && seen2.count(pair.i1->point3d_ids[k]))
            pair.shared.emplace_back(pair.i1->points2d[k], seen2[pair.i1->point3d_ids[k]]);
        if (pair.shared.size() >= 50) candidates.push_back(std::move(pair));
      }
    // The 6 pairs of each scene sharing the most tracks (the time of the test).
    std::sort(candidates.begin(), candidates.end(),
              [](const Pair& a, const Pair& b) { return a.shared.size() > b.shared.size(); });
    if (candidates.size() > 6) candidates.resize(6);
    for (const Pair& pair : candidates) {
      const cv::Mat grey1 = cv::imread(test::SourceDir() + "/" + image_dir + "/" + pair.i1->name,
                                       cv::IMREAD_GRAYSCALE);
      const cv::Mat grey2 = cv::imread(test::SourceDir() + "/" + image_dir + "/" + pair.i2->name,
                                       cv::IMREAD_GRAYSCALE);
      ASSERT_FALSE(grey1.empty() || grey2.empty()) << pair.i1->name << " " << pair.i2->name;
      ++pairs;
      const double tolerance = 0.03 * std::max(grey2.cols, grey2.rows);
      // Judges DeepMatching's matches by the shared observations (image 2's mapped by `to2`).
      auto judge = [&](const std::vector<DenseMatch>& matches, auto to2, int* n, int* ok) {
        for (const DenseMatch& m : matches) {
          // COLMAP's pixel centres are at +0.5.
          const Eigen::Vector2d p1 = m.pixel1.cast<double>() + Eigen::Vector2d(0.5, 0.5);
          const Eigen::Vector2d p2 = m.pixel2.cast<double>() + Eigen::Vector2d(0.5, 0.5);
          double nearest = 6;
          const Eigen::Vector2d* truth = nullptr;
          for (const auto& [o1, o2] : pair.shared)
            if ((o1 - p1).norm() < nearest) {
              nearest = (o1 - p1).norm();
              truth = &o2;
            }
          if (!truth) continue;
          ++*n;
          *ok += (to2(*truth) - p2).norm() < tolerance;
        }
      };
      const auto as_is = [](const Eigen::Vector2d& p) { return p; };
      judge(DeepMatch(grey1, grey2, DeepMatchingOptions()), as_is, &judged, &right);
      if (model_dir.find("real-photos") == std::string::npos || turned_pairs == 3) continue;
      ++turned_pairs;
      cv::Mat turned;
      cv::rotate(grey2, turned, cv::ROTATE_90_CLOCKWISE);  // (x, y) -> (rows - y, x)
      const auto turn = [&](const Eigen::Vector2d& p) {
        return Eigen::Vector2d(grey2.rows - p.y(), p.x());
      };
      judge(DeepMatch(grey1, turned, DeepMatchingOptions()), turn, &turned_judged, &turned_right);
      std::vector<cv::Point2f> from1, to2;
      for (const auto& [o1, o2] : pair.shared) {
        from1.emplace_back(o1.x() - 0.5, o1.y() - 0.5);
        const Eigen::Vector2d q = turn(o2);
        to2.emplace_back(q.x() - 0.5, q.y() - 0.5);
      }
      const cv::Mat similarity = cv::estimateAffinePartial2D(
          from1, to2, cv::noArray(), cv::RANSAC, 0.03 * std::max(turned.cols, turned.rows));
      ASSERT_EQ(similarity.rows, 2);
      Eigen::Matrix<double, 2, 3> warp;
      for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c) warp(r, c) = similarity.at<double>(r, c);
      judge(DeepMatchWarped(grey1, turned, {Eigen::Matrix<double, 2, 3>::Identity(), warp},
                            DeepMatchingOptions()),
            turn, &warped_judged, &warped_right);
    }
  }
  std::printf(
      "[figures] DeepMatch on %d real pairs with image 2 turned a quarter: %d judged, %d right "
      "(%.1f %%); warped by the similarity too: %d judged, %d right (%.1f %%)\n",
      turned_pairs, turned_judged, turned_right,
      turned_judged ? 100.0 * turned_right / turned_judged : 0.0, warped_judged, warped_right,
      warped_judged ? 100.0 * warped_right / warped_judged : 0.0);
  EXPECT_EQ(turned_pairs, 3);
  EXPECT_LT(turned_right, 0.5 * turned_judged);
  EXPECT_GT(warped_judged, 300);
  EXPECT_GT(warped_right, 0.9 * warped_judged);
  std::printf(
      "[figures] DeepMatch on real photos: %d pairs, %d matches judged by SfM tracks, %d "
      "right (%.1f %%)\n",
      pairs, judged, right, judged ? 100.0 * right / judged : 0.0);
  EXPECT_EQ(pairs, 12);
  EXPECT_GT(judged, 500);
  EXPECT_GT(right, 0.9 * judged);
}

// A pure translation by (-60, 40) between two 640x480 images, sampled every 4 px: every crop of
// image 1 whose image lies inside image 2 matches.
std::vector<Correspondence> TranslatedMatches(int width = 640, int height = 480, int step = 4) {
  std::vector<Correspondence> matches;
  for (int y = 2; y < height; y += step)
    for (int x = 2; x < width; x += step) {
      const Eigen::Vector2f p2(x - 60.0f, y + 40.0f);
      if (p2.x() >= 0 && p2.y() >= 0 && p2.x() < width && p2.y() < height)
        matches.push_back({Eigen::Vector2f(x, y), p2});
    }
  return matches;
}

TEST(GenerateCrops, KeptCropsAreConsistentInsideAndDisjointInImage1) {
  std::vector<Correspondence> matches = TranslatedMatches();
  CropOptions options;
  options.crop_shares = {0.5};
  const PairCrops result = GenerateCrops(matches, 640, 480, 640, 480, options);
  ASSERT_TRUE(result.skip_reason.empty()) << result.skip_reason;
  EXPECT_EQ(result.rotation_deg, 0);
  ASSERT_GE(result.crops.size(), 2u);
  for (size_t i = 0; i < result.crops.size(); ++i) {
    const CropPair& c = result.crops[i];
    EXPECT_TRUE(c.rect1.InsideImage(640, 480));
    EXPECT_TRUE(c.rect2.InsideImage(640, 480));
    EXPECT_EQ(c.rect1.width(), 240);
    EXPECT_NEAR(c.rect2.left, c.rect1.left - 60, 1);
    EXPECT_NEAR(c.rect2.top, c.rect1.top + 40, 1);
    EXPECT_GT(c.quality, 0.99);
    for (size_t j = 0; j < i; ++j) EXPECT_FALSE(c.rect1.Overlaps(result.crops[j].rect1));
  }
  options.max_crops_per_pair = 1;
  EXPECT_EQ(GenerateCrops(matches, 640, 480, 640, 480, options).crops.size(), 1u);
  matches.resize(10);
  EXPECT_EQ(GenerateCrops(matches, 640, 480, 640, 480, options).skip_reason,
            "too few correspondences");
}

// Several crop sizes fill what one size leaves: the same translated pair yields more disjoint
// crops, each still consistent, and the candidate counts add up.
TEST(GenerateCrops, SeveralSizesRaiseTheYieldAndCountEveryCandidate) {
  const std::vector<Correspondence> matches = TranslatedMatches();
  CropOptions one;
  one.crop_shares = {0.5};
  CropOptions several;  // the defaults: 0.5, 0.35, 0.25
  const PairCrops a = GenerateCrops(matches, 640, 480, 640, 480, one);
  const PairCrops b = GenerateCrops(matches, 640, 480, 640, 480, several);
  EXPECT_GT(b.crops.size(), a.crops.size() + 2);
  for (const PairCrops* r : {&a, &b}) {
    EXPECT_EQ(r->candidates, r->rejected_support + r->rejected_inliers + r->rejected_scale +
                                 r->rejected_outside + r->overlapping +
                                 static_cast<int>(r->crops.size()))
        << r->CandidateCounts();
  }
  for (size_t i = 0; i < b.crops.size(); ++i) {
    EXPECT_NEAR(b.crops[i].rect2.left, b.crops[i].rect1.left - 60, 1);
    for (size_t j = 0; j < i; ++j) EXPECT_FALSE(b.crops[i].rect1.Overlaps(b.crops[j].rect1));
  }
  EXPECT_EQ(b.crops[0].rect1.width(), 240) << "the largest crops come first";
}

// Packing: taking first, among equally consistent crops of one size, the one that overlaps the
// fewest open candidates fits more disjoint crops into the same overlap, each still right.
TEST(GenerateCrops, FewestConflictsPackingFitsMoreCrops) {
  const std::vector<Correspondence> matches = TranslatedMatches();
  CropOptions consistency;
  consistency.crop_shares = {0.3};
  CropOptions packed = consistency;
  packed.packing = "fewest-conflicts";
  const PairCrops a = GenerateCrops(matches, 640, 480, 640, 480, consistency);
  const PairCrops b = GenerateCrops(matches, 640, 480, 640, 480, packed);
  std::printf("[figures] translated pair, 144 px crops: %zu by consistency, %zu packed\n",
              a.crops.size(), b.crops.size());
  EXPECT_GT(b.crops.size(), a.crops.size());
  EXPECT_EQ(b.candidates, b.rejected_support + b.rejected_inliers + b.rejected_scale +
                              b.rejected_outside + b.overlapping + static_cast<int>(b.crops.size()))
      << b.CandidateCounts();
  // Crops at the edge of the overlap: a crop 2 leaving image 2 by at most max_shift_share of its
  // side is moved inside (so packed crops are right, at worst, to that share).
  int shifted = 0;
  for (size_t i = 0; i < b.crops.size(); ++i) {
    const CropPair& c = b.crops[i];
    const double shift =
        std::hypot(c.rect2.left - (c.rect1.left - 60), c.rect2.top - (c.rect1.top + 40));
    EXPECT_LE(shift, packed.max_shift_share * c.rect1.width() + 1);
    shifted += shift > 1;
    for (size_t j = 0; j < i; ++j) EXPECT_FALSE(c.rect1.Overlaps(b.crops[j].rect1));
  }
  std::printf("[figures] packed: %d of %zu crops 2 moved inside image 2\n", shifted,
              b.crops.size());
  packed.max_crops_per_pair = 2;
  EXPECT_EQ(GenerateCrops(matches, 640, 480, 640, 480, packed).crops.size(), 2u);
  packed.packing = "densest";
  EXPECT_NE(packed.Check().find("packing"), std::string::npos);
}

// Large photos get grids below the smallest share, log-spaced down to smallest_crop_px, each side
// at least 0.7 of the one before; photos whose smallest share is within 20 % of it keep the shares.
TEST(CropSidesPx, LargePhotosGoDownToTheSmallestCropSide) {
  CropOptions options;  // shares 0.5 0.35 0.25, smallest 256
  EXPECT_EQ(CropSidesPx(options, 1920, 1440), (std::vector<int>{720, 504, 360, 256}));
  EXPECT_EQ(CropSidesPx(options, 1919, 1079), (std::vector<int>{540, 378, 270}));
  EXPECT_EQ(CropSidesPx(options, 640, 480), (std::vector<int>{240, 168, 120}));
  const std::vector<int> big = CropSidesPx(options, 4000, 3000);  // 0.25: 750
  ASSERT_GE(big.size(), 6u);
  EXPECT_EQ(big.back(), 256);
  for (size_t i = 1; i < big.size(); ++i) EXPECT_GE(big[i], 0.7 * big[i - 1] - 1) << i;
  options.smallest_crop_px = 0;
  EXPECT_EQ(CropSidesPx(options, 1920, 1440), (std::vector<int>{720, 504, 360}));
  options.smallest_crop_px = -1;
  EXPECT_NE(options.Check().find("smallest_crop_px"), std::string::npos);
  options.smallest_crop_px = 256;
  options.size_preference = "smallest";
  EXPECT_NE(options.Check().find("size_preference"), std::string::npos);
}

// Which size wins: "smallest-unscaled" packs the 256 px crops of a large photo (more crop pairs,
// each consistent and disjoint), "larger" the widest; on a photo too small for 256 px crops both
// keep the same crops, the largest first.
TEST(GenerateCrops, SmallestUnscaledCropsRaiseTheYieldOnLargePhotos) {
  const std::vector<Correspondence> matches = TranslatedMatches(1920, 1440, 8);
  CropOptions unscaled;  // the default
  CropOptions larger;
  larger.size_preference = "larger";
  const PairCrops a = GenerateCrops(matches, 1920, 1440, 1920, 1440, unscaled);
  const PairCrops b = GenerateCrops(matches, 1920, 1440, 1920, 1440, larger);
  ASSERT_FALSE(b.crops.empty());
  EXPECT_GE(a.crops.size(), 2 * b.crops.size());
  EXPECT_EQ(b.crops[0].rect1.width(), 720);
  for (size_t i = 0; i < a.crops.size(); ++i) {
    EXPECT_EQ(a.crops[i].rect1.width(), 256);
    EXPECT_NEAR(a.crops[i].rect2.left, a.crops[i].rect1.left - 60, 1);
    EXPECT_NEAR(a.crops[i].rect2.top, a.crops[i].rect1.top + 40, 1);
    for (size_t j = 0; j < i; ++j) EXPECT_FALSE(a.crops[i].rect1.Overlaps(a.crops[j].rect1));
  }
  const std::vector<Correspondence> small = TranslatedMatches();
  const PairCrops c = GenerateCrops(small, 640, 480, 640, 480, unscaled);
  const PairCrops d = GenerateCrops(small, 640, 480, 640, 480, larger);
  ASSERT_EQ(c.crops.size(), d.crops.size());
  for (size_t i = 0; i < c.crops.size(); ++i) EXPECT_EQ(c.crops[i].rect1, d.crops[i].rect1);
  EXPECT_EQ(c.crops[0].rect1.width(), 240);
}

// The fit recovers any in-plane rotation (not only quarter turns) and reports the nearest quarter
// turn, from a prior that is off by up to 45 degrees.
TEST(FitMatchingCrop, RecoversFreeRotation) {
  for (int angle : {-40, -17, 25, 57, 130, -150}) {
    SCOPED_TRACE("angle " + std::to_string(angle));
    const CropRect rect1{200, 150, 400, 350};
    const auto matches = SimilarityMatches({300, 250}, {500, 400}, 0.8f, angle, 800, 600, 1000, 800,
                                           0.2, 3000, 40 + angle);
    std::vector<Correspondence> inside;
    for (const auto& c : matches)
      if (rect1.Contains(c.pixel1)) inside.push_back(c);
    CropPair crop;
    std::string reason;
    const double prior = NearestQuarterTurnDeg(angle) + (angle % 2 ? 20 : -20);
    ASSERT_TRUE(FitMatchingCrop(inside, rect1, prior, 1000, 800, CropOptions(), &crop, &reason))
        << reason;
    EXPECT_NEAR(crop.angle_deg, angle, 0.5);
    EXPECT_NEAR(crop.scale, 0.8, 0.01);
    EXPECT_EQ(crop.rotation_deg, NearestQuarterTurnDeg(angle));
    EXPECT_NEAR(0.5 * (crop.rect2.left + crop.rect2.right), 500, 1.0);
    EXPECT_GT(crop.quality, 0.75);
  }
  EXPECT_EQ(NearestQuarterTurnDeg(44), 0);
  EXPECT_EQ(NearestQuarterTurnDeg(46), 90);
  EXPECT_EQ(NearestQuarterTurnDeg(-46), 270);
  EXPECT_EQ(NearestQuarterTurnDeg(179), 180);
}

// Densified matches are no verified evidence: a pair with nothing else is skipped for it.
TEST(GenerateCrops, DensifiedMatchesAloneDoNotPassTheGate) {
  auto matches = SimilarityMatches({320, 240}, {320, 240}, 1.0f, 0, 640, 480, 640, 480, 0, 400, 9);
  for (auto& c : matches) c.kind = MatchKind::kDensified;
  EXPECT_EQ(GenerateCrops(matches, 640, 480, 640, 480, CropOptions()).skip_reason,
            "too few verified correspondences");
  for (size_t k = 0; k < 40; ++k) matches[k].kind = MatchKind::kTrack;
  EXPECT_EQ(GenerateCrops(matches, 640, 480, 640, 480, CropOptions()).skip_reason, "");
}

TEST(CropOptions, CheckNamesTheField) {
  CropOptions options;
  EXPECT_EQ(options.Check(), "");
  options.min_inlier_share = 2;
  EXPECT_NE(options.Check().find("min_inlier_share"), std::string::npos);
}

// A textured image and a copy turned clockwise by 90 degrees: matching finds the quarter turn, and
// the extracted crop 2, turned back as CroCo does, shows what crop 1 shows.
TEST(MatchImagesAndExtract, QuarterTurnIsFoundAndUndone) {
  const cv::Mat image1 = RandomDiscs(360, 480, cv::Scalar(90, 110, 130), 400, 3, 18, 5);
  cv::Mat image2;
  cv::rotate(image1, image2, cv::ROTATE_90_CLOCKWISE);
  ImageMatchingStats stats;
  const auto matches = MatchImages(image1, image2, ImageMatchingOptions(), &stats);
  ASSERT_GT(matches.size(), 200u) << stats.keypoints1 << " keypoints, " << stats.ratio_matches
                                  << " matches";
  // Every match agrees with the true mapping (x, y) -> (h - y, x) in continuous coordinates.
  int good = 0;
  for (const auto& c : matches)
    if ((c.pixel2 - Eigen::Vector2f(image1.rows - c.pixel1.y(), c.pixel1.x())).norm() < 2.0f)
      ++good;
  EXPECT_GT(good, 0.95 * matches.size());
  EXPECT_GT(stats.densified, 0);
  CropOptions options;
  const PairCrops crops =
      GenerateCrops(matches, image1.cols, image1.rows, image2.cols, image2.rows, options);
  ASSERT_TRUE(crops.skip_reason.empty()) << crops.skip_reason;
  EXPECT_EQ(crops.rotation_deg, 90);
  for (const CropPair& c : crops.crops) {
    const cv::Mat crop1 = PrepareCrop(image1, c.rect1, 0, 256);
    const cv::Mat crop2 = PrepareCrop(image2, c.rect2, c.rotation_deg, 256);
    cv::Mat difference;
    cv::absdiff(crop1, crop2, difference);
    EXPECT_LT(cv::mean(difference)[0], 8.0) << "crop at " << c.rect1.left << "," << c.rect1.top;
    // Without the turn the crops disagree.
    cv::absdiff(crop1, PrepareCrop(image2, c.rect2, 0, 256), difference);
    EXPECT_GT(cv::mean(difference)[0], 20.0);
  }
}

// The held-out tracks are a fixed part of the point ids, the same for every pair and run; shared
// tracks split by it; a crop is scored on the co-visible observations inside it.
TEST(Tracks, HoldOutSplitAndCropScore) {
  int held = 0;
  for (int64_t id = 0; id < 20000; ++id) held += IsHeldOutTrack(id, 0.25);
  EXPECT_NEAR(held / 20000.0, 0.25, 0.01);
  EXPECT_EQ(IsHeldOutTrack(12345, 0.25), IsHeldOutTrack(12345, 0.25));
  EXPECT_FALSE(IsHeldOutTrack(7, 0));

  std::vector<Observation> a, b;
  for (int64_t id = 0; id < 400; ++id) {
    a.push_back({Eigen::Vector2f(id % 20 * 10 + 5, id / 20 * 10 + 5), id});
    if (id % 2 == 0) b.push_back({Eigen::Vector2f(id % 20 * 10 + 105, id / 20 * 10 + 5), id});
  }
  b.push_back({Eigen::Vector2f(1, 1), 5000});
  NormaliseObservations(&a);
  NormaliseObservations(&b);
  const SharedTracks shared = ShareTracks(a, b, 0.25);
  EXPECT_EQ(shared.num_shared(), 200);
  EXPECT_GT(shared.held_out.size(), 30u);
  EXPECT_LT(shared.held_out.size(), 70u);
  // Scoring on all observations: crop 1 holds ids with x, y < 100 (100 observations, half seen by
  // image 2); crop 2 is the true translation (precision 1) or off by 50 px (2 of 5 columns inside).
  const SharedTracks all = ShareTracks(a, b, 0);
  const CropRect rect1{0, 0, 100, 100};
  const CropTrackScore right = ScoreCropWithTracks(a, all.fit, rect1, CropRect{100, 0, 200, 100});
  EXPECT_EQ(right.in_crop1, 100);
  EXPECT_EQ(right.covisible, 50);
  EXPECT_DOUBLE_EQ(*right.precision(), 1.0);
  EXPECT_DOUBLE_EQ(*right.covisible_share(), 0.5);
  const CropTrackScore off = ScoreCropWithTracks(a, all.fit, rect1, CropRect{150, 0, 250, 100});
  EXPECT_DOUBLE_EQ(*off.precision(), 0.4);  // 2 of its 5 co-visible columns stay inside
  EXPECT_FALSE(ScoreCropWithTracks(a, all.fit, CropRect{300, 300, 310, 310}, rect1).precision());
  // Agreement of matches with the tracks: a right match and a wrong one.
  const std::vector<Correspondence> matches = {{{5, 5}, {105, 5}}, {{25, 5}, {300, 300}}};
  const MatchAgreement agreement = AgreeWithTracks(matches, all.fit, 3, 5);
  EXPECT_EQ(agreement.checkable, 2);
  EXPECT_EQ(agreement.correct, 1);
}

// The SfM veto on the scores above: a right crop passes, a misplaced one and one whose tracks
// image 2 never observes are dropped with their reasons, a crop with too few observations is not
// judged.
TEST(Tracks, VetoDropsCropsTheFitTracksContradict) {
  TrackVetoOptions options;
  ASSERT_EQ(options.Check(), "");
  CropTrackScore right{100, 50, 50}, off{100, 50, 20}, unseen{56, 0, 0}, sparse{9, 0, 0},
      few_covisible{100, 6, 0}, rare{100, 3, 0};
  EXPECT_EQ(TrackVeto(right, options), "");
  EXPECT_EQ(TrackVeto(off, options), "tracks outside crop 2");
  EXPECT_EQ(TrackVeto(unseen, options), "tracks not seen in image 2");
  EXPECT_EQ(TrackVeto(sparse, options), "");
  EXPECT_EQ(TrackVeto(few_covisible, options), "tracks outside crop 2");
  EXPECT_EQ(TrackVeto(rare, options), "tracks not seen in image 2");  // 3 % co-visible
  // The model's geometry: the same observations' points projected into image 2 (in view, inside
  // crop 2). A crop its few co-visible tracks cannot judge is dropped when its points project
  // mostly elsewhere; too few points in view say nothing; --no-projected-veto turns it off.
  const CropTrackScore thin{100, 10, 10};
  const CropTrackScore projected_off{100, 40, 12}, projected_in{100, 40, 30},
      projected_few{100, 3, 0};
  EXPECT_EQ(TrackVeto(CropTrackScore{100, 6, 6}, options, &projected_off),
            "points project outside crop 2");
  EXPECT_EQ(TrackVeto(CropTrackScore{100, 6, 6}, options, &projected_in), "");
  EXPECT_EQ(TrackVeto(CropTrackScore{100, 6, 6}, options, &projected_few), "");
  EXPECT_EQ(TrackVeto(CropTrackScore{100, 6, 6}, options), "");
  EXPECT_EQ(TrackVeto(off, options, &projected_in), "tracks outside crop 2");  // tracks first
  options.projected = false;
  EXPECT_EQ(TrackVeto(thin, options, &projected_off), "");
  options.projected = true;
  options.min_projected_inside_share = 0.2;
  EXPECT_EQ(TrackVeto(thin, options, &projected_off), "");  // 30 % inside
  options.enabled = false;
  EXPECT_EQ(TrackVeto(unseen, options), "");
  options.min_inside_share = 2;
  EXPECT_NE(options.Check().find("min_inside_share"), std::string::npos);
  options.min_inside_share = 0.5;
  options.min_projected_inside_share = -1;
  EXPECT_NE(options.Check().find("min_projected_inside_share"), std::string::npos);
}

// Flat cells: a sky-like smooth gradient is flat, sensor-like noise of a few grey levels on it is
// still flat, texture is not; the share follows the part of the crop each covers.
TEST(Content, FlatShareMeasuresSkyAgainstTexture) {
  cv::Mat grey(600, 800, CV_8UC1);
  std::mt19937 random(3);
  std::uniform_int_distribution<int> noise(-2, 2), texture(0, 255);
  for (int y = 0; y < grey.rows; ++y)
    for (int x = 0; x < grey.cols; ++x)
      grey.at<uint8_t>(y, x) = x < 400 ? static_cast<uint8_t>(150 + y / 20 + noise(random))
                                       : static_cast<uint8_t>(texture(random));
  ContentOptions options;
  ASSERT_EQ(options.Check(), "");
  EXPECT_DOUBLE_EQ(MeasureContent(grey, CropRect{0, 0, 400, 400}, options).flat_share, 1.0);
  EXPECT_DOUBLE_EQ(MeasureContent(grey, CropRect{400, 0, 800, 400}, options).flat_share, 0.0);
  EXPECT_DOUBLE_EQ(MeasureContent(grey, CropRect{200, 100, 600, 500}, options).flat_share, 0.5);
  // Outside the image or an empty image: nothing measured.
  EXPECT_DOUBLE_EQ(MeasureContent(grey, CropRect{700, 0, 900, 200}, options).flat_share, 0.0);
  EXPECT_DOUBLE_EQ(MeasureContent(cv::Mat(), CropRect{0, 0, 10, 10}, options).flat_share, 0.0);
  options.grid = 0;
  EXPECT_NE(options.Check().find("grid"), std::string::npos);
}

// Orientation coherence: stripes of any direction (a ribbed mat) and a single straight edge are
// near 1 and vetoed as "one orientation"; a checkerboard, rings and noise, whose gradients run
// every way, are near 0 and kept; flat crops are "featureless" first, whatever their coherence.
TEST(Content, OrientationCoherenceFindsStripesAndSingleEdges) {
  const int side = 512;
  auto image = [&](auto&& grey_at) {
    cv::Mat grey(side, side, CV_8UC1);
    for (int y = 0; y < side; ++y)
      for (int x = 0; x < side; ++x)
        grey.at<uint8_t>(y, x) = static_cast<uint8_t>(std::clamp(grey_at(x, y), 0.0, 255.0));
    return grey;
  };
  const double kPi = 3.14159265358979;
  const CropRect whole{0, 0, side, side}, quarter{64, 96, 320, 352};
  ContentOptions options;
  ASSERT_EQ(options.Check(), "");
  for (const double angle_deg : {0.0, 30.0, 90.0, 135.0}) {
    SCOPED_TRACE(angle_deg);
    const double c = std::cos(angle_deg * kPi / 180), s = std::sin(angle_deg * kPi / 180);
    const cv::Mat ribs =
        image([&](int x, int y) { return 128 + 60 * std::sin(2 * kPi * (c * x + s * y) / 14); });
    EXPECT_GT(MeasureContent(ribs, whole, options).coherence, 0.95);
    EXPECT_GT(MeasureContent(ribs, quarter, options).coherence, 0.95);
    EXPECT_EQ(ContentVeto(MeasureContent(ribs, quarter, options), options), "one orientation");
  }
  // One straight edge across shading that runs the same way (not flat, one orientation).
  const cv::Mat edge = image([&](int x, int y) {
    const double u = x + 0.4 * y;
    return 40 + 0.25 * u + (u < 300 ? 0.0 : 80.0);
  });
  EXPECT_GT(MeasureContent(edge, whole, options).coherence, 0.9);
  EXPECT_EQ(ContentVeto(MeasureContent(edge, whole, options), options), "one orientation");
  const cv::Mat checker =
      image([&](int x, int y) { return ((x / 32 + y / 32) % 2) ? 200.0 : 50.0; });
  EXPECT_LT(MeasureContent(checker, quarter, options).coherence, 0.1);
  const cv::Mat rings = image(
      [&](int x, int y) { return 128 + 60 * std::sin(std::hypot(x - 200.0, y - 230.0) / 6); });
  EXPECT_LT(MeasureContent(rings, whole, options).coherence, 0.2);
  std::mt19937 random(5);
  std::uniform_int_distribution<int> texture(0, 255);
  const cv::Mat noise = image([&](int, int) { return static_cast<double>(texture(random)); });
  EXPECT_LT(MeasureContent(noise, whole, options).coherence, 0.1);
  EXPECT_EQ(ContentVeto(MeasureContent(noise, whole, options), options), "");
  // A flat crop: featureless, reported as such before its (noise-driven) coherence.
  const cv::Mat flat = image([&](int, int y) { return 120.0 + (y % 2); });
  EXPECT_EQ(ContentVeto(MeasureContent(flat, whole, options), options), "featureless");
  // Off: 1 keeps every crop, a disabled veto keeps everything; bounds are checked.
  options.max_coherence = 1;
  EXPECT_EQ(ContentVeto(MeasureContent(edge, whole, options), options), "");
  options.max_coherence = 0.8;
  options.enabled = false;
  EXPECT_EQ(ContentVeto(MeasureContent(flat, whole, options), options), "");
  options.max_coherence = 1.5;
  EXPECT_NE(options.Check().find("max_coherence"), std::string::npos);
  // Nothing measured outside the image or on an empty one.
  EXPECT_DOUBLE_EQ(MeasureContent(edge, CropRect{400, 0, 600, 200}, options).coherence, 0.0);
  EXPECT_DOUBLE_EQ(MeasureContent(cv::Mat(), whole, options).coherence, 0.0);
}

// A veto is asked about each crop before it is kept; a vetoed crop is counted by reason and frees
// its place; a pair whose every crop is vetoed is skipped with that reason.
TEST(GenerateCrops, VetoedCropsAreCountedAndReplaced) {
  const std::vector<Correspondence> matches = TranslatedMatches();
  CropOptions options;
  options.crop_shares = {0.5};
  const PairCrops plain = GenerateCrops(matches, 640, 480, 640, 480, options);
  ASSERT_GE(plain.crops.size(), 2u);
  const int first_left = plain.crops[0].rect1.left;
  const PairCrops vetoed =
      GenerateCrops(matches, 640, 480, 640, 480, options, [&](const CropPair& c) {
        return c.rect1.left == first_left ? std::string("left column") : std::string();
      });
  ASSERT_TRUE(vetoed.skip_reason.empty()) << vetoed.skip_reason;
  ASSERT_TRUE(vetoed.vetoed.count("left column"));
  EXPECT_GE(vetoed.vetoed.at("left column"), 1);
  for (const CropPair& c : vetoed.crops) EXPECT_NE(c.rect1.left, first_left);
  EXPECT_GE(vetoed.crops.size(), 1u);
  EXPECT_NE(vetoed.CandidateCounts().find("vetoed (left column)"), std::string::npos);
  const PairCrops none = GenerateCrops(matches, 640, 480, 640, 480, options,
                                       [](const CropPair&) { return std::string("sky"); });
  EXPECT_TRUE(none.crops.empty());
  EXPECT_EQ(none.skip_reason, "every crop vetoed: sky");
}

TEST(PrepareCrop, SizeInterpolationAndCounterClockwiseTurn) {
  cv::Mat image(400, 600, CV_8UC3, cv::Scalar(0, 0, 0));
  cv::rectangle(image, cv::Rect(100, 50, 40, 40), cv::Scalar(255, 255, 255),
                cv::FILLED);  // top-left of the crop
  const CropRect rect{100, 50, 300, 250};
  const cv::Mat plain = PrepareCrop(image, rect, 0, 64);
  ASSERT_EQ(plain.size(), cv::Size(64, 64));
  EXPECT_GT(plain.at<cv::Vec3b>(3, 3)[0], 200);
  // Counter-clockwise quarter turn (PIL's ROTATE_90): the top-left corner goes to the bottom-left.
  const cv::Mat turned = PrepareCrop(image, rect, 90, 64);
  EXPECT_GT(turned.at<cv::Vec3b>(60, 3)[0], 200);
  EXPECT_LT(turned.at<cv::Vec3b>(3, 3)[0], 50);
  // 180 and 270 (= -90).
  EXPECT_GT(PrepareCrop(image, rect, 180, 64).at<cv::Vec3b>(60, 60)[0], 200);
  EXPECT_GT(PrepareCrop(image, rect, -90, 64).at<cv::Vec3b>(3, 60)[0], 200);
  EXPECT_THROW(PrepareCrop(image, CropRect{500, 0, 700, 200}, 0, 64), std::logic_error);
}

TEST(TransposePixels, EqualsOpenCvsTransposeForEveryChannelCountAndBlockEdge) {
  for (int channels = 1; channels <= 4; ++channels)
    for (const cv::Size size :
         {cv::Size(1, 1), cv::Size(17, 5), cv::Size(33, 64), cv::Size(50, 31)}) {
      cv::Mat image(size, CV_8UC(channels));
      cv::randu(image, 0, 256);
      cv::Mat expected;
      cv::transpose(image, expected);
      const cv::Mat ours = TransposePixels(image);
      ASSERT_EQ(ours.size(), expected.size());
      EXPECT_EQ(cv::norm(ours, expected, cv::NORM_INF), 0) << channels << " " << size;
      // A region of a larger image (rows with padding between them).
      cv::Mat big(size.height + 3, size.width + 5, CV_8UC(channels));
      cv::randu(big, 0, 256);
      const cv::Mat region = big(cv::Rect(2, 1, size.width, size.height));
      cv::transpose(region, expected);
      EXPECT_EQ(cv::norm(TransposePixels(region), expected, cv::NORM_INF), 0);
    }
}

TEST(ResampleLikePil, IdentityConstantsAndAntialiasing) {
  cv::Mat image(40, 60, CV_8UC3);
  cv::randu(image, 0, 256);
  // Same size, whole box: the kernels sit on the pixel centres.
  EXPECT_EQ(cv::norm(ResampleLikePil(image, cv::Rect2d(0, 0, 60, 40), cv::Size(60, 40),
                                     ResampleFilter::kBicubic),
                     image, cv::NORM_INF),
            0);
  // A constant stays constant under both filters, shrinking or enlarging (weights sum to 1).
  const cv::Mat grey(50, 70, CV_8UC3, cv::Scalar(90, 140, 200));
  for (const ResampleFilter filter : {ResampleFilter::kBicubic, ResampleFilter::kLanczos})
    for (const cv::Size size : {cv::Size(16, 16), cv::Size(200, 90)})
      EXPECT_EQ(cv::norm(ResampleLikePil(grey, cv::Rect2d(3.5, 2.25, 40, 30), size, filter),
                         cv::Mat(size, CV_8UC3, cv::Scalar(90, 140, 200)), cv::NORM_INF),
                0);
  // Shrinking a one-pixel checkerboard by 4x averages it (the kernel widens with the factor)
  // instead of picking samples as a fixed-width kernel would.
  cv::Mat checker(64, 64, CV_8UC1);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) checker.at<uint8_t>(y, x) = ((x + y) % 2) ? 255 : 0;
  const cv::Mat small = ResampleLikePil(checker, cv::Rect2d(0, 0, 64, 64), cv::Size(16, 16),
                                        ResampleFilter::kLanczos);
  double lo, hi;
  cv::minMaxLoc(small(cv::Rect(2, 2, 12, 12)), &lo, &hi);
  EXPECT_GE(lo, 120);
  EXPECT_LE(hi, 135);
  EXPECT_THROW(
      ResampleLikePil(image, cv::Rect2d(50, 0, 20, 10), cv::Size(8, 8), ResampleFilter::kBicubic),
      std::logic_error);
}

TEST(ReducedDecode, ScaleKeepsEveryCropShrinkingAndFallsBackOffJpeg) {
  EXPECT_EQ(ReducedDecodeScale({}, 256), 1);
  EXPECT_EQ(ReducedDecodeScale({CropRect{0, 0, 511, 600}}, 256), 1);
  EXPECT_EQ(ReducedDecodeScale({CropRect{0, 0, 512, 600}}, 256), 2);
  EXPECT_EQ(ReducedDecodeScale({CropRect{0, 0, 1100, 1100}, CropRect{0, 0, 600, 2000}}, 256), 2);
  EXPECT_EQ(ReducedDecodeScale({CropRect{0, 0, 1024, 1024}}, 256), 4);
  EXPECT_EQ(ReducedDecodeScale({CropRect{0, 0, 9000, 9000}}, 256), 8);

  test::TempDir dir;
  cv::Mat image(301, 403, CV_8UC3);
  cv::randu(image, 0, 256);
  cv::GaussianBlur(image, image, cv::Size(0, 0), 3);
  const std::string jpeg = dir.File("a.jpg"), png = dir.File("a.png");
  WriteJpegAtomically(jpeg, image, 95);
  ASSERT_TRUE(cv::imwrite(png, image));
  // libjpeg's scaled output is ceil(size / scale); the full size comes from the header.
  const DecodedSource half = DecodeForCrops(jpeg, 2);
  EXPECT_EQ(half.scale, 2);
  EXPECT_EQ(half.bgr.size(), cv::Size(202, 151));
  EXPECT_EQ(half.full_width, 403);
  EXPECT_EQ(half.full_height, 301);
  EXPECT_EQ(half.transposed.size(), cv::Size(151, 202));
  // A crop from the half-size decode is close to the same crop from full size.
  const DecodedSource full = DecodeForCrops(jpeg, 1);
  const CropRect rect{7, 3, 7 + 290, 3 + 290};
  cv::Mat difference;
  cv::absdiff(PrepareCrop(half, rect, 90, 128), PrepareCrop(full, rect, 90, 128), difference);
  EXPECT_LT(cv::mean(difference)[0], 1.5);
  // Other formats decode at full size whatever the request.
  const DecodedSource from_png = DecodeForCrops(png, 4);
  EXPECT_EQ(from_png.scale, 1);
  EXPECT_EQ(from_png.bgr.size(), image.size());
  EXPECT_THROW(DecodeForCrops(dir.File("missing.jpg"), 1), DataError);
  WriteFileAtomically(dir.File("garbage.jpg"), "\xFF\xD8\xFF not a JPEG");
  EXPECT_THROW(DecodeForCrops(dir.File("garbage.jpg"), 2), DataError) << "its header is checked";
}

// ---- DecodeImageBgr against cv::imdecode ----

cv::Mat OpenCvDecode(const std::string& bytes, int flags) {
  return cv::imdecode(
      cv::Mat(1, static_cast<int>(bytes.size()), CV_8U, const_cast<char*>(bytes.data())),
      flags | cv::IMREAD_IGNORE_ORIENTATION);
}

// Largest per-channel difference of two images of one size and type; -1 if they differ in that.
int MaxDifference(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return -1;
  double most = 0;
  cv::minMaxLoc(cv::Mat(cv::abs(a - b)).reshape(1), nullptr, &most);
  return static_cast<int>(most);
}

// A PNG libpng writes from 8- or 16-bit rows: what OpenCV's encoder cannot make (palettes with
// transparency, grey + alpha, 1-bit grey, Adam7 interlacing).
std::string WritePng(int width, int height, int bit_depth, int color_type, bool interlaced,
                     const std::vector<uint8_t>& samples, const std::vector<png_color>& palette,
                     const std::vector<uint8_t>& palette_alpha) {
  std::string bytes;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png_create_info_struct(png);
  png_set_write_fn(
      png, &bytes,
      [](png_structp p, png_bytep data, png_size_t n) {
        static_cast<std::string*>(png_get_io_ptr(p))->append(reinterpret_cast<char*>(data), n);
      },
      nullptr);
  png_set_IHDR(png, info, width, height, bit_depth, color_type,
               interlaced ? PNG_INTERLACE_ADAM7 : PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  if (!palette.empty()) png_set_PLTE(png, info, palette.data(), static_cast<int>(palette.size()));
  if (!palette_alpha.empty())
    png_set_tRNS(png, info, palette_alpha.data(), static_cast<int>(palette_alpha.size()), nullptr);
  png_write_info(png, info);
  if (bit_depth == 16) png_set_swap(png);  // the samples are little-endian uint16
  const size_t row_bytes = samples.size() / height;
  std::vector<png_bytep> rows(height);
  for (int y = 0; y < height; ++y) rows[y] = const_cast<png_bytep>(samples.data()) + y * row_bytes;
  png_write_image(png, rows.data());
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return bytes;
}

// `pixels` (8-bit, 3 channels as BGR or 4 as CMYK) encoded by libjpeg: baseline, or progressive
// (libjpeg's default progression, several scans). CMYK as Photoshop writes it (Adobe marker,
// inverted samples).
std::string LibjpegEncode(const cv::Mat& pixels, bool progressive) {
  jpeg_compress_struct info;
  jpeg_error_mgr error;
  info.err = jpeg_std_error(&error);
  jpeg_create_compress(&info);
  unsigned char* data = nullptr;
  unsigned long size = 0;
  jpeg_mem_dest(&info, &data, &size);
  info.image_width = pixels.cols;
  info.image_height = pixels.rows;
  info.input_components = pixels.channels();
  info.in_color_space = pixels.channels() == 4 ? JCS_CMYK : JCS_EXT_BGR;
  jpeg_set_defaults(&info);
  jpeg_set_quality(&info, 90, TRUE);
  if (progressive) jpeg_simple_progression(&info);
  jpeg_start_compress(&info, TRUE);
  while (info.next_scanline < info.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(pixels.ptr<uchar>(static_cast<int>(info.next_scanline)));
    jpeg_write_scanlines(&info, &row, 1);
  }
  jpeg_finish_compress(&info);
  jpeg_destroy_compress(&info);
  std::string bytes(reinterpret_cast<char*>(data), size);
  std::free(data);
  return bytes;
}

TEST(DecodeImageBgr, EqualsOpenCvOnRealPhotosAtEveryScale) {
  const std::filesystem::path folder =
      std::filesystem::path(test::FixturesDir()) / "real-photos/megadepth-layout/0001/images";
  int photos = 0;
  for (const auto& entry : std::filesystem::directory_iterator(folder)) {
    const std::string bytes = ReadFileToString(entry.path().string());
    for (const auto& [scale, flag] :
         std::vector<std::pair<int, int>>{{1, cv::IMREAD_COLOR},
                                          {2, cv::IMREAD_REDUCED_COLOR_2},
                                          {4, cv::IMREAD_REDUCED_COLOR_4},
                                          {8, cv::IMREAD_REDUCED_COLOR_8}}) {
      const DecodedImage ours = DecodeImageBgr(bytes, scale);
      const cv::Mat theirs = OpenCvDecode(bytes, flag);
      ASSERT_TRUE(ours.error.empty()) << entry.path() << ": " << ours.error;
      EXPECT_EQ(ours.scale, scale);
      EXPECT_EQ(MaxDifference(ours.bgr, theirs), 0) << entry.path() << " at 1/" << scale;
      const cv::Mat full = OpenCvDecode(bytes, cv::IMREAD_COLOR);
      EXPECT_EQ(ours.full_width, full.cols);
      EXPECT_EQ(ours.full_height, full.rows);
    }
    ++photos;
  }
  EXPECT_EQ(photos, 10);
  // A greyscale and a CMYK JPEG, as OpenCV reads them.
  cv::Mat grey(37, 53, CV_8UC1);
  cv::randu(grey, 0, 256);
  std::vector<uchar> encoded;
  ASSERT_TRUE(cv::imencode(".jpg", grey, encoded));
  const std::string grey_jpeg(encoded.begin(), encoded.end());
  for (const int scale : {1, 2}) {
    EXPECT_EQ(MaxDifference(DecodeImageBgr(grey_jpeg, scale).bgr,
                            OpenCvDecode(grey_jpeg, scale == 1 ? cv::IMREAD_COLOR
                                                               : cv::IMREAD_REDUCED_COLOR_2)),
              0)
        << "grey at 1/" << scale;
  }
  cv::Mat cmyk(29, 41, CV_8UC4);
  cv::randu(cmyk, 0, 256);
  const std::string cmyk_jpeg = LibjpegEncode(cmyk, /*progressive=*/false);
  const DecodedImage from_cmyk = DecodeImageBgr(cmyk_jpeg);
  ASSERT_TRUE(from_cmyk.error.empty()) << from_cmyk.error;
  EXPECT_EQ(MaxDifference(from_cmyk.bgr, OpenCvDecode(cmyk_jpeg, cv::IMREAD_COLOR)), 0) << "CMYK";
}

TEST(DecodeImageBgr, EqualsOpenCvOnEveryPngKind) {
  std::mt19937 random(7);
  std::uniform_int_distribution<int> byte(0, 255);
  const int w = 23, h = 17;
  auto samples = [&](size_t n) {
    std::vector<uint8_t> v(n);
    for (uint8_t& x : v) x = static_cast<uint8_t>(byte(random));
    return v;
  };
  struct Case {
    const char* name;
    std::string bytes;
  };
  std::vector<Case> cases;
  for (const int channels : {1, 3, 4}) {
    for (const int depth : {CV_8U, CV_16U}) {
      cv::Mat image(h, w, CV_MAKETYPE(depth, channels));
      cv::randu(image, 0, depth == CV_8U ? 256 : 65536);
      std::vector<uchar> encoded;
      ASSERT_TRUE(cv::imencode(".png", image, encoded));
      cases.push_back({"OpenCV's encoder", std::string(encoded.begin(), encoded.end())});
    }
  }
  std::vector<png_color> palette(16);
  for (png_color& c : palette)
    c = {static_cast<png_byte>(byte(random)), static_cast<png_byte>(byte(random)),
         static_cast<png_byte>(byte(random))};
  std::vector<uint8_t> indices(w * h);
  for (uint8_t& i : indices) i = static_cast<uint8_t>(byte(random) % 16);
  cases.push_back(
      {"palette", WritePng(w, h, 8, PNG_COLOR_TYPE_PALETTE, false, indices, palette, {})});
  cases.push_back({"palette + transparency, interlaced",
                   WritePng(w, h, 8, PNG_COLOR_TYPE_PALETTE, true, indices, palette,
                            std::vector<uint8_t>(16, 100))});
  cases.push_back({"grey + alpha", WritePng(w, h, 8, PNG_COLOR_TYPE_GRAY_ALPHA, false,
                                            samples(w * h * 2), {}, {})});
  cases.push_back({"grey + alpha, 16-bit", WritePng(w, h, 16, PNG_COLOR_TYPE_GRAY_ALPHA, false,
                                                    samples(w * h * 4), {}, {})});
  cases.push_back({"1-bit grey", WritePng(w, h, 1, PNG_COLOR_TYPE_GRAY, false,
                                          samples(((w + 7) / 8) * h), {}, {})});
  cases.push_back(
      {"RGB, interlaced", WritePng(w, h, 8, PNG_COLOR_TYPE_RGB, true, samples(w * h * 3), {}, {})});
  for (const Case& c : cases) {
    const DecodedImage ours = DecodeImageBgr(c.bytes, 4);
    ASSERT_TRUE(ours.error.empty()) << c.name << ": " << ours.error;
    EXPECT_EQ(ours.scale, 1) << "PNGs decode at full size";
    EXPECT_EQ(ours.full_width, w);
    EXPECT_EQ(ours.full_height, h);
    EXPECT_EQ(MaxDifference(ours.bgr, OpenCvDecode(c.bytes, cv::IMREAD_COLOR)), 0) << c.name;
  }
}

TEST(DecodeImageBgr, DamagedDataIsAnErrorWithTheDecodersReason) {
  const std::filesystem::path photo =
      std::filesystem::path(test::FixturesDir()) /
      "real-photos/megadepth-layout/0001/images/03903474_1471484089.jpg";
  const std::string jpeg = ReadFileToString(photo.string());
  // Cut short: libjpeg would fill the rest with grey (and OpenCV return that); here it fails.
  const DecodedImage cut = DecodeImageBgr(jpeg.substr(0, jpeg.size() / 2), 2);
  EXPECT_TRUE(cut.bgr.empty());
  EXPECT_NE(cut.error.find("truncated"), std::string::npos) << cut.error;
  EXPECT_FALSE(OpenCvDecode(jpeg.substr(0, jpeg.size() / 2), cv::IMREAD_COLOR).empty())
      << "what OpenCV does with it";
  EXPECT_NE(DecodeImageBgr("\xFF\xD8\xFF not a JPEG").error.find("JPEG: "), std::string::npos);
  cv::Mat image(40, 30, CV_8UC3, cv::Scalar(1, 2, 3));
  std::vector<uchar> encoded;
  ASSERT_TRUE(cv::imencode(".png", image, encoded));
  const std::string png(encoded.begin(), encoded.end());
  for (const size_t keep : {size_t(20), png.size() / 2, png.size() - 13}) {
    const DecodedImage damaged = DecodeImageBgr(png.substr(0, keep));
    EXPECT_TRUE(damaged.bgr.empty()) << keep;
    EXPECT_EQ(damaged.error.rfind("PNG: ", 0), 0u) << damaged.error;
  }
  std::string bad_crc = png;
  bad_crc[bad_crc.size() / 2] ^= 0x55;  // inside the image data
  EXPECT_TRUE(DecodeImageBgr(bad_crc).bgr.empty());
  EXPECT_EQ(DecodeImageBgr("GIF89a....").error, "neither a JPEG nor a PNG");
  EXPECT_EQ(DecodeImageBgr("").error, "neither a JPEG nor a PNG");
  EXPECT_THROW(DecodeImageBgr(png, 3), std::logic_error);
}

// The grey decode the crop stage matches on is cv::imread's IMREAD_GRAYSCALE, pixel for pixel.
TEST(DecodeImageGrey, EqualsOpenCvGreyscaleOnRealPhotosAndPngKinds) {
  const std::filesystem::path folder =
      std::filesystem::path(test::FixturesDir()) / "real-photos/megadepth-layout/0001/images";
  int photos = 0;
  for (const auto& entry : std::filesystem::directory_iterator(folder)) {
    const std::string bytes = ReadFileToString(entry.path().string());
    const DecodedImage ours = DecodeImageGrey(bytes);
    ASSERT_TRUE(ours.error.empty()) << entry.path() << ": " << ours.error;
    EXPECT_TRUE(ours.bgr.empty());
    EXPECT_EQ(MaxDifference(ours.grey, OpenCvDecode(bytes, cv::IMREAD_GRAYSCALE)), 0)
        << entry.path();
    ++photos;
  }
  EXPECT_EQ(photos, 10);
  std::mt19937 random(11);
  for (const int channels : {1, 3, 4}) {
    cv::Mat image(19, 27, CV_8UC(channels));
    cv::randu(image, 0, 256);
    std::vector<uchar> encoded;
    ASSERT_TRUE(cv::imencode(".png", image, encoded));
    const std::string png(encoded.begin(), encoded.end());
    EXPECT_EQ(MaxDifference(DecodeImageGrey(png).grey, OpenCvDecode(png, cv::IMREAD_GRAYSCALE)), 0)
        << channels << " channels";
  }
  const std::string cut = ReadFileToString((folder / "03903474_1471484089.jpg").string());
  const DecodedImage damaged = DecodeImageGrey(cut.substr(0, cut.size() / 2));
  EXPECT_TRUE(damaged.grey.empty()) << "a truncated JPEG is an error, not grey-filled pixels";
  EXPECT_NE(damaged.error.find("truncated"), std::string::npos) << damaged.error;
}

// A progressive JPEG of noise.
std::string ProgressiveJpeg(int width, int height) {
  cv::Mat image(height, width, CV_8UC3);
  cv::randu(image, 0, 256);
  return LibjpegEncode(image, /*progressive=*/true);
}

// Offsets of a JPEG's markers of one kind (0xDA: start of scan, 0xC2: progressive frame).
std::vector<size_t> MarkerOffsets(const std::string& jpeg, unsigned char marker) {
  std::vector<size_t> at;
  for (size_t k = 0; k + 1 < jpeg.size(); ++k)
    if (static_cast<unsigned char>(jpeg[k]) == 0xFF &&
        static_cast<unsigned char>(jpeg[k + 1]) == marker)
      at.push_back(k);
  return at;
}

// A field of /proc/self/status in MB (VmRSS: resident now; VmHWM: its peak).
double StatusMegabytes(const char* field) {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);)
    if (line.rfind(field, 0) == 0) return std::atof(line.c_str() + std::strlen(field)) / 1024.0;
  return 0;
}

// What `work` adds to the peak resident memory (MB), run in a child process (whose peak starts at
// the memory it shares with this one: under AddressSanitizer several hundred MB), and whether it
// returned true there.
std::pair<double, bool> PeakMegabytesOf(const std::function<bool()>& work) {
  int fds[2];
  if (pipe(fds) != 0) return {-1, false};
  const pid_t pid = fork();
  if (pid == 0) {
    const double before = StatusMegabytes("VmRSS:");
    const bool ok = work();
    const double added = StatusMegabytes("VmHWM:") - before;
    if (write(fds[1], &added, sizeof added) != sizeof added) _exit(2);
    _exit(ok ? 0 : 1);
  }
  close(fds[1]);
  double added = -1;
  if (read(fds[0], &added, sizeof added) != sizeof added) added = -1;
  close(fds[0]);
  int status = 0;
  waitpid(pid, &status, 0);
  return {added, WIFEXITED(status) && WEXITSTATUS(status) == 0};
}

// Decompression bombs and other hostile files are refused from their headers, in bounded memory
// and time: a 300-byte progressive JPEG declaring 12000x12000 (libjpeg would allocate a 432 MB
// coefficient buffer), one scan repeated thousands of times, a tiny PNG declaring 20000x20000, a
// sparse 1.5 GB file with a JPEG's header; and libjpeg's memory limit is honoured.
TEST(DecodeLimits, HostileImagesAreRefusedFromTheirHeadersInBoundedMemory) {
  test::TempDir dir;
  // The bomb: a small progressive JPEG whose frame header is made to say 12000x12000 (under the
  // pixel limit: its 432 MB coefficient buffer is what it aims at), cut after its first scan's
  // header.
  std::string bomb = ProgressiveJpeg(16, 16);
  const std::vector<size_t> sof = MarkerOffsets(bomb, 0xC2), sos = MarkerOffsets(bomb, 0xDA);
  ASSERT_EQ(sof.size(), 1u);
  ASSERT_GE(sos.size(), 3u) << "a progressive file has several scans";
  for (const size_t k : {sof[0] + 5, sof[0] + 7}) {
    bomb[k] = 0x2E;
    bomb[k + 1] = static_cast<char>(0xE0);
  }
  bomb = bomb.substr(0, sos[0] + 40) + "\xFF\xD9";
  ASSERT_LT(bomb.size(), 400u);
  const auto start = std::chrono::steady_clock::now();
  const auto [bomb_mb, bomb_refused] = PeakMegabytesOf([&] {
    const DecodedImage decoded = DecodeImageBgr(bomb);
    return decoded.bgr.empty() && decoded.error.find("12000x12000") != std::string::npos;
  });
  EXPECT_TRUE(bomb_refused);
  EXPECT_GE(bomb_mb, 0) << "measured";
  EXPECT_LT(bomb_mb, 400) << "peak memory decoding the bomb";
  test::WriteText(dir.File("bomb.jpg"), bomb);
  try {
    ReadImageHeader(dir.File("bomb.jpg"));
    ADD_FAILURE() << "the bomb's header was accepted";
  } catch (const DataError& error) {
    EXPECT_NE(std::string(error.what()).find("(truncated or crafted)"), std::string::npos)
        << error.what();
  }
  EXPECT_THROW(DecodeForCrops(dir.File("bomb.jpg"), 1), DataError);

  // One scan repeated 5000 times (each is decoded in full): stopped at the scan limit.
  const std::string progressive = ProgressiveJpeg(64, 64);
  const std::vector<size_t> scans = MarkerOffsets(progressive, 0xDA);
  std::string repeated = progressive.substr(0, scans[1]);
  const std::string first_scan = progressive.substr(scans[0], scans[1] - scans[0]);
  for (int k = 0; k < 5000; ++k) repeated += first_scan;
  repeated += progressive.substr(scans[1]);
  const auto scans_start = std::chrono::steady_clock::now();
  const DecodedImage stopped = DecodeImageBgr(repeated);
  const double scans_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - scans_start).count();
  EXPECT_TRUE(stopped.bgr.empty());
  EXPECT_NE(stopped.error.find("more than 100 scans"), std::string::npos) << stopped.error;
  DecodeLimits unlimited;
  unlimited.max_jpeg_scans = 1 << 30;
  EXPECT_FALSE(DecodeImageBgr(repeated, 1, unlimited).bgr.empty())
      << "without the limit libjpeg decodes it (warning about the progression)";
  EXPECT_FALSE(DecodeImageBgr(progressive).bgr.empty());

  // libjpeg's own memory limit (its whole-image coefficient buffer) is in force.
  const std::string big = ProgressiveJpeg(512, 512);
  DecodeLimits small;
  small.max_decoder_bytes = 256 << 10;
  const DecodedImage refused = DecodeImageBgr(big, 1, small);
  EXPECT_TRUE(refused.bgr.empty()) << "a 1.5 MB coefficient buffer under a 256 KB limit";
  EXPECT_FALSE(refused.error.empty());
  EXPECT_FALSE(DecodeImageBgr(big).bgr.empty());

  // A PNG of a few bytes declaring 20000x20000.
  cv::Mat tiny(2, 2, CV_8UC3, cv::Scalar(9, 9, 9));
  std::vector<uchar> encoded;
  ASSERT_TRUE(cv::imencode(".png", tiny, encoded));
  std::string png(encoded.begin(), encoded.end());
  for (const size_t k : {size_t(16), size_t(20)}) {
    png[k] = 0;
    png[k + 1] = 0;
    png[k + 2] = 0x4E;
    png[k + 3] = 0x20;  // 20000
  }
  uint32_t crc = 0xFFFFFFFFu;  // the IHDR chunk's CRC-32 (over its type and data) made to match
  for (size_t k = 12; k < 29; ++k) {
    crc ^= static_cast<unsigned char>(png[k]);
    for (int bit = 0; bit < 8; ++bit) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  crc ^= 0xFFFFFFFFu;
  for (int k = 0; k < 4; ++k) png[29 + k] = static_cast<char>(crc >> (24 - 8 * k));
  const auto [png_mb, png_refused] = PeakMegabytesOf([&] {
    const DecodedImage decoded = DecodeImageBgr(png);
    return decoded.bgr.empty() && decoded.error.find("20000x20000") != std::string::npos;
  });
  EXPECT_TRUE(png_refused);
  EXPECT_GE(png_mb, 0);
  EXPECT_LT(png_mb, 400);
  test::WriteText(dir.File("bomb.png"), png);
  EXPECT_THROW(ReadImageHeader(dir.File("bomb.png")), DataError);
  EXPECT_THROW(DecodeForCrops(dir.File("bomb.png"), 1), DataError);

  // A sparse 1.5 GB file that starts as a real photo: refused without reading it.
  const std::string photo = ReadFileToString(
      test::FixturesDir() + "/real-photos/megadepth-layout/0001/images/03903474_1471484089.jpg");
  test::WriteText(dir.File("sparse.jpg"), photo);
  std::filesystem::resize_file(dir.File("sparse.jpg"), uintmax_t{1536} << 20);
  const auto [sparse_mb, sparse_refused] = PeakMegabytesOf([&] {
    try {
      DecodeForCrops(dir.File("sparse.jpg"), 1);
    } catch (const DataError& error) {
      return std::string(error.what()).find("far more than a JPEG") != std::string::npos;
    }
    return false;
  });
  EXPECT_TRUE(sparse_refused);
  EXPECT_GE(sparse_mb, 0);
  EXPECT_LT(sparse_mb, 400);
  std::printf(
      "[figures] hostile images: progressive bomb (%zu bytes declaring 12000x12000) refused adding "
      "%.0f MB; %zu-byte JPEG of 5001 scans stopped in %.3f s; 20000x20000 PNG header refused "
      "adding %.0f MB; sparse 1.5 GB file refused adding %.0f MB (to the peak resident memory, "
      "each decode in its own process)\n",
      bomb.size(), bomb_mb, repeated.size(), scans_s, png_mb, sparse_mb);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 20);
}

// An image too large for a transposed copy keeps one copy of its pixels; its crops are the same.
TEST(DecodeForCrops, LargeImagesKeepOneCopyAndCropTheSame) {
  test::TempDir dir;
  cv::Mat image(5800, 5800, CV_8UC3);
  cv::randu(image, 0, 256);
  cv::GaussianBlur(image, image, cv::Size(9, 9), 3);
  ASSERT_GT(image.total() * image.elemSize(), kMaxTransposedBytes);
  WriteFileAtomically(dir.File("large.jpg"), EncodeJpeg(image, 80));
  const DecodedSource source = DecodeForCrops(dir.File("large.jpg"), 1);
  ASSERT_FALSE(source.bgr.empty()) << source.error;
  EXPECT_TRUE(source.transposed.empty());
  const CropRect rect{100, 200, 100 + 1024, 200 + 1024};
  EXPECT_EQ(
      MaxDifference(PrepareCrop(source, rect, 90, 256), PrepareCrop(source.bgr, rect, 90, 256)), 0);
}

TEST(EncodeJpeg, RoundTripsWithinQualityNoiseAndRejectsBadInput) {
  // Left half blue, right half red (BGR): the channel order survives the round trip.
  cv::Mat image(64, 48, CV_8UC3, cv::Scalar(200, 30, 20));
  image(cv::Rect(24, 0, 24, 64)).setTo(cv::Scalar(20, 30, 200));
  const std::string bytes = EncodeJpeg(image, 95);
  const cv::Mat decoded = cv::imdecode(
      cv::Mat(1, static_cast<int>(bytes.size()), CV_8U, const_cast<char*>(bytes.data())),
      cv::IMREAD_COLOR);
  ASSERT_EQ(decoded.size(), image.size());
  for (const cv::Point at : {cv::Point(8, 32), cv::Point(40, 32)})
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(decoded.at<cv::Vec3b>(at)[c], image.at<cv::Vec3b>(at)[c], 4) << at << c;
  EXPECT_THROW(EncodeJpeg(image, 0), std::logic_error);
  EXPECT_THROW(EncodeJpeg(cv::Mat(8, 8, CV_8UC1), 90), std::logic_error);
}

TEST(CropFileStem, NamedByWhatTheCropIsNotByIds) {
  const CropRect a{10, 20, 110, 120}, b{30, 40, 130, 140};
  const std::string stem = CropFileStem("d", "s", "x.jpg", "y.jpg", a, b, 0);
  ASSERT_EQ(stem.size(), 3u + 1 + 16);
  EXPECT_EQ(stem.substr(0, 4), stem.substr(4, 3) + "/");
  // The same crop always has the same name; any change of what it is changes it.
  EXPECT_EQ(CropFileStem("d", "s", "x.jpg", "y.jpg", a, b, 0), stem);
  EXPECT_EQ(CropFileStem("d", "s", "x.jpg", "y.jpg", a, b, 30), stem);  // snaps to no rotation
  std::set<std::string> others = {stem};
  others.insert(CropFileStem("e", "s", "x.jpg", "y.jpg", a, b, 0));
  others.insert(CropFileStem("d", "t", "x.jpg", "y.jpg", a, b, 0));
  others.insert(CropFileStem("d", "s", "y.jpg", "x.jpg", a, b, 0));
  others.insert(CropFileStem("d", "s", "x.jpg", "y.jpg", b, a, 0));
  others.insert(CropFileStem("d", "s", "x.jpg", "y.jpg", a, b, 90));
  others.insert(CropFileStem("d", "s", "x.jpg", "y.jpg", a, CropRect{30, 40, 130, 141}, 0));
  // Field boundaries are unambiguous: ("ds", "") differs from ("d", "s").
  others.insert(CropFileStem("ds", "", "x.jpg", "y.jpg", a, b, 0));
  EXPECT_EQ(others.size(), 8u);
}

TEST(InverseQuarterTurn, UndoesTheSnappedRotation) {
  EXPECT_EQ(InverseQuarterTurn(0), 0);
  EXPECT_EQ(InverseQuarterTurn(90), 270);
  EXPECT_EQ(InverseQuarterTurn(-90), 90);
  EXPECT_EQ(InverseQuarterTurn(180), 180);
  EXPECT_EQ(InverseQuarterTurn(45), 0);
  // Turning crop 2 by r and then the swapped pair's crop 2 by the inverse gives the same geometry:
  // the images' relative orientation is (r + inverse) % 360 == 0.
  for (int r : {0, 90, 180, 270, -90, 100, -170})
    EXPECT_EQ((SnapRotationDeg(r) + InverseQuarterTurn(r)) % 360, 0) << r;
}

TEST(CropsRelease, RoundTripAndErrorsNameFileAndLine) {
  test::TempDir dir;
  std::vector<ReleaseCropPair> pairs(2);
  pairs[0] = {"0000/images/a.jpg", "0000/images/b.jpg", 0, {{{1, 2, 101, 102}, {5, 6, 205, 206}}}};
  pairs[1] = {"0001/images/c.jpg",
              "0001/images/d.jpg",
              -93,
              {{{0, 0, 50, 50}, {10, 10, 60, 60}}, {{50, 0, 100, 50}, {60, 0, 110, 50}}}};
  WriteCropsRelease(dir.File("crops.txt"), pairs);
  const std::string text = ReadFileToString(dir.File("crops.txt"));
  // CroCo's order on crop lines: l1, r1, t1, b1, l2, r2, t2, b2.
  EXPECT_NE(text.find("0000/images/a.jpg, 0000/images/b.jpg, 0\n1, 101, 2, 102, 5, 205, 6, 206\n"),
            std::string::npos)
      << text;
  const auto back = ReadCropsRelease(dir.File("crops.txt"));
  ASSERT_EQ(back.size(), 2u);
  EXPECT_EQ(back[1].rotation_deg, -93);
  ASSERT_EQ(back[1].crops.size(), 2u);
  EXPECT_EQ(back[1].crops[1].second, (CropRect{60, 0, 110, 50}));
  EXPECT_EQ(back[0].image2, "0000/images/b.jpg");

  const std::vector<std::pair<std::string, std::string>> bad = {
      {"1, 2, 3, 4, 5, 6, 7, 8\n", "line 1: crop line before any pair header"},
      {"a.jpg, b.jpg\n", "line 1: a pair header needs 3 fields"},
      {"a.jpg, b.jpg, x\n", "line 1: rotation 'x' is not an integer"},
      {"# c\na.jpg, b.jpg, 0\n1, 2, 3, 4, 5, 6, 7\n", "line 3: a crop line needs 8 fields"},
      {"a.jpg, b.jpg, 0\n1, 2, 3, 4, 5, 6, 7, 8, 9\n", "line 2: a crop line needs 8 integers"},
      {"a.jpg, b.jpg, 0\n1, 2, 3, 4, 5, 6, 7, z\n", "line 2: field 8 'z' is not an integer"},
      {"a.jpg, b.jpg, 0\n5, 2, 3, 4, 5, 6, 7, 8\n", "line 2: empty crop rectangle"},
  };
  for (const auto& [contents, expected] : bad) {
    test::WriteText(dir.File("bad.txt"), contents);
    try {
      ReadCropsRelease(dir.File("bad.txt"));
      ADD_FAILURE() << "expected a DataError for " << contents;
    } catch (const DataError& e) {
      EXPECT_NE(std::string(e.what()).find("bad.txt:" + expected), std::string::npos) << e.what();
    }
  }
  EXPECT_THROW(ReadCropsRelease(dir.File("missing.txt")), DataError);
  pairs[0].image1 = "odd, name.jpg";
  EXPECT_THROW(WriteCropsRelease(dir.File("x.txt"), pairs), DataError);
}

}  // namespace
}  // namespace xvc
