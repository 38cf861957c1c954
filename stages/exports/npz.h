#pragma once
// numpy's .npz (a ZIP archive of .npy arrays, format version 1.0), written without Python, for
// exports that numpy-based loaders read with np.load. Entries are stored uncompressed (as
// np.savez does); archives and members stay below 4 GiB (no ZIP64), which is checked.

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace xvc {

// One field of a structured array: its name and numpy type string ("<i8", "<f8", "|b1").
struct NpyField {
  std::string name;
  std::string type;
};

class NpzWriter {
 public:
  // Arrays of little-endian numbers, C order: `type` is numpy's ("<i8", "<f8", "<f4", "|b1"),
  // `shape` its dimensions ({} for a scalar); the size of `data` must match.
  void AddInt64(const std::string& name, const std::vector<int64_t>& values,
                const std::vector<int64_t>& shape);
  void AddFloat64(const std::string& name, const std::vector<double>& values,
                  const std::vector<int64_t>& shape);
  // Strings (UTF-8 in, numpy's fixed-width UTF-32 "<U<n>" out, n the longest); a scalar when
  // `scalar` (then exactly one value).
  void AddStrings(const std::string& name, const std::vector<std::string>& values,
                  bool scalar = false);
  // A structured array of `rows` records packed field after field (numpy's layout without
  // alignment padding); `records` holds rows * (sum of the field sizes) bytes.
  void AddRecords(const std::string& name, const std::vector<NpyField>& fields, int64_t rows,
                  std::vector<uint8_t> records);
  // The raw form: one .npy member from its header dictionary's descr, shape and data bytes.
  void AddArray(const std::string& name, const std::string& descr,
                const std::vector<int64_t>& shape, std::vector<uint8_t> data);

  // Writes the archive to `path` atomically (a temporary beside it, then renamed).
  void Write(const std::string& path) const;

 private:
  std::vector<std::pair<std::string, std::vector<uint8_t>>> members_;  // name.npy, bytes
};

}  // namespace xvc
