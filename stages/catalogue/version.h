#pragma once
// The xvc version (the CMake project's), printed by every binary's --version and recorded in the
// catalogue's meta table and the report.

namespace xvc {

const char* XvcVersion();  // e.g. "0.1.0"

}  // namespace xvc
