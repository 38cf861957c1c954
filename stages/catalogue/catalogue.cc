#include "stages/catalogue/catalogue.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "geometry/error.h"
#include "stages/catalogue/json_text.h"
#include "stages/catalogue/version.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

// Version 1: the foundation schema. Later versions append migrations; never edit a released one.
const char* kMigrationV1 = R"sql(
CREATE TABLE datasets (
  dataset_id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  kind TEXT NOT NULL,
  root TEXT NOT NULL
);
CREATE TABLE scenes (
  scene_id INTEGER PRIMARY KEY,
  dataset_id INTEGER NOT NULL REFERENCES datasets(dataset_id) ON DELETE CASCADE,
  name TEXT NOT NULL,
  path TEXT NOT NULL,
  geometry_path TEXT NOT NULL DEFAULT '',
  status TEXT NOT NULL DEFAULT 'ok' CHECK (status IN ('ok', 'failed')),
  failed_stage TEXT NOT NULL DEFAULT '',
  failure_reason TEXT NOT NULL DEFAULT '',
  info TEXT NOT NULL DEFAULT '{}',
  UNIQUE (dataset_id, name)
);
CREATE TABLE images (
  image_id INTEGER PRIMARY KEY,
  scene_id INTEGER NOT NULL REFERENCES scenes(scene_id) ON DELETE CASCADE,
  path TEXT NOT NULL,
  width INTEGER NOT NULL,
  height INTEGER NOT NULL,
  camera_model TEXT NOT NULL,
  params TEXT NOT NULL,
  qw REAL NOT NULL, qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL,
  tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
  timestamp REAL NOT NULL DEFAULT 0,
  session TEXT NOT NULL DEFAULT '',
  UNIQUE (scene_id, path)
);
CREATE TABLE visibility (
  image_id INTEGER PRIMARY KEY REFERENCES images(image_id) ON DELETE CASCADE,
  num_visible INTEGER NOT NULL,
  point_ids BLOB NOT NULL
);
CREATE TABLE pairs (
  pair_id INTEGER PRIMARY KEY,
  scene_id INTEGER NOT NULL REFERENCES scenes(scene_id) ON DELETE CASCADE,
  image1_id INTEGER NOT NULL REFERENCES images(image_id) ON DELETE CASCADE,
  image2_id INTEGER NOT NULL REFERENCES images(image_id) ON DELETE CASCADE,
  iou REAL NOT NULL,
  angle_deg REAL NOT NULL,
  score REAL NOT NULL,
  selected INTEGER NOT NULL DEFAULT 0 CHECK (selected IN (0, 1)),
  CHECK (image1_id < image2_id),
  UNIQUE (image1_id, image2_id)
);
CREATE INDEX pairs_by_scene ON pairs(scene_id, selected);
CREATE INDEX pairs_by_image2 ON pairs(image2_id);
CREATE TABLE stage_runs (
  run_id INTEGER PRIMARY KEY AUTOINCREMENT,
  stage TEXT NOT NULL,
  unit TEXT NOT NULL,
  config_hash TEXT NOT NULL,
  config TEXT NOT NULL,
  started TEXT NOT NULL,
  finished TEXT NOT NULL,
  status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
  message TEXT NOT NULL DEFAULT '',
  run_token TEXT NOT NULL,
  UNIQUE (stage, unit)
);
)sql";

// v2: crop generation and extraction (xvc-crops, xvc-extract, xvc-import-crops).
const char* kMigrationV2 = R"sql(
CREATE TABLE crop_pairs (
  pair_id INTEGER PRIMARY KEY REFERENCES pairs(pair_id) ON DELETE CASCADE,
  status TEXT NOT NULL CHECK (status IN ('ok', 'skipped')),
  reason TEXT NOT NULL DEFAULT '',
  source TEXT NOT NULL,
  rotation INTEGER NOT NULL DEFAULT 0,
  rotation_estimate REAL NOT NULL DEFAULT 0,
  num_correspondences INTEGER NOT NULL DEFAULT 0,
  reversed INTEGER NOT NULL DEFAULT 0 CHECK (reversed IN (0, 1))
);
CREATE TABLE crops (
  crop_id INTEGER PRIMARY KEY AUTOINCREMENT,
  pair_id INTEGER NOT NULL REFERENCES pairs(pair_id) ON DELETE CASCADE,
  l1 INTEGER NOT NULL, t1 INTEGER NOT NULL, r1 INTEGER NOT NULL, b1 INTEGER NOT NULL,
  l2 INTEGER NOT NULL, t2 INTEGER NOT NULL, r2 INTEGER NOT NULL, b2 INTEGER NOT NULL,
  rotation INTEGER NOT NULL DEFAULT 0,
  quality REAL NOT NULL,
  support INTEGER NOT NULL DEFAULT 0,
  true_share REAL,
  path1 TEXT,
  path2 TEXT,
  CHECK (r1 > l1 AND b1 > t1 AND r2 > l2 AND b2 > t2)
);
CREATE INDEX crops_by_pair ON crops(pair_id);
)sql";

