// xvc-ingest: reads datasets in their on-disk format into the catalogue (datasets, scenes, images).
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Read dataset manifests (data-manifests/*.yaml) into the catalogue: one work unit per scene.",
      "ingest");
  CommonStageOptions common;
  IngestOptions options;
  std::string subsampling = ToString(options.arkitscenes.subsampling);
  AddCommonOptions(&app, &common);
  app.add_option("--manifest", options.manifests, "Dataset manifest(s)")->required();
  app.add_option("--frames-asset", options.arkitscenes.frames_asset,
                 "ARKitScenes frame folder: vga_wide, lowres_wide, ultrawide, wide");
  app.add_option("--subsampling", subsampling,
                 "Frame subsampling: none, stride or motion (default)");
  app.add_option("--stride", options.arkitscenes.stride,
                 "Keep every N-th posed frame (subsampling=stride)");
  app.add_option("--min-translation-m", options.arkitscenes.min_translation_m,
                 "Motion subsampling: metres moved since the last kept frame");
  app.add_option("--min-rotation-deg", options.arkitscenes.min_rotation_deg,
                 "Motion subsampling: degrees turned since the last kept frame");
  app.add_option("--max-pose-gap-s", options.arkitscenes.max_pose_gap_s,
                 "Frames between traj rows farther apart than this have no pose");
  app.add_option("--session-gap-s", options.sfm.session_gap_s,
                 "kapture: a longer gap between consecutive images starts a new capture session");
  app.add_option("--streetview-fov-deg", options.sfm.streetview_fov_deg,
                 "3D Street View: horizontal field of view of the 640x640 crops (not in the data)");
  app.add_flag("!--no-check-images", options.arkitscenes.check_images,
               "Do not verify image files (structure, and size against the camera)");
  const StageHelp help{
      {"xvc-ingest --catalogue out/catalogue.sqlite --manifest data-manifests/megadepth.yaml",
       "xvc-ingest --catalogue out/catalogue.sqlite --manifest mine.yaml --units 0001"},
      true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    const auto parsed = FrameSubsamplingFromString(subsampling);
    if (!parsed)
      throw std::invalid_argument("--subsampling must be none, stride or motion, got '" +
                                  subsampling + "'");
    options.arkitscenes.subsampling = *parsed;
    options.sfm.check_images = options.arkitscenes.check_images;
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-ingest configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunIngest(options, common);
    SPDLOG_INFO("{}", summary.OneLine("ingest"));
    return summary.ExitCode();
  });
}
