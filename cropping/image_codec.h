#pragma once
// JPEG and PNG in and out of 8-bit BGR images through libjpeg-turbo and libpng directly.
//
// OpenCV's imgcodecs would do the same, but on Debian it links GDAL and with it about 140 shared
// libraries, which cost a process a sixth of a second before main(): as much as a whole scene's
// extraction. The decoders here apply the conversions cv::imdecode applies for IMREAD_COLOR |
// IMREAD_IGNORE_ORIENTATION (and IMREAD_REDUCED_COLOR_2/4/8 for scaled JPEGs), so the pixels are
// the same (tests/cropping/crops_test compares them on real photos and on every PNG colour type).

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

namespace xvc {

enum class ImageFormat { kJpeg, kPng, kOther };
// By the file's magic bytes.
ImageFormat SniffImageFormat(const std::string& data);

// What a decode may cost. A file beyond these is an error naming the bound, never an allocation
// that takes the machine's memory or a decode that takes minutes.
struct DecodeLimits {
  int64_t max_pixels = 2 * int64_t{89478485};  // as kMaxImagePixels (PIL's bomb limit)
  // Memory libjpeg may ask for beyond the output rows (a progressive JPEG's coefficients take 2
  // bytes per sample of the whole image): a 179-megapixel 4:2:0 progressive JPEG needs 537 MB.
  int64_t max_decoder_bytes = int64_t{768} << 20;
  // JPEG scans: libjpeg decodes each in full, so a small file repeating one scan thousands of
  // times costs minutes. Encoders write 1 (baseline) to about 12 (progressive); jpegtran's
  // most elaborate scripts stay under 64.
  int max_jpeg_scans = 100;
};

struct DecodedImage {
  cv::Mat bgr;    // 8-bit, 3 channels; empty when the data could not be decoded
  cv::Mat grey;   // 8-bit, 1 channel, instead of bgr: DecodeImageGrey
  int scale = 1;  // what was applied: pixel (x, y) covers [s x, s x + s) x [s y, s y + s)
  int full_width = 0, full_height = 0;  // the image's size in the file
  std::string error;                    // why `bgr` is empty
  // What the decoder said about data it still decoded (libjpeg's "Corrupt JPEG data: ...").
  std::string warning;
};

// Decodes a JPEG at 1/scale (1, 2, 4 or 8: libjpeg's scaled inverse DCT; the output is
// ceil(full / scale) pixels wide and high) or a PNG at full size (scale 1 whatever is asked).
// Colour as cv::imdecode's IMREAD_COLOR: greyscale replicated, CMYK/YCCK converted as Adobe writes
// them, PNG palettes expanded, 16-bit samples cut to their high byte, alpha dropped; EXIF
// orientation ignored (the catalogue's pixel coordinates are the file's). A JPEG whose data end
// early (libjpeg would fill the rest with grey) is an error, not a warning. Never throws for bad
// data: `error` says what is wrong.
DecodedImage DecodeImageBgr(const std::string& data, int scale = 1,
                            const DecodeLimits& limits = DecodeLimits());

// The same at full size into `grey`, as cv::imread's IMREAD_GRAYSCALE | IMREAD_IGNORE_ORIENTATION
// decodes (JPEG: libjpeg's luminance; colour PNG: libpng's rgb_to_gray with OpenCV's weights).
DecodedImage DecodeImageGrey(const std::string& data, const DecodeLimits& limits = DecodeLimits());

// Baseline JPEG of an 8-bit BGR image (libjpeg-turbo, 4:2:0 chroma, its default tables scaled to
// `quality`). Throws std::runtime_error with libjpeg's message on failure.
std::string EncodeJpeg(const cv::Mat& image, int quality);

}  // namespace xvc
