#pragma once
// Crop extraction and naver/croco's crop metadata format.
//
// Extraction follows naver/croco's datasets/crops/extract_crops_from_images.py (read for the facts,
// reimplemented): cut the rectangle, resize to out_size x out_size (Lanczos when the area shrinks
// by more than 4x, else bicubic), then turn crop 2 counter-clockwise by its rotation (a multiple of
// 90). Files are `<out>/<pair path>_1.jpg` and `_2.jpg`, listed one pair path per line in
// `<out>/listing.txt` under a "# pair_path" header, which is what CroCo's PairsDataset reads.

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "cropping/crops.h"

namespace xvc {

// The pair path of crop `index` in CroCo's hexadecimal layout with 500 pairs per folder:
// "<hex(index / 500)>/<hex(index)>", e.g. 1234 -> "2/4d2".
std::string CrocoPairPath(int64_t index);

// Cuts `rect` (which must lie inside the image), resizes it to out_size x out_size and turns it
// counter-clockwise by rotation_deg (snapped to a multiple of 90). When the area shrinks by more
// than 4x the image is first reduced with pixel-area averaging to twice the output size, so that
// the Lanczos step does not alias (PIL's Lanczos is antialiased, OpenCV's is not).
cv::Mat PrepareCrop(const cv::Mat& image, const CropRect& rect, int rotation_deg, int out_size);

// Encodes as JPEG and writes through a temporary file and a rename. Throws DataError on failure.
void WriteJpegAtomically(const std::string& path, const cv::Mat& image, int quality);

// ---- crops_release.txt (naver/croco's datasets/crops/README.MD and load_crop_file) ----
// '#' lines are comments; fields are separated by ", "; a line with fewer than 8 fields is a pair
// header "img1, img2, rotation" (paths relative to the dataset root); each following line of 8
// integers "l1, r1, t1, b1, l2, r2, t2, b2" is one crop pair.
struct ReleaseCropPair {
  std::string image1, image2;  // relative to the dataset root
  int rotation_deg = 0;        // as written (CroCo snaps it when extracting)
  std::vector<std::pair<CropRect, CropRect>> crops;
};

// Throws DataError naming the file and line: a crop line before any header, a header without three
// fields, a non-integer field, an empty rectangle.
std::vector<ReleaseCropPair> ReadCropsRelease(const std::string& path);
// Writes atomically.
void WriteCropsRelease(const std::string& path, const std::vector<ReleaseCropPair>& pairs,
                       const std::string& comment = "");

}  // namespace xvc
