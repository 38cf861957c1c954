#include <spdlog/spdlog.h>

#include <chrono>
#include <filesystem>

#include "geometry/colmap.h"
#include "geometry/embree_scene.h"
#include "geometry/error.h"
#include "geometry/kapture.h"
#include "geometry/mesh.h"
#include "stages/mining/stages.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

std::string ModelFor(const std::string& requested, const std::string& kind) {
  if (requested != "auto") return requested;
  if (kind == "arkitscenes") return "mesh";
  if (kind == "colmap" || kind == "megadepth") return "balls";
  if (kind == "kapture") return "frustum";
  if (kind == "streetview") return "pseudo";
  throw std::runtime_error("no visibility model for dataset kind '" + kind + "'");
}

// The 3D points of an SfM scene: COLMAP points in increasing POINT3D_ID order, or kapture's
// points3d.txt rows.
std::vector<Eigen::Vector3f> LoadScenePoints(const DatasetRecord& dataset,
                                             const SceneRecord& scene) {
  const std::string path = (fs::path(dataset.root) / scene.geometry_path).string();
  std::vector<Eigen::Vector3f> points;
  if (dataset.kind == "kapture") {
    for (const auto& p : ReadKapture(path).points3d) points.push_back(p.cast<float>());
  } else if (dataset.kind == "colmap" || dataset.kind == "megadepth") {
    for (const auto& [id, p] : ReadColmapModel(path).points) points.push_back(p.xyz.cast<float>());
  } else {
    throw std::runtime_error("dataset kind '" + dataset.kind +
                             "' has no 3D points for --model balls");
  }
  if (points.size() < 2)
    throw DataError(path, "", "fewer than two 3D points: nothing to build balls from");
  return points;
}

}  // namespace

std::string VisibilityStageOptions::Check() const {
  if (model != "auto" && model != "mesh" && model != "balls" && model != "frustum" &&
      model != "pseudo")
    return "--model must be auto, mesh, balls, frustum or pseudo, got '" + model + "'";
  if (const std::string problem = pseudo.cloud.Check(); !problem.empty()) return problem;
  if (!(pseudo.ball_radius_m > 0)) return "pseudo ball radius must be > 0";
  if (!(pseudo.max_distance_m >= 0)) return "pseudo max distance must be >= 0";
  if (const std::string problem = frustum.Check(); !problem.empty()) return problem;
  if (const std::string problem = balls.Check(); !problem.empty()) return problem;
  return mesh.Check();
}

nlohmann::json VisibilityStageOptions::ToJson() const {
  return {{"model", model},
          {"mesh",
           {{"tolerance_abs_m", mesh.tolerance_abs_m},
            {"tolerance_rel", mesh.tolerance_rel},
            {"min_depth_m", mesh.min_depth_m},
            {"max_depth_m", mesh.max_depth_m},
            {"border_px", mesh.border_px}}},
          {"balls",
           {{"radius_m", balls.radius_m},
            {"radius_nn", balls.radius_nn},
            {"margin_radii", balls.margin_radii},
            {"min_depth", balls.min_depth},
            {"border_px", balls.border_px}}},
          {"pseudo",
           {{"width_m", pseudo.cloud.width_m},
            {"height_m", pseudo.cloud.height_m},
            {"columns", pseudo.cloud.columns},
            {"rows", pseudo.cloud.rows},
            {"ball_radius_m", pseudo.ball_radius_m},
            {"max_distance_m", pseudo.max_distance_m}}},
          {"frustum",
           {{"far_m", frustum.far_m},
            {"samples_per_frustum", frustum.samples_per_frustum},
            {"seed", frustum.seed}}}};
}

