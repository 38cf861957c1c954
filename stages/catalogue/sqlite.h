#pragma once
// RAII over the SQLite C API: a connection, prepared statements and transactions. Every failure
// throws std::runtime_error with SQLite's message and the database path.

#include <sqlite3.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace xvc {

class Statement;

// A URI that opens `path` read-only (for sqlite3_open_v2 or ATTACH): mode=ro, or immutable=1 when
// nothing may be written beside it (a read-only file or folder: no -shm for WAL).
std::string ReadOnlyUri(const std::string& path);

class Database {
 public:
  // Opens (creating when `create` is true) the database at `path`, with foreign keys on and a 60 s
  // busy timeout (shards written by other processes may hold locks briefly).
  // With `read_only`, opens without write access; a file or folder this process cannot write is
  // opened as immutable (SQLite then needs no -wal/-shm files beside it).
  Database(const std::string& path, bool create, bool read_only = false);
  ~Database();
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  void Execute(const std::string& sql);
  Statement Prepare(const std::string& sql);
  int64_t LastInsertRowId() const { return sqlite3_last_insert_rowid(db_); }
  int Changes() const { return sqlite3_changes(db_); }
  sqlite3* handle() const { return db_; }
  const std::string& path() const { return path_; }

  [[noreturn]] void Fail(const std::string& what) const;

 private:
  sqlite3* db_ = nullptr;
  std::string path_;
};

class Statement {
 public:
  Statement(Database* db, const std::string& sql);
  ~Statement();
  Statement(Statement&& other) noexcept;
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  // Binds are 1-based like SQLite's.
  Statement& Bind(int index, int64_t value);
  Statement& Bind(int index, int value) { return Bind(index, static_cast<int64_t>(value)); }
  Statement& Bind(int index, double value);
  Statement& Bind(int index, const std::string& value);
  Statement& Bind(int index, const char* value) { return Bind(index, std::string(value)); }
  Statement& BindBlob(int index, const void* data, size_t size);
  Statement& BindNull(int index);
  Statement& Bind(int index, const std::optional<std::string>& value) {
    return value ? Bind(index, *value) : BindNull(index);
  }

  // Steps once; true while a row is available.
  bool Step();
  // Steps to completion (for statements without results) and resets.
  void Run();
  void Reset();

  int64_t ColumnInt(int column) const { return sqlite3_column_int64(statement_, column); }
  double ColumnDouble(int column) const { return sqlite3_column_double(statement_, column); }
  std::string ColumnText(int column) const;
  bool ColumnIsNull(int column) const {
    return sqlite3_column_type(statement_, column) == SQLITE_NULL;
  }
  std::vector<uint8_t> ColumnBlob(int column) const;

 private:
  Database* db_;
  sqlite3_stmt* statement_ = nullptr;
  std::string sql_;
};

// BEGIN IMMEDIATE on construction; ROLLBACK on destruction unless Commit() was called.
class Transaction {
 public:
  explicit Transaction(Database* db);
  ~Transaction();
  void Commit();

 private:
  Database* db_;
  bool done_ = false;
};

}  // namespace xvc
