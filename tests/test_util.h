#pragma once
// Helpers shared by the tests: temporary folders, the binaries' location, the shared fixtures.

#include <filesystem>
#include <random>
#include <string>

namespace xvc::test {

// A fresh folder under the system temp dir, removed when the object dies (kept when
// XVC_KEEP_TEST_DIRS is set).
class TempDir {
 public:
  TempDir();
  ~TempDir();
  const std::filesystem::path& path() const { return path_; }
  std::string File(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

// The generator reseeded before every test.
std::mt19937_64& Rng();

// build/bin, from XVC_BIN_DIR (set by ctest).
std::string BinDir();
// The repository root, from XVC_SOURCE_DIR.
std::string SourceDir();
// The vendored test fixtures, tests/fixtures in the source tree.
std::string FixturesDir();

// Writes text to a file (creating folders).
void WriteText(const std::string& path, const std::string& text);

}  // namespace xvc::test
