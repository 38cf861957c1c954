#include "stages/exports/npz.h"

#include <zlib.h>

#include <bit>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numeric>
#include <stdexcept>

#include "geometry/error.h"

namespace xvc {
namespace {

int64_t Product(const std::vector<int64_t>& shape) {
  return std::accumulate(shape.begin(), shape.end(), int64_t{1}, std::multiplies<>());
}

std::string ShapeText(const std::vector<int64_t>& shape) {
  std::string text = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    text += std::to_string(shape[i]);
    if (i + 1 < shape.size() || shape.size() == 1) text += ",";
    if (i + 1 < shape.size()) text += " ";
  }
  return text + ")";
}

// UTF-8 to code points; a malformed byte becomes U+FFFD.
std::u32string DecodeUtf8(const std::string& text) {
  std::u32string out;
  for (size_t i = 0; i < text.size();) {
    const auto byte = static_cast<unsigned char>(text[i]);
    int length = byte < 0x80           ? 1
                 : (byte >> 5) == 0x6  ? 2
                 : (byte >> 4) == 0xe  ? 3
                 : (byte >> 3) == 0x1e ? 4
                                       : 0;
    if (length == 0 || i + length > text.size()) {
      out.push_back(0xfffd);
      ++i;
      continue;
    }
    char32_t code = length == 1 ? byte : byte & (0x7f >> length);
    bool ok = true;
    for (int k = 1; k < length; ++k) {
      const auto next = static_cast<unsigned char>(text[i + k]);
      if ((next >> 6) != 0x2) ok = false;
      code = (code << 6) | (next & 0x3f);
    }
    // Well-formed only: no overlong form, no surrogate, nothing past U+10FFFF (numpy refuses
    // those code points).
    static constexpr char32_t kLeast[] = {0, 0, 0x80, 0x800, 0x10000};
    if (code < kLeast[length] || (code >= 0xd800 && code <= 0xdfff) || code > 0x10ffff) ok = false;
    out.push_back(ok ? code : 0xfffd);
    i += ok ? length : 1;
  }
  return out;
}

void Put16(std::vector<uint8_t>* out, uint32_t v) {
  out->push_back(v & 0xff);
  out->push_back((v >> 8) & 0xff);
}
void Put32(std::vector<uint8_t>* out, uint32_t v) {
  Put16(out, v & 0xffff);
  Put16(out, v >> 16);
}

template <typename T>
std::vector<uint8_t> Bytes(const std::vector<T>& values) {
  static_assert(std::endian::native == std::endian::little, "npz writer assumes little endian");
  std::vector<uint8_t> bytes(values.size() * sizeof(T));
  if (!values.empty()) std::memcpy(bytes.data(), values.data(), bytes.size());
  return bytes;
}

}  // namespace

void NpzWriter::AddArray(const std::string& name, const std::string& descr,
                         const std::vector<int64_t>& shape, std::vector<uint8_t> data) {
  // Version 1.0: magic, 1 0, header length (uint16), header padded with spaces to a multiple of
  // 64 bytes (numpy's alignment) and ended by a newline.
  std::string header =
      "{'descr': " + descr + ", 'fortran_order': False, 'shape': " + ShapeText(shape) + ", }";
  const size_t unpadded = 10 + header.size() + 1;
  header.append((64 - unpadded % 64) % 64, ' ');
  header.push_back('\n');
  XVC_CHECK(header.size() < 65536, "npz member " + name + ": header too long");
  std::vector<uint8_t> npy = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0};
  Put16(&npy, static_cast<uint32_t>(header.size()));
  npy.insert(npy.end(), header.begin(), header.end());
  npy.insert(npy.end(), data.begin(), data.end());
  members_.emplace_back(name + ".npy", std::move(npy));
}

void NpzWriter::AddInt64(const std::string& name, const std::vector<int64_t>& values,
                         const std::vector<int64_t>& shape) {
  XVC_CHECK(Product(shape) == static_cast<int64_t>(values.size()),
            "npz member " + name + ": shape and value count disagree");
  AddArray(name, "'<i8'", shape, Bytes(values));
}

void NpzWriter::AddFloat64(const std::string& name, const std::vector<double>& values,
                           const std::vector<int64_t>& shape) {
  XVC_CHECK(Product(shape) == static_cast<int64_t>(values.size()),
            "npz member " + name + ": shape and value count disagree");
  AddArray(name, "'<f8'", shape, Bytes(values));
}

