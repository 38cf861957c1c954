#include "cropping/content.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace xvc {

std::string ContentOptions::Check() const {
  if (measure_side_px < 8 || grid < 1 || grid > measure_side_px)
    return "content: measure_side_px must be >= 8 and grid in [1, measure_side_px]";
  if (!(flat_std >= 0)) return "content: flat_std must be >= 0";
  if (!(max_flat_share >= 0 && max_flat_share <= 1))
    return "content: max_flat_share must be in [0, 1]";
  if (!(max_coherence >= 0 && max_coherence <= 1))
    return "content: max_coherence must be in [0, 1]";
  return "";
}

ContentMeasure MeasureContent(const cv::Mat& grey, const CropRect& rect,
                              const ContentOptions& options) {
  ContentMeasure measure;
  const cv::Rect roi(rect.left, rect.top, rect.width(), rect.height());
  if (grey.empty() || grey.type() != CV_8UC1 || roi.area() <= 0 ||
      (roi & cv::Rect(0, 0, grey.cols, grey.rows)) != roi)
    return measure;
  cv::Mat small;
  cv::resize(grey(roi), small, cv::Size(options.measure_side_px, options.measure_side_px), 0, 0,
             cv::INTER_AREA);
  // Per cell: flat or not, and where not, the cell's orientation from its structure tensor J (the
  // sums of gx^2, gy^2 and gx gy of its Sobel gradients) as the doubled-angle vector
  // (Jxx - Jyy, 2 Jxy) / (Jxx + Jyy), whose length is the cell's own coherence. The crop's
  // coherence is the length of their mean: each textured cell one vote, so one strong edge does
  // not outweigh the texture around it.
  cv::Mat gx, gy;
  cv::Sobel(small, gx, CV_64F, 1, 0, 3, 1, 0, cv::BORDER_REPLICATE);
  cv::Sobel(small, gy, CV_64F, 0, 1, 3, 1, 0, cv::BORDER_REPLICATE);
  int flat = 0, textured = 0;
  double sum_cos = 0, sum_sin = 0;
  for (int row = 0; row < options.grid; ++row) {
    for (int col = 0; col < options.grid; ++col) {
      const int x0 = col * options.measure_side_px / options.grid;
      const int x1 = (col + 1) * options.measure_side_px / options.grid;
      const int y0 = row * options.measure_side_px / options.grid;
      const int y1 = (row + 1) * options.measure_side_px / options.grid;
      const cv::Rect cell(x0, y0, x1 - x0, y1 - y0);
      cv::Scalar mean, std;
      cv::meanStdDev(small(cell), mean, std);
      if (std[0] < options.flat_std) {
        ++flat;
        continue;
      }
      const double jxx = gx(cell).dot(gx(cell)), jyy = gy(cell).dot(gy(cell));
      const double jxy = gx(cell).dot(gy(cell));
      if (jxx + jyy <= 0) continue;
      sum_cos += (jxx - jyy) / (jxx + jyy);
      sum_sin += 2 * jxy / (jxx + jyy);
      ++textured;
    }
  }
  measure.flat_share = static_cast<double>(flat) / (options.grid * options.grid);
  if (textured > 0) measure.coherence = std::min(1.0, std::hypot(sum_cos, sum_sin) / textured);
  return measure;
}

std::string ContentVeto(const ContentMeasure& measure, const ContentOptions& options) {
  if (!options.enabled) return "";
  if (measure.flat_share > options.max_flat_share) return "featureless";
  if (measure.coherence > options.max_coherence) return "one orientation";
  return "";
}

}  // namespace xvc
