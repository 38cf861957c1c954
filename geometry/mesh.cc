#include "geometry/mesh.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace {

// Longest list a PLY property may declare; real meshes carry short lists (faces, texture coords).
constexpr int64_t kMaxPlyListLength = 1 << 16;

enum class PlyFormat { kAscii, kBinaryLittleEndian, kBinaryBigEndian };
enum class PlyType { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

struct PlyProperty {
  std::string name;
  PlyType type = PlyType::kFloat32;
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;
};

struct PlyElement {
  std::string name;
  int64_t count = 0;
  std::vector<PlyProperty> properties;
};

bool ParseType(const std::string& name, PlyType* type) {
  static const std::pair<const char*, PlyType> kTypes[] = {
      {"char", PlyType::kInt8},      {"int8", PlyType::kInt8},       {"uchar", PlyType::kUint8},
      {"uint8", PlyType::kUint8},    {"short", PlyType::kInt16},     {"int16", PlyType::kInt16},
      {"ushort", PlyType::kUint16},  {"uint16", PlyType::kUint16},   {"int", PlyType::kInt32},
      {"int32", PlyType::kInt32},    {"uint", PlyType::kUint32},     {"uint32", PlyType::kUint32},
      {"float", PlyType::kFloat32},  {"float32", PlyType::kFloat32}, {"double", PlyType::kFloat64},
      {"float64", PlyType::kFloat64}};
  for (const auto& [n, t] : kTypes) {
    if (name == n) {
      *type = t;
      return true;
    }
  }
  return false;
}

size_t TypeSize(PlyType type) {
  switch (type) {
    case PlyType::kInt8:
    case PlyType::kUint8:
      return 1;
    case PlyType::kInt16:
    case PlyType::kUint16:
      return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32:
      return 4;
    case PlyType::kFloat64:
      return 8;
  }
  return 0;
}

// Reads values from the body, binary or ascii, tracking the byte offset for error messages.
class BodyReader {
 public:
  BodyReader(const std::string& path, const std::string& data, size_t offset, PlyFormat format)
      : path_(path), data_(data), offset_(offset), format_(format) {}

  double Read(PlyType type, const char* what) {
    if (format_ == PlyFormat::kAscii) return ReadAscii(what);
    const size_t size = TypeSize(type);
    if (offset_ + size > data_.size()) {
      throw DataError(path_, ByteLocation(offset_),
                      std::string("truncated PLY body while reading ") + what + " (file has " +
                          std::to_string(data_.size()) + " bytes)");
    }
    unsigned char bytes[8];
    std::memcpy(bytes, data_.data() + offset_, size);
    const bool swap =
        (format_ == PlyFormat::kBinaryBigEndian) == (std::endian::native == std::endian::little);
    if (swap) std::reverse(bytes, bytes + size);
    offset_ += size;
    switch (type) {
      case PlyType::kInt8:
        return static_cast<int8_t>(bytes[0]);
      case PlyType::kUint8:
        return bytes[0];
      case PlyType::kInt16: {
        int16_t v;
        std::memcpy(&v, bytes, 2);
        return v;
      }
      case PlyType::kUint16: {
        uint16_t v;
        std::memcpy(&v, bytes, 2);
        return v;
      }
      case PlyType::kInt32: {
        int32_t v;
        std::memcpy(&v, bytes, 4);
        return v;
      }
      case PlyType::kUint32: {
        uint32_t v;
        std::memcpy(&v, bytes, 4);
        return v;
      }
      case PlyType::kFloat32: {
        float v;
        std::memcpy(&v, bytes, 4);
        return v;
      }
      case PlyType::kFloat64: {
        double v;
        std::memcpy(&v, bytes, 8);
        return v;
      }
    }
    return 0;
  }
  // Reads a value that must be an integer in [lo, hi]: list counts and vertex indices. Rejecting
  // fractional, non-finite or out-of-range values here keeps every later cast well defined.
  int64_t ReadInteger(PlyType type, const char* what, int64_t lo, int64_t hi) {
    const size_t start = offset_;
    const double value = Read(type, what);
    if (!(value >= static_cast<double>(lo) && value <= static_cast<double>(hi)) ||
        value != std::floor(value)) {
      std::ostringstream message;
      message << what << " is " << value << "; expected an integer in [" << lo << ", " << hi << "]";
      throw DataError(path_, ByteLocation(start), message.str());
    }
    return static_cast<int64_t>(value);
  }
  size_t offset() const { return offset_; }

