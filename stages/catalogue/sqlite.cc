#include "stages/catalogue/sqlite.h"

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <stdexcept>

namespace xvc {

std::string ReadOnlyUri(const std::string& path) {
  // A URI needs '?', '#' and '%' escaped.
  std::string escaped;
  for (char c : std::filesystem::absolute(path).lexically_normal().string()) {
    if (c == '?' || c == '#' || c == '%') {
      char hex[4];
      std::snprintf(hex, sizeof(hex), "%%%02X", static_cast<unsigned char>(c));
      escaped += hex;
    } else {
      escaped += c;
    }
  }
  const std::string folder = std::filesystem::path(path).parent_path().string();
  // Nothing may be written beside it (no -shm for WAL): read it as immutable.
  const bool writable = ::access(path.c_str(), W_OK) == 0 &&
                        ::access(folder.empty() ? "." : folder.c_str(), W_OK) == 0;
  return "file:" + escaped + (writable ? "?mode=ro" : "?immutable=1");
}

Database::Database(const std::string& path, bool create, bool read_only) : path_(path) {
  // URIs on, so that ATTACH can name a database read-only (ReadOnlyUri); a plain path that happens
  // to start with "file:" is kept a path.
  const int flags = (read_only ? SQLITE_OPEN_READONLY
                               : SQLITE_OPEN_READWRITE | (create ? SQLITE_OPEN_CREATE : 0)) |
                    SQLITE_OPEN_NOMUTEX | SQLITE_OPEN_URI;
  std::string name = read_only                     ? ReadOnlyUri(path)
                     : path.rfind("file:", 0) == 0 ? "./" + path
                                                   : path;
  if (sqlite3_open_v2(name.c_str(), &db_, flags, nullptr) != SQLITE_OK) {
    const std::string message = db_ ? sqlite3_errmsg(db_) : "out of memory";
    if (db_) sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(path + ": cannot open SQLite database: " + message);
  }
  sqlite3_busy_timeout(db_, 60000);
  Execute("PRAGMA foreign_keys = ON");
}

Database::~Database() {
  if (db_) sqlite3_close_v2(db_);
}

void Database::Fail(const std::string& what) const {
  throw std::runtime_error(path_ + ": SQLite error in " + what + ": " + sqlite3_errmsg(db_));
}

void Database::Execute(const std::string& sql) {
  char* error = nullptr;
  if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string message = error ? error : "unknown error";
    sqlite3_free(error);
    throw std::runtime_error(path_ + ": SQLite error: " + message + " (in: " + sql.substr(0, 200) +
                             ")");
  }
}

Statement Database::Prepare(const std::string& sql) { return Statement(this, sql); }

Statement::Statement(Database* db, const std::string& sql) : db_(db), sql_(sql) {
  if (sqlite3_prepare_v2(db->handle(), sql.c_str(), -1, &statement_, nullptr) != SQLITE_OK) {
    db->Fail("prepare: " + sql.substr(0, 200));
  }
}

Statement::~Statement() {
  if (statement_) sqlite3_finalize(statement_);
}

Statement::Statement(Statement&& other) noexcept
    : db_(other.db_), statement_(other.statement_), sql_(std::move(other.sql_)) {
  other.statement_ = nullptr;
}

Statement& Statement::Bind(int index, int64_t value) {
  if (sqlite3_bind_int64(statement_, index, value) != SQLITE_OK) db_->Fail("bind");
  return *this;
}
Statement& Statement::Bind(int index, double value) {
  if (sqlite3_bind_double(statement_, index, value) != SQLITE_OK) db_->Fail("bind");
  return *this;
}
Statement& Statement::Bind(int index, const std::string& value) {
  if (sqlite3_bind_text(statement_, index, value.data(), static_cast<int>(value.size()),
                        SQLITE_TRANSIENT) != SQLITE_OK)
    db_->Fail("bind");
  return *this;
}
Statement& Statement::BindBlob(int index, const void* data, size_t size) {
  // An empty blob must stay a blob: SQLite binds a null pointer (what an empty vector's data() may
  // be) as NULL, which a NOT NULL column refuses (an image that sees nothing is not an error).
  const int status = size == 0 || data == nullptr
                         ? sqlite3_bind_zeroblob(statement_, index, 0)
                         : sqlite3_bind_blob64(statement_, index, data, size, SQLITE_TRANSIENT);
  if (status != SQLITE_OK) db_->Fail("bind");
  return *this;
}
Statement& Statement::BindNull(int index) {
  if (sqlite3_bind_null(statement_, index) != SQLITE_OK) db_->Fail("bind");
  return *this;
}

bool Statement::Step() {
  const int rc = sqlite3_step(statement_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  db_->Fail("step: " + sql_.substr(0, 200));
}

void Statement::Run() {
  while (Step()) {
  }
  Reset();
}

void Statement::Reset() {
  sqlite3_reset(statement_);
  sqlite3_clear_bindings(statement_);
}

std::string Statement::ColumnText(int column) const {
  const auto* text = sqlite3_column_text(statement_, column);
  return text ? std::string(reinterpret_cast<const char*>(text),
                            sqlite3_column_bytes(statement_, column))
              : std::string();
}

std::vector<uint8_t> Statement::ColumnBlob(int column) const {
  const auto* data = static_cast<const uint8_t*>(sqlite3_column_blob(statement_, column));
  const int size = sqlite3_column_bytes(statement_, column);
  return data ? std::vector<uint8_t>(data, data + size) : std::vector<uint8_t>();
}

Transaction::Transaction(Database* db) : db_(db) { db_->Execute("BEGIN IMMEDIATE"); }

Transaction::~Transaction() {
  if (!done_) {
    try {
      db_->Execute("ROLLBACK");
    } catch (...) {
    }
  }
}

void Transaction::Commit() {
  db_->Execute("COMMIT");
  done_ = true;
}

}  // namespace xvc
