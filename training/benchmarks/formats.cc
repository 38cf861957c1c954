#include "training/benchmarks/formats.h"

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <vector>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"

namespace xvc::benchmarks {
namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
// Larger benchmark frames are 4K (Sintel 1024 x 436, KITTI 1242 x 375, Middlebury F 3000 x 2000):
// a header beyond this is a damaged or hostile file, refused before any allocation.
constexpr int64_t kMaxPixels = kMaxImagePixels;

uint32_t ByteSwap(uint32_t v) {
  return (v >> 24) | ((v >> 8) & 0xff00u) | ((v << 8) & 0xff0000u) | (v << 24);
}

float FloatFromBytes(const char* bytes, bool little_endian) {
  uint32_t word;
  std::memcpy(&word, bytes, 4);
  if ((std::endian::native == std::endian::little) != little_endian) word = ByteSwap(word);
  float value;
  std::memcpy(&value, &word, 4);
  return value;
}

void AppendFloat(std::string* out, float value, bool little_endian) {
  uint32_t word;
  std::memcpy(&word, &value, 4);
  if ((std::endian::native == std::endian::little) != little_endian) word = ByteSwap(word);
  char bytes[4];
  std::memcpy(bytes, &word, 4);
  out->append(bytes, 4);
}

int32_t Int32LittleEndian(const char* bytes) {
  uint32_t word;
  std::memcpy(&word, bytes, 4);
  if (std::endian::native != std::endian::little) word = ByteSwap(word);
  return static_cast<int32_t>(word);
}

void AppendInt32LittleEndian(std::string* out, int32_t value) {
  uint32_t word = static_cast<uint32_t>(value);
  if (std::endian::native != std::endian::little) word = ByteSwap(word);
  char bytes[4];
  std::memcpy(bytes, &word, 4);
  out->append(bytes, 4);
}

void CheckSize(const std::string& path, int64_t width, int64_t height) {
  if (width <= 0 || height <= 0 || width * height > kMaxPixels) {
    throw DataError(path, "",
                    "implausible image size " + std::to_string(width) + " x " +
                        std::to_string(height) + " in the header");
  }
}

// A PFM header token: skips whitespace (and '#' comments, which some writers add), then reads
// non-whitespace characters. `pos` ends on the character after the token.
std::string HeaderToken(const std::string& bytes, size_t* pos, const std::string& path) {
  while (*pos < bytes.size()) {
    const char c = bytes[*pos];
    if (c == '#') {
      while (*pos < bytes.size() && bytes[*pos] != '\n') ++*pos;
    } else if (std::isspace(static_cast<unsigned char>(c))) {
      ++*pos;
    } else {
      break;
    }
  }
  const size_t start = *pos;
  while (*pos < bytes.size() && !std::isspace(static_cast<unsigned char>(bytes[*pos])) &&
         *pos - start < 32)
    ++*pos;
  if (*pos == start) throw DataError(path, ByteLocation(start), "PFM header ends early");
  return bytes.substr(start, *pos - start);
}

cv::Mat DecodeSixteenBitPng(const std::string& path, int channels) {
  CheckPng(path);
  cv::Mat image = cv::imread(path, cv::IMREAD_UNCHANGED);
  if (image.empty()) throw DataError(path, "", "OpenCV cannot decode it as a PNG");
  if (image.depth() != CV_16U || image.channels() != channels) {
    throw DataError(path, "",
                    "expected a 16-bit PNG with " + std::to_string(channels) +
                        " channel(s) (KITTI's format), found " + std::to_string(image.channels()) +
                        " channel(s) of " + (image.depth() == CV_8U ? "8" : "other") + " bits");
  }
  return image;
}

void WriteEncoded(const std::string& path, const cv::Mat& image) {
  std::vector<uchar> bytes;
  if (!cv::imencode(".png", image, bytes))
    throw DataError(path, "", "OpenCV could not encode the PNG");
  WriteFileAtomically(path, std::string(bytes.begin(), bytes.end()));
}

}  // namespace