// v3: crop quality on held-out SfM observations and the pairs' verified evidence.
const char* kMigrationV3 = R"sql(
ALTER TABLE crops ADD COLUMN track_precision REAL;
ALTER TABLE crops ADD COLUMN track_covisible REAL;
ALTER TABLE crops ADD COLUMN track_count INTEGER NOT NULL DEFAULT 0;
ALTER TABLE crops ADD COLUMN angle REAL;
ALTER TABLE crop_pairs ADD COLUMN num_verified INTEGER NOT NULL DEFAULT 0;
ALTER TABLE crop_pairs ADD COLUMN shared_tracks INTEGER NOT NULL DEFAULT 0;
)sql";

// v4: the files xvc wrote (extracted crops), so that clean-up never touches anything else; the
// scenes a manifest excluded (benchmark test scenes), for the report's leakage table.
const char* kMigrationV4 = R"sql(
CREATE TABLE written_files (
  path TEXT PRIMARY KEY,
  dataset TEXT NOT NULL,
  scene TEXT NOT NULL,
  recorded TEXT NOT NULL
);
CREATE INDEX written_files_by_unit ON written_files(dataset, scene);
CREATE TABLE excluded_scenes (
  dataset TEXT NOT NULL,
  scene TEXT NOT NULL,
  reason TEXT NOT NULL,
  PRIMARY KEY (dataset, scene)
);
)sql";

// v5: paths of the files xvc wrote (crops.path1/path2, written_files.path) are relative to the
// catalogue's folder, so that a catalogue moved together with its crops still finds them. No table
// changes; the existing absolute paths are rewritten (xvc_store is this catalogue's SQL function).
const char* kMigrationV5 = R"sql(
UPDATE crops SET path1 = xvc_store(path1), path2 = xvc_store(path2) WHERE path1 IS NOT NULL;
UPDATE written_files SET path = xvc_store(path);
)sql";

// v6: crops judged by the SfM model's geometry as well (crop 1's evaluation points projected
// into image 2; see ProjectIntoImage in stages/mining/scene_tracks.h).
const char* kMigrationV6 = R"sql(
ALTER TABLE crops ADD COLUMN projected_precision REAL;
ALTER TABLE crops ADD COLUMN projected_count INTEGER NOT NULL DEFAULT 0;
)sql";

// The path itself, after checking that a catalogue that must exist does (or creating the folder
// of one that is created).
const std::string& CheckedCataloguePath(const std::string& path, bool must_exist) {
  if (must_exist && !std::filesystem::exists(path))
    throw std::runtime_error(path +
                             ": no such catalogue (xvc-ingest or xvc-import-crops creates one; "
                             "check --catalogue)");
  const std::filesystem::path folder = std::filesystem::path(path).parent_path();
  if (!must_exist && !folder.empty()) std::filesystem::create_directories(folder);
  return path;
}

// An image's `params` column: a JSON list of finite numbers, as many as its camera model takes
// (any number for UNKNOWN, the model of imported crops, whose images have no calibration).
std::vector<double> ParsedParams(const std::string& catalogue, const std::string& image,
                                 const std::string& model, const std::string& text) {
  const std::string where = "image " + image;
  const nlohmann::json json = nlohmann::json::parse(text, nullptr, false);
  if (json.is_discarded() || !json.is_array())
    throw DataError(catalogue, where, "camera params '" + text.substr(0, 80) + "' are not a list");
  std::vector<double> params;
  for (const nlohmann::json& value : json) {
    if (!value.is_number() || !std::isfinite(value.get<double>()))
      throw DataError(catalogue, where,
                      "camera params '" + text.substr(0, 80) + "' hold a non-number");
    params.push_back(value.get<double>());
  }
  if (model == "UNKNOWN") return params;
  const CameraModelInfo* info = FindCameraModel(model);
  if (info == nullptr) throw DataError(catalogue, where, "unknown camera model '" + model + "'");
  if (static_cast<int>(params.size()) != info->num_params)
    throw DataError(catalogue, where,
                    "camera model " + model + " takes " + std::to_string(info->num_params) +
                        " params, the catalogue holds " + std::to_string(params.size()));
  return params;
}

}  // namespace

PinholeCamera ImageRecord::Pinhole() const {
  PinholeCamera camera;
  camera.width = width;
  camera.height = height;
  if (camera_model == "PINHOLE" && params.size() == 4) {
    camera.fx = params[0];
    camera.fy = params[1];
    camera.cx = params[2];
    camera.cy = params[3];
  } else if (camera_model == "SIMPLE_PINHOLE" && params.size() == 3) {
    camera.fx = camera.fy = params[0];
    camera.cx = params[1];
    camera.cy = params[2];
  } else {
    XVC_CHECK(false, "image " + path + ": camera model " + camera_model + " is not a pinhole");
  }
  return camera;
}

std::string NowIso8601() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t seconds = std::chrono::system_clock::to_time_t(now);
  const int millis = static_cast<int>(
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000);
  std::tm utc{};
  gmtime_r(&seconds, &utc);
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", utc.tm_year + 1900,
                utc.tm_mon + 1, utc.tm_mday, utc.tm_hour, utc.tm_min, utc.tm_sec, millis);
  return buffer;
}

