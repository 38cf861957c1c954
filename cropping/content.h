#pragma once
// What a crop shows: a crop that is mostly sky, a blank wall or another featureless region gives
// cross-view completion nothing to learn from the second view, so it is not kept; nor is one
// whose structure runs in a single direction (stripes, ribs, one straight edge), which no match
// can place along that direction (the aperture problem).
//
// The measures are taken as the crop will be extracted: crop 1 resized (area averaging) to
// `measure_side_px` pixels square.
// - Flat share: the resized crop split into `grid` x `grid` cells; a cell is flat when the
//   standard deviation of its grey levels (0-255) is under `flat_std`. A crop whose flat share
//   exceeds `max_flat_share` is "featureless".
// - Orientation coherence: each cell that is not flat gets its orientation from its structure
//   tensor J (the sums of gx^2, gy^2 and gx gy of its 3x3 Sobel gradients) as the doubled-angle
//   vector (Jxx - Jyy, 2 Jxy) / (Jxx + Jyy), whose length is the cell's own coherence (0 when its
//   gradients run every way, 1 when all are parallel); the crop's coherence is the length of the
//   mean of these vectors: 1 only when every textured cell holds one direction and all share it.
//   Each cell is one vote, so a single strong edge does not outweigh the texture beside it. A
//   crop above `max_coherence` is "one orientation".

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
  // 1 keeps every crop (coherence never exceeds 1).
  double max_coherence = 0.8;
  std::string Check() const;
};

struct ContentMeasure {
  double flat_share = 0;  // [0, 1]
  double coherence = 0;   // [0, 1]; 0 where the crop has no gradient at all
};

// Both measures of `rect` in the 8-bit grey image; zeros where the image is empty, not 8-bit
// grey, or `rect` is not inside it.
ContentMeasure MeasureContent(const cv::Mat& grey, const CropRect& rect,
                              const ContentOptions& options);

// Why a crop with these measures is not kept ("featureless", "one orientation"), "" to keep it
// (also when the veto is disabled).
std::string ContentVeto(const ContentMeasure& measure, const ContentOptions& options);

}  // namespace xvc
