#include <spdlog/spdlog.h>

#include <filesystem>

#include "geometry/error.h"
#include "stages/runtime/manifest.h"
#include "stages/runtime/stages.h"

namespace xvc {
namespace fs = std::filesystem;

std::string IngestOptions::Check() const {
  if (manifests.empty()) return "at least one --manifest is required";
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
            {"check_images", a.check_images}}}};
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
    context.input_fingerprint = [&](const WorkUnit& unit) {
      const fs::path dir = fs::path(manifest.root) / unit.scene;
      return FilesFingerprint(
          {(dir / "lowres_wide.traj").string(), (dir / (unit.scene + "_3dod_mesh.ply")).string(),
           (dir / options.arkitscenes.frames_asset).string(),
           (dir / (options.arkitscenes.frames_asset + "_intrinsics")).string()});
    };
    std::vector<SceneRecord> scenes;
    {
      Transaction transaction(&catalogue.db());
      const int64_t dataset_id =
          catalogue.UpsertDataset(manifest.name, manifest.kind, manifest.root);
      // Only this invocation's units get a row: a shard's catalogue holds its own scenes and no
      // others.
      for (const std::string& scene : manifest.scenes) {
        if (UnitSelected(common, manifest.name, scene))
          catalogue.EnsureScene(dataset_id, scene, scene);
      }
      transaction.Commit();
    }
    for (const SceneRecord& scene : catalogue.Scenes(manifest.name)) {
      if (std::find(manifest.scenes.begin(), manifest.scenes.end(), scene.name) !=
          manifest.scenes.end())
        scenes.push_back(scene);
    }
    // Ingest reconsiders every scene of the manifest, failed ones included.
    for (SceneRecord& scene : scenes) scene.failed_stage = scene.status == "ok" ? "" : "ingest";
    int not_eligible = 0;
    const std::vector<WorkUnit> units = SelectUnits(context, scenes, &not_eligible);
    const StageSummary summary =
        RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
          const std::string scene_dir = (fs::path(manifest.root) / unit.scene).string();
          const ArkitScene scene = ReadArkitScene(scene_dir, unit.scene, options.arkitscenes);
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
          const nlohmann::json info = {
              {"frames_listed", scene.frames_listed},
              {"frames_without_pose", scene.frames_without_pose},
              {"frames_without_intrinsics", scene.frames_without_intrinsics},
              {"frames_subsampled_away", scene.frames_subsampled_away},
              {"frames_kept", scene.frames.size()}};
          const std::string geometry = unit.scene + "/" + scene.mesh_path;
          return [=, &manifest](Catalogue& c) {
            const int64_t dataset_id = c.FindDataset(manifest.name)->dataset_id;
            c.UpsertScene(dataset_id, unit.scene, unit.scene, geometry);
            c.ReplaceImages(unit.scene_id, images);
            c.SetSceneInfo(unit.scene_id, info.dump());
            return std::to_string(images.size()) + " frames kept of " +
                   std::to_string(scene.frames_listed) + " (" +
                   std::to_string(scene.frames_without_pose) + " without pose, " +
                   std::to_string(scene.frames_without_intrinsics) + " without intrinsics, " +
                   std::to_string(scene.frames_subsampled_away) + " subsampled away)";
          };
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