cv::Mat ReadPfm(const std::string& path) {
  const std::string bytes = ReadFileToString(path);
  size_t pos = 0;
  const std::string magic = HeaderToken(bytes, &pos, path);
  if (magic != "Pf" && magic != "PF") {
    throw DataError(path, "",
                    "not a PFM file: it starts with '" + magic.substr(0, 8) +
                        "', not 'Pf' (grey) or 'PF' (colour)");
  }
  const int channels = magic == "PF" ? 3 : 1;
  double numbers[3];
  for (int k = 0; k < 3; ++k) {
    const std::string token = HeaderToken(bytes, &pos, path);
    if (!ParseDouble(token, &numbers[k]) || !std::isfinite(numbers[k])) {
      throw DataError(path, ByteLocation(pos - token.size()),
                      std::string("PFM header: '") + token + "' is not a number (" +
                          (k == 0   ? "width"
                           : k == 1 ? "height"
                                    : "scale") +
                          ")");
    }
  }
  const double width_value = numbers[0], height_value = numbers[1], scale = numbers[2];
  if (width_value != std::floor(width_value) || height_value != std::floor(height_value))
    throw DataError(path, "", "PFM header: width and height must be whole numbers");
  if (scale == 0.0)
    throw DataError(path, "", "PFM header: scale 0 (its sign gives the byte order)");
  const int64_t width = static_cast<int64_t>(width_value),
                height = static_cast<int64_t>(height_value);
  CheckSize(path, width, height);
  // Exactly one whitespace character separates the scale from the data.
  if (pos >= bytes.size() || !std::isspace(static_cast<unsigned char>(bytes[pos])))
    throw DataError(path, ByteLocation(pos), "PFM header: no whitespace after the scale");
  ++pos;
  const bool little_endian = scale < 0.0;
  const int64_t expected = width * height * channels * 4;
  const int64_t available = static_cast<int64_t>(bytes.size() - pos);
  if (available < expected) {
    throw DataError(path, "",
                    "truncated: the header declares " + std::to_string(width) + " x " +
                        std::to_string(height) + " x " + std::to_string(channels) + " floats (" +
                        std::to_string(expected) + " bytes), the file holds " +
                        std::to_string(available));
  }
  cv::Mat values(static_cast<int>(height), static_cast<int>(width), CV_MAKETYPE(CV_32F, channels));
  const char* data = bytes.data() + pos;
  for (int64_t stored_row = 0; stored_row < height; ++stored_row) {
    // The file's first row is the image's bottom row.
    float* out = values.ptr<float>(static_cast<int>(height - 1 - stored_row));
    const char* in = data + stored_row * width * channels * 4;
    for (int64_t k = 0; k < width * channels; ++k)
      out[k] = FloatFromBytes(in + 4 * k, little_endian);
  }
  return values;
}

void WritePfm(const std::string& path, const cv::Mat& values, bool little_endian) {
  XVC_CHECK(values.type() == CV_32FC1 || values.type() == CV_32FC3,
            "PFM holds float32 with 1 or 3 channels");
  std::string out = values.channels() == 3 ? "PF\n" : "Pf\n";
  out.append(std::to_string(values.cols));
  out.push_back(' ');
  out.append(std::to_string(values.rows));
  out.append(little_endian ? "\n-1\n" : "\n1\n");
  out.reserve(out.size() + values.total() * values.channels() * 4);
  for (int row = values.rows - 1; row >= 0; --row) {
    const float* in = values.ptr<float>(row);
    for (int k = 0; k < values.cols * values.channels(); ++k)
      AppendFloat(&out, in[k], little_endian);
  }
  WriteFileAtomically(path, out);
}

