#include "stages/report/evaluation.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <vector>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/report/html_util.h"
#include "training/benchmarks/formats.h"
#include "training/benchmarks/layouts.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

constexpr int kThumbnailWidth = 240;

std::string Figure(const nlohmann::json& value, int decimals) {
  if (!value.is_number()) return "none";
  char text[32];
  std::snprintf(text, sizeof(text), "%.*f", decimals, value.get<double>());
  return text;
}

cv::Mat Thumbnail(const cv::Mat& image, int interpolation) {
  const int height = std::max(1, static_cast<int>(std::lround(image.rows * kThumbnailWidth /
                                                              static_cast<double>(image.cols))));
  cv::Mat small;
  cv::resize(image, small, cv::Size(kThumbnailWidth, height), 0, 0, interpolation);
  return small;
}

std::string ImageTag(const cv::Mat& bgr, const std::string& alt) {
  std::vector<uchar> bytes;
  cv::imencode(".png", bgr, bytes);
  return "<img alt='" + html::Escape(alt) + "' src='data:image/png;base64," +
         html::Base64(std::string(bytes.begin(), bytes.end())) + "'>";
}

// A one-channel float map in false colour over [lo, hi]; non-finite pixels black.
cv::Mat FalseColour(const cv::Mat& values, double lo, double hi, int colormap) {
  cv::Mat scaled(values.size(), CV_8UC1);
  cv::Mat known(values.size(), CV_8UC1);
  for (int y = 0; y < values.rows; ++y)
    for (int x = 0; x < values.cols; ++x) {
      const float v = values.at<float>(y, x);
      known.at<uchar>(y, x) = std::isfinite(v);
      scaled.at<uchar>(y, x) =
          std::isfinite(v)
              ? static_cast<uchar>(std::clamp((v - lo) / std::max(1e-9, hi - lo), 0.0, 1.0) * 255)
              : 0;
    }
  cv::Mat colour;
  cv::applyColorMap(scaled, colour, colormap);
  colour.setTo(cv::Scalar(0, 0, 0), known == 0);
  return colour;
}

// Optical flow as the usual colour wheel: hue the direction, brightness the length up to `largest`.
cv::Mat FlowColour(const cv::Mat& flow, double largest) {
  cv::Mat hsv(flow.size(), CV_8UC3);
  for (int y = 0; y < flow.rows; ++y)
    for (int x = 0; x < flow.cols; ++x) {
      const cv::Vec2f f = flow.at<cv::Vec2f>(y, x);
      if (!std::isfinite(f[0]) || !std::isfinite(f[1])) {
        hsv.at<cv::Vec3b>(y, x) = {0, 0, 0};
        continue;
      }
      const double angle = std::atan2(-f[1], -f[0]) / M_PI;  // (-1, 1]
      const double length = std::min(1.0, std::hypot(f[0], f[1]) / std::max(1e-9, largest));
      const uchar hue = static_cast<uchar>(static_cast<int>((angle + 1) * 90) % 180);
      hsv.at<cv::Vec3b>(y, x) = cv::Vec3b(hue, 255, static_cast<uchar>(length * 255));
    }
  cv::Mat bgr;
  cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
  return bgr;
}

// The value below which `share` of the finite values lie.
double Quantile(const cv::Mat& values, double share) {
  std::vector<float> finite;
  for (auto it = values.begin<float>(); it != values.end<float>(); ++it)
    if (std::isfinite(*it)) finite.push_back(*it);
  if (finite.empty()) return 1.0;
  const size_t k = std::min(finite.size() - 1, static_cast<size_t>(share * finite.size()));
  std::nth_element(finite.begin(), finite.begin() + k, finite.end());
  return finite[k];
}

cv::Mat Magnitude(const cv::Mat& flow) {
  std::vector<cv::Mat> channels;
  cv::split(flow, channels);
  cv::Mat magnitude;
  cv::magnitude(channels[0], channels[1], magnitude);
  return magnitude;
}

