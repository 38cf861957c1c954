// The stereo and flow benchmarks' formats, layouts and metrics: format-exact files written byte by
// byte, the real Middlebury and ETH3D pairs of tests/fixtures/stereo, and the metrics against an
// independent computation (numpy with its own PFM parser, PIL for the masks).

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "geometry/error.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"
#include "training/benchmarks/formats.h"
#include "training/benchmarks/layouts.h"
#include "training/benchmarks/metrics.h"

namespace xvc::benchmarks {
namespace {

namespace fs = std::filesystem;
constexpr float kInf = std::numeric_limits<float>::infinity();

std::string StereoFixtures() { return test::FixturesDir() + "/stereo"; }

void WriteBytes(const std::string& path, const std::string& bytes) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path, std::ios::binary) << bytes;
}

std::string BigEndianFloat(float value) {
  unsigned char b[4];
  std::memcpy(b, &value, 4);
  return std::string{static_cast<char>(b[3]), static_cast<char>(b[2]), static_cast<char>(b[1]),
                     static_cast<char>(b[0])};
}

std::string LittleEndianFloat(float value) {
  char b[4];
  std::memcpy(b, &value, 4);
  return std::string(b, 4);
}

std::string LittleEndianInt(int32_t value) {
  char b[4];
  std::memcpy(b, &value, 4);
  return std::string(b, 4);
}

// The message of the DataError `call` throws (empty when it throws none).
template <typename F>
std::string DataErrorOf(F call) {
  try {
    call();
  } catch (const DataError& error) {
    return error.what();
  }
  return "";
}

TEST(Pfm, ReadsBigEndianColourRowsBottomUp) {
  test::TempDir dir;
  // 2 x 2, three channels, scale +1 (big-endian); the file's first row is the image's bottom row.
  std::string bytes = "PF\n2 2\n1.0\n";
  for (float v : {10.f, 11.f, 12.f, 20.f, 21.f, 22.f, 30.f, 31.f, 32.f, 40.f, 41.f, 42.f})
    bytes += BigEndianFloat(v);
  WriteBytes(dir.File("a.pfm"), bytes);
  const cv::Mat values = ReadPfm(dir.File("a.pfm"));
  ASSERT_EQ(values.type(), CV_32FC3);
  EXPECT_EQ(values.at<cv::Vec3f>(1, 0), cv::Vec3f(10, 11, 12));  // bottom-left
  EXPECT_EQ(values.at<cv::Vec3f>(1, 1), cv::Vec3f(20, 21, 22));
  EXPECT_EQ(values.at<cv::Vec3f>(0, 0), cv::Vec3f(30, 31, 32));  // top-left
}

TEST(Pfm, ReadsLittleEndianGreyWithInfAndRoundTrips) {
  test::TempDir dir;
  std::string bytes = "Pf\n3 1\n-0.003922\n";  // Middlebury's scale: only its sign matters
  for (float v : {1.5f, kInf, 70.25f}) bytes += LittleEndianFloat(v);
  WriteBytes(dir.File("d.pfm"), bytes);
  const cv::Mat values = ReadPfm(dir.File("d.pfm"));
  ASSERT_EQ(values.type(), CV_32FC1);
  EXPECT_EQ(values.at<float>(0, 0), 1.5f);
  EXPECT_TRUE(std::isinf(values.at<float>(0, 1)));
  EXPECT_EQ(values.at<float>(0, 2), 70.25f);
  for (bool little : {true, false}) {
    cv::Mat random(5, 7, CV_32FC1);
    cv::randu(random, -100, 100);
    random.at<float>(2, 3) = kInf;
    WritePfm(dir.File("w.pfm"), random, little);
    const cv::Mat back = ReadPfm(dir.File("w.pfm"));
    EXPECT_EQ(cv::norm(back != random, cv::NORM_L1), 0.0) << "little-endian " << little;
  }
}

