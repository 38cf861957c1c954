// xvc-export: the mined pairs for their consumers: naver/croco's crops_release.txt, the DUSt3R
// family's precomputed-pair files, or the covisibility graph with N-view tuples (.npz).
#include <spdlog/spdlog.h>

#include "stages/exports/crops_release_stage.h"
#include "stages/exports/pair_exports.h"
#include "stages/framework/stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Writes the pairs of one dataset for their consumers: crops_release.txt (naver/croco), the "
      "DUSt3R family's pair files, or the covisibility graph with N-view tuples (docs/exports.md).",
      "export");
  std::string catalogue_path, dataset, out, format = "croco", log_level = "info";
  Dust3rExportOptions dust3r;
  PairGraphExportOptions graph;
  app.add_option("--catalogue", catalogue_path, "The catalogue")->required();
  app.add_option("--dataset", dataset, "The dataset (required when the catalogue has several)");
  app.add_option("--format", format,
                 "croco: crops_release.txt of the selected crops; dust3r: DUSt3R's precomputed "
                 "pairs (ARKitScenes, MegaDepth), a folder; pair-graph: every candidate pair, "
                 "poses and N-view tuples, one .npz")
      ->check(CLI::IsMember({"croco", "dust3r", "pair-graph"}))
      ->capture_default_str();
  app.add_option("--out", out,
                 "What to write: the crops_release.txt (croco), a folder (dust3r), the .npz "
                 "(pair-graph)")
      ->required();
  app.add_flag("--all-candidates", dust3r.all_candidates,
               "dust3r: every candidate pair, not only the selected ones");
  app.add_option("--split", dust3r.split,
                 "dust3r, ARKitScenes: Training or Test (default: from the dataset root's folder)");
  app.add_option("--views", graph.views, "pair-graph: N-view tuples of this many images (0: none)")
      ->capture_default_str();
  app.add_option("--tuple-min-iou", graph.tuple_min_iou,
                 "pair-graph: every two views of a tuple overlap at least this much")
      ->capture_default_str();
  app.add_flag("--tuple-seeds-all", graph.tuple_seeds_all,
               "pair-graph: grow tuples from every candidate pair, not only the selected ones");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{{"xvc-export --catalogue out/catalogue.sqlite --out out/crops_release.txt",
                        "xvc-export --catalogue out/catalogue.sqlite --format pair-graph --views 3 "
                        "--out out/pairs.npz"},
                       false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    if (format != "dust3r" && (dust3r.all_candidates || !dust3r.split.empty()))
      throw std::invalid_argument("--all-candidates and --split apply to --format dust3r only");
    if (format != "pair-graph" &&
        (graph.views != 0 || graph.tuple_seeds_all || app.count("--tuple-min-iou") > 0))
      throw std::invalid_argument(
          "--views, --tuple-min-iou and --tuple-seeds-all apply to --format pair-graph only");
    Catalogue catalogue(catalogue_path, Catalogue::OpenMode::kExisting);
    if (format == "croco") {
      const int lines = ExportCropsRelease(&catalogue, dataset, out);
      SPDLOG_INFO("xvc-export: {} crop lines written to {}", lines, out);
      return kExitOk;
    }
    ExportSummary summary;
    if (format == "dust3r") {
      dust3r.dataset = dataset;
      dust3r.out = out;
      summary = ExportDust3rPairs(&catalogue, dust3r);
    } else {
      graph.dataset = dataset;
      graph.out = out;
      summary = ExportPairGraph(&catalogue, graph);
    }
    for (const std::string& skip : summary.skipped) SPDLOG_WARN("xvc-export: left out {}", skip);
    SPDLOG_INFO("xvc-export: {} scenes, {} images, {} pairs{} written to {}", summary.scenes,
                summary.images, summary.pairs,
                format == "pair-graph" && graph.views > 0
                    ? ", " + std::to_string(summary.tuples) + " tuples of " +
                          std::to_string(graph.views) + " views"
                    : std::string(),
                out);
    return kExitOk;
  });
}
