// xvc-visibility: the visible point set of every image (mesh vertices by Embree ray casts for
// ARKitScenes).
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app("Per-image visible sets: mesh vertices inside the image and not occluded (Embree).",
               "visibility");
  CommonStageOptions common;
  VisibilityStageOptions options;
  AddCommonOptions(&app, &common);
  app.add_option(
      "--model", options.model,
      "Visibility model: auto (by dataset kind), mesh (ARKitScenes), balls (SfM points), "
      "frustum (kapture) or pseudo (3D Street View)");
  app.add_option("--ball-radius-m", options.balls.radius_m,
                 "Balls: absolute radius (0 = relative)");
  app.add_option("--ball-radius-nn", options.balls.radius_nn,
                 "Balls: radius as a multiple of the median nearest-neighbour distance");
  app.add_option("--ball-margin-radii", options.balls.margin_radii,
                 "Balls: the occlusion ray stops this many radii before the point's own ball");
  app.add_option("--tolerance-abs-m", options.mesh.tolerance_abs_m,
                 "Occlusion ray stops this many metres short of the vertex (at least)");
  app.add_option("--tolerance-rel", options.mesh.tolerance_rel,
                 "... or this share of the distance, whichever is larger");
  app.add_option("--min-depth-m", options.mesh.min_depth_m,
                 "Ignore vertices closer than this (camera z)");
  app.add_option("--max-depth-m", options.mesh.max_depth_m,
                 "Ignore vertices farther than this (0 = no limit)");
  app.add_option("--border-px", options.mesh.border_px, "Pixels kept free at each image edge");
  app.add_option("--pseudo-ball-radius-m", options.pseudo.ball_radius_m,
                 "Street View: radius of the pseudo point cloud's balls (m)");
  app.add_option("--pseudo-max-distance-m", options.pseudo.max_distance_m,
                 "Street View: only points this close to a camera count (m, kd-tree; 0 = all)");
  app.add_option("--pseudo-grid-width-m", options.pseudo.cloud.width_m,
                 "Street View: grid width (m)");
  app.add_option("--pseudo-grid-height-m", options.pseudo.cloud.height_m,
                 "Street View: grid height (m)");
  app.add_option("--frustum-far-m", options.frustum.far_m,
                 "Frustum: cut the frustums at this distance");
  app.add_option("--frustum-samples", options.frustum.samples_per_frustum,
                 "Frustum: sample points in a frustum of the median volume (Monte Carlo density)");
  const StageHelp help{
      {"xvc-visibility --catalogue out/catalogue.sqlite",
       "xvc-visibility --catalogue out/catalogue.sqlite --model balls --ball-radius-nn 3"},
      true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-visibility configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunVisibility(options, common);
    SPDLOG_INFO("{}", summary.OneLine("visibility"));
    return summary.ExitCode();
  });
}
