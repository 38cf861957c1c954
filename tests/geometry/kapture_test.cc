#include "geometry/kapture.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "geometry/colmap.h"
#include "geometry/error.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

std::string Samples() { return test::FixturesDir() + "/kapture/samples"; }

std::string ErrorOf(const std::string& root) {
  try {
    ReadKapture(root);
  } catch (const DataError& e) {
    return e.what();
  }
  return "";
}

// maupertuis in kapture and in COLMAP give the same camera centres (within 1e-6) for the same
// images.
TEST(Kapture, MaupertuisMatchesItsColmapTwin) {
  const KaptureDataset kapture = ReadKapture(Samples() + "/maupertuis/kapture");
  const ColmapModel colmap = ReadColmapModel(Samples() + "/maupertuis/colmap/reconstruction");
  ASSERT_EQ(kapture.images.size(), 4u);
  EXPECT_EQ(kapture.points3d.size(), 1039u);
  EXPECT_EQ(kapture.sensors.at("cam_00001").camera->model, "SIMPLE_PINHOLE");
  int compared = 0;
  for (const KaptureImageRecord& record : kapture.images) {
    const auto pose = kapture.SensorFromWorld(record.timestamp, record.device_id);
    ASSERT_TRUE(pose) << record.image_path;
    for (const auto& [id, image] : colmap.images) {
      if (image.name != record.image_path) continue;
      EXPECT_LT((CameraCenterInWorld(*pose) - CameraCenterInWorld(image.cam_from_world)).norm(),
                1e-6)
          << image.name;
      ++compared;
    }
  }
  EXPECT_EQ(compared, 4);
}

// berlin's device id has spaces and a '/': it parses whole, and its records find their poses.
TEST(Kapture, BerlinDeviceIdWithSpaces) {
  const KaptureDataset berlin = ReadKapture(Samples() + "/berlin/kapture");
  const std::string id = "v2 apple iphone 4s back camera 4.28mm f/2.4 3264 2448 perspective 0.9722";
  ASSERT_TRUE(berlin.sensors.count(id));
  EXPECT_EQ(berlin.sensors.at(id).camera->model, "RADIAL");
  EXPECT_EQ(berlin.sensors.at(id).camera->width, 3264);
  ASSERT_EQ(berlin.images.size(), 3u);
  EXPECT_EQ(berlin.images[0].device_id, id);
  for (const auto& record : berlin.images)
    EXPECT_TRUE(berlin.SensorFromWorld(record.timestamp, record.device_id));
  EXPECT_EQ(berlin.sensors.at("GPS_" + id).type, "gnss");
}

// m1x: rig poses compose with sensor_from_rig: cam_from_world = cam_from_rig * rig_from_world.
TEST(Kapture, M1xRigComposes) {
  const KaptureDataset m1x = ReadKapture(Samples() + "/m1x");
  ASSERT_TRUE(m1x.rigs.count("rig"));
  const Rigid3d& cam_from_rig = m1x.rigs.at("rig").at("22970285");
  int composed = 0;
  for (const KaptureImageRecord& record : m1x.images) {
    if (record.device_id != "22970285") continue;
    const auto pose = m1x.SensorFromWorld(record.timestamp, record.device_id);
    if (!m1x.trajectories.count({record.timestamp, "rig"})) {
      EXPECT_FALSE(pose) << "no rig row at " << record.timestamp << ": no pose";
      continue;
    }
    ASSERT_TRUE(pose);
    const Rigid3d& rig_from_world = m1x.trajectories.at({record.timestamp, "rig"});
    const Rigid3d expected = cam_from_rig * rig_from_world;
    EXPECT_LT((pose->translation - expected.translation).norm(), 1e-12);
    // The camera sits where the rig frame puts it: C_cam = world_from_rig * (rig position of the
    // camera).
    const Eigen::Vector3d in_rig = cam_from_rig.Inverse().translation;
    EXPECT_LT((CameraCenterInWorld(*pose) - rig_from_world.Inverse() * in_rig).norm(), 1e-9);
    ++composed;
  }
  EXPECT_GT(composed, 0);
  EXPECT_EQ(m1x.sensors.at("22970285").camera->model, "FULL_OPENCV");
  EXPECT_EQ(SplitKaptureLine(" a , b/c d ,, e "),
            (std::vector<std::string>{"a", "b/c d", "", "e"}));
}