cv::Mat ReadFlo(const std::string& path) {
  const std::string bytes = ReadFileToString(path);
  if (bytes.size() < 12)
    throw DataError(path, "", "truncated: shorter than a .flo header (12 bytes)");
  const float magic = FloatFromBytes(bytes.data(), /*little_endian=*/true);
  if (magic != 202021.25f) {
    throw DataError(path, "", "not a .flo file: the magic number is not 202021.25 ('PIEH')");
  }
  const int64_t width = Int32LittleEndian(bytes.data() + 4);
  const int64_t height = Int32LittleEndian(bytes.data() + 8);
  CheckSize(path, width, height);
  const int64_t expected = width * height * 8;
  const int64_t available = static_cast<int64_t>(bytes.size()) - 12;
  if (available < expected) {
    throw DataError(path, "",
                    "truncated: the header declares " + std::to_string(width) + " x " +
                        std::to_string(height) + " flow vectors (" + std::to_string(expected) +
                        " bytes), the file holds " + std::to_string(available));
  }
  cv::Mat flow(static_cast<int>(height), static_cast<int>(width), CV_32FC2);
  const char* data = bytes.data() + 12;
  for (int row = 0; row < flow.rows; ++row) {
    float* out = flow.ptr<float>(row);
    for (int col = 0; col < flow.cols; ++col) {
      const int64_t k = (static_cast<int64_t>(row) * width + col) * 2;
      const float u = FloatFromBytes(data + 4 * k, true),
                  v = FloatFromBytes(data + 4 * k + 4, true);
      const bool known =
          std::isfinite(u) && std::isfinite(v) && std::abs(u) <= 1e9f && std::abs(v) <= 1e9f;
      out[2 * col] = known ? u : kInf;
      out[2 * col + 1] = known ? v : kInf;
    }
  }
  return flow;
}

void WriteFlo(const std::string& path, const cv::Mat& flow) {
  XVC_CHECK(flow.type() == CV_32FC2, ".flo holds float32 (u, v)");
  std::string out;
  out.reserve(12 + flow.total() * 8);
  AppendFloat(&out, 202021.25f, true);
  AppendInt32LittleEndian(&out, flow.cols);
  AppendInt32LittleEndian(&out, flow.rows);
  for (int row = 0; row < flow.rows; ++row) {
    const float* in = flow.ptr<float>(row);
    for (int k = 0; k < flow.cols * 2; ++k)
      AppendFloat(&out, std::isfinite(in[k]) ? in[k] : 1e10f, true);
  }
  WriteFileAtomically(path, out);
}

cv::Mat ReadKittiDisparity(const std::string& path) {
  const cv::Mat png = DecodeSixteenBitPng(path, 1);
  cv::Mat disparity(png.size(), CV_32FC1);
  for (int row = 0; row < png.rows; ++row) {
    const uint16_t* in = png.ptr<uint16_t>(row);
    float* out = disparity.ptr<float>(row);
    for (int col = 0; col < png.cols; ++col) out[col] = in[col] == 0 ? kInf : in[col] / 256.0f;
  }
  return disparity;
}

void WriteKittiDisparity(const std::string& path, const cv::Mat& disparity) {
  XVC_CHECK(disparity.type() == CV_32FC1, "KITTI disparity is one float32 channel");
  cv::Mat png(disparity.size(), CV_16UC1);
  for (int row = 0; row < png.rows; ++row) {
    const float* in = disparity.ptr<float>(row);
    uint16_t* out = png.ptr<uint16_t>(row);
    for (int col = 0; col < png.cols; ++col) {
      const float d = in[col];
      out[col] = !(std::isfinite(d) && d > 0.0f)
                     ? 0
                     : static_cast<uint16_t>(std::clamp(std::lround(d * 256.0f), 1L, 65535L));
    }
  }
  WriteEncoded(path, png);
}

cv::Mat ReadKittiFlow(const std::string& path) {
  const cv::Mat png = DecodeSixteenBitPng(path, 3);  // OpenCV's order: B = valid, G = v, R = u
  cv::Mat flow(png.size(), CV_32FC2);
  for (int row = 0; row < png.rows; ++row) {
    const uint16_t* in = png.ptr<uint16_t>(row);
    float* out = flow.ptr<float>(row);
    for (int col = 0; col < png.cols; ++col) {
      const uint16_t valid = in[3 * col], v = in[3 * col + 1], u = in[3 * col + 2];
      out[2 * col] = valid ? (u - 32768.0f) / 64.0f : kInf;
      out[2 * col + 1] = valid ? (v - 32768.0f) / 64.0f : kInf;
    }
  }
  return flow;
}

