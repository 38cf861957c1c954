#include "training/torch_file.h"

#include <cstring>
#include <functional>
#include <limits>
#include <stdexcept>

#include "geometry/file_util.h"

namespace xvc::croco {
namespace {

[[noreturn]] void Fail(const std::string& path, const std::string& problem) {
  throw std::runtime_error(path + ": " + problem);
}

uint64_t LittleEndian(const std::string& bytes, size_t at, int width) {
  uint64_t value = 0;
  for (int k = width - 1; k >= 0; --k)
    value = (value << 8) | static_cast<unsigned char>(bytes[at + k]);
  return value;
}

// ---- zip: the central directory (with Zip64 records), stored entries only ----

struct ZipEntry {
  uint64_t data_offset = 0, size = 0;
};

std::map<std::string, ZipEntry> ReadZipDirectory(const std::string& path,
                                                 const std::string& bytes) {
  const size_t n = bytes.size();
  auto need = [&](uint64_t at, uint64_t count, const char* what) {
    if (at > n || count > n - at) Fail(path, std::string("truncated zip archive (") + what + ")");
  };
  // End of central directory: the last "PK\5\6" within the final 64 KiB + 22 bytes.
  if (n < 22) Fail(path, "not a torch.save file (too short for a zip archive)");
  size_t eocd = std::string::npos;
  const size_t lowest = n > 65557 ? n - 65557 : 0;
  for (size_t at = n - 22 + 1; at-- > lowest;) {
    if (LittleEndian(bytes, at, 4) == 0x06054b50) {
      eocd = at;
      break;
    }
  }
  if (eocd == std::string::npos) {
    // PyTorch before 1.6 wrote a bare pickle starting with a magic number.
    if (n >= 2 && static_cast<unsigned char>(bytes[0]) == 0x80)
      Fail(path,
           "a legacy torch.save file (PyTorch < 1.6, not a zip archive); re-save it with a recent "
           "PyTorch: python3 -c \"import torch, sys; torch.save(torch.load(sys.argv[1], "
           "map_location='cpu'), sys.argv[2])\" IN OUT");
    Fail(path, "not a torch.save file (no zip end-of-directory record)");
  }
  uint64_t entries = LittleEndian(bytes, eocd + 10, 2);
  uint64_t directory_size = LittleEndian(bytes, eocd + 12, 4);
  uint64_t directory_offset = LittleEndian(bytes, eocd + 16, 4);
  if (entries == 0xFFFF || directory_size == 0xFFFFFFFF || directory_offset == 0xFFFFFFFF) {
    // Zip64 end-of-directory locator right before, pointing at the Zip64 record.
    if (eocd < 20 || LittleEndian(bytes, eocd - 20, 4) != 0x07064b50)
      Fail(path, "zip archive without its Zip64 end-of-directory locator");
    const uint64_t record = LittleEndian(bytes, eocd - 20 + 8, 8);
    need(record, 56, "Zip64 end of directory");
    if (LittleEndian(bytes, record, 4) != 0x06064b50)
      Fail(path, "damaged Zip64 end-of-directory record");
    entries = LittleEndian(bytes, record + 32, 8);
    directory_size = LittleEndian(bytes, record + 40, 8);
    directory_offset = LittleEndian(bytes, record + 48, 8);
  }
  need(directory_offset, directory_size, "central directory");
  std::map<std::string, ZipEntry> result;
  uint64_t at = directory_offset;
  for (uint64_t e = 0; e < entries; ++e) {
    need(at, 46, "central directory entry");
    if (LittleEndian(bytes, at, 4) != 0x02014b50) Fail(path, "damaged zip central directory");
    const uint64_t method = LittleEndian(bytes, at + 10, 2);
    uint64_t compressed = LittleEndian(bytes, at + 20, 4);
    uint64_t size = LittleEndian(bytes, at + 24, 4);
    const uint64_t name_length = LittleEndian(bytes, at + 28, 2);
    const uint64_t extra_length = LittleEndian(bytes, at + 30, 2);
    const uint64_t comment_length = LittleEndian(bytes, at + 32, 2);
    uint64_t local = LittleEndian(bytes, at + 42, 4);
    need(at + 46, name_length + extra_length + comment_length, "central directory entry");
    const std::string name = bytes.substr(at + 46, name_length);
    // Zip64 extra field: the 64-bit values of the fields set to 0xFFFFFFFF, in this order.
    for (uint64_t x = at + 46 + name_length; x + 4 <= at + 46 + name_length + extra_length;) {
      const uint64_t id = LittleEndian(bytes, x, 2), length = LittleEndian(bytes, x + 2, 2);
      if (id == 0x0001) {
        uint64_t field = x + 4;
        for (uint64_t* value : {&size, &compressed, &local}) {
          if (*value != 0xFFFFFFFF) continue;
          if (field + 8 > x + 4 + length) Fail(path, "damaged Zip64 extra field of " + name);
          *value = LittleEndian(bytes, field, 8);
          field += 8;
        }
      }
      x += 4 + length;
    }
    if (method != 0)
      Fail(path, "zip entry " + name +
                     " is compressed; torch.save stores entries uncompressed (re-save the file "
                     "with torch.save)");
    if (compressed != size) Fail(path, "zip entry " + name + " has inconsistent sizes");
    need(local, 30, "local header");
    if (LittleEndian(bytes, local, 4) != 0x04034b50)
      Fail(path, "damaged zip local header of " + name);
    const uint64_t data =
        local + 30 + LittleEndian(bytes, local + 26, 2) + LittleEndian(bytes, local + 28, 2);
    need(data, size, ("the data of " + name).c_str());
    result[name] = {data, size};
    at += 46 + name_length + extra_length + comment_length;
  }
  return result;
}

// ---- storages ----

bool StorageType(const std::string& global, StoredType* type) {
  static const std::map<std::string, StoredType> kTypes = {
      {"torch.FloatStorage", StoredType::kFloat32},
      {"torch.DoubleStorage", StoredType::kFloat64},
      {"torch.HalfStorage", StoredType::kFloat16},
      {"torch.BFloat16Storage", StoredType::kBFloat16},
      {"torch.LongStorage", StoredType::kInt64},
      {"torch.IntStorage", StoredType::kInt32},
      {"torch.ShortStorage", StoredType::kInt16},
      {"torch.CharStorage", StoredType::kInt8},
      {"torch.ByteStorage", StoredType::kUInt8},
      {"torch.BoolStorage", StoredType::kBool}};
  const auto it = kTypes.find(global);
  if (it == kTypes.end()) return false;
  *type = it->second;
  return true;
}

// ---- the pickle machine ----

class Unpickler {
 public:
  Unpickler(std::string path, std::shared_ptr<const std::string> file, size_t begin, size_t end,
            std::string prefix, const std::map<std::string, ZipEntry>* zip)
      : path_(std::move(path)),
        file_(std::move(file)),
        at_(begin),
        end_(end),
        prefix_(std::move(prefix)),
        zip_(zip) {}

