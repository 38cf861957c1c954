#include "geometry/arkitscenes.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "geometry/error.h"
#include "geometry/image_check.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

// The two real traj lines of apple/ARKitScenes' rectify_im.py (datasets.md §1.3).
const char* kRealLine1 =
    "1627.68140546 -1.5545600446434271 1.532901960141653 0.883467254271724 0.0450016 0.0506107 "
    "-0.000194237";
const char* kRealLine2 =
    "803.47236621 1.6851560664954446 -1.7402208764128138 -0.8469396625258023 0.0404551 0.0562208 "
    "-0.00155703";

std::string ExpectDataError(const std::function<void()>& f) {
  try {
    f();
  } catch (const DataError& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected a DataError";
  return "";
}

// The real lines parse to world->camera poses whose orientation matches ARKitScenes' own
// decide_pose results: scene 41048143 is upside down (index 2), scene 41048169 is held "left"
// (index 1).
TEST(Traj, RealLinesGiveArkitScenesOrientations) {
  const TrajRow row1 = ParseTrajLine(kRealLine1, "lowres_wide.traj", 1);
  const TrajRow row2 = ParseTrajLine(kRealLine2, "lowres_wide.traj", 1);
  EXPECT_DOUBLE_EQ(row1.timestamp_s, 1627.68140546);
  EXPECT_EQ(ArkitDeviceOrientation(row1.cam_from_world), DeviceOrientation::kUpsideDown);
  EXPECT_EQ(ArkitDeviceOrientation(row2.cam_from_world), DeviceOrientation::kLeft);
  // The rotation is the Rodrigues vector's: angle = norm, axis = direction.
  const Eigen::Vector3d aa(-1.5545600446434271, 1.532901960141653, 0.883467254271724);
  const Eigen::Matrix3d expected = Eigen::AngleAxisd(aa.norm(), aa.normalized()).toRotationMatrix();
  EXPECT_LT((row1.cam_from_world.RotationMatrix() - expected).norm(), 1e-12);
  EXPECT_LT((row1.cam_from_world.translation - Eigen::Vector3d(0.0450016, 0.0506107, -0.000194237))
                .norm(),
            1e-15);
}

// Formatting then parsing gives back the same pose (the renderer writes traj files with
// FormatTrajRow).
TEST(Traj, FormatRoundTrips) {
  const TrajRow row = ParseTrajLine(kRealLine2, "x", 1);
  const TrajRow again = ParseTrajLine(FormatTrajRow(row), "x", 1);
  EXPECT_NEAR(again.timestamp_s, row.timestamp_s, 1e-8);
  EXPECT_LT((again.cam_from_world.RotationMatrix() - row.cam_from_world.RotationMatrix()).norm(),
            1e-12);
  EXPECT_LT((again.cam_from_world.translation - row.cam_from_world.translation).norm(), 1e-8);
}

// Malformed traj lines name the file, the line and the problem.
TEST(Traj, BadLinesAreDataErrors) {
  test::TempDir dir;
  const std::string path = dir.File("lowres_wide.traj");
  test::WriteText(path, std::string(kRealLine1) + "\n1627.7 nan 1 0 0 0 0\n");
  std::string message = ExpectDataError([&] { ReadTraj(path); });
  EXPECT_NE(message.find(path + ":line 2"), std::string::npos) << message;
  EXPECT_NE(message.find("not finite"), std::string::npos) << message;

  test::WriteText(path, "1627.7 1 0 0 0 0\n");
  message = ExpectDataError([&] { ReadTraj(path); });
  EXPECT_NE(message.find("expected 7 columns"), std::string::npos) << message;

  test::WriteText(path, "1627.7 7 0 0 0 0 0\n");  // |axis-angle| = 7 rad > 2 pi
  message = ExpectDataError([&] { ReadTraj(path); });
  EXPECT_NE(message.find("not a rotation"), std::string::npos) << message;

  test::WriteText(path, "1627.7 0.1 0 0 0 0 zero\n");
  message = ExpectDataError([&] { ReadTraj(path); });
  EXPECT_NE(message.find("'zero' is not a number"), std::string::npos) << message;

  test::WriteText(path, "");
  message = ExpectDataError([&] { ReadTraj(path); });
  EXPECT_NE(message.find("no poses"), std::string::npos) << message;

  message = ExpectDataError([&] { ReadTraj(dir.File("missing.traj")); });
  EXPECT_NE(message.find("cannot open"), std::string::npos) << message;
  // A folder where the file should be is named as such (it read as "no poses").
  std::filesystem::create_directories(dir.File("folder.traj"));
  message = ExpectDataError([&] { ReadTraj(dir.File("folder.traj")); });
  EXPECT_NE(message.find("folder.traj: is a folder, not a regular file"), std::string::npos)
      << message;
}

// Unsorted rows come back sorted; a repeated timestamp is an error.
TEST(Traj, SortsRowsAndRejectsDuplicates) {
  test::TempDir dir;
  const std::string path = dir.File("t.traj");
  test::WriteText(path, "2.0 0 0 0 1 0 0\n1.0 0 0 0 0 0 0\n");
  const auto rows = ReadTraj(path);
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[0].timestamp_s, 1.0);
  test::WriteText(path, "1.0 0 0 0 1 0 0\n1.0 0 0 0 0 0 0\n");
  EXPECT_NE(ExpectDataError([&] { ReadTraj(path); }).find("appears twice"), std::string::npos);
}

