#include <spdlog/spdlog.h>

#include <filesystem>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/catalogue/json_text.h"
#include "stages/manifest/manifest.h"
#include "stages/mining/sfm_ingest.h"
#include "stages/mining/stages.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

// One work unit of a manifest: its scene name, folder and (SfM kinds) model.
struct IngestUnit {
  std::string scene;
  SfmUnit sfm;  // unused for arkitscenes
};

std::vector<IngestUnit> ExpandManifest(const DatasetManifest& manifest) {
  std::vector<IngestUnit> units;
  for (const std::string& folder : manifest.scenes) {
    if (manifest.kind == "arkitscenes") {
      units.push_back({folder, {}});
    } else {
      for (const SfmUnit& u : ExpandSfmScene(manifest, folder)) units.push_back({u.scene, u});
    }
  }
  return units;
}

// Reads an ARKitScenes video folder into image records.
UnitWriter ArkitScenesUnit(const DatasetManifest& manifest, const WorkUnit& unit,
                           const ArkitScenesOptions& options) {
  const std::string scene_dir = (fs::path(manifest.root) / unit.scene).string();
  const ArkitScene scene = ReadArkitScene(scene_dir, unit.scene, options);
  std::vector<ImageRecord> images;
  for (const ArkitFrame& frame : scene.frames) {
    ImageRecord image;
    image.path = unit.scene + "/" + frame.image_path;
    image.width = frame.camera.width;
    image.height = frame.camera.height;
    image.camera_model = "PINHOLE";
    image.params = {frame.camera.fx, frame.camera.fy, frame.camera.cx, frame.camera.cy};
    image.cam_from_world = frame.cam_from_world;
    image.timestamp_s = frame.timestamp_s;
    image.session = unit.scene;
    images.push_back(image);
  }
  const nlohmann::json info = {{"frames_listed", scene.frames_listed},
                               {"frames_without_pose", scene.frames_without_pose},
                               {"frames_without_intrinsics", scene.frames_without_intrinsics},
                               {"frames_subsampled_away", scene.frames_subsampled_away},
                               {"frames_kept", scene.frames.size()}};
  const std::string geometry = unit.scene + "/" + scene.mesh_path;
  const std::string message =
      std::to_string(images.size()) + " frames kept of " + std::to_string(scene.frames_listed) +
      " (" + std::to_string(scene.frames_without_pose) + " without pose, " +
      std::to_string(scene.frames_without_intrinsics) + " without intrinsics, " +
      std::to_string(scene.frames_subsampled_away) + " subsampled away)";
  return [=, name = manifest.name](Catalogue& c) {
    c.UpsertScene(c.FindDataset(name)->dataset_id, unit.scene, unit.scene, geometry);
    c.ReplaceImages(unit.scene_id, images);
    c.SetSceneInfo(unit.scene_id, JsonText(info));
    return message;
  };
}

// xvc-sfm ran before any catalogue existed: its run (from the scene's summary.json) becomes the
// unit's "sfm" row of the stage-runs table, so that the report's table and provenance show the
// COLMAP step and its configuration. A model xvc-sfm did not make has no such row (an earlier
// one goes). Nothing downstream depends on the row (the hash of the model's files does that).
void RecordSfmRun(Catalogue* catalogue, const std::string& unit, const nlohmann::json& sfm_run) {
  if (!sfm_run.is_object()) {
    catalogue->db()
        .Prepare("DELETE FROM stage_runs WHERE stage = 'sfm' AND unit = ?1")
        .Bind(1, unit)
        .Run();
    return;
  }
  StageRunRecord run;
  run.stage = "sfm";
  run.unit = unit;
  run.config = JsonText(sfm_run["config"]);
  run.config_hash = HashHex(run.config);
  run.started = sfm_run["started"].get<std::string>();
  run.finished = sfm_run["finished"].get<std::string>();
  run.status = "done";
  run.message = std::to_string(sfm_run["photos"].get<int64_t>()) + " photos given to COLMAP, " +
                std::to_string(sfm_run["unregistered"].get<int64_t>()) + " not registered";
  if (sfm_run.contains("models"))
    run.message += "; " + std::to_string(sfm_run["models"].get<int64_t>()) + " sub-models";
  if (sfm_run.contains("registered") && sfm_run.contains("points"))
    run.message += ", largest " + std::to_string(sfm_run["registered"].get<int64_t>()) +
                   " images and " + std::to_string(sfm_run["points"].get<int64_t>()) + " points";
  run.run_token = NewRunToken();
  catalogue->RecordStageRun(run);
}