  PickleRef Run() {
    while (true) {
      const size_t opcode_at = at_;
      const unsigned char op = Byte();
      switch (op) {
        case 0x80:
          Byte();
          break;  // PROTO
        case 0x95:
          Skip(8);
          break;  // FRAME
        case '(':
          marks_.push_back(stack_.size());
          break;
        case '.':  // STOP
          if (stack_.size() != 1) Bad(opcode_at, "stack does not end with one value");
          return stack_.back();
        case 'N':
          Push(Make(PickleValue::Kind::kNone));
          break;
        case 0x88:
        case 0x89: {
          PickleRef v = Make(PickleValue::Kind::kBool);
          v->boolean = op == 0x88;
          Push(v);
          break;
        }
        case 'J':
          PushInt(static_cast<int32_t>(LittleEndian(*file_, Take(4), 4)));
          break;
        case 'K':
          PushInt(Byte());
          break;
        case 'M':
          PushInt(static_cast<int64_t>(LittleEndian(*file_, Take(2), 2)));
          break;
        case 0x8a:
        case 0x8b: {  // LONG1, LONG4: little-endian two's complement
          const uint64_t length = op == 0x8a ? Byte() : LittleEndian(*file_, Take(4), 4);
          if (length > 8) Bad(opcode_at, "integer wider than 64 bits");
          const size_t from = Take(length);
          uint64_t value = length ? LittleEndian(*file_, from, static_cast<int>(length)) : 0;
          if (length > 0 && length < 8 &&
              (static_cast<unsigned char>((*file_)[from + length - 1]) & 0x80))
            value |= ~uint64_t{0} << (8 * length);
          PushInt(static_cast<int64_t>(value));
          break;
        }
        case 'G': {  // BINFLOAT, big-endian
          const size_t from = Take(8);
          uint64_t bits = 0;
          for (int k = 0; k < 8; ++k)
            bits = (bits << 8) | static_cast<unsigned char>((*file_)[from + k]);
          double value;
          std::memcpy(&value, &bits, 8);
          PickleRef v = Make(PickleValue::Kind::kFloat);
          v->real = value;
          Push(v);
          break;
        }
        case 'X':
          PushText(PickleValue::Kind::kString, LittleEndian(*file_, Take(4), 4));
          break;
        case 0x8c:
          PushText(PickleValue::Kind::kString, Byte());
          break;
        case 0x8d:
          PushText(PickleValue::Kind::kString, LittleEndian(*file_, Take(8), 8));
          break;
        case 'T':
          PushText(PickleValue::Kind::kString, LittleEndian(*file_, Take(4), 4));
          break;
        case 'U':
          PushText(PickleValue::Kind::kString, Byte());
          break;
        case 'B':
          PushText(PickleValue::Kind::kBytes, LittleEndian(*file_, Take(4), 4));
          break;
        case 'C':
          PushText(PickleValue::Kind::kBytes, Byte());
          break;
        case 0x8e:
          PushText(PickleValue::Kind::kBytes, LittleEndian(*file_, Take(8), 8));
          break;
        case '}':
          Push(Make(PickleValue::Kind::kDict));
          break;
        case ']':
        case 0x8f:
          Push(Make(PickleValue::Kind::kList));
          break;
        case ')':
          Push(Make(PickleValue::Kind::kTuple));
          break;
        case 't':
        case 'l':
        case 0x91: {  // TUPLE, LIST, FROZENSET from the mark
          PickleRef v = Make(op == 't' ? PickleValue::Kind::kTuple : PickleValue::Kind::kList);
          v->items = PopToMark(opcode_at);
          Push(v);
          break;
        }
        case 'd': {
          PickleRef v = Make(PickleValue::Kind::kDict);
          AddEntries(v, PopToMark(opcode_at), opcode_at);
          Push(v);
          break;
        }
        case 0x85:
        case 0x86:
        case 0x87: {
          const size_t count = op - 0x84;
          PickleRef v = Make(PickleValue::Kind::kTuple);
          if (stack_.size() < count + Floor()) Bad(opcode_at, "stack underflow");
          v->items.assign(stack_.end() - count, stack_.end());
          stack_.resize(stack_.size() - count);
          Push(v);
          break;
        }
        case 'a': {
          PickleRef item = Pop(opcode_at);
          Container(opcode_at, PickleValue::Kind::kList)->items.push_back(item);
          break;
        }
        case 'e':
        case 0x90: {  // APPENDS, ADDITEMS
          std::vector<PickleRef> items = PopToMark(opcode_at);
          PickleRef list = Container(opcode_at, PickleValue::Kind::kList);
          list->items.insert(list->items.end(), items.begin(), items.end());
          break;
        }
        case 's': {
          PickleRef value = Pop(opcode_at), key = Pop(opcode_at);
          AddEntries(Container(opcode_at, PickleValue::Kind::kDict), {key, value}, opcode_at);
          break;
        }
        case 'u': {
          std::vector<PickleRef> items = PopToMark(opcode_at);
          AddEntries(Container(opcode_at, PickleValue::Kind::kDict), items, opcode_at);
          break;
        }
        case 'q':
          Memo(Byte(), opcode_at);
          break;
        case 'r':
          Memo(LittleEndian(*file_, Take(4), 4), opcode_at);
          break;
        case 0x94:
          Memo(memo_.size(), opcode_at);
          break;
        case 'h':
          Push(Recall(Byte(), opcode_at));
          break;
        case 'j':
          Push(Recall(LittleEndian(*file_, Take(4), 4), opcode_at));
          break;
        case 'c': {  // GLOBAL "module\nname\n"
          const std::string module = Line(), name = Line();
          PickleRef v = Make(PickleValue::Kind::kGlobal);
          v->text = module + "." + name;
          Push(v);
          break;
        }
        case 0x93: {  // STACK_GLOBAL
          PickleRef name = Pop(opcode_at), module = Pop(opcode_at);
          if (name->kind != PickleValue::Kind::kString ||
              module->kind != PickleValue::Kind::kString)
            Bad(opcode_at, "STACK_GLOBAL needs two strings");
          PickleRef v = Make(PickleValue::Kind::kGlobal);
          v->text = module->text + "." + name->text;
          Push(v);
          break;
        }
        case 'R': {  // REDUCE
          PickleRef args = Pop(opcode_at), callable = Pop(opcode_at);
          Push(Reduce(callable, args, opcode_at));
          break;
        }
        case 0x81: {  // NEWOBJ
          PickleRef args = Pop(opcode_at), cls = Pop(opcode_at);
          Push(Object(cls, args));
          break;
        }
        case 0x92: {  // NEWOBJ_EX
          Pop(opcode_at);
          PickleRef args = Pop(opcode_at), cls = Pop(opcode_at);
          Push(Object(cls, args));
          break;
        }
        case 'b': {  // BUILD
          PickleRef state = Pop(opcode_at);
          PickleRef target = Pop(opcode_at);
          // An OrderedDict's attributes (state_dict()'s _metadata) are not items; other objects
          // keep their state for messages.
          if (target->kind == PickleValue::Kind::kObject) target->state = state;
          Push(target);
          break;
        }
        case 'Q': {  // BINPERSID
          PickleRef id = Pop(opcode_at);
          Push(Storage(id, opcode_at));
          break;
        }
        default: {
          char hex[8];
          std::snprintf(hex, sizeof(hex), "0x%02x", op);
          Bad(opcode_at, std::string("pickle opcode ") + hex +
                             " is outside what torch.save writes (protocol 2 to 5 binary opcodes)");
        }
      }
    }
  }