// Wrong version header, wrong column count, norm-0 quaternion, rig id = sensor id: errors with file
// and line.
TEST(Kapture, MalformedFilesAreDataErrors) {
  test::TempDir dir;
  const std::string sensors = dir.File("k/sensors/sensors.txt");
  test::WriteText(sensors, "# kapture format: 2.0\ncam, , camera, PINHOLE, 10, 10, 5, 5, 5, 5\n");
  EXPECT_NE(
      ErrorOf(dir.File("k")).find("sensors.txt:line 1: unsupported kapture format version 2.0"),
      std::string::npos);
  test::WriteText(sensors, "cam, , camera, PINHOLE, 10, 10, 5, 5, 5, 5\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("missing the '# kapture format: 1.x' header"),
            std::string::npos);
  test::WriteText(sensors, "# kapture format: 1.1\ncam, , camera, PINHOLE, 10, 10, 5, 5, 5\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("line 2: sensor 'cam': PINHOLE takes 4 parameters"),
            std::string::npos);
  // A size beyond any image (its cast to int was undefined and read as "size must be positive").
  test::WriteText(sensors, "# kapture format: 1.1\ncam, , camera, PINHOLE, 1e20, 10, 5, 5, 5, 5\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("line 2: width '1e20' is not a whole number of pixels"),
            std::string::npos)
      << ErrorOf(dir.File("k"));
  test::WriteText(sensors, "# kapture format: 1.1\ncam, , camera, PINHOLE, 10, 10, 5, 5, 5, 5\n");
  test::WriteText(dir.File("k/sensors/trajectories.txt"),
                  "# kapture format: 1.1\n1, cam, 0, 0, 0, 0, 1, 2, 3\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("trajectories.txt:line 2: quaternion has norm 0"),
            std::string::npos);
  test::WriteText(dir.File("k/sensors/trajectories.txt"), "1, cam, 1, 0, 0, 0, 1, 2\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("expected 9 fields"), std::string::npos);
  // Empty pose fields mean "unknown": no pose, no error.
  test::WriteText(dir.File("k/sensors/trajectories.txt"), "1, cam, , , , , , , \n");
  EXPECT_FALSE(ReadKapture(dir.File("k")).SensorFromWorld(1, "cam"));
  test::WriteText(dir.File("k/sensors/rigs.txt"), "cam, cam, 1, 0, 0, 0, 0, 0, 0\n");
  EXPECT_NE(ErrorOf(dir.File("k")).find("rig id 'cam' is also a sensor id"), std::string::npos);
  // Rigs that contain each other made every pose lookup grow without end (std::bad_alloc).
  test::WriteText(dir.File("k/sensors/rigs.txt"),
                  "rigA, rigB, 1, 0, 0, 0, 0, 0, 0\nrigB, rigC, 1, 0, 0, 0, 0, 0, 0\n"
                  "rigB, cam, 1, 0, 0, 0, 0, 0, 0\nrigC, rigA, 1, 0, 0, 0, 0, 0, 0\n");
  EXPECT_NE(ErrorOf(dir.File("k"))
                .find("rigs.txt: rigs contain each other: rigA -> rigB -> "
                      "rigC -> rigA"),
            std::string::npos)
      << ErrorOf(dir.File("k"));
  test::WriteText(dir.File("k/sensors/rigs.txt"), "rigA, cam, 1, 0, 0, 0, 0, 0, 0\n");
  EXPECT_NO_THROW(ReadKapture(dir.File("k")));
  // A trajectories file that is a device or a folder is named, not read for ever.
  fs::remove(dir.File("k/sensors/trajectories.txt"));
  fs::create_symlink("/dev/zero", dir.File("k/sensors/trajectories.txt"));
  EXPECT_NE(ErrorOf(dir.File("k"))
                .find("trajectories.txt: is a character device, not a regular "
                      "file"),
            std::string::npos)
      << ErrorOf(dir.File("k"));
  fs::remove(dir.File("k/sensors/trajectories.txt"));
  fs::create_directories(dir.File("k/sensors/trajectories.txt"));
  EXPECT_NE(ErrorOf(dir.File("k")).find("trajectories.txt: is a folder"), std::string::npos);
  EXPECT_NE(ErrorOf(dir.File("none")).find("not a kapture dataset"), std::string::npos);
}

// reconstruction/observations.txt and the keypoint files it refers to: maupertuis' real tracks
// (1,039 points, each seen by 2 to 4 photos), and a written .kpt read back by its declared layout;
// a file whose size does not match the layout is a named error.
TEST(Kapture, ObservationsAndKeypoints) {
  const KaptureObservations maupertuis = ReadKaptureObservations(Samples() + "/maupertuis/kapture");
  ASSERT_EQ(maupertuis.tracks.size(), 1039u);
  EXPECT_EQ(maupertuis.tracks[0].keypoints_type, "SIFT");
  ASSERT_EQ(maupertuis.tracks[0].views.size(), 4u);
  EXPECT_EQ(maupertuis.tracks[0].views[0].image_path, "01.jpg");
  EXPECT_EQ(maupertuis.tracks[0].views[0].keypoint_id, 4561);
  EXPECT_TRUE(ReadKaptureObservations(Samples() + "/berlin/kapture").tracks.empty());
  // No keypoint files: nothing (the crop stage then projects the 3D points).
  EXPECT_FALSE(ReadKaptureKeypoints(Samples() + "/maupertuis/kapture", "SIFT", "01.jpg"));

  test::TempDir dir;
  const std::string folder = dir.File("k/reconstruction/keypoints/SIFT");
  std::filesystem::create_directories(folder + "/cam");
  test::WriteText(folder + "/keypoints.txt", "# kapture format: 1.1\nSIFT, float32, 4\n");
  const float rows[8] = {10.5f, 20.25f, 1.0f, 0.0f, 300.0f, 40.0f, 2.0f, 0.5f};
  test::WriteText(folder + "/cam/a.jpg.kpt",
                  std::string(reinterpret_cast<const char*>(rows), sizeof(rows)));
  const auto keypoints = ReadKaptureKeypoints(dir.File("k"), "SIFT", "cam/a.jpg");
  ASSERT_TRUE(keypoints);
  ASSERT_EQ(keypoints->size(), 2u);
  EXPECT_EQ((*keypoints)[1], Eigen::Vector2d(300.0, 40.0));
  test::WriteText(folder + "/cam/a.jpg.kpt",
                  std::string(reinterpret_cast<const char*>(rows), sizeof(rows) - 4));
  try {
    ReadKaptureKeypoints(dir.File("k"), "SIFT", "cam/a.jpg");
    FAIL() << "a truncated keypoint file was read";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("a.jpg.kpt"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("not a whole number"), std::string::npos) << e.what();
  }
  test::WriteText(dir.File("k/reconstruction/observations.txt"), "0, SIFT, a.jpg\n");
  try {
    ReadKaptureObservations(dir.File("k"));
    FAIL() << "an odd field count was accepted";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("observations.txt:line 1"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace xvc
