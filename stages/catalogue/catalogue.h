#pragma once
// The catalogue: one SQLite file per workflow run (or per shard), the public interface of xvc's
// results. docs/catalogue.md documents every table and column for people who query it with
// `sqlite3`.
//
// WAL journal, foreign keys on, a schema version in `meta` with forward migrations. Work units are
// scenes, named "<dataset>/<scene>"; a stage writes all its results for one unit and the unit's
// `stage_runs` row in a single transaction (see stage.h), so a killed process never leaves half a
// scene.

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "cropping/crops.h"
#include "geometry/camera.h"
#include "geometry/camera_models.h"
#include "geometry/pose.h"
#include "pairing/overlap.h"
#include "stages/catalogue/sqlite.h"

namespace xvc {

// The dataset kind of crops imported from a crops_release.txt (xvc-import-crops).
inline constexpr const char* kImportedCropsKind = "crops-release";

struct DatasetRecord {
  int64_t dataset_id = 0;
  std::string name;  // unique within a catalogue, e.g. "arkitscenes-demo"
  std::string kind;  // arkitscenes | colmap | megadepth | kapture | streetview
  std::string root;  // absolute path of the dataset root; image paths are relative to it
};

struct SceneRecord {
  int64_t scene_id = 0;
  int64_t dataset_id = 0;
  std::string dataset;         // the dataset's name (joined)
  std::string name;            // e.g. the ARKitScenes video id
  std::string path;            // scene folder relative to the dataset root
  std::string geometry_path;   // the mesh / model relative to the dataset root ("" when none)
  std::string status;          // "ok" or "failed"
  std::string failed_stage;    // the stage that failed it, "" when ok
  std::string failure_reason;  // the error message, "" when ok
  std::string info;            // JSON with the reader's counts (frames listed, dropped, ...)
  std::string dataset_kind;    // the dataset's kind (joined)

  std::string Unit() const { return dataset + "/" + name; }
};

struct ImageRecord {
  int64_t image_id = 0;
  int64_t scene_id = 0;
  std::string path;           // relative to the dataset root
  int width = 0, height = 0;  // pixels
  std::string camera_model = "PINHOLE";
  std::vector<double> params;  // COLMAP order for the model (PINHOLE: fx fy cx cy)
  Rigid3d cam_from_world;
  double timestamp_s = 0;  // capture time when known, else 0
  std::string session;     // capture session (the scene for ARKitScenes)

  PinholeCamera Pinhole() const;  // fx fy cx cy from params (PINHOLE / SIMPLE_PINHOLE)
  CameraIntrinsics Intrinsics() const { return {camera_model, width, height, params}; }
};

struct PairRecord {
  int64_t pair_id = 0;
  int64_t scene_id = 0;
  int64_t image1_id = 0, image2_id = 0;  // image1_id < image2_id
  double iou = 0, angle_deg = 0, score = 0;
  bool selected = false;
};

// The crop stage's outcome for one selected pair.
struct CropPairRecord {
  int64_t pair_id = 0;
  std::string status;  // "ok" (crops found) or "skipped"
  std::string reason;  // why skipped: a short, countable text
  std::string source;  // geometry | matching | imported
  int rotation_deg = 0;
  double rotation_estimate_deg = 0;
  int num_correspondences = 0;
  // True when the crops' image 1 is the pair's image2_id (imported pairs keep their file's order
  // while pairs store image1_id < image2_id).
  bool reversed = false;
  int num_verified = 0;   // correspondences that are verified evidence (tracks, verified matches)
  int shared_tracks = 0;  // 3D points of the SfM model both images observe (0 without a model)
};

struct CropRecord {
  int64_t crop_id = 0, pair_id = 0;
  CropRect rect1, rect2;  // pixels in image 1 and image 2 of the pair, right/bottom exclusive
  int rotation_deg = 0;   // crop 2 is turned counter-clockwise by this when extracted
  double quality = 0;     // inlier share of the crop fit (1 for imported crops)
  int support = 0;        // correspondences inside crop 1
  std::optional<double> true_share;  // ground-truth share (rendered scenes), see docs/catalogue.md
  std::string path1, path2;          // the extracted JPEGs (absolute), "" until extracted
  // Held-out SfM observations (see cropping/tracks.h): precision = share of the co-visible
  // observations in crop 1 whose image-2 observation lies in crop 2; covisible = share of crop 1's
  // observations that image 2 observes at all; count = co-visible observations scored.
  std::optional<double> track_precision, track_covisible;
  int track_count = 0;
  std::optional<double> angle_deg;  // fitted in-plane rotation before the quarter turn
  // The same held-out observations of image 1 (all of them, co-visible or not) with their 3D
  // points projected into image 2 by the model's pose and camera: precision = share of those in
  // view of image 2 that land in crop 2; count = those in view.
  std::optional<double> projected_precision;
  int projected_count = 0;
};

// A crop pair with both files extracted, as xvc-train reads it.
struct ExtractedCropPair {
  std::string path1, path2;  // the extracted JPEGs (absolute)
  std::string dataset;       // the dataset's name
};

struct StageRunRecord {
  int64_t run_id = 0;
  std::string stage;
  std::string unit;
  std::string config_hash;  // hash of the effective configuration and the upstream run it consumed
  std::string config;       // effective configuration, JSON
  std::string started, finished;  // ISO 8601 UTC
  std::string status;             // "done" or "failed"
  std::string message;            // the failure reason, or a short summary
  std::string run_token;  // random, unique per run: what downstream unit hashes record as input
};

class Catalogue {
 public:
  static constexpr int kSchemaVersion = 6;