 private:
  [[noreturn]] void Bad(size_t at, const std::string& problem) const {
    Fail(path_, "data.pkl byte " + std::to_string(at - begin_offset()) + ": " + problem);
  }
  size_t begin_offset() const { return begin_; }
  unsigned char Byte() {
    if (at_ >= end_) Bad(at_, "the pickle ends early (truncated file?)");
    return static_cast<unsigned char>((*file_)[at_++]);
  }
  size_t Take(uint64_t count) {
    if (count > end_ - at_) Bad(at_, "the pickle ends early (truncated file?)");
    const size_t from = at_;
    at_ += count;
    return from;
  }
  void Skip(uint64_t count) { Take(count); }
  std::string Line() {
    const size_t from = at_;
    while (at_ < end_ && (*file_)[at_] != '\n') ++at_;
    if (at_ >= end_) Bad(from, "unterminated GLOBAL name");
    const std::string line = file_->substr(from, at_ - from);
    ++at_;
    return line;
  }
  static PickleRef Make(PickleValue::Kind kind) {
    auto v = std::make_shared<PickleValue>();
    v->kind = kind;
    return v;
  }
  void Push(PickleRef v) { stack_.push_back(std::move(v)); }
  void PushInt(int64_t value) {
    PickleRef v = Make(PickleValue::Kind::kInt);
    v->integer = value;
    Push(v);
  }
  void PushText(PickleValue::Kind kind, uint64_t length) {
    const size_t from = Take(length);
    PickleRef v = Make(kind);
    v->text = file_->substr(from, length);
    Push(v);
  }
  size_t Floor() const { return marks_.empty() ? 0 : marks_.back(); }
  PickleRef Pop(size_t at) {
    if (stack_.size() <= Floor()) Bad(at, "stack underflow");
    PickleRef v = stack_.back();
    stack_.pop_back();
    return v;
  }
  std::vector<PickleRef> PopToMark(size_t at) {
    if (marks_.empty()) Bad(at, "no MARK to pop to");
    const size_t mark = marks_.back();
    marks_.pop_back();
    std::vector<PickleRef> items(stack_.begin() + mark, stack_.end());
    stack_.resize(mark);
    return items;
  }
  PickleRef Container(size_t at, PickleValue::Kind kind) {
    if (stack_.size() <= Floor()) Bad(at, "stack underflow");
    PickleRef target = stack_.back();
    // OrderedDict() and other reduced containers are dicts/lists here; objects accept items too
    // (kept out of the way).
    if (target->kind != kind && target->kind != PickleValue::Kind::kObject)
      Bad(at, "items added to " + target->Describe());
    return target;
  }
  void AddEntries(const PickleRef& dict, const std::vector<PickleRef>& items, size_t at) {
    if (items.size() % 2) Bad(at, "odd number of dict items");
    for (size_t k = 0; k < items.size(); k += 2) dict->entries.emplace_back(items[k], items[k + 1]);
  }
  void Memo(uint64_t index, size_t at) {
    if (stack_.empty()) Bad(at, "memo of an empty stack");
    if (index > (1u << 28)) Bad(at, "memo index too large");
    if (memo_.size() <= index) memo_.resize(index + 1);
    memo_[index] = stack_.back();
  }
  PickleRef Recall(uint64_t index, size_t at) {
    if (index >= memo_.size() || !memo_[index]) Bad(at, "memo " + std::to_string(index) + " unset");
    return memo_[index];
  }
  static PickleRef Object(const PickleRef& cls, const PickleRef& args) {
    PickleRef v = Make(PickleValue::Kind::kObject);
    v->text = cls->kind == PickleValue::Kind::kGlobal ? cls->text : cls->Describe();
    if (args->kind == PickleValue::Kind::kTuple) v->items = args->items;
    return v;
  }
  static int64_t Int(const PickleRef& v, const char* what,
                     const std::function<void(std::string)>& bad) {
    if (v->kind != PickleValue::Kind::kInt && v->kind != PickleValue::Kind::kBool)
      bad(std::string(what) + " is " + v->Describe() + ", not an integer");
    return v->kind == PickleValue::Kind::kBool ? v->boolean : v->integer;
  }

