// xvc-extract: the crops as 256x256 JPEG pairs in naver/croco's layout, with listing.txt; --check
// compares the files with the catalogue.
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/extract_stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Crop extraction: cut, resize as PIL does (Lanczos when shrinking the area > 4x, else "
      "bicubic), turn crop 2 by its rotation, write <out>/<pair path>_1.jpg, _2.jpg and "
      "listing.txt. Each source image is decoded once for all its crops.",
      "extract");
  CommonStageOptions common;
  ExtractOptions options;
  bool check = false, prune = false;
  AddCommonOptions(&app, &common);
  app.add_option("--out", options.out, "Output folder (naver/croco's data/<Name>_crops)")
      ->required();
  app.add_option("--size", options.size, "Output side in pixels");
  app.add_option("--jpeg-quality", options.jpeg_quality, "JPEG quality (1-100)");
  bool full_decode = false;
  app.add_flag("--full-decode", full_decode,
               "Decode every image at full size (by default a JPEG whose crops all shrink by 2x or "
               "more is decoded at 1/2, 1/4 or 1/8 size: faster, within JPEG noise of full size)");
  app.add_flag("--check", check,
               "Only compare the catalogue with the files: missing, orphaned, listing; exit 3 on "
               "any problem");
  app.add_flag("--prune", prune,
               "With --check: delete the orphaned files (only files xvc recorded as written)");
  const StageHelp help{{"xvc-extract --catalogue out/catalogue.sqlite --out out/crops",
                        "xvc-extract --catalogue out/catalogue.sqlite --out out/crops --check"},
                       true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    if (prune && !check) throw std::invalid_argument("--prune goes with --check");
    options.reduced_decode = !full_decode;
    if (check) {
      Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
      const ExtractionCheck result = CheckExtraction(&catalogue, options.out, prune);
      for (const std::string& path : result.missing) SPDLOG_ERROR("missing: {}", path);
      for (const std::string& path : result.orphaned)
        SPDLOG_ERROR("{}: {}", prune ? "orphaned, removed" : "orphaned", path);
      for (const std::string& path : result.foreign)
        SPDLOG_WARN("not written by xvc (left alone): {}", path);
      for (const std::string& problem : result.listing_problems)
        SPDLOG_ERROR("listing: {}", problem);
      SPDLOG_INFO(
          "xvc-extract --check: {} crops extracted, {} missing, {} orphaned, {} listing problems, "
          "{} files xvc did not write",
          result.crops_extracted, result.missing.size(), result.orphaned.size(),
          result.listing_problems.size(), result.foreign.size());
      return result.ok() || (prune && result.missing.empty() && result.listing_problems.empty())
                 ? kExitOk
                 : kExitUnitsFailed;
    }
    SPDLOG_INFO("xvc-extract configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunExtract(options, common);
    SPDLOG_INFO("{}", summary.OneLine("extract"));
    return summary.ExitCode();
  });
}
