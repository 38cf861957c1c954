#include "geometry/image_check.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace {

uint32_t BigEndian32(const unsigned char* p) {
  return (uint32_t(p[0]) << 24) | (uint32_t(p[1]) << 16) | (uint32_t(p[2]) << 8) | uint32_t(p[3]);
}
uint32_t BigEndian16(const unsigned char* p) { return (uint32_t(p[0]) << 8) | uint32_t(p[1]); }

// A file read by position, never whole.
class PositionalFile {
 public:
  explicit PositionalFile(const std::string& path) : path_(path) {
    RequireRegularFile(path);
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0)
      throw DataError(path, "", std::string("cannot open file: ") + std::strerror(errno));
    struct stat info {};
    if (::fstat(fd_, &info) != 0) {
      const int error = errno;
      ::close(fd_);
      throw DataError(path, "", std::string("cannot stat file: ") + std::strerror(error));
    }
    size_ = static_cast<int64_t>(info.st_size);
  }
  ~PositionalFile() { ::close(fd_); }
  PositionalFile(const PositionalFile&) = delete;
  PositionalFile& operator=(const PositionalFile&) = delete;

  int64_t size() const { return size_; }
  // Up to `count` bytes at `offset` (fewer at the end of the file).
  std::string Read(int64_t offset, size_t count) const {
    std::string data;
    if (offset < 0 || offset >= size_) return data;
    data.resize(
        static_cast<size_t>(std::min<int64_t>(static_cast<int64_t>(count), size_ - offset)));
    size_t done = 0;
    while (done < data.size()) {
      const ssize_t n = ::pread(fd_, data.data() + done, data.size() - done,
                                static_cast<off_t>(offset + static_cast<int64_t>(done)));
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) throw DataError(path_, "", std::string("read failed: ") + std::strerror(errno));
      if (n == 0) break;
      done += static_cast<size_t>(n);
    }
    data.resize(done);
    return data;
  }

 private:
  std::string path_;
  int fd_ = -1;
  int64_t size_ = 0;
};

const unsigned char* Bytes(const std::string& data) {
  return reinterpret_cast<const unsigned char*>(data.data());
}

std::string Size(int64_t width, int64_t height) {
  return std::to_string(width) + "x" + std::to_string(height);
}

// The bounds every image header is held to (see ReadImageHeader).
void CheckDeclaredSize(const std::string& path, const char* format, int64_t width, int64_t height,
                       int64_t file_bytes) {
  if (width <= 0 || height <= 0)
    throw DataError(path, "", std::string(format) + " has a zero size");
  const int64_t pixels = width * height;
  if (pixels > kMaxImagePixels)
    throw DataError(path, "",
                    std::string(format) + " declares " + Size(width, height) +
                        " pixels, more than " + std::to_string(kMaxImagePixels) +
                        " (PIL's decompression-bomb limit); not decoded");
  if (file_bytes > MaxImageFileBytes(pixels))
    throw DataError(path, "",
                    "the file has " + std::to_string(file_bytes) + " bytes, far more than a " +
                        format + " of " + Size(width, height) + " pixels can take (at most " +
                        std::to_string(MaxImageFileBytes(pixels)) + "); not read");
}

struct JpegFrame {
  int64_t offset = 0;  // of the SOF marker
  int width = 0, height = 0;
  bool block_huffman = false;  // DCT-based and Huffman-coded (SOF0-2, 5, 6)
  int64_t first_component_blocks = 0;
};

// Walks the markers up to the frame header. At most 1024 segments or 64 MiB before it (a camera's
// EXIF, ICC and XMP take a few dozen segments).
JpegFrame FindJpegFrame(const std::string& path, const PositionalFile& file) {
  int64_t offset = 2;
  for (int segments = 0; segments < 1024 && offset < (int64_t{64} << 20); ++segments) {
    const std::string head = file.Read(offset, 4);
    if (head.size() < 4) break;
    const unsigned char* b = Bytes(head);
    if (b[0] != 0xFF) throw DataError(path, ByteLocation(offset), "corrupt JPEG marker stream");
    const unsigned char marker = b[1];
    if (marker == 0xFF) {  // fill byte
      offset += 1;
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      offset += 2;
      continue;
    }
    if (marker == 0xDA || marker == 0xD9)
      throw DataError(path, ByteLocation(offset), "JPEG has no frame header (SOF) before its data");
    const int64_t length = BigEndian16(b + 2);
    if (length < 2) throw DataError(path, ByteLocation(offset), "corrupt JPEG segment length");
    const bool is_sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (!is_sof) {
      offset += 2 + length;
      continue;
    }
    const std::string sof = file.Read(offset, static_cast<size_t>(2 + length));
    if (sof.size() < 10 || length < 8)
      throw DataError(path, ByteLocation(offset), "JPEG frame header is cut short");
    const unsigned char* s = Bytes(sof);
    JpegFrame frame;
    frame.offset = offset;
    frame.height = static_cast<int>(BigEndian16(s + 5));
    frame.width = static_cast<int>(BigEndian16(s + 7));
    const int components = s[9];
    frame.block_huffman =
        marker == 0xC0 || marker == 0xC1 || marker == 0xC2 || marker == 0xC5 || marker == 0xC6;
    if (components < 1 || sof.size() < 10 + 3 * size_t(components))
      throw DataError(path, ByteLocation(offset), "JPEG frame header lists no components");
    int h_max = 1, v_max = 1;
    for (int c = 0; c < components; ++c) {
      h_max = std::max(h_max, s[11 + 3 * c] >> 4);
      v_max = std::max(v_max, s[11 + 3 * c] & 15);
    }
    const int h0 = std::max(1, s[11] >> 4), v0 = std::max(1, s[11] & 15);
    // Component 0's size in samples, then in 8x8 blocks (as libjpeg's width_in_blocks).
    const int64_t w0 = (int64_t{frame.width} * h0 + h_max - 1) / h_max;
    const int64_t h0_samples = (int64_t{frame.height} * v0 + v_max - 1) / v_max;
    frame.first_component_blocks = ((w0 + 7) / 8) * ((h0_samples + 7) / 8);
    return frame;
  }
  throw DataError(path, "", "JPEG has no frame header (SOF marker) in its first segments");
}