std::vector<uint8_t> EncodeSortedIds(const VisibleSet& ids) {
  std::vector<uint8_t> out;
  out.reserve(ids.size() * 2);
  uint32_t previous = 0;
  for (size_t k = 0; k < ids.size(); ++k) {
    uint32_t delta = k == 0 ? ids[0] : ids[k] - previous;
    previous = ids[k];
    while (delta >= 0x80) {
      out.push_back(static_cast<uint8_t>(delta | 0x80));
      delta >>= 7;
    }
    out.push_back(static_cast<uint8_t>(delta));
  }
  return out;
}

VisibleSet DecodeSortedIds(const std::vector<uint8_t>& blob) {
  VisibleSet ids;
  uint32_t value = 0, previous = 0;
  int shift = 0;
  for (uint8_t byte : blob) {
    value |= static_cast<uint32_t>(byte & 0x7F) << shift;
    if (byte & 0x80) {
      shift += 7;
      if (shift > 28) throw std::runtime_error("corrupt visibility blob (varint too long)");
      continue;
    }
    previous = ids.empty() ? value : previous + value;
    ids.push_back(previous);
    value = 0;
    shift = 0;
  }
  if (shift != 0) throw std::runtime_error("corrupt visibility blob (truncated varint)");
  return ids;
}

Catalogue::Catalogue(const std::string& path, OpenMode mode)
    : db_(CheckedCataloguePath(path, mode != OpenMode::kCreate),
          /*create=*/mode == OpenMode::kCreate, /*read_only=*/mode == OpenMode::kReadOnly),
      folder_(fs::absolute(path).lexically_normal().parent_path().string()) {
  RegisterPathFunctions();
  if (mode == OpenMode::kReadOnly) {
    Statement has_meta =
        db_.Prepare("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'meta'");
    has_meta.Step();
    if (has_meta.ColumnInt(0) == 0)
      throw std::runtime_error(path + ": not an xvc catalogue (no meta table)");
    const int version = SchemaVersion();
    if (version != kSchemaVersion)
      throw std::runtime_error(path + ": catalogue schema version " + std::to_string(version) +
                               ", this build reads " + std::to_string(kSchemaVersion) +
                               (version < kSchemaVersion
                                    ? "; opened read-only it cannot be migrated: run "
                                      "any stage on it (or on a writable copy) first"
                                    : ""));
    return;
  }
  if (mode == OpenMode::kExisting) {
    // Only ingest and import start a catalogue: an empty file (or any SQLite file without xvc's
    // meta table) given to a later stage is a mistake, not a new empty catalogue.
    Statement has_meta =
        db_.Prepare("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'meta'");
    has_meta.Step();
    if (has_meta.ColumnInt(0) == 0)
      throw std::runtime_error(path + ": not an xvc catalogue (" +
                               (fs::is_regular_file(path) && fs::file_size(path) == 0
                                    ? std::string("an empty file")
                                    : std::string("no meta table")) +
                               "; xvc-ingest or xvc-import-crops creates one: check --catalogue)");
  }
  db_.Execute("PRAGMA journal_mode = WAL");
  db_.Execute("PRAGMA synchronous = NORMAL");
  Migrate();
}

std::string Catalogue::StoredPath(const std::string& path) const {
  if (path.empty()) return path;
  const fs::path absolute = fs::absolute(path).lexically_normal();
  const fs::path relative = absolute.lexically_relative(folder_);
  return relative.empty() ? absolute.string() : relative.string();
}

std::string Catalogue::ResolvedPath(const std::string& stored) const {
  if (stored.empty() || fs::path(stored).is_absolute()) return stored;
  return (fs::path(folder_) / stored).lexically_normal().string();
}

namespace {
// SQL functions over the paths of written files; NULL stays NULL.
//   xvc_store(path): as this catalogue stores it (relative to its folder);
//   xvc_resolve(stored): absolute;
//   xvc_rebase(stored, folder): a path another catalogue in `folder` stored, as this one stores it.
template <int kind>
void PathFunction(sqlite3_context* context, int argc, sqlite3_value** argv) {
  const auto* catalogue = static_cast<const Catalogue*>(sqlite3_user_data(context));
  if (sqlite3_value_type(argv[0]) == SQLITE_NULL) {
    sqlite3_result_null(context);
    return;
  }
  const std::string value = reinterpret_cast<const char*>(sqlite3_value_text(argv[0]));
  std::string result;
  if (kind == 0) {
    result = catalogue->StoredPath(value);
  } else if (kind == 1) {
    result = catalogue->ResolvedPath(value);
  } else {
    const unsigned char* from = argc == 2 ? sqlite3_value_text(argv[1]) : nullptr;
    const fs::path path(value);
    result = catalogue->StoredPath(
        path.is_absolute() || from == nullptr
            ? value
            : (fs::path(reinterpret_cast<const char*>(from)) / path).string());
  }
  sqlite3_result_text(context, result.c_str(), static_cast<int>(result.size()), SQLITE_TRANSIENT);
}
}  // namespace