// .pincam: six numbers; five is an error naming the file.
TEST(Pincam, ParsesSixNumbersAndRejectsOthers) {
  test::TempDir dir;
  const std::string path = dir.File("a.pincam");
  test::WriteText(path, "640 480 588.8 588.8 320 240\n");
  const PinholeCamera camera = ReadPincam(path);
  EXPECT_EQ(camera.width, 640);
  EXPECT_EQ(camera.height, 480);
  EXPECT_DOUBLE_EQ(camera.fx, 588.8);
  EXPECT_DOUBLE_EQ(camera.cy, 240);
  test::WriteText(path, "640 480 588.8 588.8 320\n");
  const std::string message = ExpectDataError([&] { ReadPincam(path); });
  EXPECT_NE(message.find(path), std::string::npos);
  EXPECT_NE(message.find("expected 6 numbers"), std::string::npos) << message;
  test::WriteText(path, "640 480 -1 588.8 320 240\n");
  EXPECT_NE(ExpectDataError([&] { ReadPincam(path); }).find("focal"), std::string::npos);
  test::WriteText(path, "640.5 480 1 1 320 240\n");
  EXPECT_NE(ExpectDataError([&] { ReadPincam(path); }).find("integers"), std::string::npos);
}

// Interpolation: slerp + linear centre between bracketing rows; nothing in a tracking gap or far
// outside.
TEST(Traj, InterpolatesBetweenRows) {
  std::vector<TrajRow> rows;
  rows.push_back({10.0, LookAt({0, 0, 0}, {1, 0, 0}, {0, 0, 1})});
  rows.push_back({10.1, LookAt({1, 0, 0}, {1, 1, 0}, {0, 0, 1})});
  rows.push_back({20.0, LookAt({2, 0, 0}, {3, 0, 0}, {0, 0, 1})});
  const auto mid = InterpolateTraj(rows, 10.05, 0.25, 0.02);
  ASSERT_TRUE(mid);
  EXPECT_LT((CameraCenterInWorld(*mid) - Eigen::Vector3d(0.5, 0, 0)).norm(), 1e-12);
  EXPECT_NEAR(ViewingAngleDeg(*mid, rows[0].cam_from_world), 45.0, 1e-9);
  EXPECT_FALSE(InterpolateTraj(rows, 15.0, 0.25, 0.02));  // gap of 9.9 s
  EXPECT_FALSE(InterpolateTraj(rows, 9.9, 0.25, 0.02));   // before the start
  EXPECT_TRUE(InterpolateTraj(rows, 9.99, 0.25, 0.02));   // within the extrapolation slack
  const auto exact = InterpolateTraj(rows, 10.1, 0.25, 0.02);
  EXPECT_LT((CameraCenterInWorld(*exact) - Eigen::Vector3d(1, 0, 0)).norm(), 1e-12);
}

