#pragma once
// A reader of the files Python's torch.save (PyTorch >= 1.6) and LibTorch's torch::pickle_save
// write, for weights users download: a zip archive holding <prefix>/data.pkl (a pickle) and one
// <prefix>/data/<key> entry per tensor storage (PyTorch's serialization notes, "torch.save zip
// format"). The pickle is interpreted, never executed: globals are only names, objects of unknown
// classes (argparse.Namespace, optimiser state, numpy scalars) become inert records, and only the
// globals that rebuild tensors (torch._utils._rebuild_tensor_v2, _rebuild_parameter,
// collections.OrderedDict, torch.<Type>Storage) have meaning. Every tensor's storage, offset, sizes
// and strides are checked against its zip entry before anything reads it, so a hostile or damaged
// file is a named error, not an out-of-bounds read.

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace xvc::croco {

enum class StoredType {
  kFloat32,
  kFloat64,
  kFloat16,
  kBFloat16,
  kInt64,
  kInt32,
  kInt16,
  kInt8,
  kUInt8,
  kBool
};
// "float32", ... and the bytes per element.
const char* StoredTypeName(StoredType type);
int StoredTypeSize(StoredType type);

// A dense tensor as the file describes it; `data` points into the file's bytes (kept alive by
// `file`) at the storage's first element, which holds `storage_numel` elements, and the tensor
// fits inside it (checked).
struct StoredTensor {
  StoredType type = StoredType::kFloat32;
  std::vector<int64_t> sizes, strides;
  int64_t storage_offset = 0, storage_numel = 0;
  const char* data = nullptr;
  std::shared_ptr<const std::string> file;
  int64_t numel() const;
};

// A value of the pickle.
struct PickleValue;
using PickleRef = std::shared_ptr<PickleValue>;
struct PickleValue {
  enum class Kind {
    kNone,
    kBool,
    kInt,
    kFloat,
    kString,
    kBytes,
    kList,
    kTuple,
    kDict,
    kGlobal,
    kObject,
    kStorage,
    kTensor
  };
  Kind kind = Kind::kNone;
  bool boolean = false;
  int64_t integer = 0;
  double real = 0;
  std::string text;              // string, bytes, "module.name" of a global or of an object's class
  std::vector<PickleRef> items;  // list, tuple, object's arguments
  std::vector<std::pair<PickleRef, PickleRef>> entries;  // dict, in order
  PickleRef state;                                       // an object's BUILD state
  StoredTensor tensor;                                   // kTensor; kStorage: type, numel, data
  // "a dict of 7 entries", "an argparse.Namespace object", ...: for messages.
  std::string Describe() const;
};

// Reads the whole file. Throws std::runtime_error naming the path and the problem: not a zip
// archive (with a hint for the legacy pre-1.6 format), a compressed or missing entry, a pickle
// opcode outside the protocol subset torch.save uses, a storage smaller than a tensor needs, a
// negative size or stride, a big-endian file.
PickleRef ReadTorchFile(const std::string& path);

// The name -> tensor map of a state dict: the root itself when it is one (a dict or an OrderedDict
// as state_dict() returns), else the value of 'model', 'state_dict' or 'model_state_dict' of a
// checkpoint (naver/croco's {'model', 'optimizer', 'args', 'epoch', ...}). A "module." prefix on
// every key (a model saved inside DistributedDataParallel) is dropped. `used` says which (for the
// log). Throws std::runtime_error describing the top level when no state dict is there.
std::map<std::string, StoredTensor> StateDictTensors(const PickleRef& root, const std::string& path,
                                                     std::string* used = nullptr);

}  // namespace xvc::croco
