#pragma once
// Crop extraction and naver/croco's crop metadata format.
//
// Extraction follows naver/croco's datasets/crops/extract_crops_from_images.py (read for the facts,
// reimplemented): cut the rectangle, resize to out_size x out_size with PIL's filters (Lanczos when
// the area shrinks by more than 4x, else bicubic), then turn crop 2 counter-clockwise by its
// rotation (a multiple of 90). Files are `<out>/<pair path>_1.jpg` and `_2.jpg`, listed one pair
// path per line in `<out>/listing.txt` under a "# pair_path" header, which is what CroCo's
// PairsDataset reads (naver/croco numbers its pair paths; xvc names them, see CropFileStem).

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "cropping/crops.h"
#include "cropping/image_codec.h"

namespace xvc {

// The pair path (file stem) of an extracted crop pair, named after what the crop is rather than a
// catalogue's ids, so that shards and merges extracting into one folder never collide and the same
// crop always gets the same name: "<3 hex digits>/<16 hex digits>", the 16 digits a 64-bit FNV-1a
// hash of the dataset, the scene, both image paths (in extraction order), both rectangles and the
// rotation, the 3 their first ones (4096 folders). CroCo's loader only needs unique pair paths.
std::string CropFileStem(const std::string& dataset, const std::string& scene,
                         const std::string& image1, const std::string& image2,
                         const CropRect& rect1, const CropRect& rect2, int rotation_deg);

// Cuts `rect` (which must lie inside the image), resizes it to out_size x out_size as PIL does
// (ResampleLikePil: Lanczos when the area shrinks by more than 4x, else bicubic, antialiased) and
// turns it counter-clockwise by rotation_deg (snapped to a multiple of 90).
cv::Mat PrepareCrop(const cv::Mat& image, const CropRect& rect, int rotation_deg, int out_size);

// ---- Decoding each source image once, at reduced size where the crops allow ----
// The factor (1, 2, 4 or 8) by which an image may be decoded smaller for these crops: the largest
// power of two s with every rectangle's shorter side >= s * out_size, so that every crop still
// shrinks (or keeps its size) from the reduced image. 1 when `rects` is empty.
int ReducedDecodeScale(const std::vector<CropRect>& rects, int out_size);

// A source image decoded for cropping: the decoded image (`bgr` empty and `error` saying why when
// the data cannot be decoded; `scale` what was applied, pixel (x, y) covering [s x, s x + s) x
// [s y, s y + s) of the full-resolution image) and its transpose, which every crop's horizontal
// pass reads.
struct DecodedSource : DecodedImage {
  cv::Mat transposed;  // TransposePixels(bgr); empty for images over kMaxTransposedBytes
};
// Decoded images larger than this keep no transposed copy (peak memory: one copy of the pixels).
constexpr size_t kMaxTransposedBytes = size_t{96} << 20;
// Decodes `path` with DecodeImageBgr (EXIF orientation ignored, as the catalogue's pixel
// coordinates are the file's) at 1/scale through libjpeg's scaled inverse DCT when the file is a
// JPEG and scale > 1, else at full size. Checks the header first (geometry/image_check.h's
// ReadImageHeader: size bounds, before the file is read), then reads the file once. Throws
// DataError when it is not a regular file, when its header breaks a bound, or when memory runs
// out; data that cannot be decoded give empty pixels and the reason in `error`.
DecodedSource DecodeForCrops(const std::string& path, int scale);

// PrepareCrop for a rectangle in full-resolution pixels on a DecodedSource: with scale 1 exactly
// PrepareCrop (reading the source's transpose); otherwise the rectangle maps to rect / scale
// (a fractional box) on the reduced pixels, resampled with the filter the full-size crop would get.
cv::Mat PrepareCrop(const DecodedSource& source, const CropRect& rect, int rotation_deg,
                    int out_size);

// Encodes as JPEG (EncodeJpeg) and writes through a temporary file and a rename. Throws DataError
// on failure.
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