  // ('storage', torch.<Type>Storage, key, location, numel): the zip entry <prefix>data/<key>.
  PickleRef Storage(const PickleRef& id, size_t at) {
    if (id->kind != PickleValue::Kind::kTuple || id->items.size() < 5 ||
        id->items[0]->kind != PickleValue::Kind::kString || id->items[0]->text != "storage")
      Bad(at, "persistent id is not a ('storage', type, key, location, numel) tuple");
    PickleRef v = Make(PickleValue::Kind::kStorage);
    if (id->items[1]->kind != PickleValue::Kind::kGlobal ||
        !StorageType(id->items[1]->text, &v->tensor.type))
      Bad(at, "unknown storage type " + id->items[1]->Describe());
    if (id->items[2]->kind != PickleValue::Kind::kString) Bad(at, "storage key is not a string");
    const std::string key = id->items[2]->text;
    const int64_t numel =
        Int(id->items[4], "storage size", [&](const std::string& p) { Bad(at, p); });
    if (numel < 0) Bad(at, "storage " + key + " has a negative size");
    const auto entry = zip_->find(prefix_ + "data/" + key);
    if (entry == zip_->end()) Bad(at, "storage " + key + " is not in the archive");
    const uint64_t element = StoredTypeSize(v->tensor.type);
    if (static_cast<uint64_t>(numel) > entry->second.size / element)
      Fail(path_, "storage " + key + " declares " + std::to_string(numel) + " " +
                      StoredTypeName(v->tensor.type) + " elements but its zip entry holds " +
                      std::to_string(entry->second.size) + " bytes (a damaged or cut file)");
    v->tensor.storage_numel = numel;
    v->tensor.data = file_->data() + entry->second.data_offset;
    v->tensor.file = file_;
    v->text = key;
    return v;
  }

