#include "cropping/extract.h"

#include <charconv>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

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

cv::Mat PrepareCrop(const cv::Mat& image, const CropRect& rect, int rotation_deg, int out_size) {
  XVC_CHECK(rect.InsideImage(image.cols, image.rows), "crop rectangle outside the image");
  const cv::Mat cut = image(cv::Rect(rect.left, rect.top, rect.width(), rect.height()));
  cv::Mat resized;
  const double area_ratio = static_cast<double>(rect.width()) * rect.height() /
                            (static_cast<double>(out_size) * out_size);
  if (area_ratio > 4.0) {
    cv::Mat reduced;
    cv::resize(cut, reduced, cv::Size(2 * out_size, 2 * out_size), 0, 0, cv::INTER_AREA);
    cv::resize(reduced, resized, cv::Size(out_size, out_size), 0, 0, cv::INTER_LANCZOS4);
  } else {
    cv::resize(cut, resized, cv::Size(out_size, out_size), 0, 0, cv::INTER_CUBIC);
  }
  switch (SnapRotationDeg(rotation_deg)) {
    case 90:
      cv::rotate(resized, resized, cv::ROTATE_90_COUNTERCLOCKWISE);
      break;
    case 180:
      cv::rotate(resized, resized, cv::ROTATE_180);
      break;
    case 270:
      cv::rotate(resized, resized, cv::ROTATE_90_CLOCKWISE);
      break;
    default:
      break;
  }
  return resized;
}

void WriteJpegAtomically(const std::string& path, const cv::Mat& image, int quality) {
  std::vector<uchar> bytes;
  if (!cv::imencode(".jpg", image, bytes, {cv::IMWRITE_JPEG_QUALITY, quality}))
    throw DataError(path, "", "JPEG encoding failed");
  WriteFileAtomically(path, std::string(bytes.begin(), bytes.end()));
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