void Catalogue::RegisterPathFunctions() {
  const int flags = SQLITE_UTF8 | SQLITE_DETERMINISTIC;
  void* self = this;
  if (sqlite3_create_function(db_.handle(), "xvc_store", 1, flags, self, &PathFunction<0>, nullptr,
                              nullptr) != SQLITE_OK ||
      sqlite3_create_function(db_.handle(), "xvc_resolve", 1, flags, self, &PathFunction<1>,
                              nullptr, nullptr) != SQLITE_OK ||
      sqlite3_create_function(db_.handle(), "xvc_rebase", 2, flags, self, &PathFunction<2>, nullptr,
                              nullptr) != SQLITE_OK)
    db_.Fail("registering the path functions");
}

int Catalogue::SchemaVersion() {
  Statement s = db_.Prepare("SELECT value FROM meta WHERE key = 'schema_version'");
  if (!s.Step()) return 0;
  const std::string text = s.ColumnText(0);
  char* end = nullptr;
  const long version = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || version < 0)
    throw std::runtime_error(path() + ": catalogue schema version '" + text +
                             "' is not a number (a damaged catalogue, or not one of xvc's)");
  return static_cast<int>(version);
}

void Catalogue::Migrate() {
  Transaction transaction(&db_);
  {
    Statement tables = db_.Prepare(
        "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'");
    tables.Step();
    const int64_t num_tables = tables.ColumnInt(0);
    Statement has_meta =
        db_.Prepare("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'meta'");
    has_meta.Step();
    if (has_meta.ColumnInt(0) == 0) {
      if (num_tables > 0)
        throw std::runtime_error(path() + ": not an xvc catalogue (tables but no meta table)");
      db_.Execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)");
      db_.Execute("INSERT INTO meta VALUES ('schema_version', '0'), ('created_by', 'xvc')");
    }
  }
  int version = SchemaVersion();
  if (version > kSchemaVersion) {
    throw std::runtime_error(path() + ": catalogue schema version " + std::to_string(version) +
                             " is newer than this build's " + std::to_string(kSchemaVersion));
  }
  const char* migrations[] = {kMigrationV1, kMigrationV2, kMigrationV3,
                              kMigrationV4, kMigrationV5, kMigrationV6};
  for (; version < kSchemaVersion; ++version) {
    db_.Execute(migrations[version]);
    db_.Execute("UPDATE meta SET value = '" + std::to_string(version + 1) +
                "' WHERE key = 'schema_version'");
  }
  // The version of xvc that last opened the catalogue for writing (written only when it changes).
  bool current = false;
  {
    Statement written = db_.Prepare("SELECT value FROM meta WHERE key = 'xvc_version'");
    current = written.Step() && written.ColumnText(0) == XvcVersion();
  }
  if (!current) {
    db_.Prepare(
           "INSERT INTO meta(key, value) VALUES ('xvc_version', ?1) ON CONFLICT(key) DO UPDATE "
           "SET value = excluded.value")
        .Bind(1, std::string(XvcVersion()))
        .Run();
  }
  transaction.Commit();
}

int64_t Catalogue::UpsertDataset(const std::string& name, const std::string& kind,
                                 const std::string& root) {
  Statement s = db_.Prepare(
      "INSERT INTO datasets(name, kind, root) VALUES (?1, ?2, ?3) "
      "ON CONFLICT(name) DO UPDATE SET kind = excluded.kind, root = excluded.root");
  s.Bind(1, name).Bind(2, kind).Bind(3, root).Run();
  return FindDataset(name)->dataset_id;
}

std::optional<DatasetRecord> Catalogue::FindDataset(const std::string& name) {
  Statement s = db_.Prepare("SELECT dataset_id, name, kind, root FROM datasets WHERE name = ?1");
  s.Bind(1, name);
  if (!s.Step()) return std::nullopt;
  return DatasetRecord{s.ColumnInt(0), s.ColumnText(1), s.ColumnText(2), s.ColumnText(3)};
}

std::vector<DatasetRecord> Catalogue::Datasets() {
  std::vector<DatasetRecord> result;
  Statement s = db_.Prepare("SELECT dataset_id, name, kind, root FROM datasets ORDER BY name");
  while (s.Step())
    result.push_back({s.ColumnInt(0), s.ColumnText(1), s.ColumnText(2), s.ColumnText(3)});
  return result;
}

int64_t Catalogue::UpsertScene(int64_t dataset_id, const std::string& name, const std::string& path,
                               const std::string& geometry_path) {
  Statement s = db_.Prepare(
      "INSERT INTO scenes(dataset_id, name, path, geometry_path) VALUES (?1, ?2, ?3, ?4) "
      "ON CONFLICT(dataset_id, name) DO UPDATE SET path = excluded.path, geometry_path = "
      "excluded.geometry_path");
  s.Bind(1, dataset_id).Bind(2, name).Bind(3, path).Bind(4, geometry_path).Run();
  Statement q = db_.Prepare("SELECT scene_id FROM scenes WHERE dataset_id = ?1 AND name = ?2");
  q.Bind(1, dataset_id).Bind(2, name);
  q.Step();
  return q.ColumnInt(0);
}

