#pragma once
// What a crop shows: a crop that is mostly sky, a blank wall or another featureless region gives
// cross-view completion nothing to learn from the second view, so it is not kept.
//
// The measure is taken as the crop will be extracted: crop 1 resized (area averaging) to
// `measure_side_px` pixels square, split into `grid` x `grid` cells; a cell is flat when the
// standard deviation of its grey levels (0-255) is under `flat_std`. The share of flat cells is
// the crop's flat share; a crop whose flat share exceeds `max_flat_share` is "featureless".

#include <opencv2/core.hpp>
#include <string>

#include "cropping/crops.h"

namespace xvc {

struct ContentOptions {
  bool enabled = true;
  int measure_side_px = 128;
  int grid = 8;
  double flat_std = 4.0;
  double max_flat_share = 0.5;
  std::string Check() const;
};

// The share of flat cells of `rect` in the 8-bit grey image (rect inside the image).
double FlatCellShare(const cv::Mat& grey, const CropRect& rect, const ContentOptions& options);

}  // namespace xvc
