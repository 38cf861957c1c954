#include "geometry/error.h"

namespace xvc::internal {

void ThrowCheckFailure(const char* file, int line, const std::string& message) {
  throw std::logic_error("[" + std::string(file) + ":" + std::to_string(line) + "] " + message);
}

}  // namespace xvc::internal