int64_t Catalogue::EnsureScene(int64_t dataset_id, const std::string& name,
                               const std::string& path) {
  db_.Prepare(
         "INSERT INTO scenes(dataset_id, name, path) VALUES (?1, ?2, ?3) ON CONFLICT(dataset_id, "
         "name) DO NOTHING")
      .Bind(1, dataset_id)
      .Bind(2, name)
      .Bind(3, path)
      .Run();
  Statement q = db_.Prepare("SELECT scene_id FROM scenes WHERE dataset_id = ?1 AND name = ?2");
  q.Bind(1, dataset_id).Bind(2, name);
  q.Step();
  return q.ColumnInt(0);
}

void Catalogue::SetSceneStatus(int64_t scene_id, const std::string& status,
                               const std::string& failed_stage, const std::string& reason) {
  db_.Prepare(
         "UPDATE scenes SET status = ?2, failed_stage = ?3, failure_reason = ?4 WHERE scene_id = "
         "?1")
      .Bind(1, scene_id)
      .Bind(2, status)
      .Bind(3, failed_stage)
      .Bind(4, reason)
      .Run();
}

void Catalogue::SetSceneInfo(int64_t scene_id, const std::string& info_json) {
  db_.Prepare("UPDATE scenes SET info = ?2 WHERE scene_id = ?1")
      .Bind(1, scene_id)
      .Bind(2, info_json)
      .Run();
}

std::vector<SceneRecord> Catalogue::Scenes(const std::string& dataset) {
  Statement s = db_.Prepare(
      "SELECT s.scene_id, s.dataset_id, d.name, s.name, s.path, s.geometry_path, s.status, "
      "s.failed_stage, "
      "s.failure_reason, s.info, d.kind FROM scenes s JOIN datasets d USING (dataset_id) "
      "WHERE ?1 = '' OR d.name = ?1 ORDER BY d.name, s.name");
  s.Bind(1, dataset);
  std::vector<SceneRecord> result;
  while (s.Step()) {
    SceneRecord r;
    r.scene_id = s.ColumnInt(0);
    r.dataset_id = s.ColumnInt(1);
    r.dataset = s.ColumnText(2);
    r.name = s.ColumnText(3);
    r.path = s.ColumnText(4);
    r.geometry_path = s.ColumnText(5);
    r.status = s.ColumnText(6);
    r.failed_stage = s.ColumnText(7);
    r.failure_reason = s.ColumnText(8);
    r.info = s.ColumnText(9);
    r.dataset_kind = s.ColumnText(10);
    result.push_back(std::move(r));
  }
  return result;
}

std::vector<int64_t> Catalogue::ReplaceImages(int64_t scene_id,
                                              const std::vector<ImageRecord>& images) {
  db_.Prepare("DELETE FROM images WHERE scene_id = ?1").Bind(1, scene_id).Run();
  Statement insert = db_.Prepare(
      "INSERT INTO images(scene_id, path, width, height, camera_model, params, qw, qx, qy, qz, tx, "
      "ty, tz, "
      "timestamp, session) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, "
      "?15)");
  std::vector<int64_t> ids;
  ids.reserve(images.size());
  for (const ImageRecord& image : images) {
    const Eigen::Quaterniond& q = image.cam_from_world.rotation;
    const Eigen::Vector3d& t = image.cam_from_world.translation;
    insert.Bind(1, scene_id)
        .Bind(2, image.path)
        .Bind(3, image.width)
        .Bind(4, image.height)
        .Bind(5, image.camera_model)
        .Bind(6, JsonText(nlohmann::json(image.params)))
        .Bind(7, q.w())
        .Bind(8, q.x())
        .Bind(9, q.y())
        .Bind(10, q.z())
        .Bind(11, t.x())
        .Bind(12, t.y())
        .Bind(13, t.z())
        .Bind(14, image.timestamp_s)
        .Bind(15, image.session);
    insert.Run();
    ids.push_back(db_.LastInsertRowId());
  }
  return ids;
}

std::vector<ImageRecord> Catalogue::Images(int64_t scene_id) {
  Statement s = db_.Prepare(
      "SELECT image_id, scene_id, path, width, height, camera_model, params, qw, qx, qy, qz, tx, "
      "ty, tz, "
      "timestamp, session FROM images WHERE scene_id = ?1 ORDER BY image_id");
  s.Bind(1, scene_id);
  std::vector<ImageRecord> result;
  while (s.Step()) {
    ImageRecord r;
    r.image_id = s.ColumnInt(0);
    r.scene_id = s.ColumnInt(1);
    r.path = s.ColumnText(2);
    r.width = static_cast<int>(s.ColumnInt(3));
    r.height = static_cast<int>(s.ColumnInt(4));
    r.camera_model = s.ColumnText(5);
    r.params = ParsedParams(path(), r.path, r.camera_model, s.ColumnText(6));
    r.cam_from_world =
        Rigid3d(Eigen::Quaterniond(s.ColumnDouble(7), s.ColumnDouble(8), s.ColumnDouble(9),
                                   s.ColumnDouble(10)),
                Eigen::Vector3d(s.ColumnDouble(11), s.ColumnDouble(12), s.ColumnDouble(13)));
    r.timestamp_s = s.ColumnDouble(14);
    r.session = s.ColumnText(15);
    result.push_back(std::move(r));
  }
  return result;
}

