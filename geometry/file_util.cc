#include "geometry/file_util.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <sstream>

#include "geometry/error.h"

namespace xvc {

void RequireRegularFile(const std::string& path) {
  struct stat info {};
  if (::stat(path.c_str(), &info) != 0)
    throw DataError(path, "", std::string("cannot open file: ") + std::strerror(errno));
  if (S_ISREG(info.st_mode)) return;
  const char* what = S_ISDIR(info.st_mode)    ? "a folder"
                     : S_ISFIFO(info.st_mode) ? "a FIFO (named pipe)"
                     : S_ISCHR(info.st_mode)  ? "a character device"
                     : S_ISBLK(info.st_mode)  ? "a block device"
                     : S_ISSOCK(info.st_mode) ? "a socket"
                                              : "not a regular file";
  throw DataError(path, "", std::string("is ") + what + ", not a regular file");
}

std::string ReadFileToString(const std::string& path) {
  RequireRegularFile(path);
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw DataError(path, "", std::string("cannot open file: ") + std::strerror(errno));
  std::string data;
  struct stat info {};
  if (::fstat(fd, &info) == 0 && info.st_size > 0) data.reserve(static_cast<size_t>(info.st_size));
  char buffer[1 << 16];
  while (true) {
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n == 0) break;
    if (n < 0) {
      if (errno == EINTR) continue;
      const int error = errno;
      ::close(fd);
      throw DataError(path, "", std::string("read failed: ") + std::strerror(error));
    }
    data.append(buffer, static_cast<size_t>(n));
  }
  ::close(fd);
  return data;
}

void WriteFileAtomically(const std::string& path, const std::string& contents) {
  const std::filesystem::path target(path);
  const std::string temporary = TemporaryPath(path);
  // The folder is created only when it is missing (the common case, writing many files into a
  // few folders, costs one open).
  int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0 && errno == ENOENT && target.has_parent_path()) {
    std::filesystem::create_directories(target.parent_path());
    fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  }
  if (fd < 0)
    throw DataError(temporary, "", std::string("cannot create file: ") + std::strerror(errno));
  const char* data = contents.data();
  size_t left = contents.size();
  while (left > 0) {
    const ssize_t n = ::write(fd, data, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int error = n < 0 ? errno : ENOSPC;
      ::close(fd);
      ::unlink(temporary.c_str());
      throw DataError(temporary, "", std::string("write failed: ") + std::strerror(error));
    }
    data += n;
    left -= static_cast<size_t>(n);
  }
  if (::close(fd) != 0) {
    const int error = errno;
    ::unlink(temporary.c_str());
    throw DataError(temporary, "", std::string("write failed: ") + std::strerror(error));
  }
  if (::rename(temporary.c_str(), path.c_str()) != 0) {
    const int error = errno;
    ::unlink(temporary.c_str());
    throw DataError(
        path, "",
        std::string("cannot rename the written file into place: ") + std::strerror(error));
  }
}

namespace {

std::string HostAndNamespace() {
  char name[256] = {};
  ::gethostname(name, sizeof(name) - 1);
  std::string host;
  for (const char* c = name; *c != 0; ++c)
    host += std::isalnum(static_cast<unsigned char>(*c)) || *c == '-' ? *c : '_';
  if (host.empty()) host.push_back('_');
  // The PID namespace's inode: "pid:[4026531836]".
  std::string ns = "0";
  char link[64] = {};
  if (::readlink("/proc/self/ns/pid", link, sizeof(link) - 1) > 0) {
    const std::string text = link;
    const size_t open = text.find('['), close = text.find(']');
    if (open != std::string::npos && close != std::string::npos && close > open + 1)
      ns = text.substr(open + 1, close - open - 1);
  }
  return host + "." + ns;
}

}  // namespace

