// xvc-report: statistics of a catalogue as an HTML page with plots and the same figures as JSON.
#include "stages/report/report.h"

#include <spdlog/spdlog.h>

#include <filesystem>

#include "stages/framework/stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app("Write the statistics report (HTML with SVG plots, plus JSON) of a catalogue.",
               "report");
  std::string catalogue_path, log_level = "info";
  ReportOptions options;
  app.add_option("--catalogue", catalogue_path, "The catalogue SQLite file")->required();
  app.add_option("--out", options.html_path, "The HTML page to write (the JSON goes beside it)");
  app.add_option("--bins", options.bins, "Histogram bins for IoU and score");
  app.add_option("--gallery", options.gallery, "Extracted crop pairs shown per dataset");
  app.add_option("--train-run", options.train_runs,
                 "xvc-train run folders to show (loss curve, completion figure); repeatable");
  app.add_option(
      "--evaluation", options.evaluations,
      "xvc-evaluate output folders to show (figures, gallery of predictions); repeatable");
  app.add_option("--evaluation-gallery", options.evaluation_gallery,
                 "Pairs drawn per evaluation (default 4)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{
      {"xvc-report --catalogue out/catalogue.sqlite --out out/report.html --train-run out/train"},
      false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (options.html_path.empty())
      options.html_path =
          (std::filesystem::path(catalogue_path).parent_path() / "report.html").string();
    if (const std::string problem = options.Check(); !problem.empty())
      throw std::invalid_argument(problem);
    if (!std::filesystem::exists(catalogue_path))
      throw std::invalid_argument(catalogue_path + ": catalogue does not exist");
    Catalogue catalogue(catalogue_path, Catalogue::OpenMode::kReadOnly);
    const std::string json_path = WriteReport(&catalogue, options);
    SPDLOG_INFO("xvc-report: wrote {} and {}", options.html_path, json_path);
    return kExitOk;
  });
}
