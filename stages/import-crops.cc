// xvc-import-crops: naver/croco's crops_release.txt into the catalogue, ready for xvc-extract.
#include <spdlog/spdlog.h>

#include "stages/exports/crops_release_stage.h"
#include "stages/framework/stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Imports a crops_release.txt (NAVER's released crop metadata, or xvc-export's) as a dataset "
      "of kind crops-release, so that xvc-extract cuts the crops.",
      "import-crops");
  std::string catalogue_path, log_level = "info";
  ImportCropsOptions options;
  app.add_option("--catalogue", catalogue_path, "The catalogue (created when missing)")->required();
  app.add_option("--crops", options.crops, "The crops_release.txt")->required();
  app.add_option("--dataset", options.dataset, "Name of the dataset to create")->required();
  app.add_option("--root", options.root, "Folder the image paths are relative to")->required();
  app.add_option("--scene-depth", options.scene_depth,
                 "Scene = the first n folders of the first image's path (0: one scene)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{{"xvc-import-crops --catalogue out/catalogue.sqlite --crops "
                        "crops_release.txt --dataset arkitscenes-release --root /data/arkitscenes"},
                       false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (const std::string problem = options.Check(); !problem.empty())
      throw std::invalid_argument(problem);
    Catalogue catalogue(catalogue_path);
    const ImportSummary s = ImportCropsRelease(&catalogue, options);
    SPDLOG_INFO(
        "xvc-import-crops: {} scenes, {} pairs, {} crops, {} images ({} not found and {} "
        "unreadable under {})",
        s.scenes, s.pairs, s.crops, s.images, s.images_missing, s.images_unreadable, options.root);
    if (s.headers_flipped > 0)
      SPDLOG_INFO(
          "{} headers named their pair in the other order than its first header: their "
          "crops were stored with the images swapped and the rotation inverted",
          s.headers_flipped);
    return kExitOk;
  });
}