StageSummary RunVisibility(const VisibilityStageOptions& options,
                           const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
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
        const std::string model = ModelFor(options.model, dataset.kind);
        if (model == "mesh" && dataset.kind != "arkitscenes")
          throw std::runtime_error("dataset kind '" + dataset.kind +
                                   "' has no mesh for --model mesh");
        // Frustums need only the cameras; a kapture scene group has no single geometry file.
        if (scene.geometry_path.empty() && model != "pseudo" && model != "frustum")
          throw std::runtime_error(
              "scene has no geometry recorded (was it ingested? a kapture scene group has no "
              "single point cloud: use --model frustum)");
        const auto start = std::chrono::steady_clock::now();
        const std::vector<ImageRecord> images = catalogue.Images(unit.scene_id);
        Progress progress("visibility " + unit.name + " images",
                          static_cast<int64_t>(images.size()), common.progress);
        const uint64_t rays_before = VisibilityRaysCast();
        std::vector<std::vector<uint32_t>> sets;
        size_t num_points = 0;
        std::string details;
        if (model == "mesh") {
          const std::string path = (fs::path(dataset.root) / scene.geometry_path).string();
          const TriangleMesh mesh = ReadPly(path);
          if (mesh.faces.empty()) throw DataError(path, "", "mesh has no faces");
          const EmbreeScene embree(mesh);
          std::vector<FrameView> views;
          for (const ImageRecord& image : images)
            views.push_back({image.Pinhole(), image.cam_from_world});
          MeshVisibilityOptions mesh_options = options.mesh;
          mesh_options.num_threads = common.threads;
          sets = VisibleVerticesPerFrame(embree, mesh.vertices_in_world, views, mesh_options,
                                         [&progress] { progress.Tick(); });
          num_points = mesh.NumVertices();
          details = std::to_string((VisibilityRaysCast() - rays_before) / 1000) + " k rays";
        } else if (model == "frustum") {
          std::vector<CameraView> views;
          for (const ImageRecord& image : images)
            views.push_back({image.Intrinsics(), image.cam_from_world});
          size_t samples = 0;
          FrustumOptions frustum = options.frustum;
          frustum.num_threads = common.threads;
          sets = FrustumSampleSets(views, frustum, &samples);
          for (size_t i = 0; i < images.size(); ++i) progress.Tick();
          num_points = samples;
          char text[64];
          std::snprintf(text, sizeof(text), "far %.3g", options.frustum.far_m);
          details = text;
        } else if (model == "pseudo") {
          // 3D Street View: 7 x 11 balls on a 10 x 6 m grid per target (targets from ingest).
          if (dataset.kind != "streetview")
            throw std::runtime_error("--model pseudo needs a streetview dataset, not '" +
                                     dataset.kind + "'");
          const nlohmann::json info = nlohmann::json::parse(scene.info);
          std::vector<Eigen::Vector3f> points;
          for (const auto& [id, t] : info.at("targets").items()) {
            const Eigen::Vector3d target(t[0].get<double>(), t[1].get<double>(),
                                         t[2].get<double>());
            const Eigen::Vector3d normal(t[3].get<double>(), t[4].get<double>(),
                                         t[5].get<double>());
            const auto cloud = PseudoPointCloud(target, normal, options.pseudo.cloud);
            points.insert(points.end(), cloud.begin(), cloud.end());
          }
          if (points.empty()) throw std::runtime_error("scene has no Street View targets");
          BallVisibilityOptions ball_options = options.balls;
          ball_options.num_threads = common.threads;
          ball_options.radius_m = options.pseudo.ball_radius_m;
          ball_options.max_distance = options.pseudo.max_distance_m;
          const BallScene balls(points, options.pseudo.ball_radius_m);
          std::vector<CameraView> views;
          for (const ImageRecord& image : images)
            views.push_back({image.Intrinsics(), image.cam_from_world});
          sets = VisiblePointsPerView(balls, points, views, ball_options,
                                      [&progress] { progress.Tick(); });
          num_points = points.size();
          char text[96];
          std::snprintf(text, sizeof(text), "%zu targets, ball radius %.3g m, within %.3g m",
                        info.at("targets").size(), options.pseudo.ball_radius_m,
                        options.pseudo.max_distance_m);
          details = text;
        } else {
          const std::vector<Eigen::Vector3f> points = LoadScenePoints(dataset, scene);
          BallVisibilityOptions ball_options = options.balls;
          ball_options.num_threads = common.threads;
          const double radius = BallRadius(points, ball_options);
          const BallScene balls(points, radius);
          std::vector<CameraView> views;
          for (const ImageRecord& image : images)
            views.push_back({image.Intrinsics(), image.cam_from_world});
          sets = VisiblePointsPerView(balls, points, views, ball_options,
                                      [&progress] { progress.Tick(); });
          num_points = points.size();
          char text[64];
          std::snprintf(text, sizeof(text), "ball radius %.4g", radius);
          details = text;
        }
        progress.Finish();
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
                      "%s model: %zu images, %zu points, %.0f visible per image, %s, %.1f s",
                      model.c_str(), images.size(), num_points,
                      images.empty() ? 0.0 : double(total_visible) / images.size(), details.c_str(),
                      seconds);
        return [rows = std::move(rows), text = std::string(message),
                scene_id = unit.scene_id](Catalogue& c) {
          c.ReplaceVisibility(scene_id, rows);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  return summary;
}

}  // namespace xvc
