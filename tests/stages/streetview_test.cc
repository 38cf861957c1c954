// 3D Street View: names, d-line metadata, the local frame, camera poses and the pseudo point cloud;
// then a synthetic city block through ingest -> visibility -> overlap -> select, where cameras that
// look at the same facade pair up and cameras on opposite sides of the street never do.
#include "geometry/streetview.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>

#include "geometry/error.h"
#include "stages/catalogue/catalogue.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
using test::RunStage;

TEST(StreetView, NamesAndMetadataErrors) {
  StreetViewName name;
  ASSERT_TRUE(ParseStreetViewName("0000002_0000001_0000002_0000007", &name));
  EXPECT_EQ(name.dataset_id, 2);
  EXPECT_EQ(name.target_id, 7);
  EXPECT_FALSE(ParseStreetViewName("0000002_0000001_0000002", &name));
  EXPECT_FALSE(ParseStreetViewName("000002_0000001_0000002_00000071", &name));
  EXPECT_FALSE(ParseStreetViewName("000000a_0000001_0000002_0000007", &name));

  test::TempDir dir;
  const std::string good =
      "d 2 7 1 3 48.85 2.35 35.0 0 -1 0 48.8499 2.35 32.5 12.1 0 10.5 0\na 1 2 3\n";
  test::WriteText(dir.File("ok.txt"), good);
  const StreetViewRecord r = ReadStreetViewMetadata(dir.File("ok.txt"));
  EXPECT_EQ(r.target_id, 7);
  EXPECT_EQ(r.view_id, 3);
  EXPECT_DOUBLE_EQ(r.camera_lla.z(), 32.5);
  EXPECT_DOUBLE_EQ(r.pitch_deg, 10.5);
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"a 1 2\n", "no 'd' metadata line"},
      {"d 2 7 1 3 48.85 2.35\n", "line 1: the d line needs 17 numbers after 'd', found 6"},
      {"d 2 7 1 3 48.85 2.35 35.0 0 -1 0 48.8499 2.35 nan 12.1 0 10.5 0\n",
       "line 1: field 13 'nan'"},
      {"d 2 7 1 3 98.85 2.35 35.0 0 -1 0 48.8499 2.35 32.5 12.1 0 10.5 0\n",
       "latitude or longitude"},
      {"d 2 7 1 3 48.85 2.35 35.0 0 0 0 48.8499 2.35 32.5 12.1 0 10.5 0\n",
       "the target normal is zero"}};
  for (const auto& [text, expected] : bad) {
    test::WriteText(dir.File("bad.txt"), text);
    try {
      ReadStreetViewMetadata(dir.File("bad.txt"));
      ADD_FAILURE() << "expected a DataError for " << text;
    } catch (const DataError& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("bad.txt"), std::string::npos) << e.what();
    }
  }
}

