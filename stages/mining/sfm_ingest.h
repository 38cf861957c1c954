#pragma once
// Ingest of the SfM-style dataset kinds (datasets.md §2, §4):
//   megadepth: <root>/<scene>/images/<name>, one unit per sub-model
//   <root>/<scene>/sparse/manhattan/<k>/,
//              named "<scene>/<k>";
//   colmap:    <root>/<scene>/images/<name> with the model in <scene>/sparse/ (one unit "<scene>")
//   or in
//              <scene>/sparse/<k>/ (one unit "<scene>/<k>" each);
//   kapture:   <root>/<scene>/ is a kapture root (sensors/, reconstruction/), one unit "<scene>";
//   images are
//              sensors/records_data/<path>; cameras on rigs get rig pose x sensor_from_rig. A
//              manifest's scene_groups make one unit of several kapture roots (a building's
//              mapping and query sessions): images "<kapture root>/sensors/records_data/<path>",
//              sessions "<kapture root>#<n>", so pairs across roots are cross-session.
// The capture session of a kapture image: images sorted by timestamp start a new session after a
// gap longer than `session_gap_s`; timestamps are taken as microseconds above 1e14, milliseconds
// above 1e11, else seconds (NAVER's IndoorVL uses 16-digit microseconds). COLMAP and MegaDepth
// images get the unit as their session.

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "stages/catalogue/catalogue.h"
#include "stages/manifest/manifest.h"

namespace xvc {

struct SfmIngestOptions {
  bool check_images = true;  // verify each image's header and that its size matches its camera
  double session_gap_s =
      600.0;  // kapture: a longer gap between consecutive images starts a new session

  double streetview_fov_deg = 60.0;  // 3D Street View: horizontal field of view (not in the data)

  std::string Check() const;
};

struct SfmUnit {
  std::string scene;       // unit's scene name, e.g. "0000/1"
  std::string scene_path;  // relative to the root
  std::string
      model_path;  // relative to the root: the COLMAP model folder or the kapture root ("" if none)
  std::string images_path;  // relative to the root
  // kapture scene groups: every kapture root of the scene (model_path is the first); empty for a
  // scene of one root.
  std::vector<std::string> kapture_roots;
};

// The units of one manifest scene folder. A folder without any model yields one unit with an empty
// model_path (it fails at ingest with that reason).
std::vector<SfmUnit> ExpandSfmScene(const DatasetManifest& manifest, const std::string& folder);

struct IngestedScene {
  std::vector<ImageRecord> images;
  nlohmann::json info;
  // xvc-sfm's record of the COLMAP run that made the model (its configuration; when it started
  // and finished, in all and per step; what it registered), from <scene>/.xvc-sfm/summary.json;
  // null for a model xvc-sfm did not make. Ingest records it as the unit's "sfm" stage run.
  nlohmann::json sfm_run;
};

// Reads one unit. Throws DataError for a missing or malformed model, an image missing on disk,
// truncated, or of a size that disagrees with its camera (with check_images).
IngestedScene ReadSfmUnit(const DatasetManifest& manifest, const SfmUnit& unit,
                          const SfmIngestOptions& options);

}  // namespace xvc
