#include "geometry/colmap.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>

#include "geometry/epipolar.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/model_check.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

std::string Maupertuis() {
  return test::FixturesDir() + "/kapture/samples/maupertuis/colmap/reconstruction";
}

std::string ErrorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const DataError& e) {
    return e.what();
  }
  return "";
}

void ExpectSameModel(const ColmapModel& a, const ColmapModel& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  ASSERT_EQ(a.images.size(), b.images.size());
  ASSERT_EQ(a.points.size(), b.points.size());
  for (const auto& [id, camera] : a.cameras) {
    EXPECT_EQ(camera.intrinsics.model, b.cameras.at(id).intrinsics.model);
    EXPECT_EQ(camera.intrinsics.params, b.cameras.at(id).intrinsics.params);
  }
  for (const auto& [id, image] : a.images) {
    const ColmapImage& other = b.images.at(id);
    EXPECT_EQ(image.name, other.name);
    EXPECT_LT((image.cam_from_world.translation - other.cam_from_world.translation).norm(), 1e-9);
    EXPECT_LT(image.cam_from_world.rotation.angularDistance(other.cam_from_world.rotation), 1e-9);
    EXPECT_EQ(image.point3d_ids, other.point3d_ids);
  }
  for (const auto& [id, point] : a.points) {
    EXPECT_LT((point.xyz - b.points.at(id).xyz).norm(), 1e-9);
    EXPECT_EQ(point.track, b.points.at(id).track);
  }
}

// The real maupertuis text model (kapture's sample) reads: 1 SIMPLE_PINHOLE camera, 4 images, 1,039
// points.
TEST(Colmap, ReadsMaupertuisText) {
  const ColmapModel model = ReadColmapModel(Maupertuis());
  ASSERT_EQ(model.cameras.size(), 1u);
  EXPECT_EQ(model.cameras.at(1).intrinsics.model, "SIMPLE_PINHOLE");
  EXPECT_EQ(model.cameras.at(1).intrinsics.params, (std::vector<double>{1847.53, 959.5, 539.5}));
  ASSERT_EQ(model.images.size(), 4u);
  EXPECT_EQ(model.images.at(4).name, "03.jpg");
  EXPECT_NEAR(model.images.at(4).cam_from_world.rotation.w(),
              0.860298 / std::sqrt(0.860298 * 0.860298 + 0.0113506 * 0.0113506 +
                                   0.344769 * 0.344769 + 0.375358 * 0.375358),
              1e-12);
  EXPECT_EQ(model.points.size(), 1039u);
  EXPECT_EQ(model.points.at(708).track.size(), 4u);
}

// Our binary writer and reader agree with the text model, and with COLMAP's own model_converter
// both ways.
TEST(Colmap, BinaryRoundTripAndColmapCrossCheck) {
  test::TempDir dir;
  const ColmapModel text = ReadColmapText(Maupertuis());
  WriteColmapBinary(dir.File("ours_bin"), text);
  ExpectSameModel(ReadColmapBinary(dir.File("ours_bin")), text);
  WriteColmapText(dir.File("ours_txt"), text);
  ExpectSameModel(ReadColmapText(dir.File("ours_txt")), text);
  // COLMAP converts its text model to binary: our binary reader reads that; and converts our binary
  // back to text.
  fs::create_directories(dir.File("colmap_bin"));
  fs::create_directories(dir.File("colmap_txt"));
  auto r = test::RunCommand("QT_QPA_PLATFORM=offscreen colmap model_converter --input_path '" +
                            Maupertuis() + "' --output_path '" + dir.File("colmap_bin") +
                            "' --output_type BIN");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ExpectSameModel(ReadColmapBinary(dir.File("colmap_bin")), text);
  r = test::RunCommand("QT_QPA_PLATFORM=offscreen colmap model_converter --input_path '" +
                       dir.File("ours_bin") + "' --output_path '" + dir.File("colmap_txt") +
                       "' --output_type TXT");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ExpectSameModel(ReadColmapText(dir.File("colmap_txt")), text);
}

// Every camera model survives a binary round trip; an image line with no points (empty second line)
// parses.
TEST(Colmap, AllCameraModelsAndEmptyPointLines) {
  test::TempDir dir;
  ColmapModel model;
  uint32_t id = 1;
  for (const CameraModelInfo& info : AllCameraModels()) {
    ColmapCamera camera;
    camera.camera_id = id;
    camera.intrinsics = {info.name, 640, 480, std::vector<double>(info.num_params, 0.01)};
    camera.intrinsics.params[0] = 500;
    if (info.num_params > 3) camera.intrinsics.params[1] = 500;
    model.cameras[id] = camera;
    ColmapImage image;
    image.image_id = id;
    image.camera_id = id;
    image.name = "img" + std::to_string(id) + ".jpg";
    model.images[id] = image;
    ++id;
  }
  WriteColmapBinary(dir.File("bin"), model);
  const ColmapModel read = ReadColmapBinary(dir.File("bin"));
  ExpectSameModel(read, model);
  WriteColmapText(dir.File("txt"), model);
  ExpectSameModel(ReadColmapText(dir.File("txt")), model);
  EXPECT_EQ(ReadColmapText(dir.File("txt")).images.at(3).points2d.size(), 0u);
}