TEST(FrameNames, ParseAndFormatTimestamps) {
  EXPECT_EQ(ArkitFrameStem("41069021", 305.244), "41069021_305.244");
  EXPECT_DOUBLE_EQ(*ParseArkitFrameTimestamp("41069021_305.244.png", "41069021"), 305.244);
  EXPECT_FALSE(ParseArkitFrameTimestamp("41069022_305.244.png", "41069021"));
  EXPECT_FALSE(ParseArkitFrameTimestamp("41069021_abc.png", "41069021"));
}

// Motion subsampling keeps a frame once the camera moved or turned enough since the last kept one.
TEST(Subsampling, MotionAndStride) {
  std::vector<Rigid3d> poses;
  for (int i = 0; i < 10; ++i)
    poses.push_back(LookAt({0.04 * i, 0, 0}, {0.04 * i, 1, 0}, {0, 0, 1}));
  ArkitScenesOptions options;
  options.min_translation_m = 0.1;
  options.min_rotation_deg = 10;
  EXPECT_EQ(SubsampleFrames(poses, options), (std::vector<size_t>{0, 3, 6, 9}));
  options.subsampling = FrameSubsampling::kStride;
  options.stride = 4;
  EXPECT_EQ(SubsampleFrames(poses, options), (std::vector<size_t>{0, 4, 8}));
  options.subsampling = FrameSubsampling::kNone;
  EXPECT_EQ(SubsampleFrames(poses, options).size(), 10u);
}

// A PNG cut short anywhere fails the structural check with a clear message.
TEST(ImageCheck, TruncatedPngIsAnError) {
  test::TempDir dir;
  // A 2x1 PNG made by hand: signature, IHDR, IDAT (zlib of two filtered rows), IEND.
  const unsigned char png[] = {
      0x89, 0x50, 0x4E, 0x47, 0x0D, 0x0A, 0x1A, 0x0A, 0x00, 0x00, 0x00, 0x0D, 0x49, 0x48,
      0x44, 0x52, 0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, 0x01, 0x08, 0x00, 0x00, 0x00,
      0x00, 0xDF, 0xE1, 0x4F, 0xE0, 0x00, 0x00, 0x00, 0x0B, 0x49, 0x44, 0x41, 0x54, 0x78,
      0x9C, 0x63, 0x60, 0x60, 0x00, 0x00, 0x00, 0x03, 0x00, 0x01, 0x61, 0x6F, 0x41, 0x8D,
      0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4E, 0x44, 0xAE, 0x42, 0x60, 0x82};
  const std::string full(reinterpret_cast<const char*>(png), sizeof(png));
  test::WriteText(dir.File("ok.png"), full);
  const ImageHeader header = CheckPng(dir.File("ok.png"));
  EXPECT_EQ(header.width, 2);
  EXPECT_EQ(header.height, 1);
  for (size_t cut : {size_t(4), size_t(20), size_t(40), full.size() - 1}) {
    test::WriteText(dir.File("cut.png"), full.substr(0, cut));
    const std::string message = ExpectDataError([&] { CheckPng(dir.File("cut.png")); });
    EXPECT_NE(message.find("cut.png"), std::string::npos);
    EXPECT_TRUE(message.find("truncated") != std::string::npos ||
                message.find("signature") != std::string::npos)
        << message;
  }
}

}  // namespace
}  // namespace xvc