void Catalogue::ReplaceVisibility(int64_t scene_id,
                                  const std::vector<std::pair<int64_t, VisibleSet>>& sets) {
  db_.Prepare(
         "DELETE FROM visibility WHERE image_id IN (SELECT image_id FROM images WHERE scene_id = "
         "?1)")
      .Bind(1, scene_id)
      .Run();
  Statement insert =
      db_.Prepare("INSERT INTO visibility(image_id, num_visible, point_ids) VALUES (?1, ?2, ?3)");
  for (const auto& [image_id, ids] : sets) {
    const std::vector<uint8_t> blob = EncodeSortedIds(ids);
    insert.Bind(1, image_id)
        .Bind(2, static_cast<int64_t>(ids.size()))
        .BindBlob(3, blob.data(), blob.size());
    insert.Run();
  }
}

std::map<int64_t, VisibleSet> Catalogue::Visibility(int64_t scene_id) {
  Statement s = db_.Prepare(
      "SELECT v.image_id, v.num_visible, v.point_ids FROM visibility v JOIN images i USING "
      "(image_id) "
      "WHERE i.scene_id = ?1");
  s.Bind(1, scene_id);
  std::map<int64_t, VisibleSet> result;
  while (s.Step()) {
    VisibleSet ids = DecodeSortedIds(s.ColumnBlob(2));
    if (static_cast<int64_t>(ids.size()) != s.ColumnInt(1)) {
      throw std::runtime_error(
          path() + ": visibility blob of image " + std::to_string(s.ColumnInt(0)) + " holds " +
          std::to_string(ids.size()) + " ids, expected " + std::to_string(s.ColumnInt(1)));
    }
    result.emplace(s.ColumnInt(0), std::move(ids));
  }
  return result;
}

void Catalogue::ReplacePairs(int64_t scene_id, const std::vector<PairRecord>& pairs) {
  db_.Prepare("DELETE FROM pairs WHERE scene_id = ?1").Bind(1, scene_id).Run();
  Statement insert = db_.Prepare(
      "INSERT INTO pairs(scene_id, image1_id, image2_id, iou, angle_deg, score, selected) "
      "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  for (const PairRecord& p : pairs) {
    insert.Bind(1, scene_id)
        .Bind(2, p.image1_id)
        .Bind(3, p.image2_id)
        .Bind(4, p.iou)
        .Bind(5, p.angle_deg)
        .Bind(6, p.score)
        .Bind(7, p.selected ? 1 : 0);
    insert.Run();
  }
}

std::vector<PairRecord> Catalogue::Pairs(int64_t scene_id) {
  Statement s = db_.Prepare(
      "SELECT pair_id, scene_id, image1_id, image2_id, iou, angle_deg, score, selected FROM pairs "
      "WHERE scene_id = ?1 ORDER BY pair_id");
  s.Bind(1, scene_id);
  std::vector<PairRecord> result;
  while (s.Step()) {
    result.push_back({s.ColumnInt(0), s.ColumnInt(1), s.ColumnInt(2), s.ColumnInt(3),
                      s.ColumnDouble(4), s.ColumnDouble(5), s.ColumnDouble(6),
                      s.ColumnInt(7) != 0});
  }
  return result;
}

void Catalogue::SetSelected(int64_t scene_id, const std::vector<int64_t>& pair_ids) {
  db_.Prepare("UPDATE pairs SET selected = 0 WHERE scene_id = ?1").Bind(1, scene_id).Run();
  Statement update =
      db_.Prepare("UPDATE pairs SET selected = 1 WHERE pair_id = ?1 AND scene_id = ?2");
  for (int64_t id : pair_ids) update.Bind(1, id).Bind(2, scene_id).Run();
}

std::optional<StageRunRecord> Catalogue::FindStageRun(const std::string& stage,
                                                      const std::string& unit) {
  Statement s = db_.Prepare(
      "SELECT run_id, stage, unit, config_hash, config, started, finished, status, message, "
      "run_token FROM stage_runs WHERE stage = ?1 AND unit = ?2");
  s.Bind(1, stage).Bind(2, unit);
  if (!s.Step()) return std::nullopt;
  return StageRunRecord{s.ColumnInt(0),  s.ColumnText(1), s.ColumnText(2), s.ColumnText(3),
                        s.ColumnText(4), s.ColumnText(5), s.ColumnText(6), s.ColumnText(7),
                        s.ColumnText(8), s.ColumnText(9)};
}

void Catalogue::RecordStageRun(const StageRunRecord& run) {
  // A new row each time; its run_token tells downstream stages that their input changed.
  db_.Prepare("DELETE FROM stage_runs WHERE stage = ?1 AND unit = ?2")
      .Bind(1, run.stage)
      .Bind(2, run.unit)
      .Run();
  db_.Prepare(
         "INSERT INTO stage_runs(stage, unit, config_hash, config, started, finished, status, "
         "message, run_token) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)")
      .Bind(1, run.stage)
      .Bind(2, run.unit)
      .Bind(3, run.config_hash)
      .Bind(4, run.config)
      .Bind(5, run.started)
      .Bind(6, run.finished)
      .Bind(7, run.status)
      .Bind(8, run.message)
      .Bind(9, run.run_token)
      .Run();
}

