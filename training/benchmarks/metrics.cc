#include "training/benchmarks/metrics.h"

#include <cmath>
#include <limits>
#include <stdexcept>

namespace xvc::benchmarks {
namespace {

nlohmann::json Share(int64_t count, int64_t pixels) {
  return pixels ? nlohmann::json(100.0 * static_cast<double>(count) / static_cast<double>(pixels))
                : nlohmann::json(nullptr);
}

nlohmann::json Mean(double sum, int64_t pixels) {
  // A JSON number must be finite: a sum made infinite by a non-finite prediction is reported as
  // null with the pixel count, never as an invalid document.
  if (!pixels || !std::isfinite(sum)) return nullptr;
  return sum / static_cast<double>(pixels);
}

std::string BadKey(double threshold) {
  char text[16];
  std::snprintf(text, sizeof(text), "bad@%.1f", threshold);
  return text;
}

void CheckShapes(const cv::Mat& prediction, const cv::Mat& truth, const cv::Mat& nonoccluded,
                 int type) {
  if (prediction.type() != type || truth.type() != type)
    throw std::invalid_argument(
        "prediction and ground truth must both be float32 with the task's channels");
  if (prediction.size() != truth.size()) {
    throw std::invalid_argument("prediction is " + std::to_string(prediction.cols) + " x " +
                                std::to_string(prediction.rows) + ", the ground truth " +
                                std::to_string(truth.cols) + " x " + std::to_string(truth.rows));
  }
  if (!nonoccluded.empty() && (nonoccluded.size() != truth.size() || nonoccluded.type() != CV_8UC1))
    throw std::invalid_argument("the non-occlusion mask must be 8-bit, of the ground truth's size");
}

}  // namespace

void StereoErrorSums::Add(double error_px, double truth_px) {
  ++pixels;
  sum_abs += error_px;
  sum_squared += error_px * error_px;
  for (size_t k = 0; k < kBadThresholds.size(); ++k) bad[k] += !(error_px <= kBadThresholds[k]);
  d1_bad += !(error_px <= 3.0 || error_px <= 0.05 * std::abs(truth_px));
}

StereoErrorSums& StereoErrorSums::operator+=(const StereoErrorSums& other) {
  pixels += other.pixels;
  sum_abs += other.sum_abs;
  sum_squared += other.sum_squared;
  for (size_t k = 0; k < bad.size(); ++k) bad[k] += other.bad[k];
  d1_bad += other.d1_bad;
  return *this;
}

nlohmann::json StereoErrorSums::Json() const {
  nlohmann::json out;
  out["pixels"] = pixels;
  out["avgerr"] = Mean(sum_abs, pixels);
  const nlohmann::json mean_squared = Mean(sum_squared, pixels);
  out["rmse"] = mean_squared.is_null() ? nlohmann::json(nullptr)
                                       : nlohmann::json(std::sqrt(mean_squared.get<double>()));
  for (size_t k = 0; k < kBadThresholds.size(); ++k)
    out[BadKey(kBadThresholds[k])] = Share(bad[k], pixels);
  out["D1"] = Share(d1_bad, pixels);
  return out;
}

StereoMetrics& StereoMetrics::operator+=(const StereoMetrics& other) {
  all += other.all;
  nonoccluded += other.nonoccluded;
  has_nonoccluded = has_nonoccluded || other.has_nonoccluded;
  return *this;
}

nlohmann::json StereoMetrics::Json() const {
  nlohmann::json out;
  out["all"] = all.Json();
  if (has_nonoccluded) out["noc"] = nonoccluded.Json();
  return out;
}

StereoMetrics EvaluateStereo(const cv::Mat& prediction, const cv::Mat& truth,
                             const cv::Mat& nonoccluded) {
  CheckShapes(prediction, truth, nonoccluded, CV_32FC1);
  StereoMetrics metrics;
  metrics.has_nonoccluded = !nonoccluded.empty();
  for (int row = 0; row < truth.rows; ++row) {
    const float* p = prediction.ptr<float>(row);
    const float* t = truth.ptr<float>(row);
    const uchar* m = nonoccluded.empty() ? nullptr : nonoccluded.ptr<uchar>(row);
    for (int col = 0; col < truth.cols; ++col) {
      if (!std::isfinite(t[col])) continue;
      const double error = std::isfinite(p[col]) ? std::abs(static_cast<double>(p[col]) - t[col])
                                                 : std::numeric_limits<double>::infinity();
      metrics.all.Add(error, t[col]);
      if (m && m[col]) metrics.nonoccluded.Add(error, t[col]);
    }
  }
  return metrics;
}

void FlowErrorSums::Add(double du, double dv, double truth_speed) {
  const double epe = std::sqrt(du * du + dv * dv);
  ++pixels;
  sum_epe += epe;
  sum_l1 += std::abs(du) + std::abs(dv);
  for (size_t k = 0; k < kBadThresholds.size(); ++k) bad[k] += !(epe <= kBadThresholds[k]);
  f1_bad += !(epe <= 3.0 || epe <= 0.05 * truth_speed);
  for (size_t k = 0; k < speed_pixels.size(); ++k) {
    if (truth_speed >= kSpeedEdges[k] && truth_speed < kSpeedEdges[k + 1]) {
      ++speed_pixels[k];
      speed_sum_epe[k] += epe;
    }
  }
}

FlowErrorSums& FlowErrorSums::operator+=(const FlowErrorSums& other) {
  pixels += other.pixels;
  sum_epe += other.sum_epe;
  sum_l1 += other.sum_l1;
  for (size_t k = 0; k < bad.size(); ++k) bad[k] += other.bad[k];
  f1_bad += other.f1_bad;
  for (size_t k = 0; k < speed_pixels.size(); ++k) {
    speed_pixels[k] += other.speed_pixels[k];
    speed_sum_epe[k] += other.speed_sum_epe[k];
  }
  return *this;
}

nlohmann::json FlowErrorSums::Json() const {
  nlohmann::json out;
  out["pixels"] = pixels;
  out["EPE"] = Mean(sum_epe, pixels);
  out["L1"] = Mean(sum_l1, pixels);
  for (size_t k = 0; k < kBadThresholds.size(); ++k)
    out[BadKey(kBadThresholds[k])] = Share(bad[k], pixels);
  out["F1-all"] = Share(f1_bad, pixels);
  const char* bins[] = {"s0-10", "s10-40", "s40+"};
  for (size_t k = 0; k < speed_pixels.size(); ++k)
    out[bins[k]] = Mean(speed_sum_epe[k], speed_pixels[k]);
  return out;
}

FlowMetrics& FlowMetrics::operator+=(const FlowMetrics& other) {
  all += other.all;
  nonoccluded += other.nonoccluded;
  has_nonoccluded = has_nonoccluded || other.has_nonoccluded;
  return *this;
}

nlohmann::json FlowMetrics::Json() const {
  nlohmann::json out;
  out["all"] = all.Json();
  if (has_nonoccluded) out["noc"] = nonoccluded.Json();
  return out;
}

FlowMetrics EvaluateFlow(const cv::Mat& prediction, const cv::Mat& truth,
                         const cv::Mat& nonoccluded) {
  CheckShapes(prediction, truth, nonoccluded, CV_32FC2);
  FlowMetrics metrics;
  metrics.has_nonoccluded = !nonoccluded.empty();
  constexpr double kInf = std::numeric_limits<double>::infinity();
  for (int row = 0; row < truth.rows; ++row) {
    const float* p = prediction.ptr<float>(row);
    const float* t = truth.ptr<float>(row);
    const uchar* m = nonoccluded.empty() ? nullptr : nonoccluded.ptr<uchar>(row);
    for (int col = 0; col < truth.cols; ++col) {
      const float tu = t[2 * col], tv = t[2 * col + 1];
      if (!std::isfinite(tu) || !std::isfinite(tv)) continue;
      const bool finite = std::isfinite(p[2 * col]) && std::isfinite(p[2 * col + 1]);
      const double du = finite ? static_cast<double>(p[2 * col]) - tu : kInf;
      const double dv = finite ? static_cast<double>(p[2 * col + 1]) - tv : kInf;
      const double speed = std::sqrt(static_cast<double>(tu) * tu + static_cast<double>(tv) * tv);
      metrics.all.Add(du, dv, speed);
      if (m && m[col]) metrics.nonoccluded.Add(du, dv, speed);
    }
  }
  return metrics;
}

}  // namespace xvc::benchmarks