TEST(StreetView, LocalFramePoseAndPseudoCloud) {
  const Eigen::Vector3d origin(48.8566, 2.3522, 35.0);
  const EnuFrame frame(origin);
  // One arc-minute of latitude is about 1,853 m at this latitude; a longitude minute is cos(lat)
  // shorter; height is up.
  const Eigen::Vector3d north = frame.FromGeodetic(origin + Eigen::Vector3d(1.0 / 60, 0, 0));
  EXPECT_NEAR(north.y(), 1853.0, 5.0);
  EXPECT_NEAR(north.x(), 0.0, 0.01);
  const Eigen::Vector3d east = frame.FromGeodetic(origin + Eigen::Vector3d(0, 1.0 / 60, 0));
  EXPECT_NEAR(east.x(), 1853.0 * std::cos(origin.x() * M_PI / 180), 6.0);
  EXPECT_NEAR(frame.FromGeodetic(origin + Eigen::Vector3d(0, 0, 10)).z(), 10.0, 1e-6);

  // Heading 90 (east), pitch 20 up: the point along that direction is straight ahead; a point
  // higher up is above the centre (smaller y), one farther south is to the right (larger x).
  const Eigen::Vector3d c(5, -3, 2);
  const Rigid3d pose = StreetViewCamFromWorld(c, 90, 20, 0);
  const double p = 20 * M_PI / 180;
  const Eigen::Vector3d ahead = pose * (c + 10 * Eigen::Vector3d(std::cos(p), 0, std::sin(p)));
  EXPECT_NEAR(ahead.x(), 0, 1e-9);
  EXPECT_NEAR(ahead.y(), 0, 1e-9);
  EXPECT_NEAR(ahead.z(), 10, 1e-9);
  EXPECT_LT((pose * (c + Eigen::Vector3d(10, 0, 6))).y(), 0);
  EXPECT_GT((pose * (c + Eigen::Vector3d(10, -2, 3.6))).x(), 0);

  const std::vector<Eigen::Vector3f> cloud =
      PseudoPointCloud(Eigen::Vector3d(0, 12, 5), Eigen::Vector3d(0, -1, 0), PseudoCloudOptions());
  ASSERT_EQ(cloud.size(), 77u);
  Eigen::Vector3f sum = Eigen::Vector3f::Zero();
  for (const auto& q : cloud) {
    EXPECT_NEAR(q.y(), 12.0f, 1e-5);  // in the facade plane
    sum += q;
  }
  EXPECT_LT((sum / 77 - Eigen::Vector3f(0, 12, 5)).norm(), 1e-4);
  EXPECT_NEAR((cloud[1] - cloud[0]).norm(), 1.0f, 1e-5);          // 11 columns over 10 m
  EXPECT_NEAR((cloud[11] - cloud[0]).norm(), 1.0f, 1e-5);         // 7 rows over 6 m
  EXPECT_NEAR(cloud.back().z() - cloud.front().z(), 6.0f, 1e-4);  // rows go up
  EXPECT_NEAR(std::abs(cloud.back().x() - cloud.front().x()), 10.0f,
              1e-4);  // columns along the street
}

