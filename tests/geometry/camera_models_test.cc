#include "geometry/camera_models.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/calib3d.hpp>
#include <random>

#include "tests/test_util.h"

namespace xvc {
namespace {

std::vector<Eigen::Vector3d> RandomPoints(int n) {
  std::vector<Eigen::Vector3d> points;
  std::uniform_real_distribution<double> xy(-0.6, 0.6), z(1.0, 5.0);
  for (int i = 0; i < n; ++i) {
    const double depth = z(test::Rng());
    points.emplace_back(xy(test::Rng()) * depth, xy(test::Rng()) * depth, depth);
  }
  return points;
}

Eigen::Vector2d OpenCvProject(const Eigen::Vector3d& p, const cv::Matx33d& K,
                              const std::vector<double>& distortion, bool fisheye) {
  std::vector<cv::Point3d> object = {cv::Point3d(p.x(), p.y(), p.z())};
  std::vector<cv::Point2d> image;
  const cv::Vec3d zero(0, 0, 0);
  if (fisheye)
    cv::fisheye::projectPoints(object, image, zero, zero, K, distortion);
  else
    cv::projectPoints(object, zero, zero, K, distortion, image);
  return {image[0].x, image[0].y};
}

// Every model COLMAP 3.8 defines is known by name and id with its parameter count.
TEST(CameraModels, TableMatchesColmap) {
  EXPECT_EQ(AllCameraModels().size(), 11u);
  EXPECT_EQ(FindCameraModel("SIMPLE_RADIAL")->num_params, 4);
  EXPECT_EQ(FindCameraModel("FULL_OPENCV")->num_params, 12);
  EXPECT_EQ(FindCameraModel(5)->name, std::string("OPENCV_FISHEYE"));
  EXPECT_EQ(FindCameraModel("THIN_PRISM_FISHEYE")->id, 10);
  EXPECT_EQ(FindCameraModel("NOPE"), nullptr);
  CameraIntrinsics bad{"PINHOLE", 10, 10, {1, 2, 3}};
  EXPECT_NE(bad.Check().find("takes 4 parameters"), std::string::npos);
}

// OPENCV and FULL_OPENCV agree with OpenCV's projectPoints, OPENCV_FISHEYE with
// cv::fisheye::projectPoints.
TEST(CameraModels, DistortionMatchesOpenCv) {
  const cv::Matx33d K(800, 0, 320, 0, 780, 240, 0, 0, 1);
  const CameraIntrinsics opencv{
      "OPENCV", 640, 480, {800, 780, 320, 240, -0.2, 0.05, 0.001, -0.002}};
  const CameraIntrinsics full{
      "FULL_OPENCV",
      640,
      480,
      {800, 780, 320, 240, -0.2, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.003}};
  const CameraIntrinsics fisheye{
      "OPENCV_FISHEYE", 640, 480, {800, 780, 320, 240, 0.05, -0.01, 0.002, -0.001}};
  for (const Eigen::Vector3d& p : RandomPoints(200)) {
    EXPECT_LT((*opencv.Project(p) - OpenCvProject(p, K, {-0.2, 0.05, 0.001, -0.002}, false)).norm(),
              1e-6);
    EXPECT_LT((*full.Project(p) -
               OpenCvProject(p, K, {-0.2, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.003}, false))
                  .norm(),
              1e-6);
    EXPECT_LT(
        (*fisheye.Project(p) - OpenCvProject(p, K, {0.05, -0.01, 0.002, -0.001}, true)).norm(),
        1e-6);
  }
}

// The single-focal models reduce to their multi-parameter relatives; zero distortion is a pinhole.
TEST(CameraModels, ModelsReduceToEachOther) {
  for (const Eigen::Vector3d& p : RandomPoints(50)) {
    const CameraIntrinsics simple_radial{"SIMPLE_RADIAL", 640, 480, {700, 320, 240, 0.1}};
    const CameraIntrinsics radial{"RADIAL", 640, 480, {700, 320, 240, 0.1, 0.0}};
    const CameraIntrinsics opencv{"OPENCV", 640, 480, {700, 700, 320, 240, 0.1, 0.0, 0.0, 0.0}};
    EXPECT_LT((*simple_radial.Project(p) - *radial.Project(p)).norm(), 1e-9);
    EXPECT_LT((*radial.Project(p) - *opencv.Project(p)).norm(), 1e-9);
    const CameraIntrinsics simple_pinhole{"SIMPLE_PINHOLE", 640, 480, {700, 320, 240}};
    const CameraIntrinsics full_zero{
        "FULL_OPENCV", 640, 480, {700, 700, 320, 240, 0, 0, 0, 0, 0, 0, 0, 0}};
    EXPECT_LT((*simple_pinhole.Project(p) - *full_zero.Project(p)).norm(), 1e-9);
    const CameraIntrinsics srf{"SIMPLE_RADIAL_FISHEYE", 640, 480, {700, 320, 240, 0.03}};
    const CameraIntrinsics rf{"RADIAL_FISHEYE", 640, 480, {700, 320, 240, 0.03, 0.0}};
    const CameraIntrinsics of{"OPENCV_FISHEYE", 640, 480, {700, 700, 320, 240, 0.03, 0, 0, 0}};
    const CameraIntrinsics tp{
        "THIN_PRISM_FISHEYE", 640, 480, {700, 700, 320, 240, 0.03, 0, 0, 0, 0, 0, 0, 0}};
    EXPECT_LT((*srf.Project(p) - *rf.Project(p)).norm(), 1e-9);
    EXPECT_LT((*rf.Project(p) - *of.Project(p)).norm(), 1e-9);
    EXPECT_LT((*of.Project(p) - *tp.Project(p)).norm(), 1e-9);
    const CameraIntrinsics fov_zero{"FOV", 640, 480, {700, 700, 320, 240, 0.0}};
    EXPECT_LT((*fov_zero.Project(p) - *simple_pinhole.Project(p)).norm(), 1e-9);
  }
  const CameraIntrinsics pinhole{"PINHOLE", 640, 480, {700, 710, 320, 240}};
  EXPECT_FALSE(pinhole.Project({0, 0, -1}));
  EXPECT_LT((*pinhole.Project({1, 2, 4}) - Eigen::Vector2d(320 + 175, 240 + 355)).norm(), 1e-12);
}

// A polynomial distortion folds far off-axis points back into the image: SIMPLE_RADIAL with k =
// -0.1 maps a point 73 degrees off-axis near the principal point. Projection stops where the
// distorted radius stops growing (r + k r^3: r = sqrt(-1 / (3k)), 61.3 degrees).
TEST(CameraModels, NoProjectionBeyondTheMonotonicRadius) {
  const CameraIntrinsics folded{"SIMPLE_RADIAL", 640, 480, {300, 320, 240, -0.1}};
  EXPECT_NEAR(folded.MaxNormalizedRadius(), std::sqrt(1 / 0.3), 0.005);
  const double far = std::tan(73 * M_PI / 180);
  // Before the bound existed this "projected" inside the image.
  const Eigen::Vector2d distorted = folded.Distort({far, 0});
  EXPECT_LT(std::abs(300 * distorted.x()), 320);
  EXPECT_FALSE(folded.Project({far, 0, 1}));
  EXPECT_FALSE(folded.Project({0, far, 1}));
  const double near = std::tan(45 * M_PI / 180);
  ASSERT_TRUE(folded.Project({near, 0, 1}));
  EXPECT_NEAR(folded.Project({near, 0, 1})->x(), 320 + 300 * near * (1 - 0.1 * near * near), 1e-9);
  // RADIAL: r (1 + k1 r^2 + k2 r^4) grows while 1 + 3 k1 s + 5 k2 s^2 > 0 (s = r^2): k1 = -0.2,
  // k2 = 0.01 stops at s = 2.
  const CameraIntrinsics radial{"RADIAL", 640, 480, {300, 320, 240, -0.2, 0.01}};
  EXPECT_NEAR(radial.MaxNormalizedRadius(), std::sqrt(2.0), 0.005);
  // No bound without distortion or with a growing one.
  EXPECT_TRUE(std::isinf(
      CameraIntrinsics{"PINHOLE", 640, 480, {300, 300, 320, 240}}.MaxNormalizedRadius()));
  EXPECT_TRUE(std::isinf(
      CameraIntrinsics{"SIMPLE_RADIAL", 640, 480, {300, 320, 240, 0.1}}.MaxNormalizedRadius()));
  // Fisheyes distort the angle: OPENCV_FISHEYE with a strongly negative k1 folds too.
  const CameraIntrinsics fisheye{"OPENCV_FISHEYE", 640, 480, {300, 300, 320, 240, -0.3, 0, 0, 0}};
  const double fisheye_bound = fisheye.MaxNormalizedRadius();
  // theta (1 - 0.3 theta^2) grows while 1 - 0.9 theta^2 > 0: theta < 1.054 rad.
  EXPECT_NEAR(std::atan(fisheye_bound), std::sqrt(1 / 0.9), 0.002);
}

}  // namespace
}  // namespace xvc
