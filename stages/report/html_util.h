#pragma once
// What the report's HTML pieces share: text escaping and inline (base64) images.

#include <string>

namespace xvc::html {

// The text with < > & " ' as entities, for element content and attribute values.
std::string Escape(const std::string& text);
// RFC 4648 base64 of the bytes, for data: URIs.
std::string Base64(const std::string& bytes);

}  // namespace xvc::html
