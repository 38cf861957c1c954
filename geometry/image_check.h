#pragma once
// Cheap structural checks of image files, without decoding them: enough to catch a truncated or
// mislabelled frame at ingest time (a full decode of every frame would cost more than the rest of
// ingest together).

#include <string>

namespace xvc {

struct ImageHeader {
  int width = 0;
  int height = 0;
};

// Reads a PNG's size from its IHDR chunk and verifies that the file ends with an IEND chunk (a file
// cut short anywhere fails this). Throws DataError naming the file and the problem.
ImageHeader CheckPng(const std::string& path);

// Reads a JPEG's size from its SOF marker and verifies the EOI marker at the end. Throws DataError.
ImageHeader CheckJpeg(const std::string& path);

// Dispatches on the file's magic bytes (PNG or JPEG). Throws DataError for anything else.
ImageHeader CheckImage(const std::string& path);

}  // namespace xvc