  PickleRef Tensor(const PickleRef& storage, const PickleRef& offset, const PickleRef& sizes,
                   const PickleRef& strides, size_t at) {
    auto bad = [&](const std::string& p) { Bad(at, p); };
    if (storage->kind != PickleValue::Kind::kStorage) bad("tensor without a storage");
    PickleRef v = Make(PickleValue::Kind::kTensor);
    v->tensor = storage->tensor;
    v->tensor.storage_offset = Int(offset, "storage offset", bad);
    for (const auto& [list, out] :
         {std::make_pair(sizes, &v->tensor.sizes), std::make_pair(strides, &v->tensor.strides)}) {
      if (list->kind != PickleValue::Kind::kTuple && list->kind != PickleValue::Kind::kList)
        bad("tensor sizes and strides must be tuples");
      for (const PickleRef& item : list->items) out->push_back(Int(item, "a size or stride", bad));
    }
    const StoredTensor& t = v->tensor;
    const std::string name = "the tensor on storage " + storage->text;
    if (t.sizes.size() != t.strides.size())
      Fail(path_, name + ": sizes and strides differ in rank");
    if (t.storage_offset < 0) Fail(path_, name + ": negative storage offset");
    __int128 last = t.storage_offset, count = 1;
    for (size_t d = 0; d < t.sizes.size(); ++d) {
      if (t.sizes[d] < 0 || t.strides[d] < 0) Fail(path_, name + ": negative size or stride");
      count *= t.sizes[d];
      if (count > std::numeric_limits<int64_t>::max()) Fail(path_, name + ": too many elements");
      if (t.sizes[d] > 0) last += static_cast<__int128>(t.sizes[d] - 1) * t.strides[d];
    }
    if (count > 0 && last >= t.storage_numel)
      Fail(path_, name + " reaches element " +
                      (last > std::numeric_limits<int64_t>::max()
                           ? std::string("beyond 2^63")
                           : std::to_string(static_cast<int64_t>(last))) +
                      " (storage offset " + std::to_string(t.storage_offset) +
                      ") of a storage of " + std::to_string(t.storage_numel) +
                      " elements: a damaged or hostile file");
    return v;
  }

