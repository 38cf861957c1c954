// libFuzzer target for the PNG and JPEG structure checks run on every frame at ingest
// (geometry/image_check.h). A DataError is an expected rejection; a crash, a sanitizer report or
// any other exception is a bug.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "geometry/error.h"
#include "geometry/image_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path = [] {
    std::string pattern =
        (std::filesystem::temp_directory_path() / "xvc-fuzz-image-XXXXXX").string();
    return std::string(mkdtemp(pattern.data())) + "/frame";
  }();
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  }
  try {
    xvc::CheckImage(path);
  } catch (const xvc::DataError&) {
  }
  return 0;
}
