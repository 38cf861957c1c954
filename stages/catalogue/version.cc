#include "stages/catalogue/version.h"

namespace xvc {

const char* XvcVersion() { return XVC_VERSION; }

}  // namespace xvc
