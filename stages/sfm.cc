// xvc-sfm: COLMAP structure from motion (CPU) on a photo folder, in the MegaDepth layout, so that
// the MegaDepth path mines pairs from any photo collection.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <string>

#include "stages/framework/stage.h"
#include "stages/mining/sfm_stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Runs COLMAP (feature extraction, matching, mapping; CPU) on a folder of photos and writes "
      "<root>/<scene>/{images, sparse/manhattan/<k>} for a megadepth manifest. Rerun to resume.",
      "sfm");
  SfmStageOptions options;
  std::string log_level = "info";
  app.add_option("--images", options.images, "Folder of photos (jpg, jpeg, png)")->required();
  app.add_option("--root", options.root, "Dataset root to write (MegaDepth layout)")->required();
  app.add_option("--scene", options.scene, "Scene folder name under the root")->required();
  app.add_option("--matcher", options.matcher,
                 "exhaustive, or sequential for video-like sequences");
  app.add_option("--camera-model", options.camera_model, "COLMAP camera model of the photos");
  app.add_flag("--single-camera", options.single_camera, "All photos share one camera");
  app.add_option("--max-image-size", options.max_image_size,
                 "SIFT runs on images downscaled to this side");
  app.add_option("--min-model-size", options.min_model_size,
                 "Keep COLMAP sub-models with at least this many images");
  app.add_option("--mapper-attempts", options.mapper_attempts,
                 "Run COLMAP's mapper up to this many times (another seed each, keeping only "
                 "larger models) until a model has --good-model-share of the photos")
      ->check(CLI::PositiveNumber);
  app.add_option("--good-model-share", options.good_model_share,
                 "Share of the photos the largest model must register to stop retrying")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--matching-rounds", options.matching_rounds,
                 "Rerun COLMAP's matcher and the mapper attempts up to this many times in all "
                 "while no attempt gives a usable model")
      ->check(CLI::PositiveNumber);
  app.add_option("--retry-init-trials", options.retry_init_trials,
                 "COLMAP's Mapper.init_num_trials on the later mapper attempts")
      ->check(CLI::PositiveNumber);
  app.add_option("--threads", options.threads, "Threads (0 = all cores)");
  app.add_option("--progress-seconds", options.progress_seconds,
                 "Seconds between progress lines during each COLMAP step");
  app.add_option("--colmap-option", options.colmap_options,
                 "A COLMAP option for one step, STEP:--Name=value (STEP: feature_extractor, "
                 "matcher, mapper), e.g. mapper:--Mapper.init_min_tri_angle=4; repeatable");
  app.add_option("--colmap", options.colmap,
                 "The colmap program (default: the one found at build time)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{
      {"xvc-sfm --images ~/photos --root out/dataset --scene 0001",
       "xvc-sfm --images ~/video-frames --root out/dataset --scene 0002 --matcher sequential"},
      false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    const SfmStageSummary s = RunSfm(options);
    SPDLOG_INFO(
        "xvc-sfm: {} photos ({} left out, {} removed since the last run), {} steps run, {} "
        "skipped; {} mapper attempts in {} matching rounds, {} collapsed sub-models rejected, {} "
        "thin; {} sub-models, largest {} images and {} points{}; {:.1f} s",
        s.images, s.images_skipped, s.images_removed, s.steps_run.size(), s.steps_skipped.size(),
        s.mapper_attempts, s.matching_rounds, s.models_rejected, s.models_thin, s.models,
        s.registered, s.points,
        s.target_share_missed ? " (under the target share of the photos)" : "", s.seconds);
    if (!s.unregistered.empty()) {
      std::string names;
      const size_t kShown = 20;
      for (size_t i = 0; i < std::min(s.unregistered.size(), kShown); ++i)
        names.append((i == 0 ? "" : ", ") + s.unregistered[i]);
      if (s.unregistered.size() > kShown)
        names.append(", ... (" + std::to_string(s.unregistered.size() - kShown) + " more above)");
      SPDLOG_WARN("xvc-sfm: {} of {} photos not registered in any model, so not mined: {}",
                  s.unregistered.size(), s.images, names);
    }
    return kExitOk;
  });
}