// A street along east with facades 12 m to the north and south. Each target (three per side) is
// seen by three cameras on the opposite kerb, 8 m apart, looking across at it.
TEST(StreetView, CityBlockPairsCamerasThatSeeTheSameFacade) {
  test::TempDir dir;
  const std::string folder = dir.File("streetview/0001");
  std::filesystem::create_directories(folder);
  const double lat0 = 48.8566, lon0 = 2.3522, h0 = 35.0, r = 6371008.8;
  auto lla = [&](const Eigen::Vector3d& enu) {
    return Eigen::Vector3d(lat0 + enu.y() / r * 180 / M_PI,
                           lon0 + enu.x() / (r * std::cos(lat0 * M_PI / 180)) * 180 / M_PI,
                           h0 + enu.z());
  };
  struct Camera {
    Eigen::Vector3d position, target;
    int target_id;
    bool north_side;
  };
  std::vector<Camera> cameras;
  int target_id = 0;
  for (const bool north : {true, false}) {
    for (const double x : {0.0, 20.0, 40.0}) {
      ++target_id;
      const Eigen::Vector3d target(x, north ? 12 : -12, 5);
      for (const double dx : {-8.0, 0.0, 8.0})
        cameras.push_back({Eigen::Vector3d(x + dx, north ? -2 : 2, 2.5), target, target_id, north});
    }
  }
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const Camera& c : cameras) mean += lla(c.position);
  const EnuFrame frame(mean / cameras.size());
  const cv::Mat black(640, 640, CV_8UC3, cv::Scalar(0, 0, 0));
  for (size_t k = 0; k < cameras.size(); ++k) {
    const Camera& c = cameras[k];
    const Eigen::Vector3d d =
        frame.FromGeodetic(lla(c.target)) - frame.FromGeodetic(lla(c.position));
    const double heading = std::atan2(d.x(), d.y()) * 180 / M_PI;
    const double pitch = std::atan2(d.z(), std::hypot(d.x(), d.y())) * 180 / M_PI;
    char stem[64], line[512];
    std::snprintf(stem, sizeof(stem), "0000001_%07zu_%07zu_%07d", k + 1, k + 1, c.target_id);
    const Eigen::Vector3d t = lla(c.target), p = lla(c.position);
    std::snprintf(line, sizeof(line),
                  "d 1 %d %zu %zu %.9f %.9f %.3f 0 %d 0 %.9f %.9f %.3f %.3f %.6f %.6f 0\n",
                  c.target_id, k + 1, k + 1, t.x(), t.y(), t.z(), c.north_side ? -1 : 1, p.x(),
                  p.y(), p.z(), d.norm(), heading, pitch);
    test::WriteText(folder + "/" + stem + ".txt", line);
    cv::imwrite(folder + "/" + stem + ".jpg", black);
  }
  test::WriteText(dir.File("manifest.yaml"),
                  "name: city\nkind: streetview\nroot: streetview\nscenes: [\"0001\"]\n");
  const std::string catalogue = dir.File("c.sqlite");
  for (const std::vector<std::string>& step :
       std::vector<std::vector<std::string>>{{"ingest", "--manifest", dir.File("manifest.yaml")},
                                             {"visibility"},
                                             {"overlap"},
                                             {"select"}}) {
    std::vector<std::string> args(step.begin() + 1, step.end());
    args.insert(args.end(), {"--catalogue", catalogue, "--log-level", "warn"});
    const test::CommandResult result = RunStage(step[0], args);
    ASSERT_EQ(result.exit_code, 0) << step[0] << ": " << result.output;
  }
  Catalogue c(catalogue);
  const auto scenes = c.Scenes();
  ASSERT_EQ(scenes.size(), 1u);
  std::map<int64_t, size_t> index;  // image id -> camera
  for (const ImageRecord& image : c.Images(scenes[0].scene_id)) {
    const std::string stem = std::filesystem::path(image.path).stem().string();
    index[image.image_id] = std::stoul(stem.substr(8, 7)) - 1;
    // The camera sees its own target at the image centre.
    const Camera& cam = cameras[index[image.image_id]];
    const Eigen::Vector3d target_cam = image.cam_from_world * frame.FromGeodetic(lla(cam.target));
    const auto pixel = image.Intrinsics().Project(target_cam);
    ASSERT_TRUE(pixel.has_value());
    EXPECT_NEAR(pixel->x(), 320, 2.0);
    EXPECT_NEAR(pixel->y(), 320, 2.0);
  }
  ASSERT_EQ(index.size(), cameras.size());
  int same_target = 0, across = 0, selected = 0;
  double min_iou = 1, max_iou = 0;
  std::set<std::pair<size_t, size_t>> paired;
  for (const PairRecord& p : c.Pairs(scenes[0].scene_id)) {
    const Camera& a = cameras[index.at(p.image1_id)];
    const Camera& b = cameras[index.at(p.image2_id)];
    paired.insert(std::minmax(index.at(p.image1_id), index.at(p.image2_id)));
    EXPECT_EQ(a.north_side, b.north_side) << "cameras looking at opposite facades share no points";
    across += a.north_side != b.north_side;
    if (a.target_id == b.target_id) {
      ++same_target;
      min_iou = std::min(min_iou, p.iou);
      max_iou = std::max(max_iou, p.iou);
      EXPECT_GT(p.iou, 0.3) << "cameras " << index.at(p.image1_id) << ", " << index.at(p.image2_id);
      EXPECT_GT(p.score, 0.05);
    }
    selected += p.selected;
  }
  EXPECT_EQ(across, 0);
  std::printf("city block: %zu candidate pairs, same-target IoU %.3f..%.3f, %d selected\n",
              paired.size(), min_iou, max_iou, selected);
  // Every two cameras of one target are a candidate pair (3 per target, 6 targets).
  EXPECT_EQ(same_target, 18);
  EXPECT_GE(selected, 6);

  // Kd-tree candidates over the camera positions (the Street View workflow's setting): with a bound
  // of twice the visibility distance they lose nothing, so the pairs are the same.
  std::map<std::pair<int64_t, int64_t>, double> by_index;
  for (const PairRecord& p : c.Pairs(scenes[0].scene_id))
    by_index[{p.image1_id, p.image2_id}] = p.iou;
  const test::CommandResult bounded = RunStage(
      "overlap", {"--max-camera-distance", "120", "--catalogue", catalogue, "--log-level", "warn"});
  ASSERT_EQ(bounded.exit_code, 0) << bounded.output;
  std::map<std::pair<int64_t, int64_t>, double> by_kdtree;
  for (const PairRecord& p : Catalogue(catalogue).Pairs(scenes[0].scene_id))
    by_kdtree[{p.image1_id, p.image2_id}] = p.iou;
  EXPECT_EQ(by_kdtree, by_index);
}

}  // namespace
}  // namespace xvc