  PickleRef Reduce(const PickleRef& callable, const PickleRef& args, size_t at) {
    const std::string name =
        callable->kind == PickleValue::Kind::kGlobal ? callable->text : std::string();
    const std::vector<PickleRef> empty;
    const std::vector<PickleRef>& a = args->kind == PickleValue::Kind::kTuple ? args->items : empty;
    if (name == "collections.OrderedDict") return Make(PickleValue::Kind::kDict);
    if (name == "torch._utils._rebuild_tensor_v2" || name == "torch._utils._rebuild_tensor") {
      if (a.size() < 4) Bad(at, name + " needs (storage, offset, size, stride, ...)");
      return Tensor(a[0], a[1], a[2], a[3], at);
    }
    if (name == "torch._utils._rebuild_parameter" ||
        name == "torch._utils._rebuild_parameter_with_state") {
      if (a.empty() || a[0]->kind != PickleValue::Kind::kTensor)
        Bad(at, name + " without a tensor");
      return a[0];
    }
    if (name == "torch._tensor._rebuild_from_type_v2") {
      // (function, type, function's arguments, state): the function rebuilt the tensor already
      // when it was a tensor rebuild; apply it otherwise.
      if (a.size() < 3) Bad(at, name + " needs (function, type, args, state)");
      return Reduce(a[0], a[2], at);
    }
    if (name == "torch.jit._pickle.restore_type_tag") {
      if (a.empty()) Bad(at, name + " without a value");
      return a[0];
    }
    if (name.rfind("torch.jit._pickle.build_", 0) == 0) {
      if (a.empty()) Bad(at, name + " without a value");
      return a[0];
    }
    return Object(callable, args);
  }

