#pragma once
// Error types shared by every layer.
//
// Two kinds of failure, as in COLMAP and abseil:
//  - Programmer and precondition errors: XVC_CHECK throws std::logic_error with "[file:line]".
//  - Bad input data (a malformed file, a NaN pose, a truncated image): DataError, which names the
//  file,
//    the line (or byte offset) when known, and the problem. Stages catch DataError per work unit,
//    record the unit as failed with that message and go on with the others.

#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>

namespace xvc {

class DataError : public std::runtime_error {
 public:
  // `location` is "line N" or "byte N" or empty; `path` is the offending file.
  DataError(const std::string& path, const std::string& location, const std::string& problem)
      : std::runtime_error(path + (location.empty() ? "" : ":" + location) + ": " + problem),
        path_(path),
        location_(location),
        problem_(problem) {}

  const std::string& path() const { return path_; }
  const std::string& location() const { return location_; }
  const std::string& problem() const { return problem_; }

 private:
  std::string path_;
  std::string location_;
  std::string problem_;
};

// What an options struct's Check() collected as "a; b; " (each problem followed by "; "), as the
// one line "a; b"; "" when there is none.
inline std::string JoinedProblems(const std::ostringstream& problems) {
  std::string text = problems.str();
  if (text.size() >= 2 && text.compare(text.size() - 2, 2, "; ") == 0) text.resize(text.size() - 2);
  return text;
}

// "line 12" for a 1-based line number.
inline std::string LineLocation(int64_t line) { return "line " + std::to_string(line); }
inline std::string ByteLocation(int64_t offset) { return "byte " + std::to_string(offset); }

namespace internal {
[[noreturn]] void ThrowCheckFailure(const char* file, int line, const std::string& message);
}  // namespace internal

}  // namespace xvc

#define XVC_CHECK(condition, message)                                                     \
  do {                                                                                    \
    if (!(condition)) {                                                                   \
      ::xvc::internal::ThrowCheckFailure(                                                 \
          __FILE__, __LINE__, std::string("check failed: " #condition ": ") + (message)); \
    }                                                                                     \
  } while (false)
