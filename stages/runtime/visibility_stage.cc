#include <spdlog/spdlog.h>

#include <chrono>
#include <filesystem>

#include "geometry/embree_scene.h"
#include "geometry/error.h"
#include "geometry/mesh.h"
#include "stages/runtime/stages.h"

namespace xvc {
namespace fs = std::filesystem;

std::string VisibilityStageOptions::Check() const {
  if (model != "auto" && model != "mesh")
    return "--model must be auto or mesh, got '" + model + "'";
  return mesh.Check();
}

nlohmann::json VisibilityStageOptions::ToJson() const {
  return {{"model", model},
          {"mesh",
           {{"tolerance_abs_m", mesh.tolerance_abs_m},
            {"tolerance_rel", mesh.tolerance_rel},
            {"min_depth_m", mesh.min_depth_m},
            {"max_depth_m", mesh.max_depth_m},
            {"border_px", mesh.border_px}}}};
}

StageSummary RunVisibility(const VisibilityStageOptions& options,
                           const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue);
  StageContext context{"visibility", "ingest", options.ToJson(), common, {}};
  int not_eligible = 0;
  const std::vector<WorkUnit> units =
      SelectUnits(context, catalogue.Scenes(common.dataset), &not_eligible);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;
  std::map<int64_t, SceneRecord> scenes;
  for (const SceneRecord& s : catalogue.Scenes()) scenes[s.scene_id] = s;

  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const DatasetRecord& dataset = datasets.at(unit.dataset);
        const SceneRecord& scene = scenes.at(unit.scene_id);
        const std::string model =
            options.model == "auto" ? "mesh" : options.model;  // arkitscenes -> mesh
        if (model == "mesh" && dataset.kind != "arkitscenes") {
          throw std::runtime_error("dataset kind '" + dataset.kind +
                                   "' has no mesh for --model mesh");
        }
        if (scene.geometry_path.empty())
          throw std::runtime_error("scene has no mesh recorded (was it ingested?)");
        const auto start = std::chrono::steady_clock::now();
        const TriangleMesh mesh = ReadPly((fs::path(dataset.root) / scene.geometry_path).string());
        if (mesh.faces.empty())
          throw DataError((fs::path(dataset.root) / scene.geometry_path).string(), "",
                          "mesh has no faces");
        const EmbreeScene embree(mesh);
        const std::vector<ImageRecord> images = catalogue.Images(unit.scene_id);
        std::vector<FrameView> views;
        for (const ImageRecord& image : images)
          views.push_back({image.Pinhole(), image.cam_from_world});
        MeshVisibilityOptions mesh_options = options.mesh;
        mesh_options.num_threads = common.threads;
        const uint64_t rays_before = VisibilityRaysCast();
        Progress progress("visibility " + unit.name + " frames", static_cast<int64_t>(views.size()),
                          common.progress);
        const auto sets = VisibleVerticesPerFrame(embree, mesh.vertices_in_world, views,
                                                  mesh_options, [&progress] { progress.Tick(); });
        progress.Finish();
        const uint64_t rays = VisibilityRaysCast() - rays_before;
        const double seconds =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        std::vector<std::pair<int64_t, VisibleSet>> rows;
        size_t total_visible = 0;
        for (size_t i = 0; i < images.size(); ++i) {
          rows.emplace_back(images[i].image_id, sets[i]);
          total_visible += sets[i].size();
        }
        char message[256];
        std::snprintf(message, sizeof(message),
                      "%zu frames, %zu vertices, %.0f visible per frame, %.2f M rays, %.1f s",
                      images.size(), mesh.NumVertices(),
                      images.empty() ? 0.0 : double(total_visible) / images.size(), rays / 1e6,
                      seconds);
        const std::string text = message;
        return [rows = std::move(rows), text, scene_id = unit.scene_id](Catalogue& c) {
          c.ReplaceVisibility(scene_id, rows);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  return summary;
}

}  // namespace xvc