UnitWriter SfmUnitWriter(const DatasetManifest& manifest, const WorkUnit& unit, const SfmUnit& sfm,
                         const SfmIngestOptions& options) {
  IngestedScene scene = ReadSfmUnit(manifest, sfm, options);
  const std::string message =
      std::to_string(scene.images.size()) + " images from " +
      (sfm.kapture_roots.empty() ? sfm.model_path
                                 : std::to_string(sfm.kapture_roots.size()) + " kapture roots");
  // A scene group has no single geometry file: its 3D points and tracks are per root (frustum
  // visibility and image matching need none).
  const std::string geometry = sfm.kapture_roots.empty() ? sfm.model_path : "";
  return [=, name = manifest.name, scene = std::move(scene)](Catalogue& c) {
    c.UpsertScene(c.FindDataset(name)->dataset_id, unit.scene, sfm.scene_path, geometry);
    c.ReplaceImages(unit.scene_id, scene.images);
    c.SetSceneInfo(unit.scene_id, JsonText(scene.info));
    RecordSfmRun(&c, unit.name, scene.sfm_run);
    return message;
  };
}

}  // namespace

std::string IngestOptions::Check() const {
  if (manifests.empty()) return "at least one --manifest is required";
  if (const std::string problem = sfm.Check(); !problem.empty()) return problem;
  return arkitscenes.Check();
}

nlohmann::json IngestOptions::ToJson() const {
  const ArkitScenesOptions& a = arkitscenes;
  return {{"arkitscenes",
           {{"frames_asset", a.frames_asset},
            {"subsampling", ToString(a.subsampling)},
            {"stride", a.stride},
            {"min_translation_m", a.min_translation_m},
            {"min_rotation_deg", a.min_rotation_deg},
            {"max_pose_gap_s", a.max_pose_gap_s},
            {"max_extrapolation_s", a.max_extrapolation_s},
            {"check_images", a.check_images}}},
          {"sfm",
           {{"check_images", sfm.check_images},
            {"session_gap_s", sfm.session_gap_s},
            {"streetview_fov_deg", sfm.streetview_fov_deg}}}};
}

