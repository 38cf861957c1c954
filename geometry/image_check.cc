#include "geometry/image_check.h"

#include <cstdint>
#include <cstring>
#include <fstream>
#include <vector>

#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace {

uint32_t BigEndian32(const unsigned char* p) {
  return (uint32_t(p[0]) << 24) | (uint32_t(p[1]) << 16) | (uint32_t(p[2]) << 8) | uint32_t(p[3]);
}

}  // namespace

ImageHeader CheckPng(const std::string& path) {
  const std::string data = ReadFileToString(path);
  static const unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (data.size() < 8 || std::memcmp(data.data(), kSignature, 8) != 0)
    throw DataError(path, ByteLocation(0), "not a PNG file (bad signature)");
  const auto* bytes = reinterpret_cast<const unsigned char*>(data.data());
  if (data.size() < 33 || std::memcmp(bytes + 12, "IHDR", 4) != 0)
    throw DataError(path, ByteLocation(8), "PNG has no IHDR chunk (truncated?)");
  ImageHeader header{static_cast<int>(BigEndian32(bytes + 16)),
                     static_cast<int>(BigEndian32(bytes + 20))};
  // Walk the chunks: each is length, type, data, CRC. A truncated file ends inside a chunk or
  // before IEND.
  size_t offset = 8;
  while (true) {
    if (offset + 12 > data.size())
      throw DataError(path, ByteLocation(offset),
                      "PNG is truncated (ends before its IEND chunk; file has " +
                          std::to_string(data.size()) + " bytes)");
    const uint32_t length = BigEndian32(bytes + offset);
    const size_t next = offset + 12 + static_cast<size_t>(length);
    if (next > data.size())
      throw DataError(path, ByteLocation(offset),
                      "PNG is truncated (chunk of " + std::to_string(length) +
                          " bytes runs past the end of the file)");
    if (std::memcmp(bytes + offset + 4, "IEND", 4) == 0) break;
    offset = next;
  }
  if (header.width <= 0 || header.height <= 0)
    throw DataError(path, ByteLocation(16), "PNG has a zero size");
  return header;
}

ImageHeader CheckJpeg(const std::string& path) {
  const std::string data = ReadFileToString(path);
  const auto* bytes = reinterpret_cast<const unsigned char*>(data.data());
  if (data.size() < 4 || bytes[0] != 0xFF || bytes[1] != 0xD8)
    throw DataError(path, ByteLocation(0), "not a JPEG file (no SOI marker)");
  size_t end = data.size();
  while (end > 2 && (bytes[end - 1] == 0 || bytes[end - 1] == '\n' || bytes[end - 1] == '\r'))
    --end;  // padding
  if (!(bytes[end - 2] == 0xFF && bytes[end - 1] == 0xD9))
    throw DataError(path, ByteLocation(data.size()),
                    "JPEG is truncated (no EOI marker at the end)");
  size_t offset = 2;
  while (offset + 4 <= data.size()) {
    if (bytes[offset] != 0xFF)
      throw DataError(path, ByteLocation(offset), "corrupt JPEG marker stream");
    const unsigned char marker = bytes[offset + 1];
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      offset += 2;
      continue;
    }
    const size_t length = (size_t(bytes[offset + 2]) << 8) | bytes[offset + 3];
    const bool is_sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (is_sof) {
      if (offset + 9 > data.size()) break;
      ImageHeader header{static_cast<int>((bytes[offset + 7] << 8) | bytes[offset + 8]),
                         static_cast<int>((bytes[offset + 5] << 8) | bytes[offset + 6])};
      if (header.width <= 0 || header.height <= 0)
        throw DataError(path, ByteLocation(offset), "JPEG has a zero size");
      return header;
    }
    offset += 2 + length;
  }
  throw DataError(path, "", "JPEG has no frame header (SOF marker)");
}

ImageHeader CheckImage(const std::string& path) {
  RequireRegularFile(path);
  std::ifstream in(path, std::ios::binary);
  unsigned char magic[2] = {0, 0};
  in.read(reinterpret_cast<char*>(magic), 2);
  if (magic[0] == 0x89 && magic[1] == 'P') return CheckPng(path);
  if (magic[0] == 0xFF && magic[1] == 0xD8) return CheckJpeg(path);
  if (!in && !std::ifstream(path)) throw DataError(path, "", "cannot open image file");
  throw DataError(path, ByteLocation(0), "neither a PNG nor a JPEG file");
}

}  // namespace xvc
