// The pre-training ablation (bench/pretraining-ablation), as a user runs it, at its smoke scale.

#include <gtest/gtest.h>

#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "geometry/file_util.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

namespace fs = std::filesystem;

// The pre-training ablation's command (bench/pretraining-ablation) end to end at its smoke scale:
// both corpora from the shipped workflow (rendered rooms and the bundled photos), both
// pre-trainings, three arms x two fine-tuning seeds, each evaluated on the real Middlebury and
// ETH3D pairs and on rendered validation pairs; the JSON holds every arm x seed x benchmark x
// metric, the table and the plot exist, and a rerun resumes to the same figures; then the same
// arms for flow. (The figures at this scale mean nothing; docs/benchmarks.md has the full run.)
TEST(PretrainingAblation, SmokeScaleRunsEveryArmAndSeedAndRerunsToTheSameFigures) {
  test::TempDir dir;
  const std::string command = "/usr/bin/env python3 '" + test::SourceDir() +
                              "/bench/pretraining-ablation' --scale smoke --seeds 1 2 --work '" +
                              dir.File("work") + "' --out '" + dir.File("out") + "' --bin-dir '" +
                              test::BinDir() + "'";
  test::CommandResult r = test::RunCommand(command);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json doc =
      nlohmann::json::parse(ReadFileToString(dir.File("out/pretraining-ablation.json")));
  // Both corpora have crop pairs from the rooms and from real photos; the random arm draws as
  // many pairs as the greedy rule selects, without its score, so they differ.
  const nlohmann::json& selected = doc["corpus"]["selected"];
  const nlohmann::json& random = doc["corpus"]["random"];
  EXPECT_GT(selected["by_dataset"]["ablation-rooms"]["crop_pairs"].get<int>(), 50);
  EXPECT_GT(selected["by_dataset"]["sacre-coeur"]["crop_pairs"].get<int>(), 0);
  EXPECT_GT(random["crop_pairs"].get<int>(), 50);
  EXPECT_EQ(selected["selected_pairs"], random["selected_pairs"]);
  EXPECT_NE(selected["selected_mean_angle_deg"], random["selected_mean_angle_deg"]);
  for (const char* arm : {"selected", "scratch", "random"}) {
    SCOPED_TRACE(arm);
    for (const char* seed : {"1", "2"}) {
      for (const char* bench : {"middlebury", "eth3d", "rendered-val"}) {
        SCOPED_TRACE(std::string(seed) + " " + bench);
        const nlohmann::json& figures = doc["results"][arm][seed][bench];
        for (const char* subset : {"noc", "all"})
          for (const char* metric : {"bad@1.0", "bad@2.0", "avgerr"}) {
            ASSERT_TRUE(figures[subset][metric].is_number()) << subset << " " << metric;
            const double value = figures[subset][metric].get<double>();
            EXPECT_GT(value, 0) << subset << " " << metric;
            if (metric[0] == 'b') {
              EXPECT_LE(value, 100) << subset << " " << metric;
            }
          }
      }
      EXPECT_TRUE(fs::exists(doc["weights"][arm]["finetuned"][seed].get<std::string>()));
      EXPECT_FALSE(doc["finetune_curves"][arm][seed].empty());
    }
    EXPECT_TRUE(doc["summary"][arm]["eth3d"]["noc"]["avgerr"]["std"].is_number());
  }
  EXPECT_TRUE(fs::exists(doc["weights"]["selected"]["pretrained"].get<std::string>()));
  EXPECT_TRUE(doc["weights"]["scratch"]["pretrained"].is_null());
  // The arms really start from different weights.
  EXPECT_NE(doc["results"]["selected"]["1"]["rendered-val"]["all"]["avgerr"],
            doc["results"]["scratch"]["1"]["rendered-val"]["all"]["avgerr"]);
  EXPECT_NE(doc["results"]["selected"]["1"]["rendered-val"]["all"]["avgerr"],
            doc["results"]["random"]["1"]["rendered-val"]["all"]["avgerr"]);
  const std::string table = ReadFileToString(dir.File("out/pretraining-ablation.md"));
  for (const char* row : {"(a) pre-trained on xvc's selected pairs", "(b) random initialisation",
                          "(c) pre-trained on random candidate pairs"})
    EXPECT_NE(table.find(row), std::string::npos) << table;
  const std::string svg = ReadFileToString(dir.File("out/pretraining-ablation.svg"));
  EXPECT_EQ(svg.rfind("<svg", 0), 0u);
  int curves = 0;
  for (size_t at = svg.find("<polyline"); at != std::string::npos;
       at = svg.find("<polyline", at + 1))
    ++curves;
  EXPECT_EQ(curves, 3 * 3) << "each arm: two seeds and their mean";
  // A rerun finds everything done and writes the same figures.
  r = test::RunCommand(command);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json again =
      nlohmann::json::parse(ReadFileToString(dir.File("out/pretraining-ablation.json")));
  EXPECT_EQ(again["results"], doc["results"]);
  EXPECT_EQ(again["corpus"], doc["corpus"]);

  // --task flow: the same corpora and pre-trained weights, fine-tuned for flow on rendered
  // two-frame pairs and evaluated on the real pairs read as flow (u = -disparity) and on rendered
  // flow pairs; its own files, the stereo ones untouched.
  // (xvc-train on a finished run re-exports its state dict; its checkpoints stay as they were.)
  const fs::path pretrain_dir =
      fs::path(doc["weights"]["selected"]["pretrained"].get<std::string>()).parent_path();
  auto checkpoints = [&] {
    std::map<std::string, fs::file_time_type> written;
    for (const auto& entry : fs::directory_iterator(pretrain_dir))
      if (entry.path().filename().string().rfind("checkpoint-", 0) == 0)
        written[entry.path().filename().string()] = entry.last_write_time();
    return written;
  };
  const auto checkpoints_before = checkpoints();
  ASSERT_FALSE(checkpoints_before.empty());
  r = test::RunCommand(command + " --task flow");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(checkpoints() == checkpoints_before) << "the pre-training is reused, not rerun";
  const nlohmann::json flow =
      nlohmann::json::parse(ReadFileToString(dir.File("out/pretraining-ablation-flow.json")));
  EXPECT_EQ(flow["task"], "flow");
  EXPECT_EQ(flow["corpus"], doc["corpus"]);
  EXPECT_EQ(flow["weights"]["selected"]["pretrained"], doc["weights"]["selected"]["pretrained"]);
  for (const char* arm : {"selected", "scratch", "random"}) {
    for (const char* seed : {"1", "2"}) {
      SCOPED_TRACE(std::string(arm) + " " + seed);
      const std::string weights = flow["weights"][arm]["finetuned"][seed].get<std::string>();
      EXPECT_TRUE(fs::exists(weights));
      EXPECT_NE(weights.find("croco-flow-"), std::string::npos);
      EXPECT_NE(weights, doc["weights"][arm]["finetuned"][seed].get<std::string>());
      for (const char* bench : {"middlebury", "eth3d", "rendered-val"})
        for (const char* metric : {"bad@1.0", "bad@3.0", "EPE"}) {
          const nlohmann::json& value = flow["results"][arm][seed][bench]["all"][metric];
          ASSERT_TRUE(value.is_number()) << bench << " " << metric;
          EXPECT_GT(value.get<double>(), 0) << bench << " " << metric;
        }
    }
  }
  // The constant reference of a stereo pair read as flow is the stereo one (EPE = avgerr).
  EXPECT_NEAR(
      flow["constant_disparity_all"]["middlebury"]["benchmark_median"]["EPE"].get<double>(),
      doc["constant_disparity_all"]["middlebury"]["benchmark_median"]["avgerr"].get<double>(),
      1e-9);
  EXPECT_NE(ReadFileToString(dir.File("out/pretraining-ablation-flow.md")).find("EPE"),
            std::string::npos);
  EXPECT_TRUE(fs::exists(dir.File("out/pretraining-ablation-flow.svg")));
  const nlohmann::json stereo_after =
      nlohmann::json::parse(ReadFileToString(dir.File("out/pretraining-ablation.json")));
  EXPECT_EQ(stereo_after["results"], doc["results"]);
}

}  // namespace
}  // namespace xvc