TEST(Pfm, DamagedFilesAreNamedErrors) {
  test::TempDir dir;
  const std::string path = dir.File("bad.pfm");
  auto error_for = [&](const std::string& bytes) {
    WriteBytes(path, bytes);
    return DataErrorOf([&] { ReadPfm(path); });
  };
  EXPECT_NE(error_for("P6\n2 2\n255\n").find("not a PFM file"), std::string::npos);
  EXPECT_NE(error_for("Pf\n4 4\n-1\n" + std::string(12, '\0')).find("truncated"),
            std::string::npos);
  EXPECT_NE(error_for("Pf\n100000 100000\n-1\n").find("implausible image size"), std::string::npos);
  EXPECT_NE(error_for("Pf\n2 x\n-1\n").find("not a number (height)"), std::string::npos);
  EXPECT_NE(error_for("Pf\n2 2\n0\n" + std::string(16, '\0')).find("scale 0"), std::string::npos);
  EXPECT_NE(error_for("Pf\n2").find("ends early"), std::string::npos);
  EXPECT_NE(error_for("Pf\n2 2\n-1\n").find(path), std::string::npos);
  EXPECT_NE(DataErrorOf([&] { ReadPfm(dir.File("missing.pfm")); }).find("missing.pfm"),
            std::string::npos);
}