// The gallery row of one pair: five panels, or a line saying why they cannot be drawn.
std::string GalleryRow(const nlohmann::json& item, bool stereo) {
  std::ostringstream html;
  try {
    const cv::Mat image = benchmarks::ReadImage(item["image1"].get<std::string>());
    const cv::Mat prediction = stereo ? benchmarks::ReadPfm(item["prediction"].get<std::string>())
                                      : benchmarks::ReadFlo(item["prediction"].get<std::string>());
    cv::Mat truth;
    if (!item["ground_truth"].get<std::string>().empty()) {
      benchmarks::BenchmarkPair pair;
      pair.ground_truth = item["ground_truth"].get<std::string>();
      pair.ground_truth_format = item["ground_truth_format"].get<std::string>();
      truth = benchmarks::LoadGroundTruth(pair, image.size()).values;
    }
    const cv::Mat shown_truth = truth.empty() ? cv::Mat() : (stereo ? truth : Magnitude(truth));
    const cv::Mat shown_prediction = stereo ? prediction : Magnitude(prediction);
    const double hi =
        std::max(Quantile(shown_truth.empty() ? shown_prediction : shown_truth, 0.99), 1.0);
    auto colour = [&](const cv::Mat& values, const cv::Mat& original) {
      return stereo ? FalseColour(values, 0, hi, cv::COLORMAP_TURBO) : FlowColour(original, hi);
    };
    html << "<tr><td class='l'>" << html::Escape(item["name"].get<std::string>()) << "</td><td>"
         << ImageTag(Thumbnail(image, cv::INTER_AREA), "image 1") << "</td><td>";
    if (truth.empty()) {
      html << "<span class='empty'>no ground truth</span>";
    } else {
      html << ImageTag(Thumbnail(colour(shown_truth, truth), cv::INTER_NEAREST), "ground truth");
    }
    html << "</td><td>"
         << ImageTag(Thumbnail(colour(shown_prediction, prediction), cv::INTER_AREA), "prediction")
         << "</td><td>";
    if (!truth.empty()) {
      cv::Mat error(truth.size(), CV_32FC1);
      for (int y = 0; y < truth.rows; ++y)
        for (int x = 0; x < truth.cols; ++x) {
          if (stereo) {
            const float t = truth.at<float>(y, x);
            error.at<float>(y, x) = std::isfinite(t) ? std::abs(prediction.at<float>(y, x) - t)
                                                     : std::numeric_limits<float>::infinity();
          } else {
            const cv::Vec2f t = truth.at<cv::Vec2f>(y, x), p = prediction.at<cv::Vec2f>(y, x);
            error.at<float>(y, x) = std::isfinite(t[0]) ? std::hypot(p[0] - t[0], p[1] - t[1])
                                                        : std::numeric_limits<float>::infinity();
          }
        }
      html << ImageTag(Thumbnail(FalseColour(error, 0, 8, cv::COLORMAP_INFERNO), cv::INTER_NEAREST),
                       "error");
    }
    html << "</td><td>";
    if (item.contains("scale") && !item["scale"].get<std::string>().empty()) {
      const cv::Mat scale = benchmarks::ReadPfm(item["scale"].get<std::string>());
      html << ImageTag(Thumbnail(FalseColour(scale, Quantile(scale, 0.01), Quantile(scale, 0.99),
                                             cv::COLORMAP_VIRIDIS),
                                 cv::INTER_AREA),
                       "scale");
    }
    html << "</td></tr>\n";
  } catch (const std::exception& error) {
    return "<tr><td class='l'>" + html::Escape(item.value("name", "")) +
           "</td><td colspan='5' class='l'>" +
           html::Escape(std::string("cannot draw: ") + error.what()) + "</td></tr>\n";
  }
  return html.str();
}

}  // namespace

nlohmann::json ReadEvaluation(const std::string& folder, int gallery) {
  const std::string path = (fs::path(folder) / "metrics.json").string();
  if (!fs::is_regular_file(path))
    throw DataError(path, "", "no metrics.json: not an xvc-evaluate --out folder (--evaluation)");
  nlohmann::json metrics;
  try {
    metrics = nlohmann::json::parse(ReadFileToString(path));
  } catch (const nlohmann::json::exception& error) {
    throw DataError(path, "", std::string("not JSON: ") + error.what());
  }
  for (const char* key : {"benchmark", "task", "overall", "pairs", "counts"})
    if (!metrics.contains(key))
      throw DataError(path, "", std::string("no '") + key + "': not xvc-evaluate's metrics.json");
  nlohmann::json section = {{"folder", folder},
                            {"benchmark", metrics["benchmark"]},
                            {"task", metrics["task"]},
                            {"root", metrics.value("root", "")},
                            {"model", metrics.value("model", nlohmann::json::object())},
                            {"tiling", metrics.value("tiling", nlohmann::json::object())},
                            {"counts", metrics["counts"]},
                            {"overall", metrics["overall"]}};
  nlohmann::json pairs = nlohmann::json::array(), items = nlohmann::json::array();
  for (const auto& pair : metrics["pairs"]) {
    nlohmann::json row = {{"name", pair.value("name", "")}, {"status", pair.value("status", "")}};
    if (pair.contains("metrics")) row["metrics"] = pair["metrics"];
    if (pair.contains("error")) row["error"] = pair["error"];
    if (pair.contains("seconds")) row["seconds"] = pair["seconds"];
    pairs.push_back(row);
    if (static_cast<int>(items.size()) < gallery && pair.value("status", "") == "ok" &&
        pair.contains("prediction")) {
      // xvc-evaluate records each pair's ground-truth format (PFM, .flo, KITTI PNG).
      const std::string format = pair.value("ground_truth_format", "");
      items.push_back(
          {{"name", pair["name"]},
           {"image1", pair.value("image1", "")},
           {"ground_truth", format.empty() ? "" : pair.value("ground_truth", "")},
           {"ground_truth_format", format},
           {"prediction", (fs::path(folder) / pair["prediction"].get<std::string>()).string()},
           {"scale", pair.contains("scale")
                         ? (fs::path(folder) / pair["scale"].get<std::string>()).string()
                         : std::string()}});
    }
  }
  section["pairs"] = pairs;
  section["gallery"] = items;
  return section;
}

