#include "cropping/extract.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <new>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "cropping/image_codec.h"
#include "cropping/resample.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"

namespace xvc {
namespace {

bool ParseInt(const std::string& token, int* value) {
  const char* end = token.data() + token.size();
  const auto [ptr, error] = std::from_chars(token.data(), end, *value);
  return error == std::errc() && ptr == end;
}

// Splits on ", " exactly as CroCo's loader does.
std::vector<std::string> SplitCommaSpace(const std::string& line) {
  std::vector<std::string> fields;
  size_t start = 0;
  while (true) {
    const size_t at = line.find(", ", start);
    if (at == std::string::npos) {
      fields.push_back(line.substr(start));
      return fields;
    }
    fields.push_back(line.substr(start, at - start));
    start = at + 2;
  }
}

}  // namespace

std::string CropFileStem(const std::string& dataset, const std::string& scene,
                         const std::string& image1, const std::string& image2,
                         const CropRect& rect1, const CropRect& rect2, int rotation_deg) {
  // Fields joined by a byte no path or name holds in practice; lengths make it unambiguous anyway.
  std::string key;
  for (const std::string* field : {&dataset, &scene, &image1, &image2})
    key += std::to_string(field->size()) + ":" + *field + '\0';
  for (const CropRect& r : {rect1, rect2})
    key += std::to_string(r.left) + "," + std::to_string(r.top) + "," + std::to_string(r.right) +
           "," + std::to_string(r.bottom) + ";";
  key += std::to_string(SnapRotationDeg(rotation_deg));
  const std::string hash = HashHex(key);
  return hash.substr(0, 3) + "/" + hash;
}

namespace {

cv::Mat TurnCounterClockwise(cv::Mat image, int rotation_deg) {
  switch (SnapRotationDeg(rotation_deg)) {
    case 90:
      cv::rotate(image, image, cv::ROTATE_90_COUNTERCLOCKWISE);
      break;
    case 180:
      cv::rotate(image, image, cv::ROTATE_180);
      break;
    case 270:
      cv::rotate(image, image, cv::ROTATE_90_CLOCKWISE);
      break;
    default:
      break;
  }
  return image;
}

ResampleFilter CropFilter(const CropRect& rect, int out_size) {
  // naver/croco: Lanczos when the crop's area is more than 4x the output's, else bicubic.
  const double area_ratio = static_cast<double>(rect.width()) * rect.height() /
                            (static_cast<double>(out_size) * out_size);
  return area_ratio > 4.0 ? ResampleFilter::kLanczos : ResampleFilter::kBicubic;
}

// PIL crops, then resizes the crop: the kernels see nothing outside the rectangle.
cv::Mat CutAndResize(const cv::Mat& image, const cv::Mat* transposed, const CropRect& rect,
                     int rotation_deg, int out_size) {
  XVC_CHECK(rect.InsideImage(image.cols, image.rows), "crop rectangle outside the image");
  const cv::Rect region(rect.left, rect.top, rect.width(), rect.height());
  cv::Mat cut_transposed;
  if (transposed != nullptr)
    cut_transposed = (*transposed)(cv::Rect(region.y, region.x, region.height, region.width));
  const cv::Mat resized = ResampleLikePil(
      image(region), cv::Rect2d(0, 0, region.width, region.height), cv::Size(out_size, out_size),
      CropFilter(rect, out_size), transposed != nullptr ? &cut_transposed : nullptr);
  return TurnCounterClockwise(resized, rotation_deg);
}

}  // namespace

cv::Mat PrepareCrop(const cv::Mat& image, const CropRect& rect, int rotation_deg, int out_size) {
  return CutAndResize(image, nullptr, rect, rotation_deg, out_size);
}

int ReducedDecodeScale(const std::vector<CropRect>& rects, int out_size) {
  XVC_CHECK(out_size > 0, "output size must be positive");
  if (rects.empty()) return 1;
  int shortest = std::numeric_limits<int>::max();
  for (const CropRect& r : rects) shortest = std::min({shortest, r.width(), r.height()});
  int scale = 1;
  while (scale < 8 && shortest >= 2 * scale * out_size) scale *= 2;
  return scale;
}

DecodedSource DecodeForCrops(const std::string& path, int scale) {
  // The header first (missing, irregular and hostile files are named before anything is read
  // whole); libjpeg scales only JPEGs.
  ReadImageHeader(path);
  DecodedSource source;
  try {
    static_cast<DecodedImage&>(source) = DecodeImageBgr(ReadFileToString(path), scale);
    // The transposed copy speeds up the resampler's vertical passes; a large image keeps one
    // copy only (each crop's band is transposed instead).
    if (!source.bgr.empty() && source.bgr.total() * source.bgr.elemSize() <= kMaxTransposedBytes)
      source.transposed = TransposePixels(source.bgr);
  } catch (const std::bad_alloc&) {
    throw DataError(path, "", "not enough memory to decode the image");
  }
  return source;
}

cv::Mat PrepareCrop(const DecodedSource& source, const CropRect& rect, int rotation_deg,
                    int out_size) {
  const cv::Mat* transposed = source.transposed.empty() ? nullptr : &source.transposed;
  if (source.scale == 1) return CutAndResize(source.bgr, transposed, rect, rotation_deg, out_size);
  XVC_CHECK(rect.InsideImage(source.full_width, source.full_height),
            "crop rectangle outside the image");
  const cv::Mat& image = source.bgr;
  const double s = source.scale;
  const double x0 = rect.left / s, y0 = rect.top / s;
  const double x1 = rect.right / s, y1 = rect.bottom / s;
  // The reduced pixels the rectangle touches (the crop PIL would cut, at this scale).
  const int wx0 = static_cast<int>(std::floor(x0)), wy0 = static_cast<int>(std::floor(y0));
  const int wx1 = std::min(image.cols, static_cast<int>(std::ceil(x1)));
  const int wy1 = std::min(image.rows, static_cast<int>(std::ceil(y1)));
  XVC_CHECK(wx1 > wx0 && wy1 > wy0, "crop rectangle outside the reduced image");
  const cv::Mat window = image(cv::Rect(wx0, wy0, wx1 - wx0, wy1 - wy0));
  const cv::Rect2d box(x0 - wx0, y0 - wy0, std::min(x1, double(wx1)) - x0,
                       std::min(y1, double(wy1)) - y0);
  cv::Mat window_transposed;
  if (transposed != nullptr)
    window_transposed = (*transposed)(cv::Rect(wy0, wx0, wy1 - wy0, wx1 - wx0));
  const cv::Mat resized =
      ResampleLikePil(window, box, cv::Size(out_size, out_size), CropFilter(rect, out_size),
                      transposed != nullptr ? &window_transposed : nullptr);
  return TurnCounterClockwise(resized, rotation_deg);
}

void WriteJpegAtomically(const std::string& path, const cv::Mat& image, int quality) {
  std::string bytes;
  try {
    bytes = EncodeJpeg(image, quality);
  } catch (const std::runtime_error& e) {
    throw DataError(path, "", e.what());
  }
  WriteFileAtomically(path, bytes);
}

std::vector<ReleaseCropPair> ReadCropsRelease(const std::string& path) {
  const std::vector<std::string> lines = ReadLines(path);
  std::vector<ReleaseCropPair> pairs;
  for (size_t k = 0; k < lines.size(); ++k) {
    const std::string& line = lines[k];
    const std::string where = "line " + std::to_string(k + 1);
    if (line.empty() || line[0] == '#') continue;
    const std::vector<std::string> fields = SplitCommaSpace(line);
    if (fields.size() < 8) {
      if (fields.size() != 3)
        throw DataError(
            path, where,
            fields.size() > 3
                ? "a crop line needs 8 fields 'l1, r1, t1, b1, l2, r2, t2, b2', found " +
                      std::to_string(fields.size())
                : "a pair header needs 3 fields 'img1, img2, rotation', found " +
                      std::to_string(fields.size()));
      ReleaseCropPair pair;
      pair.image1 = fields[0];
      pair.image2 = fields[1];
      if (pair.image1.empty() || pair.image2.empty())
        throw DataError(path, where, "empty image path in the pair header");
      if (!ParseInt(fields[2], &pair.rotation_deg))
        throw DataError(path, where, "rotation '" + fields[2] + "' is not an integer");
      pairs.push_back(std::move(pair));
      continue;
    }
    if (fields.size() != 8)
      throw DataError(path, where,
                      "a crop line needs 8 integers 'l1, r1, t1, b1, l2, r2, t2, b2', found " +
                          std::to_string(fields.size()) + " fields");
    if (pairs.empty()) throw DataError(path, where, "crop line before any pair header");
    int v[8];
    for (int i = 0; i < 8; ++i)
      if (!ParseInt(fields[i], &v[i]))
        throw DataError(
            path, where,
            "field " + std::to_string(i + 1) + " '" + fields[i] + "' is not an integer");
    const CropRect rect1{v[0], v[2], v[1], v[3]}, rect2{v[4], v[6], v[5], v[7]};
    if (rect1.width() <= 0 || rect1.height() <= 0 || rect2.width() <= 0 || rect2.height() <= 0)
      throw DataError(path, where, "empty crop rectangle (right <= left or bottom <= top)");
    pairs.back().crops.emplace_back(rect1, rect2);
  }
  return pairs;
}

void WriteCropsRelease(const std::string& path, const std::vector<ReleaseCropPair>& pairs,
                       const std::string& comment) {
  std::ostringstream out;
  out << "# crops_release.txt written by xvc";
  if (!comment.empty()) out << ": " << comment;
  out << "\n# img1, img2, rotation\n# l1, r1, t1, b1, l2, r2, t2, b2\n";
  for (const ReleaseCropPair& pair : pairs) {
    for (const std::string& image : {pair.image1, pair.image2}) {
      if (image.find(", ") != std::string::npos || image.find('\n') != std::string::npos)
        throw DataError(
            path, "",
            "image path '" + image + "' contains ', ' or a newline, which the format cannot hold");
    }
    out << pair.image1 << ", " << pair.image2 << ", " << pair.rotation_deg << "\n";
    for (const auto& [r1, r2] : pair.crops) {
      out << r1.left << ", " << r1.right << ", " << r1.top << ", " << r1.bottom << ", " << r2.left
          << ", " << r2.right << ", " << r2.top << ", " << r2.bottom << "\n";
    }
  }
  WriteFileAtomically(path, out.str());
}

}  // namespace xvc