// Malformed models name the file and the line or byte offset.
TEST(Colmap, MalformedModelsAreDataErrors) {
  test::TempDir dir;
  const ColmapModel text = ReadColmapText(Maupertuis());
  WriteColmapBinary(dir.File("bin"), text);
  const std::string points = ReadFileToString(dir.File("bin/points3D.bin"));
  test::WriteText(dir.File("bin/points3D.bin"), points.substr(0, points.size() - 5));
  std::string e = ErrorOf([&] { ReadColmapBinary(dir.File("bin")); });
  EXPECT_NE(e.find("points3D.bin:byte "), std::string::npos) << e;
  EXPECT_TRUE(e.find("truncated") != std::string::npos ||
              e.find("disagrees with the file size") != std::string::npos)
      << e;
  // A count that promises more than the file holds.
  std::string images = ReadFileToString(dir.File("bin/images.bin"));
  images[5] = 1;  // 2^40 images
  test::WriteText(dir.File("bin/images.bin"), images);
  e = ErrorOf([&] { ReadColmapBinary(dir.File("bin")); });
  EXPECT_NE(e.find("disagrees with the file size"), std::string::npos) << e;
  // Text: a point id that the model does not have, and a quaternion of norm 0.
  fs::create_directories(dir.File("txt"));
  test::WriteText(dir.File("txt/cameras.txt"), "1 PINHOLE 100 100 50 50 50 50\n");
  test::WriteText(dir.File("txt/points3D.txt"), "# none\n");
  test::WriteText(dir.File("txt/images.txt"), "1 1 0 0 0 0 0 0 1 a.jpg\n10 20 7\n");
  e = ErrorOf([&] { ReadColmapText(dir.File("txt")); });
  EXPECT_NE(e.find("observes point3D 7"), std::string::npos) << e;
  test::WriteText(dir.File("txt/images.txt"), "1 0 0 0 0 0 0 0 1 a.jpg\n\n");
  e = ErrorOf([&] { ReadColmapText(dir.File("txt")); });
  EXPECT_NE(e.find("images.txt:line 1: quaternion has norm 0"), std::string::npos) << e;
  test::WriteText(dir.File("txt/images.txt"), "1 1 0 0 0 0 0 0 2 a.jpg\n\n");
  EXPECT_NE(ErrorOf([&] { ReadColmapText(dir.File("txt")); }).find("uses camera 2"),
            std::string::npos);
  test::WriteText(dir.File("txt/cameras.txt"), "1 PINHOLE 100 100 50 50 50\n");
  e = ErrorOf([&] { ReadColmapText(dir.File("txt")); });
  EXPECT_NE(e.find("cameras.txt:line 1: PINHOLE takes 4 parameters, got 3"), std::string::npos)
      << e;
  test::WriteText(dir.File("txt/cameras.txt"), "1 PINHOL 100 100 50 50 50 50\n");
  EXPECT_NE(ErrorOf([&] { ReadColmapText(dir.File("txt")); }).find("unknown camera model 'PINHOL'"),
            std::string::npos);
  EXPECT_NE(ErrorOf([&] { ReadColmapModel(dir.File("nothing")); }).find("does not exist"),
            std::string::npos);
}

// A huge coordinate (1e39 overflows the float the visibility indexes use; 1e300 in a binary model)
// is a named data error at read time, not a library assertion in a later stage.
TEST(Colmap, HugeCoordinatesAreDataErrors) {
  test::TempDir dir;
  fs::create_directories(dir.File("txt"));
  test::WriteText(dir.File("txt/cameras.txt"), "1 PINHOLE 100 100 50 50 50 50\n");
  test::WriteText(dir.File("txt/images.txt"), "1 1 0 0 0 0 0 0 1 a.jpg\n10 20 5\n");
  test::WriteText(dir.File("txt/points3D.txt"), "5 1e39 0 1 0 0 0 0.5 1 0\n");
  std::string e = ErrorOf([&] { ReadColmapText(dir.File("txt")); });
  EXPECT_NE(e.find("point3D 5: coordinate 1e+39 is beyond"), std::string::npos) << e;
  ColmapModel model = ReadColmapText(Maupertuis());
  model.points.begin()->second.xyz.x() = 1e300;
  WriteColmapBinary(dir.File("bin"), model);
  e = ErrorOf([&] { ReadColmapBinary(dir.File("bin")); });
  EXPECT_NE(e.find("is beyond"), std::string::npos) << e;
  EXPECT_NE(e.find(dir.File("bin")), std::string::npos) << e;
}

