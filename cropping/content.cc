#include "cropping/content.h"

#include <algorithm>
#include <opencv2/imgproc.hpp>

namespace xvc {

std::string ContentOptions::Check() const {
  if (measure_side_px < 8 || grid < 1 || grid > measure_side_px)
    return "content: measure_side_px must be >= 8 and grid in [1, measure_side_px]";
  if (!(flat_std >= 0)) return "content: flat_std must be >= 0";
  if (!(max_flat_share >= 0 && max_flat_share <= 1))
    return "content: max_flat_share must be in [0, 1]";
  return "";
}

double FlatCellShare(const cv::Mat& grey, const CropRect& rect, const ContentOptions& options) {
  const cv::Rect roi(rect.left, rect.top, rect.width(), rect.height());
  if (grey.empty() || grey.type() != CV_8UC1 || (roi & cv::Rect(0, 0, grey.cols, grey.rows)) != roi)
    return 0;
  cv::Mat small;
  cv::resize(grey(roi), small, cv::Size(options.measure_side_px, options.measure_side_px), 0, 0,
             cv::INTER_AREA);
  int flat = 0;
  for (int row = 0; row < options.grid; ++row) {
    for (int col = 0; col < options.grid; ++col) {
      const int x0 = col * options.measure_side_px / options.grid;
      const int x1 = (col + 1) * options.measure_side_px / options.grid;
      const int y0 = row * options.measure_side_px / options.grid;
      const int y1 = (row + 1) * options.measure_side_px / options.grid;
      cv::Scalar mean, std;
      cv::meanStdDev(small(cv::Rect(x0, y0, x1 - x0, y1 - y0)), mean, std);
      if (std[0] < options.flat_std) ++flat;
    }
  }
  return static_cast<double>(flat) / (options.grid * options.grid);
}

}  // namespace xvc