std::string EvaluationHtml(const nlohmann::json& e) {
  const bool stereo = e["task"] == "stereo";
  std::ostringstream html;
  const nlohmann::json& model = e["model"];
  html << "<h3>" << html::Escape(e["benchmark"].get<std::string>()) << " ("
       << html::Escape(e["task"].get<std::string>()) << ")</h3><p>"
       << html::Escape(model.value("preset", std::string("?"))) << " model, weights "
       << html::Escape(model.value("weights", std::string("?"))) << "; tiles "
       << e["tiling"].value("tile_height", 0) << "×" << e["tiling"].value("tile_width", 0)
       << ", overlap " << Figure(e["tiling"].value("overlap", nlohmann::json()), 2) << "; "
       << e["counts"].value("evaluated", 0) << " of " << e["counts"].value("pairs", 0)
       << " pairs evaluated, " << e["counts"].value("failed", 0) << " failed. Folder "
       << html::Escape(e["folder"].get<std::string>()) << ".</p>\n";
  const std::vector<std::string> keys =
      stereo ? std::vector<std::string>{"avgerr",  "rmse",    "bad@0.5", "bad@1.0",
                                        "bad@2.0", "bad@3.0", "D1"}
             : std::vector<std::string>{"EPE",     "L1",     "bad@0.5", "bad@1.0", "bad@3.0",
                                        "bad@5.0", "F1-all", "s0-10",   "s10-40",  "s40+"};
  html << "<div class='scroll'><table><tr><th class='l'>pair</th><th "
          "class='l'>subset</th><th>pixels</th>";
  for (const auto& key : keys)
    html << "<th>" << html::Escape(key)
         << (key.rfind("bad", 0) == 0 || key == "D1" || key == "F1-all" ? " (%)" : " (px)")
         << "</th>";
  html << "</tr>\n";
  auto rows = [&](const std::string& name, const nlohmann::json& figures) {
    for (const char* subset : {"all", "noc"}) {
      if (!figures.contains(subset)) continue;
      html << "<tr><td class='l'>" << html::Escape(name) << "</td><td class='l'>"
           << (std::string(subset) == "all" ? "all valid" : "non-occluded") << "</td><td>"
           << figures[subset].value("pixels", 0) << "</td>";
      for (const auto& key : keys)
        html << "<td>" << Figure(figures[subset].value(key, nlohmann::json()), 2) << "</td>";
      html << "</tr>\n";
    }
  };
  rows("overall", e["overall"]);
  for (const auto& pair : e["pairs"]) {
    if (pair.contains("metrics")) {
      rows(pair["name"].get<std::string>(), pair["metrics"]);
    } else {
      html << "<tr><td class='l'>" << html::Escape(pair["name"].get<std::string>())
           << "</td><td class='l' colspan='" << keys.size() + 2 << "'>"
           << html::Escape(pair.value("status", "")) << ": "
           << html::Escape(pair.value("error", "")) << "</td></tr>\n";
    }
  }
  html << "</table></div>\n";
  if (!e["gallery"].empty()) {
    html << "<div class='scroll'><table class='evalgallery'><tr><th class='l'>pair</th><th>image "
            "1</th><th>ground "
            "truth</th><th>prediction</th><th>error (0-8 px)</th><th>predicted scale</th></tr>\n";
    for (const auto& item : e["gallery"]) html << GalleryRow(item, stereo);
    html << "</table></div><p>"
         << (stereo ? "Disparity in false colour from 0 to the ground truth's 99th percentile"
                    : "Flow as a colour wheel (hue the direction, brightness the length up to the "
                      "ground truth's "
                      "99th percentile)")
         << "; black where there is no ground truth. The scale is the merged raw scale channel "
            "(low: confident).</p>\n";
  }
  return html.str();
}

}  // namespace xvc
