#pragma once
// JSON text for logs, catalogue columns and files. Names and paths on disk need not be UTF-8 (a
// folder copied from an old Windows share, a Latin-1 scene name); nlohmann::json refuses to dump
// such strings (type_error.316). Here an invalid byte becomes U+FFFD instead: the text is for
// people and hashes, the exact bytes stay in the catalogue's TEXT columns.

#include <nlohmann/json.hpp>
#include <string>

namespace xvc {

inline std::string JsonText(const nlohmann::json& value, int indent = -1) {
  return value.dump(indent, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace xvc
