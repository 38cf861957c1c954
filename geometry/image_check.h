#pragma once
// Cheap structural checks of image files, without decoding them: enough to catch a truncated or
// mislabelled frame at ingest time (a full decode of every frame would cost more than the rest of
// ingest together), and to refuse a hostile file (a decompression bomb: a small file declaring a
// huge image, or a huge file) before anything reads it whole. Files are read by position: only the
// header, the chunk or marker headers and the end are read, whatever the file's size.

#include <cstdint>
#include <string>

namespace xvc {

// The most pixels an image may declare: PIL's own bound (Image.MAX_IMAGE_PIXELS, 89,478,485,
// raises DecompressionBombError beyond twice that), so that xvc refuses what naver/croco's
// PIL-based code would refuse too. 8-bit BGR of the largest image allowed takes 537 MB.
constexpr int64_t kMaxImagePixels = 2 * int64_t{89478485};

// The largest file a real image of `pixels` pixels can be: 16 bytes a pixel (a 16-bit RGBA PNG
// stored without compression takes 8, and JPEG less) plus 64 MiB of metadata (EXIF, ICC, XMP).
int64_t MaxImageFileBytes(int64_t pixels);

struct ImageHeader {
  int width = 0;
  int height = 0;
};

// The image's size from its header (PNG IHDR or JPEG SOF), checked against the bounds above: at
// most kMaxImagePixels, a file no larger than MaxImageFileBytes, and for Huffman-coded JPEGs at
// least one bit per 8x8 block of the first component (less cannot code its DC coefficients: a
// smaller file is truncated or crafted). No check of the file's end. Throws DataError naming the
// file and the problem.
ImageHeader ReadImageHeader(const std::string& path);

// ReadImageHeader, then the whole chunk list up to IEND (a file cut short anywhere fails this).
ImageHeader CheckPng(const std::string& path);

// ReadImageHeader, then the EOI marker at the end.
ImageHeader CheckJpeg(const std::string& path);

// Dispatches on the file's magic bytes (PNG or JPEG). Throws DataError for anything else.
ImageHeader CheckImage(const std::string& path);

}  // namespace xvc
