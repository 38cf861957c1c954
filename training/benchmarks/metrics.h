#pragma once
// The benchmarks' error measures, accumulated over pixels so that a benchmark's overall figure
// weighs every valid pixel alike (as naver/croco's per-dataset metrics): add each pair's
// prediction, read the figures of a pair or of the sum of pairs.
//
// Stereo, on the pixels with finite ground truth ("all") and on those of them the benchmark marks
// non-occluded ("noc"): avgerr (mean |d - d_gt|, px), rmse, bad@t (% of pixels with error > t px)
// for t = 0.5, 1, 2, 3 (Middlebury's thresholds; KITTI's D1 is bad@3 with the 5 % rule below).
// Flow: EPE (mean end-point error, px), L1 (mean |du| + |dv|), bad@t (% with EPE > t) for t = 0.5,
// 1, 3, 5, F1-all (KITTI: % with EPE > 3 px and EPE > 5 % of |flow_gt|), and EPE per ground-truth
// speed bin s0-10, s10-40, s40+ (px per frame; Sintel's), empty bins reported as no value.

#include <array>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace xvc::benchmarks {

struct StereoErrorSums {
  static constexpr std::array<double, 4> kBadThresholds = {0.5, 1.0, 2.0, 3.0};
  int64_t pixels = 0;
  double sum_abs = 0.0, sum_squared = 0.0;
  std::array<int64_t, 4> bad = {0, 0, 0, 0};
  int64_t d1_bad = 0;  // KITTI D1: error > 3 px and > 5 % of the true disparity

  void Add(double error_px, double truth_px);
  StereoErrorSums& operator+=(const StereoErrorSums& other);
  // {"pixels", "avgerr", "rmse", "bad@0.5", "bad@1.0", "bad@2.0", "bad@3.0", "D1"}; the figures
  // are null when no pixel was added.
  nlohmann::json Json() const;
};

struct StereoMetrics {
  StereoErrorSums all, nonoccluded;
  bool has_nonoccluded = false;
  StereoMetrics& operator+=(const StereoMetrics& other);
  nlohmann::json Json() const;  // {"all": ..., "noc": ...} ("noc" only with a mask)
};

// prediction and truth CV_32FC1 of one size; nonoccluded CV_8UC1 (nonzero = non-occluded) or
// empty. Pixels whose truth is not finite are left out; a non-finite prediction at a valid pixel
// counts as an infinite error (bad at every threshold). Throws std::invalid_argument on sizes.
StereoMetrics EvaluateStereo(const cv::Mat& prediction, const cv::Mat& truth,
                             const cv::Mat& nonoccluded = cv::Mat());

struct FlowErrorSums {
  static constexpr std::array<double, 4> kBadThresholds = {0.5, 1.0, 3.0, 5.0};
  static constexpr std::array<double, 4> kSpeedEdges = {0.0, 10.0, 40.0, 1e300};
  int64_t pixels = 0;
  double sum_epe = 0.0, sum_l1 = 0.0;
  std::array<int64_t, 4> bad = {0, 0, 0, 0};
  int64_t f1_bad = 0;
  std::array<int64_t, 3> speed_pixels = {0, 0, 0};
  std::array<double, 3> speed_sum_epe = {0.0, 0.0, 0.0};

  void Add(double du, double dv, double truth_speed);
  FlowErrorSums& operator+=(const FlowErrorSums& other);
  // {"pixels", "EPE", "L1", "bad@0.5", "bad@1.0", "bad@3.0", "bad@5.0", "F1-all", "s0-10",
  // "s10-40", "s40+"}.
  nlohmann::json Json() const;
};

struct FlowMetrics {
  FlowErrorSums all, nonoccluded;
  bool has_nonoccluded = false;
  FlowMetrics& operator+=(const FlowMetrics& other);
  nlohmann::json Json() const;
};

// prediction and truth CV_32FC2 (u, v); as EvaluateStereo.
FlowMetrics EvaluateFlow(const cv::Mat& prediction, const cv::Mat& truth,
                         const cv::Mat& nonoccluded = cv::Mat());

}  // namespace xvc::benchmarks
