// xvc-render: renders procedural rooms (or a PLY mesh) into the ARKitScenes raw layout, with ground
// truth.
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/render_stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Render ARKitScenes-format scenes with Embree: frames, depth, .pincam, traj and mesh.",
      "render");
  RenderStageOptions options;
  std::string log_level = "info";
  app.add_option("--root", options.root, "Dataset root to write into (one folder per video id)")
      ->required();
  app.add_option("--layout", options.layout,
                 "arkitscenes (default), stereo (rectified pairs, exact disparity) or flow (two "
                 "frames, exact optical flow)");
  app.add_option("--baseline-m", options.baseline_m,
                 "stereo: the right camera's offset (default 0.1 m)");
  app.add_option(
      "--flow-step-s", options.flow_step_s,
      "flow: the second frame's time after the first on the camera path (default 0.1 s)");
  app.add_option("--scenes", options.scenes, "Video ids to render")->required();
  app.add_option("--mesh", options.mesh,
                 "Render this PLY mesh (with vertex colours) instead of a procedural room");
  app.add_option("--frames", options.frames,
                 "Frames per scene (pairs for --layout stereo or flow)");
  app.add_option("--fps", options.fps, "Frame rate");
  app.add_option("--width", options.width, "vga_wide width");
  app.add_option("--height", options.height, "vga_wide height");
  app.add_option("--focal-share", options.focal_share, "fx = fy = focal_share * width");
  app.add_flag("!--no-lowres", options.lowres, "Skip lowres_wide and lowres_depth");
  app.add_option("--cell-m", options.cell_m, "Room tessellation cell (metres)");
  app.add_option("--texture-scale", options.texture_scale,
                 "Procedural texture wavelengths x this (below 1: finer detail)");
  app.add_option(
      "--photo-textures", options.photo_textures,
      "Tile the rooms with distinct tiles of these photos (files or folders of .jpg/.png; "
      "panels of --photo-panel-m) instead of the procedural textures");
  app.add_option("--photo-panel-m", options.photo_panel_m,
                 "Side of the photo panels in metres (default 0.6)");
  app.add_option("--boxes", options.boxes, "Furniture boxes per room");
  app.add_flag("--dividing-wall", options.dividing_wall, "Split each room by a full wall");
  app.add_option("--seed", options.seed, "Random seed (mixed with each video id)");
  app.add_flag("--force", options.force, "Re-render complete scenes");
  app.add_option("--threads", options.threads, "Worker threads (0 = all cores)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  app.add_flag("!--no-progress", options.progress, "No progress display");
  const StageHelp help{
      {"xvc-render --root out/arkitscenes/raw/Training --scenes 42000001 42000002 --frames 60",
       "xvc-render --layout stereo --root out/rendered-stereo --scenes 1 2 --frames 20 --width 448 "
       "--height 320"},
      true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (const std::string problem = options.Check(); !problem.empty())
      throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-render configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunRender(options);
    SPDLOG_INFO("{}", summary.OneLine("render"));
    return summary.ExitCode();
  });
}