void Catalogue::ReplaceCrops(int64_t scene_id, const std::vector<CropPairRecord>& pairs,
                             const std::vector<CropRecord>& crops) {
  db_.Prepare("DELETE FROM crops WHERE pair_id IN (SELECT pair_id FROM pairs WHERE scene_id = ?1)")
      .Bind(1, scene_id)
      .Run();
  db_.Prepare(
         "DELETE FROM crop_pairs WHERE pair_id IN (SELECT pair_id FROM pairs WHERE scene_id = ?1)")
      .Bind(1, scene_id)
      .Run();
  Statement insert_pair = db_.Prepare(
      "INSERT INTO crop_pairs(pair_id, status, reason, source, rotation, rotation_estimate, "
      "num_correspondences, reversed, num_verified, shared_tracks) VALUES (?1, ?2, ?3, ?4, ?5, "
      "?6, ?7, ?8, ?9, ?10)");
  for (const CropPairRecord& p : pairs) {
    insert_pair.Bind(1, p.pair_id)
        .Bind(2, p.status)
        .Bind(3, p.reason)
        .Bind(4, p.source)
        .Bind(5, p.rotation_deg)
        .Bind(6, p.rotation_estimate_deg)
        .Bind(7, p.num_correspondences)
        .Bind(8, p.reversed ? 1 : 0)
        .Bind(9, p.num_verified)
        .Bind(10, p.shared_tracks)
        .Run();
  }
  Statement insert = db_.Prepare(
      "INSERT INTO crops(pair_id, l1, t1, r1, b1, l2, t2, r2, b2, rotation, quality, support, "
      "true_share, path1, path2, track_precision, track_covisible, track_count, angle, "
      "projected_precision, projected_count) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, "
      "?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21)");
  for (const CropRecord& c : crops) {
    insert.Bind(1, c.pair_id)
        .Bind(2, c.rect1.left)
        .Bind(3, c.rect1.top)
        .Bind(4, c.rect1.right)
        .Bind(5, c.rect1.bottom)
        .Bind(6, c.rect2.left)
        .Bind(7, c.rect2.top)
        .Bind(8, c.rect2.right)
        .Bind(9, c.rect2.bottom)
        .Bind(10, c.rotation_deg)
        .Bind(11, c.quality)
        .Bind(12, c.support);
    if (c.true_share) {
      insert.Bind(13, *c.true_share);
    } else {
      insert.BindNull(13);
    }
    insert.Bind(14, c.path1.empty() ? std::optional<std::string>() : StoredPath(c.path1))
        .Bind(15, c.path2.empty() ? std::optional<std::string>() : StoredPath(c.path2));
    auto bind_optional = [&](int index, const std::optional<double>& value) {
      if (value) {
        insert.Bind(index, *value);
      } else {
        insert.BindNull(index);
      }
    };
    bind_optional(16, c.track_precision);
    bind_optional(17, c.track_covisible);
    insert.Bind(18, c.track_count);
    bind_optional(19, c.angle_deg);
    bind_optional(20, c.projected_precision);
    insert.Bind(21, c.projected_count);
    insert.Run();
  }
}

std::vector<CropRecord> Catalogue::Crops(int64_t scene_id) {
  Statement s = db_.Prepare(
      "SELECT c.crop_id, c.pair_id, l1, t1, r1, b1, l2, t2, r2, b2, rotation, quality, support, "
      "true_share, path1, path2, track_precision, track_covisible, track_count, angle, "
      "projected_precision, projected_count FROM crops c JOIN pairs p USING (pair_id) WHERE "
      "p.scene_id = ?1 ORDER BY c.crop_id");
  s.Bind(1, scene_id);
  std::vector<CropRecord> result;
  while (s.Step()) {
    CropRecord c;
    c.crop_id = s.ColumnInt(0);
    c.pair_id = s.ColumnInt(1);
    c.rect1 = {static_cast<int>(s.ColumnInt(2)), static_cast<int>(s.ColumnInt(3)),
               static_cast<int>(s.ColumnInt(4)), static_cast<int>(s.ColumnInt(5))};
    c.rect2 = {static_cast<int>(s.ColumnInt(6)), static_cast<int>(s.ColumnInt(7)),
               static_cast<int>(s.ColumnInt(8)), static_cast<int>(s.ColumnInt(9))};
    c.rotation_deg = static_cast<int>(s.ColumnInt(10));
    c.quality = s.ColumnDouble(11);
    c.support = static_cast<int>(s.ColumnInt(12));
    if (!s.ColumnIsNull(13)) c.true_share = s.ColumnDouble(13);
    c.path1 = ResolvedPath(s.ColumnText(14));
    c.path2 = ResolvedPath(s.ColumnText(15));
    if (!s.ColumnIsNull(16)) c.track_precision = s.ColumnDouble(16);
    if (!s.ColumnIsNull(17)) c.track_covisible = s.ColumnDouble(17);
    c.track_count = static_cast<int>(s.ColumnInt(18));
    if (!s.ColumnIsNull(19)) c.angle_deg = s.ColumnDouble(19);
    if (!s.ColumnIsNull(20)) c.projected_precision = s.ColumnDouble(20);
    c.projected_count = static_cast<int>(s.ColumnInt(21));
    result.push_back(c);
  }
  return result;
}

