// xvc-export: the selected crops as naver/croco's crops_release.txt.
#include <spdlog/spdlog.h>

#include "stages/runtime/crops_stages.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Writes the crops of the selected pairs of one dataset as naver/croco's crops_release.txt.",
      "export");
  std::string catalogue_path, dataset, out, log_level = "info";
  app.add_option("--catalogue", catalogue_path, "The catalogue")->required();
  app.add_option("--dataset", dataset, "The dataset (required when the catalogue has several)");
  app.add_option("--out", out, "The crops_release.txt to write")->required();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  return StageMain(&app, argc, argv, [&] {
    SetUpLogging(log_level);
    Catalogue catalogue(catalogue_path, Catalogue::OpenMode::kExisting);
    const int lines = ExportCropsRelease(&catalogue, dataset, out);
    SPDLOG_INFO("xvc-export: {} crop lines written to {}", lines, out);
    return kExitOk;
  });
}
