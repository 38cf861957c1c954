// libFuzzer target for the COLMAP binary model reader. The first input byte picks which of
// cameras.bin, images.bin and points3D.bin receives the rest of the input; the other two are empty
// models (count 0). Any DataError is an expected rejection; a crash, a sanitizer report or any
// other exception is a bug.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "geometry/colmap.h"
#include "geometry/error.h"

namespace {

const std::string& Dir() {
  static const std::string dir = [] {
    std::string pattern =
        (std::filesystem::temp_directory_path() / "xvc-fuzz-colmap-XXXXXX").string();
    return std::string(mkdtemp(pattern.data()));
  }();
  return dir;
}

void Write(const std::string& name, const uint8_t* data, size_t size) {
  std::ofstream out(Dir() + "/" + name, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  static const uint8_t kEmpty[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  const char* names[3] = {"cameras.bin", "images.bin", "points3D.bin"};
  const int target = data[0] % 3;
  for (int k = 0; k < 3; ++k) {
    if (k == target)
      Write(names[k], data + 1, size - 1);
    else
      Write(names[k], kEmpty, sizeof(kEmpty));
  }
  try {
    xvc::ReadColmapBinary(Dir());
  } catch (const xvc::DataError&) {
  }
  return 0;
}
