#include "tests/test_util.h"

#include <unistd.h>

#include <cstdlib>
#include <fstream>

namespace xvc::test {

TempDir::TempDir() {
  std::string pattern = (std::filesystem::temp_directory_path() / "xvc-test-XXXXXX").string();
  if (mkdtemp(pattern.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
  path_ = pattern;
}

TempDir::~TempDir() {
  if (std::getenv("XVC_KEEP_TEST_DIRS") == nullptr) {
    std::error_code error;
    std::filesystem::remove_all(path_, error);
  }
}

std::mt19937_64& Rng() {
  static std::mt19937_64 rng(42);
  return rng;
}

namespace {
std::string Env(const char* name, const std::string& fallback) {
  const char* value = std::getenv(name);
  return value ? value : fallback;
}
}  // namespace

std::string BinDir() { return Env("XVC_BIN_DIR", "build/bin"); }
std::string SourceDir() { return Env("XVC_SOURCE_DIR", "."); }
std::string FixturesDir() { return SourceDir() + "/tests/fixtures"; }

void WriteText(const std::string& path, const std::string& text) {
  const std::filesystem::path p(path);
  if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path());
  std::ofstream out(path, std::ios::binary);
  out << text;
}

}  // namespace xvc::test