std::vector<CropPairRecord> Catalogue::CropPairs(int64_t scene_id) {
  Statement s = db_.Prepare(
      "SELECT c.pair_id, status, reason, source, rotation, rotation_estimate, num_correspondences, "
      "reversed, num_verified, shared_tracks FROM crop_pairs c JOIN pairs p USING (pair_id) WHERE "
      "p.scene_id = ?1 ORDER BY c.pair_id");
  s.Bind(1, scene_id);
  std::vector<CropPairRecord> result;
  while (s.Step()) {
    result.push_back({s.ColumnInt(0), s.ColumnText(1), s.ColumnText(2), s.ColumnText(3),
                      static_cast<int>(s.ColumnInt(4)), s.ColumnDouble(5),
                      static_cast<int>(s.ColumnInt(6)), s.ColumnInt(7) != 0,
                      static_cast<int>(s.ColumnInt(8)), static_cast<int>(s.ColumnInt(9))});
  }
  return result;
}

void Catalogue::SetCropPaths(const std::vector<CropRecord>& crops) {
  Statement update = db_.Prepare("UPDATE crops SET path1 = ?2, path2 = ?3 WHERE crop_id = ?1");
  for (const CropRecord& c : crops) {
    update.Bind(1, c.crop_id)
        .Bind(2, c.path1.empty() ? std::optional<std::string>() : StoredPath(c.path1))
        .Bind(3, c.path2.empty() ? std::optional<std::string>() : StoredPath(c.path2))
        .Run();
  }
}

std::vector<ExtractedCropPair> Catalogue::ExtractedCropPairs(double min_quality) {
  Statement s = db_.Prepare(
      "SELECT xvc_resolve(c.path1), xvc_resolve(c.path2), d.name FROM crops c JOIN pairs p USING "
      "(pair_id) JOIN scenes sc ON sc.scene_id = p.scene_id JOIN datasets d ON d.dataset_id = "
      "sc.dataset_id WHERE c.path1 IS NOT NULL AND c.path2 IS NOT NULL AND p.selected = 1 AND "
      "c.quality >= ?1 ORDER BY c.path1");
  s.Bind(1, min_quality);
  std::vector<ExtractedCropPair> pairs;
  while (s.Step()) pairs.push_back({s.ColumnText(0), s.ColumnText(1), s.ColumnText(2)});
  return pairs;
}

void Catalogue::RecordWrittenFiles(const std::string& dataset, const std::string& scene,
                                   const std::vector<std::string>& paths) {
  Statement insert = db_.Prepare(
      "INSERT INTO written_files(path, dataset, scene, recorded) VALUES (?1, ?2, ?3, ?4) ON "
      "CONFLICT(path) DO UPDATE SET dataset = excluded.dataset, scene = excluded.scene");
  const std::string now = NowIso8601();
  for (const std::string& path : paths)
    insert.Bind(1, StoredPath(path)).Bind(2, dataset).Bind(3, scene).Bind(4, now).Run();
}

std::vector<std::string> Catalogue::WrittenFiles(const std::string& prefix,
                                                 const std::string& dataset,
                                                 const std::string& scene) {
  // Compared as absolute paths: a stored path relative to this folder may start with "../".
  Statement s = db_.Prepare(
      "SELECT path FROM written_files WHERE (?2 = '' OR (dataset = ?2 AND scene = ?3)) ORDER BY "
      "path");
  s.Bind(2, dataset).Bind(3, scene);
  std::vector<std::string> paths;
  while (s.Step()) {
    std::string path = ResolvedPath(s.ColumnText(0));
    if (path.compare(0, prefix.size(), prefix) == 0) paths.push_back(std::move(path));
  }
  std::sort(paths.begin(), paths.end());
  return paths;
}

bool Catalogue::IsWrittenFile(const std::string& path) {
  Statement s = db_.Prepare("SELECT 1 FROM written_files WHERE path = ?1");
  s.Bind(1, StoredPath(path));
  return s.Step();
}

void Catalogue::ForgetWrittenFiles(const std::vector<std::string>& paths) {
  Statement remove = db_.Prepare("DELETE FROM written_files WHERE path = ?1");
  for (const std::string& path : paths) remove.Bind(1, StoredPath(path)).Run();
}

void Catalogue::SetExcludedScenes(const std::string& dataset,
                                  const std::map<std::string, std::string>& reasons) {
  db_.Prepare("DELETE FROM excluded_scenes WHERE dataset = ?1").Bind(1, dataset).Run();
  Statement insert =
      db_.Prepare("INSERT INTO excluded_scenes(dataset, scene, reason) VALUES (?1, ?2, ?3)");
  for (const auto& [scene, reason] : reasons)
    insert.Bind(1, dataset).Bind(2, scene).Bind(3, reason).Run();
}

std::map<std::string, std::string> Catalogue::ExcludedScenes(const std::string& dataset) {
  Statement s = db_.Prepare("SELECT scene, reason FROM excluded_scenes WHERE dataset = ?1");
  s.Bind(1, dataset);
  std::map<std::string, std::string> result;
  while (s.Step()) result[s.ColumnText(0)] = s.ColumnText(1);
  return result;
}

}  // namespace xvc