void NpzWriter::AddStrings(const std::string& name, const std::vector<std::string>& values,
                           bool scalar) {
  XVC_CHECK(!scalar || values.size() == 1, "npz member " + name + ": a scalar holds one string");
  std::vector<std::u32string> decoded;
  size_t width = 1;
  for (const std::string& v : values) {
    decoded.push_back(DecodeUtf8(v));
    width = std::max(width, decoded.back().size());
  }
  std::vector<char32_t> cells(decoded.size() * width, U'\0');
  for (size_t i = 0; i < decoded.size(); ++i)
    std::copy(decoded[i].begin(), decoded[i].end(), cells.begin() + i * width);
  const std::vector<int64_t> shape =
      scalar ? std::vector<int64_t>{} : std::vector<int64_t>{static_cast<int64_t>(values.size())};
  AddArray(name, "'<U" + std::to_string(width) + "'", shape, Bytes(cells));
}

void NpzWriter::AddRecords(const std::string& name, const std::vector<NpyField>& fields,
                           int64_t rows, std::vector<uint8_t> records) {
  std::string descr = "[";
  int64_t row_bytes = 0;
  for (size_t i = 0; i < fields.size(); ++i) {
    const std::string& type = fields[i].type;
    XVC_CHECK(type.size() >= 3, "npz member " + name + ": bad field type " + type);
    row_bytes += std::stoi(type.substr(2));
    descr += "('" + fields[i].name + "', '" + type + "')";
    if (i + 1 < fields.size()) descr += ", ";
  }
  descr += "]";
  XVC_CHECK(row_bytes * rows == static_cast<int64_t>(records.size()),
            "npz member " + name + ": record bytes and row count disagree");
  AddArray(name, descr, {rows}, std::move(records));
}

void NpzWriter::Write(const std::string& path) const {
  // ZIP: a local header + data per member, then the central directory and its end record. Stored
  // (method 0), CRC-32 from zlib, a fixed DOS time (1980-01-01) so equal content gives equal bytes.
  std::vector<uint8_t> archive, directory;
  for (const auto& [name, data] : members_) {
    XVC_CHECK(data.size() < std::numeric_limits<uint32_t>::max() &&
                  archive.size() + data.size() < std::numeric_limits<uint32_t>::max(),
              path + ": npz over 4 GiB (ZIP64) is not supported; export fewer scenes per file");
    const uint32_t crc = crc32(crc32(0L, Z_NULL, 0), data.data(), static_cast<uInt>(data.size()));
    const auto offset = static_cast<uint32_t>(archive.size());
    const auto size = static_cast<uint32_t>(data.size());
    auto common = [&](std::vector<uint8_t>* out) {
      Put16(out, 20);    // version needed
      Put16(out, 0);     // flags
      Put16(out, 0);     // stored
      Put16(out, 0);     // time
      Put16(out, 0x21);  // date 1980-01-01
      Put32(out, crc);
      Put32(out, size);  // compressed
      Put32(out, size);  // uncompressed
      Put16(out, static_cast<uint32_t>(name.size()));
      Put16(out, 0);  // extra length
    };
    Put32(&archive, 0x04034b50);
    common(&archive);
    archive.insert(archive.end(), name.begin(), name.end());
    archive.insert(archive.end(), data.begin(), data.end());
    Put32(&directory, 0x02014b50);
    Put16(&directory, 20);  // version made by
    common(&directory);
    Put16(&directory, 0);  // comment length
    Put16(&directory, 0);  // disk
    Put16(&directory, 0);  // internal attributes
    Put32(&directory, 0);  // external attributes
    Put32(&directory, offset);
    directory.insert(directory.end(), name.begin(), name.end());
  }
  const auto directory_offset = static_cast<uint32_t>(archive.size());
  archive.insert(archive.end(), directory.begin(), directory.end());
  Put32(&archive, 0x06054b50);
  Put16(&archive, 0);
  Put16(&archive, 0);
  Put16(&archive, static_cast<uint32_t>(members_.size()));
  Put16(&archive, static_cast<uint32_t>(members_.size()));
  Put32(&archive, static_cast<uint32_t>(directory.size()));
  Put32(&archive, directory_offset);
  Put16(&archive, 0);

  const std::filesystem::path target(path);
  if (target.has_parent_path()) std::filesystem::create_directories(target.parent_path());
  const std::string temporary = path + ".partial";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) throw DataError(temporary, "", "cannot create the file");
    out.write(reinterpret_cast<const char*>(archive.data()),
              static_cast<std::streamsize>(archive.size()));
    out.flush();
    if (!out) throw DataError(temporary, "", "write failed (disk full?)");
  }
  std::filesystem::rename(temporary, path);
}

}  // namespace xvc
