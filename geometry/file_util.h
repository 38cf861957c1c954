#pragma once
// Small file helpers with the error behaviour every reader needs.

#include <cstdint>
#include <string>
#include <vector>

namespace xvc {

// Throws DataError naming the path when it is missing or not a regular file (a folder, a FIFO, a
// device such as /dev/zero or /dev/urandom, a socket; symbolic links are followed), which would
// hang a reader or exhaust memory.
void RequireRegularFile(const std::string& path);

// The whole file as bytes. Throws DataError naming the path when it is missing, not a regular file
// or unreadable.
std::string ReadFileToString(const std::string& path);

// Writes `contents` to `path` through a temporary file in the same folder (TemporaryPath) and a
// rename, so a reader never sees a half-written file and a killed writer leaves at most a stray
// temporary. Creates parent folders.
void WriteFileAtomically(const std::string& path, const std::string& contents);

// The temporary a writer in this process uses for `path`: "<path>.tmp.<owner>" with owner
// "<pid>.<process start, clock ticks since boot>.<host>.<PID namespace>", so that a folder
// shared by several hosts or containers tells whose a temporary is.
std::string TemporaryPath(const std::string& path);
std::string TemporaryOwnerTag();

// A process's start time in clock ticks since boot (/proc/<pid>/stat, field 22): with the pid it
// names one process for good (pids are reused). "" when there is no such process or it is a
// zombie.
std::string ProcessStartTicks(long pid);

// What a file named like a temporary is, for clean-up of what killed writers left.
enum class TemporaryKind {
  kNotATemporary,
  kLive,       // its writer runs (this process, or one on this host and PID namespace)
  kAbandoned,  // its writer is gone: on this host and namespace, no process with that pid and
               // start time (or, for the "<path>.tmp.<pid>" of earlier versions, no such pid)
  kForeign,    // another host's or namespace's, whose liveness cannot be told from here
};
// Classifies `path` and sets `target` to the file it was to become.
TemporaryKind ClassifyTemporary(const std::string& path, std::string* target);

// The lines of a text file (without '\n' or a trailing '\r').
std::vector<std::string> ReadLines(const std::string& path);

// True for a relative path that stays below whatever folder it is joined to: not empty, not
// absolute, no ".." component, not "." alone. Scene names and image paths read from manifests and
// models must be such paths, so that nothing is read or written outside a dataset root.
bool StaysUnderBase(const std::string& relative);

// Splits on any run of the characters in `separators`, dropping empty tokens.
std::vector<std::string> SplitTokens(const std::string& text, const char* separators = " \t");

// Parses a whole token as a finite or non-finite double; false when the token is not entirely a
// number.
bool ParseDouble(const std::string& token, double* value);

// 64-bit FNV-1a of bytes, as 16 hex digits (configuration hashes, shard assignment).
std::string HashHex(const std::string& bytes);
uint64_t Fnv1a64(const std::string& bytes);

}  // namespace xvc