void WriteKittiFlow(const std::string& path, const cv::Mat& flow) {
  XVC_CHECK(flow.type() == CV_32FC2, "KITTI flow is float32 (u, v)");
  cv::Mat png(flow.size(), CV_16UC3);
  for (int row = 0; row < png.rows; ++row) {
    const float* in = flow.ptr<float>(row);
    uint16_t* out = png.ptr<uint16_t>(row);
    for (int col = 0; col < png.cols; ++col) {
      const float u = in[2 * col], v = in[2 * col + 1];
      const bool valid = std::isfinite(u) && std::isfinite(v);
      auto encode = [&](float x) {
        return valid ? static_cast<uint16_t>(
                           std::clamp(std::lround(x * 64.0f + 32768.0f), 0L, 65535L))
                     : uint16_t{0};
      };
      out[3 * col] = valid ? 1 : 0;
      out[3 * col + 1] = encode(v);
      out[3 * col + 2] = encode(u);
    }
  }
  WriteEncoded(path, png);
}

cv::Mat ReadMask(const std::string& path, cv::Size expected) {
  CheckImage(path);
  cv::Mat mask = cv::imread(path, cv::IMREAD_GRAYSCALE);
  if (mask.empty()) throw DataError(path, "", "OpenCV cannot decode the mask");
  if (!expected.empty() && mask.size() != expected) {
    throw DataError(path, "",
                    "mask is " + std::to_string(mask.cols) + " x " + std::to_string(mask.rows) +
                        ", the image " + std::to_string(expected.width) + " x " +
                        std::to_string(expected.height));
  }
  return mask;
}

cv::Mat ReadImage(const std::string& path) {
  RequireRegularFile(path);
  // PNG and JPEG get the structural check (a truncated file is refused, not half-decoded); the
  // PPMs of FlyingChairs have none and rely on OpenCV's decoder.
  char head[2] = {0, 0};
  std::ifstream(path, std::ios::binary).read(head, 2);
  if (!(head[0] == 'P' && (head[1] == '6' || head[1] == '5'))) CheckImage(path);
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  if (image.empty()) throw DataError(path, "", "OpenCV cannot decode the image");
  return image;
}

StereoCalibration ReadStereoCalibration(const std::string& path) {
  const std::vector<std::string> lines = ReadLines(path);
  StereoCalibration calibration;
  std::map<std::string, std::string> values;
  for (size_t k = 0; k < lines.size(); ++k) {
    std::string line = lines[k];
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    const size_t equals = line.find('=');
    if (equals == std::string::npos || equals == 0)
      throw DataError(path, LineLocation(k + 1), "expected key=value, found '" + line + "'");
    values[line.substr(0, equals)] = line.substr(equals + 1);
  }
  auto number = [&](const char* key, double* out) {
    const auto it = values.find(key);
    if (it == values.end()) return;
    if (!ParseDouble(it->second, out) || !std::isfinite(*out))
      throw DataError(path, "", std::string(key) + "='" + it->second + "' is not a number");
  };
  double width = 0, height = 0, ndisp = 0;
  number("width", &width);
  number("height", &height);
  number("ndisp", &ndisp);
  number("baseline", &calibration.baseline);
  number("doffs", &calibration.doffs);
  if (width < 0 || height < 0 || ndisp < 0 || width > 1e6 || height > 1e6 || ndisp > 1e6)
    throw DataError(path, "", "width, height and ndisp must be non-negative sizes");
  calibration.width = static_cast<int>(width);
  calibration.height = static_cast<int>(height);
  calibration.ndisp = static_cast<int>(ndisp);
  return calibration;
}

}  // namespace xvc::benchmarks