// The command name (field 2) may hold spaces and parentheses: fields count from the last ')'.
std::string ProcessStartTicks(long pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string stat((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t close = stat.rfind(')');
  if (close == std::string::npos) return "";
  std::istringstream fields(stat.substr(close + 1));
  std::string field;
  if (!(fields >> field) || field == "Z" || field == "X") return "";  // state: a zombie is gone
  for (int k = 4; k <= 22 && fields >> field; ++k) {
    if (k == 22) return field;
  }
  return "";
}

std::string TemporaryOwnerTag() {
  static const std::string tag =
      std::to_string(::getpid()) + "." + ProcessStartTicks(::getpid()) + "." + HostAndNamespace();
  // A fork keeps the parent's statics: the tag is rebuilt when the pid is not the cached one.
  if (tag.rfind(std::to_string(::getpid()) + ".", 0) == 0) return tag;
  return std::to_string(::getpid()) + "." + ProcessStartTicks(::getpid()) + "." +
         HostAndNamespace();
}

std::string TemporaryPath(const std::string& path) { return path + ".tmp." + TemporaryOwnerTag(); }

TemporaryKind ClassifyTemporary(const std::string& path, std::string* target) {
  const size_t at = path.rfind(".tmp.");
  if (at == std::string::npos || at == 0) return TemporaryKind::kNotATemporary;
  const std::string owner = path.substr(at + 5);
  const std::vector<std::string> parts = SplitTokens(owner, ".");
  auto digits = [](const std::string& t) {
    return !t.empty() && t.size() <= 20 &&
           std::all_of(t.begin(), t.end(), [](char c) { return c >= '0' && c <= '9'; });
  };
  if (target) *target = path.substr(0, at);
  if (parts.size() == 1 && digits(parts[0]) && owner == parts[0]) {
    // Earlier versions: "<path>.tmp.<pid>", written on this host.
    const long pid = std::strtol(parts[0].c_str(), nullptr, 10);
    if (pid == ::getpid()) return TemporaryKind::kLive;
    return pid > 0 && ::kill(static_cast<pid_t>(pid), 0) == 0 ? TemporaryKind::kLive
                                                              : TemporaryKind::kAbandoned;
  }
  if (parts.size() != 4 || !digits(parts[0]) || !digits(parts[1]) || !digits(parts[3]) ||
      owner != parts[0] + "." + parts[1] + "." + parts[2] + "." + parts[3])
    return TemporaryKind::kNotATemporary;
  if (parts[2] + "." + parts[3] != HostAndNamespace()) return TemporaryKind::kForeign;
  const long pid = std::strtol(parts[0].c_str(), nullptr, 10);
  return ProcessStartTicks(pid) == parts[1] ? TemporaryKind::kLive : TemporaryKind::kAbandoned;
}

std::vector<std::string> ReadLines(const std::string& path) {
  const std::string data = ReadFileToString(path);
  std::vector<std::string> lines;
  size_t pos = 0;
  while (pos < data.size()) {
    size_t end = data.find('\n', pos);
    if (end == std::string::npos) end = data.size();
    std::string line = data.substr(pos, end - pos);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    lines.push_back(std::move(line));
    pos = end + 1;
  }
  return lines;
}

bool StaysUnderBase(const std::string& relative) {
  if (relative.empty()) return false;
  const std::filesystem::path path(relative);
  if (path.is_absolute() || path.has_root_name() || path.has_root_directory()) return false;
  bool any = false;
  for (const auto& part : path) {
    if (part == "..") return false;
    if (part != "." && !part.empty()) any = true;
  }
  return any;
}

std::vector<std::string> SplitTokens(const std::string& text, const char* separators) {
  std::vector<std::string> tokens;
  size_t pos = 0;
  while (pos < text.size()) {
    const size_t begin = text.find_first_not_of(separators, pos);
    if (begin == std::string::npos) break;
    size_t end = text.find_first_of(separators, begin);
    if (end == std::string::npos) end = text.size();
    tokens.push_back(text.substr(begin, end - begin));
    pos = end;
  }
  return tokens;
}

bool ParseDouble(const std::string& token, double* value) {
  if (token.empty()) return false;
  char* end = nullptr;
  errno = 0;
  *value = std::strtod(token.c_str(), &end);
  return end == token.c_str() + token.size();
}

uint64_t Fnv1a64(const std::string& bytes) {
  uint64_t hash = 14695981039346656037ull;
  for (unsigned char c : bytes) {
    hash ^= c;
    hash *= 1099511628211ull;
  }
  return hash;
}

std::string HashHex(const std::string& bytes) {
  char buffer[17];
  std::snprintf(buffer, sizeof(buffer), "%016llx", static_cast<unsigned long long>(Fnv1a64(bytes)));
  return buffer;
}

}  // namespace xvc