TEST(Flo, RoundTripsAndMarksSintelUnknownsInfinite) {
  test::TempDir dir;
  std::string bytes = LittleEndianFloat(202021.25f) + LittleEndianInt(2) + LittleEndianInt(1);
  for (float v : {1.25f, -2.5f, 1e10f, 1e10f}) bytes += LittleEndianFloat(v);
  WriteBytes(dir.File("a.flo"), bytes);
  const cv::Mat flow = ReadFlo(dir.File("a.flo"));
  ASSERT_EQ(flow.type(), CV_32FC2);
  EXPECT_EQ(flow.at<cv::Vec2f>(0, 0), cv::Vec2f(1.25f, -2.5f));
  EXPECT_TRUE(std::isinf(flow.at<cv::Vec2f>(0, 1)[0]) && std::isinf(flow.at<cv::Vec2f>(0, 1)[1]));
  WriteFlo(dir.File("b.flo"), flow);
  std::ifstream in(dir.File("b.flo"), std::ios::binary);
  const std::string written((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(written, bytes) << "the writer gives the format byte for byte";
  WriteBytes(dir.File("c.flo"), bytes.substr(0, bytes.size() - 3));
  EXPECT_NE(DataErrorOf([&] { ReadFlo(dir.File("c.flo")); }).find("truncated"), std::string::npos);
  WriteBytes(dir.File("d.flo"), "PIEX" + bytes.substr(4));
  EXPECT_NE(DataErrorOf([&] { ReadFlo(dir.File("d.flo")); }).find("magic"), std::string::npos);
}

TEST(Kitti, DisparityAndFlowPngsDecodeAsTheDevkit) {
  test::TempDir dir;
  // Written with OpenCV directly, as the KITTI devkit writes them.
  cv::Mat disparity_png(1, 3, CV_16UC1);
  disparity_png.at<uint16_t>(0, 0) = 0;
  disparity_png.at<uint16_t>(0, 1) = 256 * 12 + 64;  // 12.25 px
  disparity_png.at<uint16_t>(0, 2) = 65535;
  cv::imwrite(dir.File("disp.png"), disparity_png);
  const cv::Mat disparity = ReadKittiDisparity(dir.File("disp.png"));
  EXPECT_TRUE(std::isinf(disparity.at<float>(0, 0)));
  EXPECT_FLOAT_EQ(disparity.at<float>(0, 1), 12.25f);
  EXPECT_FLOAT_EQ(disparity.at<float>(0, 2), 65535 / 256.0f);
  WriteKittiDisparity(dir.File("disp2.png"), disparity);
  EXPECT_EQ(cv::norm(cv::imread(dir.File("disp2.png"), cv::IMREAD_UNCHANGED), disparity_png,
                     cv::NORM_INF),
            0);

  cv::Mat flow_png(1, 2, CV_16UC3);  // OpenCV order B, G, R = valid, v, u
  flow_png.at<cv::Vec<uint16_t, 3>>(0, 0) = {1, 32768 - 64, 32768 + 160};  // u 2.5, v -1
  flow_png.at<cv::Vec<uint16_t, 3>>(0, 1) = {0, 40000, 40000};
  cv::imwrite(dir.File("flow.png"), flow_png);
  const cv::Mat flow = ReadKittiFlow(dir.File("flow.png"));
  EXPECT_EQ(flow.at<cv::Vec2f>(0, 0), cv::Vec2f(2.5f, -1.0f));
  EXPECT_TRUE(std::isinf(flow.at<cv::Vec2f>(0, 1)[0]));
  WriteKittiFlow(dir.File("flow2.png"), flow);
  const cv::Mat again = ReadKittiFlow(dir.File("flow2.png"));
  EXPECT_EQ(again.at<cv::Vec2f>(0, 0), cv::Vec2f(2.5f, -1.0f));
  EXPECT_TRUE(std::isinf(again.at<cv::Vec2f>(0, 1)[1]));

  cv::imwrite(dir.File("eight.png"), cv::Mat(2, 2, CV_8UC1, cv::Scalar(3)));
  EXPECT_NE(DataErrorOf([&] { ReadKittiDisparity(dir.File("eight.png")); }).find("16-bit PNG"),
            std::string::npos);
  std::ifstream in(dir.File("flow.png"), std::ios::binary);
  std::string png((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  WriteBytes(dir.File("cut.png"), png.substr(0, png.size() / 2));
  EXPECT_NE(DataErrorOf([&] { ReadKittiFlow(dir.File("cut.png")); }).find("cut.png"),
            std::string::npos);
}

// The seven real pairs: every ground truth decodes at its image's size, and the pixels the
// benchmark marks invalid (mask 0) are those without a finite disparity.
TEST(RealFixtures, MiddleburyAndEth3dGroundTruthMatchTheirImagesAndMasks) {
  const auto middlebury =
      ListBenchmark("middlebury", Task::kStereo, StereoFixtures() + "/Middlebury");
  const auto eth3d = ListBenchmark("eth3d", Task::kStereo, StereoFixtures() + "/ETH3D");
  ASSERT_EQ(middlebury.size(), 3u);
  ASSERT_EQ(eth3d.size(), 4u);
  EXPECT_EQ(middlebury[0].name, "MiddEval3/trainingQ/ArtL");
  EXPECT_EQ(eth3d[0].name, "two_view_training/delivery_area_1s");
  std::vector<BenchmarkPair> all = middlebury;
  all.insert(all.end(), eth3d.begin(), eth3d.end());
  for (const BenchmarkPair& pair : all) {
    SCOPED_TRACE(pair.name);
    const cv::Mat image = ReadImage(pair.image1);
    const StereoCalibration calibration =
        ReadStereoCalibration((fs::path(pair.image1).parent_path() / "calib.txt").string());
    EXPECT_EQ(image.cols, calibration.width);
    EXPECT_EQ(image.rows, calibration.height);
    EXPECT_GT(calibration.ndisp, 0);
    const GroundTruth truth = LoadGroundTruth(pair, image.size());
    ASSERT_FALSE(truth.values.empty());
    ASSERT_FALSE(truth.nonoccluded.empty());
    const cv::Mat mask = ReadMask(pair.nonoccluded, image.size());
    int64_t finite = 0, agree = 0, noc = 0, noc_finite = 0;
    double max_disparity = 0;
    for (int r = 0; r < mask.rows; ++r) {
      for (int c = 0; c < mask.cols; ++c) {
        const float d = truth.values.at<float>(r, c);
        const bool known = std::isfinite(d);
        finite += known;
        agree += known == (mask.at<uchar>(r, c) != 0);
        noc += truth.nonoccluded.at<uchar>(r, c);
        noc_finite += truth.nonoccluded.at<uchar>(r, c) && known;
        if (known) max_disparity = std::max<double>(max_disparity, d);
      }
    }
    const double pixels = static_cast<double>(mask.total());
    EXPECT_GT(finite / pixels, 0.2);
    EXPECT_EQ(noc_finite, noc) << "every non-occluded pixel has ground truth";
    EXPECT_GT(agree / pixels, 0.99) << "mask 0 where the disparity is unknown";
    EXPECT_LE(max_disparity, calibration.ndisp) << "disparities within calib.txt's ndisp";
  }
}

// The same real pairs as flow pairs: u = -disparity, v = 0 wherever the disparity is known, the
// same masks; a flow prediction of (-d', 0) scores exactly the stereo prediction d' (EPE = avgerr).
TEST(RealFixtures, MiddleburyAndEth3dPairsServeAsFlowGroundTruth) {
  for (const char* name : {"middlebury", "eth3d"}) {
    const std::string root =
        StereoFixtures() + (std::string(name) == "middlebury" ? "/Middlebury" : "/ETH3D");
    const auto stereo = ListBenchmark(name, Task::kStereo, root);
    const auto flow = ListBenchmark(name, Task::kFlow, root);
    ASSERT_EQ(flow.size(), stereo.size());
    for (size_t k = 0; k < flow.size(); ++k) {
      SCOPED_TRACE(flow[k].name);
      EXPECT_EQ(flow[k].name, stereo[k].name);
      EXPECT_EQ(flow[k].image1, stereo[k].image1);
      EXPECT_EQ(flow[k].image2, stereo[k].image2);
      EXPECT_EQ(flow[k].ground_truth_format, "pfm_disparity_as_flow");
      const cv::Size size = ReadImage(flow[k].image1).size();
      const GroundTruth d = LoadGroundTruth(stereo[k], size);
      const GroundTruth uv = LoadGroundTruth(flow[k], size);
      ASSERT_EQ(uv.values.type(), CV_32FC2);
      EXPECT_EQ(cv::countNonZero(uv.nonoccluded != d.nonoccluded), 0);
      int64_t known = 0, mismatched = 0;
      cv::Mat stereo_prediction(size, CV_32FC1), flow_prediction(size, CV_32FC2);
      for (int r = 0; r < size.height; ++r) {
        for (int c = 0; c < size.width; ++c) {
          const float disparity = d.values.at<float>(r, c);
          const cv::Vec2f f = uv.values.at<cv::Vec2f>(r, c);
          if (std::isfinite(disparity)) {
            ++known;
            mismatched += !(f[0] == -disparity && f[1] == 0.0f);
          } else {
            mismatched += std::isfinite(f[0]) || std::isfinite(f[1]);
          }
          const float guess = 20.0f + 0.01f * static_cast<float>(c);  // any prediction
          stereo_prediction.at<float>(r, c) = guess;
          flow_prediction.at<cv::Vec2f>(r, c) = cv::Vec2f(-guess, 0.0f);
        }
      }
      EXPECT_GT(known, 0);
      EXPECT_EQ(mismatched, 0);
      const nlohmann::json s = EvaluateStereo(stereo_prediction, d.values, d.nonoccluded).Json();
      const nlohmann::json f = EvaluateFlow(flow_prediction, uv.values, uv.nonoccluded).Json();
      for (const char* subset : {"all", "noc"}) {
        EXPECT_EQ(f[subset]["pixels"], s[subset]["pixels"]);
        EXPECT_NEAR(f[subset]["EPE"].get<double>(), s[subset]["avgerr"].get<double>(), 1e-4);
        EXPECT_NEAR(f[subset]["bad@1.0"].get<double>(), s[subset]["bad@1.0"].get<double>(), 1e-9);
      }
    }
  }
}

// A KITTI 2015, KITTI 2012, SceneFlow, Sintel and FlyingChairs folder in their download layouts.
TEST(Layouts, EachBenchmarkListsItsPairsFromItsOwnLayout) {
  test::TempDir dir;
  const cv::Mat grey(4, 6, CV_8UC1, cv::Scalar(100));
  cv::Mat disparity_png(4, 6, CV_16UC1, cv::Scalar(256 * 3));
  auto image = [&](const std::string& relative) {
    fs::create_directories(fs::path(dir.File(relative)).parent_path());
    cv::imwrite(dir.File(relative), grey);
  };
  for (const char* id : {"000000", "000001"}) {
    const std::string s(id);
    image("k15/training/image_2/" + s + "_10.png");
    image("k15/training/image_2/" + s + "_11.png");
    image("k15/training/image_3/" + s + "_10.png");
    fs::create_directories(dir.File("k15/training/disp_occ_0"));
    fs::create_directories(dir.File("k15/training/disp_noc_0"));
    cv::imwrite(dir.File("k15/training/disp_occ_0/" + s + "_10.png"), disparity_png);
    cv::Mat noc = disparity_png.clone();
    noc.at<uint16_t>(0, 0) = 0;
    cv::imwrite(dir.File("k15/training/disp_noc_0/" + s + "_10.png"), noc);
  }
  const auto k15 = ListBenchmark("kitti2015", Task::kStereo, dir.File("k15"));
  ASSERT_EQ(k15.size(), 2u);
  EXPECT_EQ(k15[1].name, "000001");
  EXPECT_EQ(fs::path(k15[1].image2).parent_path().filename(), "image_3");
  const GroundTruth k15_truth = LoadGroundTruth(k15[0], grey.size());
  EXPECT_FLOAT_EQ(k15_truth.values.at<float>(1, 1), 3.0f);
  EXPECT_EQ(k15_truth.nonoccluded.at<uchar>(0, 0), 0);
  EXPECT_EQ(k15_truth.nonoccluded.at<uchar>(0, 1), 1);
  EXPECT_THROW(ListBenchmark("kitti2015", Task::kFlow, dir.File("k15")), DataError)
      << "no flow_occ folder: no flow pair";

  image("k12/training/colored_0/000007_10.png");
  image("k12/training/colored_0/000007_11.png");
  fs::create_directories(dir.File("k12/training/flow_occ"));
  cv::imwrite(dir.File("k12/training/flow_occ/000007_10.png"),
              cv::Mat(4, 6, CV_16UC3, cv::Scalar(1, 32768, 32768 + 64)));
  const auto k12 = ListBenchmark("kitti2012", Task::kFlow, dir.File("k12"));
  ASSERT_EQ(k12.size(), 1u);
  EXPECT_EQ(fs::path(k12[0].image2).filename(), "000007_11.png");
  EXPECT_EQ(LoadGroundTruth(k12[0], grey.size()).values.at<cv::Vec2f>(2, 2), cv::Vec2f(1.0f, 0.0f));

  image("sf/frames_finalpass/TRAIN/A/0001/left/0006.png");
  image("sf/frames_finalpass/TRAIN/A/0001/right/0006.png");
  WritePfm(dir.File("sf/disparity/TRAIN/A/0001/left/0006.pfm"),
           cv::Mat(4, 6, CV_32FC1, cv::Scalar(7)));
  const auto sceneflow = ListBenchmark("sceneflow", Task::kStereo, dir.File("sf"));
  ASSERT_EQ(sceneflow.size(), 1u);
  EXPECT_EQ(sceneflow[0].name, "TRAIN/A/0001/0006");
  EXPECT_EQ(LoadGroundTruth(sceneflow[0], grey.size()).values.at<float>(3, 5), 7.0f);
  EXPECT_THROW(ListBenchmark("sceneflow", Task::kStereo, dir.File("sf"), "clean"), DataError);

  for (const char* frame : {"frame_0001", "frame_0002", "frame_0003"}) {
    image(std::string("sintel/training/final/alley_1/") + frame + ".png");
  }
  for (const char* frame : {"frame_0001", "frame_0002"}) {
    WriteFlo(dir.File(std::string("sintel/training/flow/alley_1/") + frame + ".flo"),
             cv::Mat(4, 6, CV_32FC2, cv::Scalar(1, 2)));
    image(std::string("sintel/training/occlusions/alley_1/") + frame + ".png");
  }
  const auto sintel = ListBenchmark("sintel", Task::kFlow, dir.File("sintel"));
  ASSERT_EQ(sintel.size(), 2u) << "frames 1-2 and 2-3";
  EXPECT_EQ(sintel[1].name, "alley_1/frame_0002");
  EXPECT_EQ(fs::path(sintel[1].image2).filename(), "frame_0003.png");
  EXPECT_EQ(cv::countNonZero(LoadGroundTruth(sintel[0], grey.size()).nonoccluded), 0)
      << "occlusions/ 100 everywhere: nothing non-occluded";

  fs::create_directories(dir.File("chairs/data"));
  for (const char* name : {"chairs/data/00001_img1.ppm", "chairs/data/00001_img2.ppm"})
    cv::imwrite(dir.File(name), cv::Mat(4, 6, CV_8UC3, cv::Scalar(10, 20, 30)));
  WriteFlo(dir.File("chairs/data/00001_flow.flo"), cv::Mat(4, 6, CV_32FC2, cv::Scalar(-1, 0.5)));
  const auto chairs = ListBenchmark("flyingchairs", Task::kFlow, dir.File("chairs"));
  ASSERT_EQ(chairs.size(), 1u);
  EXPECT_EQ(ReadImage(chairs[0].image1).size(), grey.size()) << "PPM decodes";

  // Middlebury 2014's layout: <scene>-perfect/ with disp0.pfm (no mask).
  image("mb2014/Adirondack-perfect/im0.png");
  image("mb2014/Adirondack-perfect/im1.png");
  WritePfm(dir.File("mb2014/Adirondack-perfect/disp0.pfm"), cv::Mat(4, 6, CV_32FC1, cv::Scalar(9)));
  const auto mb2014 = ListBenchmark("middlebury", Task::kStereo, dir.File("mb2014"));
  ASSERT_EQ(mb2014.size(), 1u);
  EXPECT_EQ(mb2014[0].name, "Adirondack-perfect");
  const GroundTruth mb2014_truth = LoadGroundTruth(mb2014[0], grey.size());
  EXPECT_EQ(mb2014_truth.values.at<float>(0, 0), 9.0f);
  EXPECT_TRUE(mb2014_truth.nonoccluded.empty());

  EXPECT_THROW(ListBenchmark("sceneflow", Task::kFlow, dir.File("sf")), std::invalid_argument);
  EXPECT_THROW(ListBenchmark("sintel", Task::kStereo, dir.File("sintel")), std::invalid_argument);
  const auto mb2014_flow = ListBenchmark("middlebury", Task::kFlow, dir.File("mb2014"));
  ASSERT_EQ(mb2014_flow.size(), 1u);
  EXPECT_EQ(LoadGroundTruth(mb2014_flow[0], grey.size()).values.at<cv::Vec2f>(0, 0),
            cv::Vec2f(-9.0f, 0.0f));
  EXPECT_THROW(ListBenchmark("kitti", Task::kStereo, dir.File("k15")), std::invalid_argument);
  EXPECT_NE(DataErrorOf([&] {
              ListBenchmark("eth3d", Task::kStereo, dir.File("chairs"));
            }).find("no eth3d pair found"),
            std::string::npos);
  EXPECT_NE(DataErrorOf([&] {
              ListBenchmark("eth3d", Task::kStereo, dir.File("none"));
            }).find("benchmark folder not found"),
            std::string::npos);
}

TEST(Metrics, StereoFiguresOfAHandWorkedExample) {
  // Errors 0.25, 0.75, 1.5, 2.5, 4 on five valid pixels; one pixel without ground truth.
  cv::Mat truth = (cv::Mat_<float>(1, 6) << 10, 10, 10, 10, 100, kInf);
  cv::Mat prediction = (cv::Mat_<float>(1, 6) << 10.25f, 9.25f, 11.5f, 12.5f, 104, 3);
  cv::Mat noc = (cv::Mat_<uchar>(1, 6) << 1, 1, 0, 0, 1, 1);
  const nlohmann::json metrics = EvaluateStereo(prediction, truth, noc).Json();
  EXPECT_EQ(metrics["all"]["pixels"], 5);
  EXPECT_DOUBLE_EQ(metrics["all"]["avgerr"].get<double>(), 9.0 / 5);
  EXPECT_DOUBLE_EQ(metrics["all"]["rmse"].get<double>(),
                   std::sqrt((0.0625 + 0.5625 + 2.25 + 6.25 + 16) / 5));
  EXPECT_DOUBLE_EQ(metrics["all"]["bad@0.5"].get<double>(), 80.0);
  EXPECT_DOUBLE_EQ(metrics["all"]["bad@1.0"].get<double>(), 60.0);
  EXPECT_DOUBLE_EQ(metrics["all"]["bad@2.0"].get<double>(), 40.0);
  EXPECT_DOUBLE_EQ(metrics["all"]["bad@3.0"].get<double>(), 20.0);
  EXPECT_DOUBLE_EQ(metrics["all"]["D1"].get<double>(), 0.0) << "4 px is under 5 % of 100 px";
  EXPECT_EQ(metrics["noc"]["pixels"], 3);
  EXPECT_DOUBLE_EQ(metrics["noc"]["avgerr"].get<double>(), 5.0 / 3);
  const nlohmann::json empty = StereoMetrics().Json();
  EXPECT_TRUE(empty["all"]["avgerr"].is_null());
}

TEST(Metrics, FlowFiguresOfAHandWorkedExample) {
  cv::Mat truth(1, 4, CV_32FC2), prediction(1, 4, CV_32FC2);
  truth.at<cv::Vec2f>(0, 0) = {3, 4};          // speed 5
  prediction.at<cv::Vec2f>(0, 0) = {3, 4.5f};  // EPE 0.5
  truth.at<cv::Vec2f>(0, 1) = {30, 40};        // speed 50
  prediction.at<cv::Vec2f>(0, 1) = {33, 44};   // EPE 5, 10 % of 50: a KITTI outlier
  truth.at<cv::Vec2f>(0, 2) = {12, 0};         // speed 12
  prediction.at<cv::Vec2f>(0, 2) = {12, -2};   // EPE 2
  truth.at<cv::Vec2f>(0, 3) = {kInf, kInf};
  prediction.at<cv::Vec2f>(0, 3) = {0, 0};
  const nlohmann::json m = EvaluateFlow(prediction, truth).Json()["all"];
  EXPECT_EQ(m["pixels"], 3);
  EXPECT_DOUBLE_EQ(m["EPE"].get<double>(), 7.5 / 3);
  EXPECT_DOUBLE_EQ(m["L1"].get<double>(), (0.5 + 7 + 2) / 3);
  EXPECT_NEAR(m["bad@0.5"].get<double>(), 200.0 / 3, 1e-12) << "EPE 0.5 is not above 0.5";
  EXPECT_NEAR(m["bad@3.0"].get<double>(), 100.0 / 3, 1e-12);
  EXPECT_NEAR(m["F1-all"].get<double>(), 100.0 / 3, 1e-12);
  EXPECT_DOUBLE_EQ(m["s0-10"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(m["s10-40"].get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(m["s40+"].get<double>(), 5.0);
  EXPECT_FALSE(EvaluateFlow(prediction, truth).Json().contains("noc"));
  EXPECT_THROW(EvaluateFlow(prediction, truth(cv::Rect(0, 0, 2, 1)).clone()),
               std::invalid_argument);
}

// On the seven real pairs, with a prediction made from the ground truth plus a known disturbance,
// the C++ figures equal numpy's, computed from the files with its own PFM parser and PIL.
TEST(Metrics, RealPairsAgreeWithAnIndependentNumpyComputation) {
  test::TempDir dir;
  std::vector<BenchmarkPair> pairs =
      ListBenchmark("middlebury", Task::kStereo, StereoFixtures() + "/Middlebury");
  const auto eth3d = ListBenchmark("eth3d", Task::kStereo, StereoFixtures() + "/ETH3D");
  pairs.insert(pairs.end(), eth3d.begin(), eth3d.end());
  nlohmann::json expected = nlohmann::json::array();
  std::string listing;
  StereoMetrics overall;
  for (size_t k = 0; k < pairs.size(); ++k) {
    const cv::Mat image = ReadImage(pairs[k].image1);
    const GroundTruth truth = LoadGroundTruth(pairs[k], image.size());
    cv::Mat prediction(truth.values.size(), CV_32FC1);
    for (int r = 0; r < prediction.rows; ++r)
      for (int c = 0; c < prediction.cols; ++c)
        prediction.at<float>(r, c) =
            (std::isfinite(truth.values.at<float>(r, c)) ? truth.values.at<float>(r, c) : 20.0f) +
            2.5f * std::sin(0.37f * r + 0.11f * c);
    const std::string out = dir.File("pred" + std::to_string(k) + ".pfm");
    WritePfm(out, prediction);
    const StereoMetrics metrics = EvaluateStereo(prediction, truth.values, truth.nonoccluded);
    overall += metrics;
    expected.push_back(metrics.Json());
    listing += out + " " + pairs[k].ground_truth + " " + pairs[k].nonoccluded + "\n";
  }
  test::WriteText(dir.File("pairs.txt"), listing);
  test::WriteText(dir.File("check.py"), R"(
import sys, json, numpy as np
def pfm(path):
    with open(path, 'rb') as f:
        kind = f.readline().strip(); w, h = map(int, f.readline().split()); scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype='<f4' if scale < 0 else '>f4')
    return np.flipud(data[:w * h].reshape(h, w))
def png_grey(path):
    from PIL import Image
    return np.asarray(Image.open(path).convert('L'), dtype=np.int32)
def figures(err):
    n = err.size
    return dict(pixels=int(n), avgerr=float(err.mean()), rmse=float(np.sqrt((err ** 2).mean())),
                **{'bad@%.1f' % t: float((err > t).mean() * 100) for t in (0.5, 1, 2, 3)})
results, total_all, total_noc = [], [], []
for line in open(sys.argv[1]):
    pred_path, gt_path, mask_path = line.split()
    pred, gt, mask = pfm(pred_path), pfm(gt_path), png_grey(mask_path)
    valid = np.isfinite(gt) & (gt > 0)
    err = np.abs(pred.astype(np.float64) - gt.astype(np.float64))
    noc = valid & (mask == 255)
    results.append(dict(all=figures(err[valid]), noc=figures(err[noc])))
    total_all.append(err[valid]); total_noc.append(err[noc])
print(json.dumps(dict(pairs=results, overall=dict(all=figures(np.concatenate(total_all)), noc=figures(np.concatenate(total_noc))))))
)");
  const test::CommandResult python = test::RunCommand("/usr/bin/python3 " + dir.File("check.py") +
                                                      " " + dir.File("pairs.txt") + " 2>&1");
  ASSERT_EQ(python.exit_code, 0) << python.output;
  const nlohmann::json numpy = nlohmann::json::parse(python.output);
  auto compare = [](const nlohmann::json& ours, const nlohmann::json& theirs,
                    const std::string& what) {
    for (const char* subset : {"all", "noc"}) {
      EXPECT_EQ(ours[subset]["pixels"], theirs[subset]["pixels"]) << what << " " << subset;
      for (const char* key : {"avgerr", "rmse", "bad@0.5", "bad@1.0", "bad@2.0", "bad@3.0"}) {
        EXPECT_NEAR(ours[subset][key].get<double>(), theirs[subset][key].get<double>(),
                    1e-9 * std::max(1.0, std::abs(theirs[subset][key].get<double>())))
            << what << " " << subset << " " << key;
      }
    }
  };
  for (size_t k = 0; k < pairs.size(); ++k) compare(expected[k], numpy["pairs"][k], pairs[k].name);
  compare(overall.Json(), numpy["overall"], "overall");
  std::printf(
      "[ figures ] 7 real pairs, prediction = truth + 2.5 sin(...): overall avgerr %.4f px, "
      "bad@1.0 %.2f %% (numpy agrees)\n",
      overall.Json()["all"]["avgerr"].get<double>(),
      overall.Json()["all"]["bad@1.0"].get<double>());
}

}  // namespace
}  // namespace xvc::benchmarks