// A ring of cameras around a cloud: nothing collapsed; the same with a third of its points put at
// a camera centre: a third; the real models of the fixtures: nothing.
TEST(ModelCheck, CollapsedPointShareOfRingsAndRealModels) {
  EXPECT_EQ(CollapsedPointShare(test::RingModel(6, 200)), 0.0);
  EXPECT_NEAR(CollapsedPointShare(test::RingModel(6, 200, 100)), 100.0 / 300, 1e-12);
  EXPECT_GT(CollapsedPointShare(test::RingModel(6, 0, 50)), kMaxCollapsedPointShare);
  EXPECT_TRUE(std::isnan(CollapsedPointShare(test::RingModel(1, 20))));
  EXPECT_TRUE(std::isnan(CollapsedPointShare(test::RingModel(4, 0))));
  // Points behind a camera that observes them count too.
  ColmapModel behind = test::RingModel(6, 200);
  const Rigid3d& first = behind.images.at(1).cam_from_world;
  for (auto& [id, point] : behind.points)
    if (id % 2 == 0)
      point.xyz = CameraCenterInWorld(first) - 2 * OpticalAxisInWorld(first) + 0.1 * point.xyz;
  EXPECT_EQ(CollapsedPointShare(behind), 0.5);
  const std::string real =
      test::SourceDir() + "/tests/fixtures/real-photos/megadepth-layout/0001/sparse/manhattan/0";
  const double landmark = CollapsedPointShare(ReadColmapModel(real));
  const double room = CollapsedPointShare(ReadColmapModel(Maupertuis()));
  std::printf("[figures] collapsed point share: Sacre-Coeur model %.4f, maupertuis %.4f\n",
              landmark, room);
  EXPECT_LT(landmark, 0.01);
  EXPECT_LT(room, 0.01);
}

// A model collapsed away from every camera centre, as COLMAP gave one on the Sacre-Coeur photos:
// four cameras within 1e-3 of each other, a fifth 10 units away, every point 5e-4 in front of the
// four. CollapsedPointShare (against the median spacing) sees nothing; the points' depth against
// the cameras' extent does. Rings and the fixtures' real models are far from the bound.
TEST(ModelCheck, PointDepthShareOfCameraExtentFindsAModelCollapsedAwayFromTheCameras) {
  ColmapModel collapsed = test::RingModel(5, 82);
  const std::vector<Eigen::Vector3d> centres = {
      {0, 0, 0}, {1e-3, 0, 0}, {0, 1e-3, 0}, {1e-3, 1e-3, 0}, {10, 0, 0}};
  for (auto& [id, image] : collapsed.images)
    image.cam_from_world = Rigid3d(Eigen::Quaterniond::Identity(), -centres.at(id - 1));
  int k = 0;
  for (auto& [id, point] : collapsed.points) {
    point.xyz = Eigen::Vector3d(1e-6 * (k % 9), 1e-6 * (k % 7), 5e-4);
    ++k;
  }
  EXPECT_EQ(CollapsedPointShare(collapsed), 0.0);
  const double share = PointDepthShareOfCameraExtent(collapsed);
  EXPECT_LT(share, kMinPointDepthShareOfCameraExtent);
  EXPECT_NEAR(share, 5e-5, 1e-6);

  const double ring = PointDepthShareOfCameraExtent(test::RingModel(6, 200));
  const std::string real =
      test::SourceDir() + "/tests/fixtures/real-photos/megadepth-layout/0001/sparse/manhattan/0";
  const double landmark = PointDepthShareOfCameraExtent(ReadColmapModel(real));
  const double room = PointDepthShareOfCameraExtent(ReadColmapModel(Maupertuis()));
  std::printf(
      "[figures] point depth / camera extent: ring %.3f, Sacre-Coeur model %.3f, maupertuis %.3f, "
      "the collapsed model %.1e\n",
      ring, landmark, room, share);
  for (const double healthy : {ring, landmark, room})
    EXPECT_GT(healthy, 100 * kMinPointDepthShareOfCameraExtent);
  EXPECT_TRUE(std::isnan(PointDepthShareOfCameraExtent(test::RingModel(1, 20))));
  EXPECT_TRUE(std::isnan(PointDepthShareOfCameraExtent(test::RingModel(4, 0))));
}

}  // namespace