  // kCreate: ingest and import start catalogues; kExisting: every later stage, so that a mistyped
  // --catalogue is an error naming the path instead of an empty new file and "0 units".
  // kReadOnly: readers (the report), which work on a catalogue on read-only media or owned by
  // someone else; it must be at kSchemaVersion already (migrating writes).
  enum class OpenMode { kCreate, kExisting, kReadOnly };

  // Opens (or, with kCreate, creates) the catalogue and migrates it to kSchemaVersion. Throws when
  // the file is missing (kExisting, kReadOnly), newer than this build or not an xvc catalogue, and
  // with kReadOnly when it is older.
  explicit Catalogue(const std::string& path, OpenMode mode = OpenMode::kCreate);

  Database& db() { return db_; }
  const std::string& path() const { return db_.path(); }
  // The paths of files xvc wrote (extracted crops, written_files) are stored relative to the
  // catalogue's folder, so that a catalogue moved together with its crops still finds them. The
  // API takes and returns absolute paths; these convert (SQL: xvc_store, xvc_resolve, and
  // xvc_rebase(stored, other_folder) for paths another catalogue stored).
  std::string StoredPath(const std::string& path) const;
  std::string ResolvedPath(const std::string& stored) const;
  const std::string& folder() const { return folder_; }
  int SchemaVersion();

  int64_t UpsertDataset(const std::string& name, const std::string& kind, const std::string& root);
  std::optional<DatasetRecord> FindDataset(const std::string& name);
  std::vector<DatasetRecord> Datasets();

  // Creates the scene if needed; updates its path and geometry path; returns its id.
  int64_t UpsertScene(int64_t dataset_id, const std::string& name, const std::string& path,
                      const std::string& geometry_path);
  // Creates the scene when missing; leaves an existing one untouched. Returns its id.
  int64_t EnsureScene(int64_t dataset_id, const std::string& name, const std::string& path);
  void SetSceneStatus(int64_t scene_id, const std::string& status, const std::string& failed_stage,
                      const std::string& reason);
  void SetSceneInfo(int64_t scene_id, const std::string& info_json);
  // All scenes (of one dataset when `dataset` is non-empty), ordered by dataset then name.
  std::vector<SceneRecord> Scenes(const std::string& dataset = "");

  // Replaces the scene's images (their visibility and pairs go with them, by cascade). Ids are
  // assigned in the given order. Returns the new ids.
  std::vector<int64_t> ReplaceImages(int64_t scene_id, const std::vector<ImageRecord>& images);
  std::vector<ImageRecord> Images(int64_t scene_id);

  // Per-image visible point sets, stored as compressed blobs (delta + varint), see
  // docs/catalogue.md.
  void ReplaceVisibility(int64_t scene_id, const std::vector<std::pair<int64_t, VisibleSet>>& sets);
  std::map<int64_t, VisibleSet> Visibility(int64_t scene_id);

  void ReplacePairs(int64_t scene_id, const std::vector<PairRecord>& pairs);
  std::vector<PairRecord> Pairs(int64_t scene_id);
  // Marks exactly these pairs of the scene as selected (all others 0).
  void SetSelected(int64_t scene_id, const std::vector<int64_t>& pair_ids);

  // Replaces the crop results of the scene's pairs.
  void ReplaceCrops(int64_t scene_id, const std::vector<CropPairRecord>& pairs,
                    const std::vector<CropRecord>& crops);
  std::vector<CropRecord> Crops(int64_t scene_id);  // by crop id
  std::vector<CropPairRecord> CropPairs(int64_t scene_id);
  // Sets path1 and path2 of these crops.
  void SetCropPaths(const std::vector<CropRecord>& crops);

  // The crops of selected pairs with both files extracted and quality >= min_quality, ordered by
  // their image-1 file.
  std::vector<ExtractedCropPair> ExtractedCropPairs(double min_quality);

  // Files xvc wrote (absolute paths in and out), recorded before they are written, so that cleaning
  // up may remove what xvc wrote and nothing else. `dataset`/`scene` name the unit that wrote them.
  void RecordWrittenFiles(const std::string& dataset, const std::string& scene,
                          const std::vector<std::string>& paths);
  // The recorded files whose path starts with `prefix`, of one unit (both names non-empty) or of
  // all units (both empty).
  std::vector<std::string> WrittenFiles(const std::string& prefix, const std::string& dataset = "",
                                        const std::string& scene = "");
  bool IsWrittenFile(const std::string& path);
  void ForgetWrittenFiles(const std::vector<std::string>& paths);

  // The scenes a dataset's manifest excluded (benchmark test scenes, exclude_scenes) and why.
  void SetExcludedScenes(const std::string& dataset,
                         const std::map<std::string, std::string>& reasons);
  std::map<std::string, std::string> ExcludedScenes(const std::string& dataset);

  std::optional<StageRunRecord> FindStageRun(const std::string& stage, const std::string& unit);
  void RecordStageRun(const StageRunRecord& run);

 private:
  void Migrate();
  void RegisterPathFunctions();
  Database db_;
  std::string folder_;  // absolute, the catalogue file's folder
};

// Delta + LEB128 varint coding of a sorted id list (the visibility blobs).
std::vector<uint8_t> EncodeSortedIds(const VisibleSet& ids);
VisibleSet DecodeSortedIds(const std::vector<uint8_t>& blob);

// Current UTC time as ISO 8601 with milliseconds.
std::string NowIso8601();

}  // namespace xvc