StageSummary RunIngest(const IngestOptions& options, const CommonStageOptions& common) {
  // Read every manifest first: a wrong manifest stops the stage before anything is written.
  std::vector<DatasetManifest> manifests;
  for (const std::string& path : options.manifests) manifests.push_back(ReadManifest(path));

  Catalogue catalogue(common.catalogue);
  StageSummary total;
  for (const DatasetManifest& manifest : manifests) {
    StageContext context{"ingest", "", options.ToJson(), common, {}};
    context.config["dataset"] = {
        {"name", manifest.name}, {"kind", manifest.kind}, {"root", manifest.root}};
    const std::vector<IngestUnit> expanded = ExpandManifest(manifest);
    std::map<std::string, SfmUnit> sfm_units;
    for (const IngestUnit& u : expanded) sfm_units[u.scene] = u.sfm;
    context.input_fingerprint = [&](const WorkUnit& unit) {
      const fs::path root(manifest.root);
      if (manifest.kind == "arkitscenes") {
        const fs::path dir = root / unit.scene;
        return FilesFingerprint(
            {(dir / "lowres_wide.traj").string(), (dir / (unit.scene + "_3dod_mesh.ply")).string(),
             (dir / options.arkitscenes.frames_asset).string(),
             (dir / (options.arkitscenes.frames_asset + "_intrinsics")).string()});
      }
      const SfmUnit& sfm = sfm_units.at(unit.scene);
      const fs::path model = root / sfm.model_path;
      if (manifest.kind == "kapture") {
        std::vector<std::string> files;
        for (const std::string& kapture_root : sfm.kapture_roots.empty()
                                                   ? std::vector<std::string>{sfm.model_path}
                                                   : sfm.kapture_roots) {
          for (const char* name :
               {"sensors.txt", "rigs.txt", "trajectories.txt", "records_camera.txt"})
            files.push_back((root / kapture_root / "sensors" / name).string());
        }
        return FilesFingerprint(files);
      }
      return FilesFingerprint({(model / "cameras.bin").string(), (model / "images.bin").string(),
                               (model / "cameras.txt").string(), (model / "images.txt").string(),
                               (root / sfm.images_path).string()});
    };
    {
      Transaction transaction(&catalogue.db());
      const int64_t dataset_id =
          catalogue.UpsertDataset(manifest.name, manifest.kind, manifest.root);
      // Excluded scenes (benchmark test scenes, exclude_scenes) are never mined: recorded for the
      // report, and removed with everything computed from them if an earlier run ingested them.
      catalogue.SetExcludedScenes(manifest.name, manifest.excluded);
      // Provenance for the report: the manifest this dataset was last ingested from, as written
      // (not part of the units' configuration: moving a manifest redoes nothing).
      catalogue.db()
          .Prepare(
              "INSERT INTO meta(key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET "
              "value = excluded.value")
          .Bind(1, "manifest:" + manifest.name)
          .Bind(2, JsonText({{"path", fs::absolute(manifest.path).lexically_normal().string()},
                             {"text", ReadFileToString(manifest.path)}}))
          .Run();
      for (const auto& [folder, reason] : manifest.excluded)
        SPDLOG_INFO("{}/{}: not mined: {}", manifest.name, folder, reason);
      for (const SceneRecord& scene : catalogue.Scenes(manifest.name)) {
        const std::string folder = scene.name.substr(0, scene.name.find('/'));
        if (!manifest.excluded.count(folder) || !UnitSelected(common, manifest.name, scene.name))
          continue;
        SPDLOG_WARN("{}: now excluded ({}); its images, pairs and crops are removed from {}",
                    scene.Unit(), manifest.excluded.at(folder), catalogue.path());
        catalogue.db()
            .Prepare("DELETE FROM scenes WHERE scene_id = ?1")
            .Bind(1, scene.scene_id)
            .Run();
        catalogue.db()
            .Prepare("DELETE FROM stage_runs WHERE unit = ?1")
            .Bind(1, scene.Unit())
            .Run();
      }
      // Only this invocation's units get a row: a shard's catalogue holds its own scenes and no
      // others.
      for (const IngestUnit& u : expanded) {
        if (UnitSelected(common, manifest.name, u.scene))
          catalogue.EnsureScene(dataset_id, u.scene, u.scene);
      }
      transaction.Commit();
    }
    std::vector<SceneRecord> scenes;
    for (SceneRecord& scene : catalogue.Scenes(manifest.name)) {
      if (!sfm_units.count(scene.name)) continue;
      // Ingest reconsiders every scene of the manifest, failed ones included.
      scene.failed_stage = scene.status == "ok" ? "" : "ingest";
      scenes.push_back(scene);
    }
    int not_eligible = 0;
    const std::vector<WorkUnit> units = SelectUnits(context, scenes, &not_eligible);
    const StageSummary summary =
        RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
          if (manifest.kind == "arkitscenes")
            return ArkitScenesUnit(manifest, unit, options.arkitscenes);
          return SfmUnitWriter(manifest, unit, sfm_units.at(unit.scene), options.sfm);
        });
    total.units += summary.units;
    total.done += summary.done;
    total.skipped += summary.skipped;
    total.failed += summary.failed;
    total.not_eligible += not_eligible;
    total.seconds += summary.seconds;
    for (const auto& [reason, count] : summary.failure_reasons)
      total.failure_reasons[reason] += count;
  }
  return total;
}

}  // namespace xvc
