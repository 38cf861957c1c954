#include "cropping/extract.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <csetjmp>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

// jpeglib.h needs <cstdio> before it.
#include <jpeglib.h>

#include "cropping/resample.h"
#include "geometry/error.h"
#include "geometry/file_util.h"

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

// The frame size from a JPEG's start-of-frame segment; false when there is none.
bool JpegDimensions(const std::string& data, int* width, int* height) {
  size_t at = 2;
  while (at + 4 <= data.size()) {
    if (static_cast<unsigned char>(data[at]) != 0xFF) return false;
    const unsigned char marker = static_cast<unsigned char>(data[at + 1]);
    if (marker == 0xFF) {  // fill byte
      ++at;
      continue;
    }
    if (marker == 0xD8 || (marker >= 0xD0 && marker <= 0xD7) || marker == 0x01) {
      at += 2;
      continue;
    }
    const size_t length =
        (static_cast<unsigned char>(data[at + 2]) << 8) | static_cast<unsigned char>(data[at + 3]);
    const bool frame =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (frame) {
      if (at + 9 > data.size()) return false;
      *height = (static_cast<unsigned char>(data[at + 5]) << 8) |
                static_cast<unsigned char>(data[at + 6]);
      *width = (static_cast<unsigned char>(data[at + 7]) << 8) |
               static_cast<unsigned char>(data[at + 8]);
      return *width > 0 && *height > 0;
    }
    if (marker == 0xD9 || marker == 0xDA || length < 2) return false;
    at += 2 + length;
  }
  return false;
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

namespace {

DecodedSource Decode(const std::string& path, int scale) {
  XVC_CHECK(scale == 1 || scale == 2 || scale == 4 || scale == 8,
            "decode scale must be 1, 2, 4 or 8");
  const std::string data = ReadFileToString(path);  // names a missing or irregular file
  const cv::Mat bytes(1, static_cast<int>(data.size()), CV_8U, const_cast<char*>(data.data()));
  DecodedSource source;
  // libjpeg scales only JPEGs; other formats keep full size (OpenCV would resize them instead).
  const bool jpeg = data.size() > 3 && static_cast<unsigned char>(data[0]) == 0xFF &&
                    static_cast<unsigned char>(data[1]) == 0xD8 &&
                    static_cast<unsigned char>(data[2]) == 0xFF;
  source.scale = jpeg ? scale : 1;
  int flags = cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION;
  if (source.scale == 2) flags = cv::IMREAD_REDUCED_COLOR_2 | cv::IMREAD_IGNORE_ORIENTATION;
  if (source.scale == 4) flags = cv::IMREAD_REDUCED_COLOR_4 | cv::IMREAD_IGNORE_ORIENTATION;
  if (source.scale == 8) flags = cv::IMREAD_REDUCED_COLOR_8 | cv::IMREAD_IGNORE_ORIENTATION;
  source.pixels = cv::imdecode(bytes, flags);
  if (source.pixels.empty()) return source;
  if (source.scale == 1) {
    source.full_width = source.pixels.cols;
    source.full_height = source.pixels.rows;
  } else {
    // libjpeg's scaled output is ceil(full / scale); the header gives the full size exactly.
    int width = 0, height = 0;
    if (!JpegDimensions(data, &width, &height) ||
        (width + source.scale - 1) / source.scale != source.pixels.cols ||
        (height + source.scale - 1) / source.scale != source.pixels.rows) {
      // Not the libjpeg scaling this assumes: decode at full size instead.
      source.scale = 1;
      source.pixels = cv::imdecode(bytes, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
      source.full_width = source.pixels.cols;
      source.full_height = source.pixels.rows;
      return source;
    }
    source.full_width = width;
    source.full_height = height;
  }
  return source;
}

}  // namespace

DecodedSource DecodeForCrops(const std::string& path, int scale) {
  DecodedSource source = Decode(path, scale);
  if (!source.pixels.empty()) source.transposed = TransposePixels(source.pixels);
  return source;
}

cv::Mat PrepareCrop(const DecodedSource& source, const CropRect& rect, int rotation_deg,
                    int out_size) {
  const cv::Mat* transposed = source.transposed.empty() ? nullptr : &source.transposed;
  if (source.scale == 1)
    return CutAndResize(source.pixels, transposed, rect, rotation_deg, out_size);
  XVC_CHECK(rect.InsideImage(source.full_width, source.full_height),
            "crop rectangle outside the image");
  const cv::Mat& image = source.pixels;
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

namespace {

struct JpegErrorManager {
  jpeg_error_mgr base;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};

void JpegErrorExit(j_common_ptr info) {
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  (*info->err->format_message)(info, manager->message);
  std::longjmp(manager->jump, 1);
}

// libjpeg-turbo straight from OpenCV's BGR rows (no colour conversion copy), into memory.
// Returns false with `error` set on failure. Only plain data lives across the setjmp.
bool EncodeBgrJpeg(const cv::Mat& image, int quality, unsigned char** data, unsigned long* size,
                   std::string* error) {
  jpeg_compress_struct info;
  JpegErrorManager manager;
  info.err = jpeg_std_error(&manager.base);
  manager.base.error_exit = JpegErrorExit;
  if (setjmp(manager.jump)) {
    *error = manager.message;
    jpeg_destroy_compress(&info);
    return false;
  }
  jpeg_create_compress(&info);
  jpeg_mem_dest(&info, data, size);
  info.image_width = static_cast<JDIMENSION>(image.cols);
  info.image_height = static_cast<JDIMENSION>(image.rows);
  info.input_components = 3;
  info.in_color_space = JCS_EXT_BGR;
  jpeg_set_defaults(&info);  // 4:2:0 chroma, as OpenCV's and PIL's encoders by default
  jpeg_set_quality(&info, quality, TRUE);
  jpeg_start_compress(&info, TRUE);
  while (info.next_scanline < info.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(image.ptr<uchar>(static_cast<int>(info.next_scanline)));
    jpeg_write_scanlines(&info, &row, 1);
  }
  jpeg_finish_compress(&info);
  jpeg_destroy_compress(&info);
  return true;
}

}  // namespace

std::string EncodeJpeg(const cv::Mat& image, int quality) {
  XVC_CHECK(quality >= 1 && quality <= 100, "JPEG quality must be in 1-100");
  XVC_CHECK(!image.empty() && image.depth() == CV_8U && image.channels() == 3,
            "EncodeJpeg takes 8-bit BGR images");
  unsigned char* data = nullptr;
  unsigned long size = 0;
  std::string error;
  const bool ok = EncodeBgrJpeg(image, quality, &data, &size, &error);
  std::string bytes = ok ? std::string(reinterpret_cast<const char*>(data), size) : std::string();
  std::free(data);
  if (!ok) throw std::runtime_error("JPEG encoding failed: " + error);
  return bytes;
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