 private:
  double ReadAscii(const char* what) {
    while (offset_ < data_.size() && std::isspace(static_cast<unsigned char>(data_[offset_])))
      ++offset_;
    if (offset_ >= data_.size()) {
      throw DataError(path_, ByteLocation(offset_),
                      std::string("truncated PLY body while reading ") + what);
    }
    const char* begin = data_.data() + offset_;
    char* end = nullptr;
    const double value = std::strtod(begin, &end);
    if (end == begin) {
      throw DataError(path_, ByteLocation(offset_),
                      std::string("expected a number for ") + what + ", found '" +
                          std::string(begin, std::min<size_t>(16, data_.size() - offset_)) + "'");
    }
    offset_ += end - begin;
    return value;
  }

  const std::string& path_;
  const std::string& data_;
  size_t offset_;
  PlyFormat format_;
};

}  // namespace

TriangleMesh ReadPly(const std::string& path) {
  const std::string data = ReadFileToString(path);
  size_t pos = 0;
  int line_number = 0;
  auto next_line = [&](std::string* line) {
    if (pos >= data.size()) return false;
    size_t end = data.find('\n', pos);
    if (end == std::string::npos) end = data.size();
    *line = data.substr(pos, end - pos);
    if (!line->empty() && line->back() == '\r') line->pop_back();
    pos = std::min(end + 1, data.size());
    ++line_number;
    return true;
  };

  std::string line;
  if (!next_line(&line) || line != "ply")
    throw DataError(path, LineLocation(1), "not a PLY file (missing 'ply' magic)");
  PlyFormat format = PlyFormat::kAscii;
  bool have_format = false;
  std::vector<PlyElement> elements;
  bool header_done = false;
  while (next_line(&line)) {
    std::istringstream tokens(line);
    std::string keyword;
    tokens >> keyword;
    if (keyword.empty() || keyword == "comment" || keyword == "obj_info") continue;
    if (keyword == "format") {
      std::string name, version;
      tokens >> name >> version;
      if (name == "ascii")
        format = PlyFormat::kAscii;
      else if (name == "binary_little_endian")
        format = PlyFormat::kBinaryLittleEndian;
      else if (name == "binary_big_endian")
        format = PlyFormat::kBinaryBigEndian;
      else
        throw DataError(path, LineLocation(line_number), "unknown PLY format '" + name + "'");
      have_format = true;
    } else if (keyword == "element") {
      PlyElement element;
      if (!(tokens >> element.name >> element.count) || element.count < 0) {
        throw DataError(path, LineLocation(line_number), "malformed element line '" + line + "'");
      }
      elements.push_back(element);
    } else if (keyword == "property") {
      if (elements.empty())
        throw DataError(path, LineLocation(line_number), "property before any element");
      PlyProperty property;
      std::string type_name;
      tokens >> type_name;
      if (type_name == "list") {
        std::string count_type, item_type;
        tokens >> count_type >> item_type >> property.name;
        property.is_list = true;
        if (!ParseType(count_type, &property.count_type) || !ParseType(item_type, &property.type)) {
          throw DataError(path, LineLocation(line_number),
                          "unknown PLY list types in '" + line + "'");
        }
      } else {
        tokens >> property.name;
        if (!ParseType(type_name, &property.type)) {
          throw DataError(path, LineLocation(line_number), "unknown PLY type '" + type_name + "'");
        }
      }
      if (property.name.empty())
        throw DataError(path, LineLocation(line_number), "property without a name");
      elements.back().properties.push_back(property);
    } else if (keyword == "end_header") {
      header_done = true;
      break;
    } else {
      throw DataError(path, LineLocation(line_number), "unexpected PLY header line '" + line + "'");
    }
  }
  if (!have_format) throw DataError(path, "", "PLY header has no format line");
  if (!header_done) throw DataError(path, "", "PLY header has no end_header (truncated file?)");

  // The declared counts must fit in the body: a corrupt count must not allocate gigabytes.
  {
    const double body_bytes = static_cast<double>(data.size() - pos);
    double needed = 0;
    for (const PlyElement& element : elements) {
      if (element.count > 0 && element.properties.empty())
        throw DataError(path, "", "PLY element '" + element.name + "' has " +
                                      std::to_string(element.count) + " rows but no properties");
      double per_row = 0;
      for (const PlyProperty& p : element.properties)
        per_row += format == PlyFormat::kAscii ? 2 : TypeSize(p.is_list ? p.count_type : p.type);
      needed += per_row * static_cast<double>(element.count);
    }
    if (format == PlyFormat::kAscii) needed -= 1;  // no separator after the last value
    if (needed > body_bytes) {
      std::ostringstream message;
      message << "the header declares rows needing at least " << needed << " bytes but the body has "
              << body_bytes << " (truncated file or corrupt count?)";
      throw DataError(path, ByteLocation(pos), message.str());
    }
  }
  TriangleMesh mesh;
  BodyReader reader(path, data, pos, format);
  bool have_vertices = false;
  for (const PlyElement& element : elements) {
    if (element.name == "vertex") {
      have_vertices = true;
      int ix = -1, iy = -1, iz = -1, ir = -1, ig = -1, ib = -1;
      for (size_t k = 0; k < element.properties.size(); ++k) {
        const std::string& n = element.properties[k].name;
        if (n == "x") ix = k;
        if (n == "y") iy = k;
        if (n == "z") iz = k;
        if (n == "red" || n == "r") ir = k;
        if (n == "green" || n == "g") ig = k;
        if (n == "blue" || n == "b") ib = k;
      }
      if (ix < 0 || iy < 0 || iz < 0)
        throw DataError(path, "", "PLY vertex element lacks x, y or z");
      const bool has_color = ir >= 0 && ig >= 0 && ib >= 0;
      mesh.vertices_in_world.resize(element.count);
      if (has_color) mesh.colors.resize(element.count);
      std::vector<double> values(element.properties.size());
      for (int64_t v = 0; v < element.count; ++v) {
        for (size_t k = 0; k < element.properties.size(); ++k) {
          const PlyProperty& p = element.properties[k];
          if (p.is_list) {
            const int64_t n =
                reader.ReadInteger(p.count_type, "a vertex list count", 0, kMaxPlyListLength);
            for (int64_t q = 0; q < n; ++q) reader.Read(p.type, "a vertex list item");
            values[k] = 0;
          } else {
            values[k] = reader.Read(p.type, "a vertex property");
          }
        }
        const Eigen::Vector3f xyz(values[ix], values[iy], values[iz]);
        if (!xyz.allFinite()) {
          throw DataError(path, ByteLocation(reader.offset()),
                          "vertex " + std::to_string(v) + " is not finite");
        }
        mesh.vertices_in_world[v] = xyz;
        if (has_color) {
          // Integer colours are 0..255; float colours are 0..1. Out-of-range values are clamped
          // (found by fuzzing: an int colour of 256 was undefined behaviour in the cast).
          auto channel = [&](int k) {
            const PlyType type = element.properties[k].type;
            const double scale =
                (type == PlyType::kFloat32 || type == PlyType::kFloat64) ? 255.0 : 1.0;
            const double value = values[k] * scale;
            return static_cast<uint8_t>(
                std::isfinite(value) ? std::clamp(std::round(value), 0.0, 255.0) : 0.0);
          };
          mesh.colors[v] = {channel(ir), channel(ig), channel(ib)};
        }
      }
    } else if (element.name == "face") {
      int index_property = -1;
      for (size_t k = 0; k < element.properties.size(); ++k) {
        const std::string& n = element.properties[k].name;
        if (element.properties[k].is_list && (n == "vertex_indices" || n == "vertex_index"))
          index_property = k;
      }
      if (index_property < 0)
        throw DataError(path, "", "PLY face element lacks a vertex_indices list");
      mesh.faces.reserve(element.count);
      std::vector<int64_t> polygon;
      for (int64_t f = 0; f < element.count; ++f) {
        for (size_t k = 0; k < element.properties.size(); ++k) {
          const PlyProperty& p = element.properties[k];
          if (!p.is_list) {
            reader.Read(p.type, "a face property");
            continue;
          }
          const int64_t n = reader.ReadInteger(p.count_type, "a face vertex count", 0, 1000);
          polygon.resize(static_cast<size_t>(n));
          for (auto& index : polygon) {
            index = reader.ReadInteger(p.type, "a face vertex index", 0,
                                       std::numeric_limits<int32_t>::max());
          }
          if (static_cast<int>(k) != index_property) continue;
          if (!have_vertices)
            throw DataError(path, "", "PLY face element comes before the vertex element");
          for (int64_t index : polygon) {
            if (index < 0 || index >= static_cast<int64_t>(mesh.vertices_in_world.size())) {
              throw DataError(path, ByteLocation(reader.offset()),
                              "face " + std::to_string(f) + " references vertex " +
                                  std::to_string(index) + " but the mesh has " +
                                  std::to_string(mesh.vertices_in_world.size()) + " vertices");
            }
          }
          for (size_t q = 2; q < polygon.size(); ++q) {
            mesh.faces.emplace_back(polygon[0], polygon[q - 1], polygon[q]);
          }
        }
      }
    } else {
      for (int64_t r = 0; r < element.count; ++r) {
        for (const PlyProperty& p : element.properties) {
          if (p.is_list) {
            const int64_t n =
                reader.ReadInteger(p.count_type, "a list count", 0, kMaxPlyListLength);
            for (int64_t q = 0; q < n; ++q) reader.Read(p.type, "a list item");
          } else {
            reader.Read(p.type, "a property");
          }
        }
      }
    }
  }
  if (!have_vertices) throw DataError(path, "", "PLY file has no vertex element");
  return mesh;
}

void WritePly(const std::string& path, const TriangleMesh& mesh) {
  const bool has_color =
      mesh.colors.size() == mesh.vertices_in_world.size() && !mesh.colors.empty();
  std::ostringstream out;
  out << "ply\nformat binary_little_endian 1.0\ncomment written by xvc\n";
  out << "element vertex " << mesh.vertices_in_world.size() << "\n";
  out << "property float x\nproperty float y\nproperty float z\n";
  if (has_color) out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  out << "element face " << mesh.faces.size()
      << "\nproperty list uchar int vertex_indices\nend_header\n";
  std::string body = out.str();
  static_assert(std::endian::native == std::endian::little,
                "WritePly assumes a little-endian host");
  for (size_t v = 0; v < mesh.vertices_in_world.size(); ++v) {
    body.append(reinterpret_cast<const char*>(mesh.vertices_in_world[v].data()), 12);
    if (has_color) body.append(reinterpret_cast<const char*>(mesh.colors[v].data()), 3);
  }
  for (const Eigen::Vector3i& face : mesh.faces) {
    body.push_back(3);
    body.append(reinterpret_cast<const char*>(face.data()), 12);
  }
  WriteFileAtomically(path, body);
}

}  // namespace xvc