  std::string path_;
  std::shared_ptr<const std::string> file_;
  size_t at_, end_;
  size_t begin_ = at_;
  std::string prefix_;
  const std::map<std::string, ZipEntry>* zip_;
  std::vector<PickleRef> stack_, memo_;
  std::vector<size_t> marks_;
};

}  // namespace

const char* StoredTypeName(StoredType type) {
  switch (type) {
    case StoredType::kFloat32:
      return "float32";
    case StoredType::kFloat64:
      return "float64";
    case StoredType::kFloat16:
      return "float16";
    case StoredType::kBFloat16:
      return "bfloat16";
    case StoredType::kInt64:
      return "int64";
    case StoredType::kInt32:
      return "int32";
    case StoredType::kInt16:
      return "int16";
    case StoredType::kInt8:
      return "int8";
    case StoredType::kUInt8:
      return "uint8";
    case StoredType::kBool:
      return "bool";
  }
  return "?";
}

int StoredTypeSize(StoredType type) {
  switch (type) {
    case StoredType::kFloat64:
    case StoredType::kInt64:
      return 8;
    case StoredType::kFloat32:
    case StoredType::kInt32:
      return 4;
    case StoredType::kFloat16:
    case StoredType::kBFloat16:
    case StoredType::kInt16:
      return 2;
    default:
      return 1;
  }
}

int64_t StoredTensor::numel() const {
  int64_t count = 1;
  for (int64_t size : sizes) count *= size;
  return count;
}

std::string PickleValue::Describe() const {
  switch (kind) {
    case Kind::kNone:
      return "None";
    case Kind::kBool:
      return boolean ? "True" : "False";
    case Kind::kInt:
      return "the integer " + std::to_string(integer);
    case Kind::kFloat:
      return "a float";
    case Kind::kString:
      return "the string '" + text.substr(0, 60) + "'";
    case Kind::kBytes:
      return "bytes";
    case Kind::kList:
      return "a list of " + std::to_string(items.size());
    case Kind::kTuple:
      return "a tuple of " + std::to_string(items.size());
    case Kind::kDict: {
      std::string keys;
      for (size_t k = 0; k < entries.size() && k < 8; ++k)
        keys += (k ? ", " : "") + (entries[k].first->kind == Kind::kString
                                       ? entries[k].first->text
                                       : entries[k].first->Describe());
      if (entries.size() > 8) keys += ", ...";
      return "a dict of " + std::to_string(entries.size()) + " entries (" + keys + ")";
    }
    case Kind::kGlobal:
      return "the global " + text;
    case Kind::kObject:
      return "a " + text + " object";
    case Kind::kStorage:
      return "a storage";
    case Kind::kTensor:
      return std::string("a ") + StoredTypeName(tensor.type) + " tensor";
  }
  return "?";
}

PickleRef ReadTorchFile(const std::string& path) {
  auto file = std::make_shared<const std::string>(ReadFileToString(path));
  const std::map<std::string, ZipEntry> zip = ReadZipDirectory(path, *file);
  // <prefix>/data.pkl: "archive/" for LibTorch and recent PyTorch, the file's stem for older.
  std::string prefix;
  const ZipEntry* pickle = nullptr;
  for (const auto& [name, entry] : zip) {
    const size_t slash = name.find('/');
    if (slash != std::string::npos && name.substr(slash + 1) == "data.pkl") {
      if (pickle) Fail(path, "zip archive holds two data.pkl records");
      prefix = name.substr(0, slash + 1);
      pickle = &entry;
    }
  }
  if (!pickle) Fail(path, "zip archive without a <prefix>/data.pkl record: not a torch.save file");
  const auto byteorder = zip.find(prefix + "byteorder");
  if (byteorder != zip.end() &&
      file->substr(byteorder->second.data_offset, byteorder->second.size) != "little")
    Fail(path, "tensors stored big-endian are not supported");
  Unpickler unpickler(path, file, pickle->data_offset, pickle->data_offset + pickle->size, prefix,
                      &zip);
  return unpickler.Run();
}

std::map<std::string, StoredTensor> StateDictTensors(const PickleRef& root, const std::string& path,
                                                     std::string* used) {
  using Kind = PickleValue::Kind;
  auto as_state_dict = [](const PickleRef& value, std::map<std::string, StoredTensor>* out) {
    if (value->kind != Kind::kDict || value->entries.empty()) return false;
    for (const auto& [key, tensor] : value->entries)
      if (key->kind != Kind::kString || tensor->kind != Kind::kTensor) return false;
    for (const auto& [key, tensor] : value->entries) (*out)[key->text] = tensor->tensor;
    return true;
  };
  std::map<std::string, StoredTensor> tensors;
  std::string where;
  if (as_state_dict(root, &tensors)) {
    where = "the state dict";
  } else if (root->kind == Kind::kDict) {
    for (const char* name : {"model", "state_dict", "model_state_dict"}) {
      for (const auto& [key, value] : root->entries) {
        if (key->kind == Kind::kString && key->text == name && as_state_dict(value, &tensors)) {
          where = std::string("'") + name + "' of a checkpoint holding " + root->Describe();
          break;
        }
      }
      if (!where.empty()) break;
    }
  }
  if (where.empty())
    Fail(path,
         "neither a state dict (name -> tensor) nor a checkpoint with a 'model' state dict; "
         "it holds " +
             root->Describe());
  bool all_prefixed = true;
  for (const auto& [key, tensor] : tensors) all_prefixed &= key.rfind("module.", 0) == 0;
  if (all_prefixed) {
    std::map<std::string, StoredTensor> stripped;
    for (auto& [key, tensor] : tensors) stripped[key.substr(7)] = tensor;
    tensors = std::move(stripped);
    where += " (the 'module.' prefix of DistributedDataParallel dropped)";
  }
  if (used) *used = where;
  return tensors;
}

}  // namespace xvc::croco