// The fundamental matrix of two posed cameras: exact on synthetic points, and on the bundled real
// models (maupertuis, SIMPLE_PINHOLE; Sacre-Coeur, SIMPLE_RADIAL) every observation shared by two
// images lies near the epipolar line of the other's (what COLMAP's bundle adjustment left, plus
// the lens distortion the pinhole part leaves out).
TEST(Epipolar, FundamentalFromPosesHoldsOnSyntheticPointsAndRealModels) {
  const Eigen::Vector4d k1(500, 520, 320, 240), k2(800, 800, 400, 300);
  const Rigid3d cam1_from_world(
      Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized())),
      Eigen::Vector3d(0.2, -0.1, 1.5));
  const Rigid3d cam2_from_world(
      Eigen::Quaterniond(Eigen::AngleAxisd(-0.5, Eigen::Vector3d(0, 1, 0.2).normalized())),
      Eigen::Vector3d(-1.0, 0.3, 2.0));
  const Eigen::Matrix3d f = FundamentalFromPoses(k1, cam1_from_world, k2, cam2_from_world);
  auto project = [](const Eigen::Vector4d& k, const Rigid3d& pose, const Eigen::Vector3d& x) {
    const Eigen::Vector3d c = pose * x;
    return Eigen::Vector2d(k[0] * c.x() / c.z() + k[2], k[1] * c.y() / c.z() + k[3]);
  };
  double worst = 0;
  for (int i = 0; i < 50; ++i) {
    const Eigen::Vector3d x(std::sin(i) * 2, std::cos(3 * i), 4 + std::sin(7 * i));
    worst = std::max(worst, EpipolarDistancePx(f, project(k1, cam1_from_world, x),
                                               project(k2, cam2_from_world, x)));
  }
  EXPECT_LT(worst, 1e-9);
  // A point off the line by 5 px along the line's normal is 5 px away.
  const Eigen::Vector2d p1 = project(k1, cam1_from_world, Eigen::Vector3d(0.1, 0.2, 4));
  const Eigen::Vector2d p2 = project(k2, cam2_from_world, Eigen::Vector3d(0.1, 0.2, 4));
  const Eigen::Vector3d line = f * p1.homogeneous();
  const Eigen::Vector2d normal = line.head<2>().normalized();
  EXPECT_NEAR(EpipolarDistancePx(f, p1, p2 + 5 * normal), 5, 1e-6);
  // Coinciding centres: no epipolar geometry.
  EXPECT_TRUE(FundamentalFromPoses(k1, cam1_from_world, k2, cam1_from_world).isZero());
  EXPECT_TRUE(std::isinf(EpipolarDistancePx(Eigen::Matrix3d::Zero(), p1, p2)));

  for (const std::string& dir :
       {Maupertuis(), test::SourceDir() +
                          "/tests/fixtures/real-photos/megadepth-layout/0001/sparse/manhattan/0"}) {
    const ColmapModel model = ReadColmapModel(dir);
    std::vector<double> distances;
    for (auto a = model.images.begin(); a != model.images.end(); ++a)
      for (auto b = std::next(a); b != model.images.end(); ++b) {
        const ColmapImage &i1 = a->second, &i2 = b->second;
        const Eigen::Matrix3d pair_f = FundamentalFromPoses(
            model.cameras.at(i1.camera_id).intrinsics.PinholePart(), i1.cam_from_world,
            model.cameras.at(i2.camera_id).intrinsics.PinholePart(), i2.cam_from_world);
        std::map<int64_t, Eigen::Vector2d> seen2;
        for (size_t k = 0; k < i2.points2d.size(); ++k)
          if (i2.point3d_ids[k] >= 0) seen2[i2.point3d_ids[k]] = i2.points2d[k];
        for (size_t k = 0; k < i1.points2d.size(); ++k)
          if (i1.point3d_ids[k] >= 0 && seen2.count(i1.point3d_ids[k]))
            distances.push_back(
                EpipolarDistancePx(pair_f, i1.points2d[k], seen2.at(i1.point3d_ids[k])));
      }
    ASSERT_GT(distances.size(), 500u) << dir;
    std::sort(distances.begin(), distances.end());
    const double median = distances[distances.size() / 2];
    const double p95 = distances[distances.size() * 95 / 100];
    std::printf(
        "[figures] epipolar distance of shared observations in %s: %zu, median %.2f px, "
        "95th percentile %.2f px\n",
        fs::path(dir).filename().c_str(), distances.size(), median, p95);
    EXPECT_LT(median, 0.6) << dir;
    EXPECT_LT(p95, 3.0) << dir;
  }
}

}  // namespace xvc