ImageHeader HeaderOf(const std::string& path, const PositionalFile& file) {
  const std::string head = file.Read(0, 33);
  const unsigned char* b = Bytes(head);
  static const unsigned char kPngSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (head.size() >= 2 && b[0] == 0x89 && b[1] == 'P') {
    if (head.size() < 8 || std::memcmp(b, kPngSignature, 8) != 0)
      throw DataError(path, ByteLocation(0), "not a PNG file (bad signature)");
    if (head.size() < 33 || std::memcmp(b + 12, "IHDR", 4) != 0)
      throw DataError(path, ByteLocation(8), "PNG has no IHDR chunk (truncated?)");
    const uint32_t width = BigEndian32(b + 16), height = BigEndian32(b + 20);
    if (width > 0x7FFFFFFFu || height > 0x7FFFFFFFu)
      throw DataError(path, ByteLocation(16), "PNG declares an impossible size");
    CheckDeclaredSize(path, "PNG", width, height, file.size());
    return {static_cast<int>(width), static_cast<int>(height)};
  }
  if (head.size() >= 2 && b[0] == 0xFF && b[1] == 0xD8) {
    if (head.size() < 4) throw DataError(path, "", "JPEG is truncated (ends after its SOI marker)");
    const JpegFrame frame = FindJpegFrame(path, file);
    CheckDeclaredSize(path, "JPEG", frame.width, frame.height, file.size());
    if (frame.block_huffman && file.size() * 8 < frame.first_component_blocks)
      throw DataError(path, "",
                      "JPEG declares " + Size(frame.width, frame.height) + " pixels, whose " +
                          std::to_string(frame.first_component_blocks) +
                          " blocks take at least one bit each, but the file has only " +
                          std::to_string(file.size()) + " bytes (truncated or crafted)");
    return {frame.width, frame.height};
  }
  throw DataError(path, ByteLocation(0), "neither a PNG nor a JPEG file");
}

ImageHeader CheckedPng(const std::string& path, const PositionalFile& file) {
  if (file.Read(0, 4) != "\x89PNG")
    throw DataError(path, ByteLocation(0), "not a PNG file (bad signature)");
  const ImageHeader header = HeaderOf(path, file);
  // Walk the chunks: each is length, type, data, CRC. A truncated file ends inside a chunk or
  // before IEND.
  int64_t offset = 8;
  for (int64_t chunks = 0;; ++chunks) {
    if (chunks > (int64_t{1} << 22))
      throw DataError(path, ByteLocation(offset), "PNG has more than 4,194,304 chunks");
    const std::string chunk = file.Read(offset, 8);
    if (chunk.size() < 8 || offset + 12 > file.size())
      throw DataError(path, ByteLocation(offset),
                      "PNG is truncated (ends before its IEND chunk; file has " +
                          std::to_string(file.size()) + " bytes)");
    const uint32_t length = BigEndian32(Bytes(chunk));
    const int64_t next = offset + 12 + static_cast<int64_t>(length);
    if (next > file.size())
      throw DataError(path, ByteLocation(offset),
                      "PNG is truncated (chunk of " + std::to_string(length) +
                          " bytes runs past the end of the file)");
    if (std::memcmp(chunk.data() + 4, "IEND", 4) == 0) break;
    offset = next;
  }
  return header;
}

ImageHeader CheckedJpeg(const std::string& path, const PositionalFile& file) {
  if (file.Read(0, 2) != "\xFF\xD8")
    throw DataError(path, ByteLocation(0), "not a JPEG file (no SOI marker)");
  const ImageHeader header = HeaderOf(path, file);
  const int64_t tail_at = std::max<int64_t>(0, file.size() - 4096);
  const std::string tail = file.Read(tail_at, 4096);
  const unsigned char* b = Bytes(tail);
  size_t end = tail.size();
  while (end > 2 && (b[end - 1] == 0 || b[end - 1] == '\n' || b[end - 1] == '\r'))
    --end;  // padding
  if (end < 2 || !(b[end - 2] == 0xFF && b[end - 1] == 0xD9))
    throw DataError(path, ByteLocation(file.size()),
                    "JPEG is truncated (no EOI marker at the end)");
  return header;
}

}  // namespace

int64_t MaxImageFileBytes(int64_t pixels) { return 16 * pixels + (int64_t{64} << 20); }

ImageHeader ReadImageHeader(const std::string& path) {
  return HeaderOf(path, PositionalFile(path));
}
ImageHeader CheckPng(const std::string& path) { return CheckedPng(path, PositionalFile(path)); }
ImageHeader CheckJpeg(const std::string& path) { return CheckedJpeg(path, PositionalFile(path)); }

ImageHeader CheckImage(const std::string& path) {
  const PositionalFile file(path);
  const std::string magic = file.Read(0, 2);
  if (magic.size() == 2 && magic[0] == '\x89' && magic[1] == 'P') return CheckedPng(path, file);
  if (magic.size() == 2 && magic[0] == '\xFF' && magic[1] == '\xD8') return CheckedJpeg(path, file);
  throw DataError(path, ByteLocation(0), "neither a PNG nor a JPEG file");
}

}  // namespace xvc
