#pragma once
// Convolution resampling that reproduces PIL's Image.resize (Pillow's libImaging/Resample.c,
// read for the method): the kernel is widened by the shrink factor (antialiased downscaling),
// normalised per output pixel, quantised to 22-bit fixed point, applied horizontally then
// vertically with 8-bit pixels in between. naver/croco's crop extractor resizes its crops with
// PIL, so resampling the same decoded pixels this way gives its crops to within rounding.

#include <opencv2/core.hpp>

namespace xvc {

enum class ResampleFilter {
  kBicubic,  // PIL's BICUBIC: Keys' cubic with a = -0.5, support 2
  kLanczos,  // PIL's LANCZOS: sinc windowed by sinc(x / 3), support 3
};

// Resamples the region `box` of `image` (8-bit, 1 to 4 channels; box in pixel edges, may be
// fractional, must lie inside the image) to `size`. Pixels outside `box` but inside the image
// feed the kernels near the box's edges, as they do in PIL when resizing with a box; to get
// PIL's crop-then-resize, pass the cropped image and its full box.
// `transposed`, when given, is TransposePixels(image) (or the matching region of the transposed
// whole image when `image` is a region of it): the horizontal pass reads it instead of
// transposing `image` itself, which pays when many boxes are cut from one image.
cv::Mat ResampleLikePil(const cv::Mat& image, const cv::Rect2d& box, cv::Size size,
                        ResampleFilter filter, const cv::Mat* transposed = nullptr);

// image.t() for 8-bit images of 1 to 4 channels, in cache blocks.
cv::Mat TransposePixels(const cv::Mat& image);

}  // namespace xvc
