// CroCo-Stereo / CroCo-Flow: the DPT head's hooks and names, the losses and tile weights against
// their formulas, tiling against naver/croco's window rule, state dicts both ways with Python, the
// xvc-evaluate program on the real Middlebury and ETH3D pairs (its metrics recomputed by numpy from
// the predictions it wrote), the flow augmentation's flips against a known warp, and, when
// CROCO_SRC names a naver/croco checkout, parity with naver's own model, loss and tiled prediction.

#include "training/croco_downstream.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "geometry/file_util.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"
#include "training/downstream_inference.h"
#include "training/finetune.h"

namespace xvc::croco {
namespace {

namespace fs = std::filesystem;

// A CPU-sized model: the tiny backbone, a narrow head, 64 x 128 tiles.
DownstreamConfig SmallConfig(Task task) {
  DownstreamConfig config = DownstreamConfig::ForTask(task, "tiny");
  config.head.feature_dim = 32;
  config.head.layer_dims = {16, 32, 64, 128};
  config.head.last_dim = 8;
  config.tile_height = 64;
  config.tile_width = 128;
  config.backbone.img_size = 128;
  return config;
}

// The flow augmentation's flips (unimatch's and RAFT's: left-right 50 %, up-down 10 %), with ground
// truth: image 2 is image 1 moved by (5, 2) px, so after any flip image 2 at p + flow(p) must still
// be image 1 at p, with the flow's component along the flip negated. The caller's images and flow
// are left as they were. Stereo never flips left-right.
TEST(Augment, FlowFlipsKeepImage2AtPixelPlusFlowEqualToImage1) {
  cv::Mat image1(64, 96, CV_8UC3), image2(64, 96, CV_8UC3, cv::Scalar::all(0));
  cv::RNG rng(7);
  rng.fill(image1, cv::RNG::UNIFORM, 0, 256);
  const int du = 5, dv = 2;
  cv::Mat flow(64, 96, CV_32FC2, cv::Scalar::all(std::numeric_limits<float>::infinity()));
  for (int y = 0; y + dv < 64; ++y)
    for (int x = 0; x + du < 96; ++x) {
      image2.at<cv::Vec3b>(y + dv, x + du) = image1.at<cv::Vec3b>(y, x);
      flow.at<cv::Vec2f>(y, x) = cv::Vec2f(du, dv);
    }
  const cv::Mat image1_before = image1.clone(), flow_before = flow.clone();
  EXPECT_EQ(AugmentOptions::ForTask(Task::kFlow).horizontal_flip_prob, 0.5);
  EXPECT_EQ(AugmentOptions::ForTask(Task::kFlow).vertical_flip_prob, 0.1);
  EXPECT_EQ(AugmentOptions::ForTask(Task::kStereo).horizontal_flip_prob, 0.0);
  for (const auto& [h, v] : {std::pair{1.0, 0.0}, {0.0, 1.0}, {1.0, 1.0}, {0.0, 0.0}}) {
    SCOPED_TRACE(std::to_string(h) + " " + std::to_string(v));
    AugmentOptions options = AugmentOptions::ForTask(Task::kFlow);
    options.colour_prob = options.scale_prob = options.stretch_prob = 0;
    options.horizontal_flip_prob = h;
    options.vertical_flip_prob = v;
    const FinetuneSample sample =
        AugmentAndCrop(image1, image2, flow, Task::kFlow, 48, 80, options, 3);
    ASSERT_EQ(sample.truth.size(), cv::Size(80, 48));
    const cv::Vec2f expected(h > 0 ? -du : du, v > 0 ? -dv : dv);
    int checked = 0, wrong = 0;
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 80; ++x) {
        const cv::Vec2f f = sample.truth.at<cv::Vec2f>(y, x);
        if (!std::isfinite(f[0])) continue;
        wrong += f != expected;
        const int x2 = x + static_cast<int>(f[0]), y2 = y + static_cast<int>(f[1]);
        if (x2 < 0 || y2 < 0 || x2 >= 80 || y2 >= 48) continue;
        ++checked;
        wrong += sample.image2.at<cv::Vec3b>(y2, x2) != sample.image1.at<cv::Vec3b>(y, x);
      }
    EXPECT_GT(checked, 2000);
    EXPECT_EQ(wrong, 0);
  }
  EXPECT_EQ(cv::norm(image1, image1_before, cv::NORM_INF), 0);
  EXPECT_EQ(cv::countNonZero(flow.reshape(1) != flow_before.reshape(1)), 0);
}

TEST(DownstreamConfig, HooksAreNaverCrocosForEveryPreset) {
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kStereo, "vitl_base").Hooks(),
            (std::array<int, 4>{23, 27, 31, 35}));
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kStereo, "vitb_base").Hooks(),
            (std::array<int, 4>{11, 15, 19, 23}));
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kStereo, "vitb_small").Hooks(),
            (std::array<int, 4>{10, 13, 16, 19}));
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kStereo, "mini").Hooks(),
            (std::array<int, 4>{5, 7, 9, 11}));
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kFlow, "tiny").Hooks(),
            (std::array<int, 4>{0, 1, 2, 3}));
  const DownstreamConfig flow = DownstreamConfig::ForTask(Task::kFlow, "vitb_small");
  EXPECT_EQ(flow.tile_height, 320);
  EXPECT_EQ(flow.tile_width, 384);
  EXPECT_EQ(flow.OutputChannels(), 3);
  EXPECT_EQ(DownstreamConfig::ForTask(Task::kStereo, "tiny").OutputChannels(), 2);
  DownstreamConfig odd = SmallConfig(Task::kStereo);
  odd.tile_width = 120;
  EXPECT_NE(odd.Check().find("multiples of 32"), std::string::npos);
  SetTile("224x448", &odd);
  EXPECT_EQ(odd.tile_height, 224);
  EXPECT_EQ(odd.tile_width, 448);
  EXPECT_EQ(odd.backbone.img_size, 448) << "the position grid covers the tile";
  for (const char* bad : {"224", "224x", "x448", "0x448", "224x448x", "axb", "-32x64"})
    EXPECT_THROW(SetTile(bad, &odd), std::invalid_argument) << bad;
}

// Every pre-training preset gives a working model; with naver/croco's default head the head alone
// has about 20M parameters whatever the backbone (its reference notes).
TEST(CrocoDownstream, EveryPresetBuildsAndPredictsAtFullResolution) {
  torch::NoGradGuard no_grad;
  for (const char* preset : {"tiny", "mini", "vitb_small", "vitb_base", "vitl_base"}) {
    SCOPED_TRACE(preset);
    DownstreamConfig config = DownstreamConfig::ForTask(Task::kStereo, preset);
    CrocoDownstream model(config);
    EXPECT_GT(model->HeadParameterCount(), 19'000'000);
    EXPECT_LT(model->HeadParameterCount(), 23'000'000);
    const torch::Tensor a = torch::randn({1, 3, 64, 96}), b = torch::randn({1, 3, 64, 96});
    const torch::Tensor out = model->forward(a, b);
    EXPECT_EQ(out.sizes(), (std::vector<int64_t>{1, 2, 64, 96}));
    EXPECT_TRUE(torch::isfinite(out).all().item<bool>());
  }
  CrocoDownstream flow(SmallConfig(Task::kFlow));
  EXPECT_EQ(flow->forward(torch::randn({2, 3, 64, 128}), torch::randn({2, 3, 64, 128})).sizes(),
            (std::vector<int64_t>{2, 3, 64, 128}));
  EXPECT_THROW(flow->forward(torch::randn({1, 3, 48, 128}), torch::randn({1, 3, 48, 128})),
               std::invalid_argument);
}

TEST(CrocoDownstream, StateDictNamesAreNaverCrocosWithoutPretrainingHead) {
  CrocoDownstream model(DownstreamConfig::ForTask(Task::kStereo, "tiny"));
  std::map<std::string, std::vector<int64_t>> shapes;
  for (const auto& item : model->named_parameters())
    shapes[item.key()] = item.value().sizes().vec();
  const std::map<std::string, std::vector<int64_t>> expected = {
      {"patch_embed.proj.weight", {96, 3, 16, 16}},
      {"dec_blocks.1.cross_attn.projq.weight", {64, 64}},
      {"head.dpt.act_1_postprocess.0.weight", {96, 96, 1, 1}},    // token dim 96 (encoder block 0)
      {"head.dpt.act_1_postprocess.1.weight", {96, 96, 4, 4}},    // ConvTranspose 4 x 4 / 4
      {"head.dpt.act_3_postprocess.0.weight", {384, 64, 1, 1}},   // decoder block: 64 wide
      {"head.dpt.act_4_postprocess.1.weight", {768, 768, 3, 3}},  // 3 x 3 / 2
      {"head.dpt.scratch.layer1_rn.weight", {256, 96, 3, 3}},
      {"head.dpt.scratch.refinenet4.resConfUnit2.conv1.bias", {256}},
      {"head.dpt.scratch.refinenet1.out_conv.weight", {256, 256, 1, 1}},
      {"head.dpt.head.0.weight", {128, 256, 3, 3}},
      {"head.dpt.head.2.weight", {32, 128, 3, 3}},
      {"head.dpt.head.4.weight", {2, 32, 1, 1}}};
  for (const auto& [key, shape] : expected) {
    ASSERT_TRUE(shapes.count(key)) << key;
    EXPECT_EQ(shapes[key], shape) << key;
  }
  EXPECT_FALSE(shapes.count("mask_token"));
  EXPECT_FALSE(shapes.count("prediction_head.weight"));
  EXPECT_FALSE(shapes.count("head.dpt.scratch.layer1_rn.bias")) << "3 x 3 projections without bias";
}

TEST(DownstreamLoss, LaplacianLossesFollowTheirFormulasAndSkipUnknownPixels) {
  const float inf = std::numeric_limits<float>::infinity();
  // Two pixels: one valid, one without ground truth.
  const torch::Tensor truth = torch::tensor({10.0f, inf}).view({1, 1, 1, 2});
  const torch::Tensor out = torch::tensor({12.0f, 3.0f, 1.5f, 0.0f}).view({1, 2, 1, 2});
  // out channel 0 = disparity (12, 3), channel 1 = raw scale (1.5, 0).
  DownstreamConfig stereo = DownstreamConfig::ForTask(Task::kStereo, "tiny");
  const double c = 1.5, log_d = 2 * 3 * (1 / (1 + std::exp(-c / 3)) - 0.5);
  EXPECT_NEAR(DownstreamLossValue(stereo, out, truth).item<double>(), 2.0 / std::exp(log_d) + log_d,
              1e-6);
  stereo.loss = DownstreamLoss::kLaplacianUnbounded;
  EXPECT_NEAR(DownstreamLossValue(stereo, out, truth).item<double>(), 2.0 / std::exp(c) + c, 1e-6);
  stereo.loss = DownstreamLoss::kL1;
  EXPECT_NEAR(DownstreamLossValue(stereo, out.slice(1, 0, 1), truth).item<double>(), 2.0, 1e-6);

  DownstreamConfig flow = DownstreamConfig::ForTask(Task::kFlow, "tiny");
  const torch::Tensor flow_truth = torch::tensor({1.0f, inf, 2.0f, inf}).view({1, 2, 1, 2});
  const torch::Tensor flow_out =
      torch::tensor({1.5f, 9.0f, 4.0f, 9.0f, -0.5f, 7.0f}).view({1, 3, 1, 2});
  const double d = 3.75 / (1 + std::exp(0.5)) + 0.25;  // (b - a) sigmoid(-0.5) + a
  EXPECT_NEAR(DownstreamLossValue(flow, flow_out, flow_truth).item<double>(), 2.5 / d + std::log(d),
              1e-6);

  // No valid pixel: 0 with zero gradients, never NaN.
  const torch::Tensor unknown = torch::full({1, 1, 1, 2}, inf);
  torch::Tensor leaf = out.clone().requires_grad_(true);
  const torch::Tensor none =
      DownstreamLossValue(DownstreamConfig::ForTask(Task::kStereo, "tiny"), leaf, unknown);
  none.backward();
  EXPECT_EQ(none.item<double>(), 0.0);
  EXPECT_TRUE(torch::isfinite(leaf.grad()).all().item<bool>());
}

TEST(Tiling, WindowsFollowNaverCrocosRule) {
  EXPECT_EQ(TileOffsets(1000, 704, 0.7), (std::vector<int64_t>{0, 148, 296}));
  EXPECT_EQ(TileOffsets(704, 704, 0.9), (std::vector<int64_t>{0}));
  EXPECT_EQ(TileOffsets(705, 704, 0.9), (std::vector<int64_t>{0, 1}));
  // linspace(0, 5, 3) = 0, 2.5, 5: numpy rounds 2.5 to even.
  EXPECT_EQ(TileOffsets(709, 704, 0.995), (std::vector<int64_t>{0, 2, 5}));
  // 960 x 540 with the stereo tile at 0.9 overlap: 1 + ceil(256 / 70.4) = 5 columns, 1 + ceil(188
  // / 35.2) = 7 rows.
  EXPECT_EQ(TileOffsets(960, 704, 0.9).size(), 5u);
  EXPECT_EQ(TileOffsets(540, 352, 0.9).size(), 7u);
}

TEST(Tiling, MergeWeighsEachTileByItsScaleChannel) {
  const DownstreamConfig config = SmallConfig(Task::kStereo);
  // Two 64 x 128 tiles on a 64 x 192 image, overlapping on columns 64-127.
  TileOutput left{0, 0, torch::zeros({1, 2, 64, 128})}, right{0, 64, torch::zeros({1, 2, 64, 128})};
  left.output.select(1, 0).fill_(10.0);
  left.output.select(1, 1).fill_(0.0);  // weight exp(0) = 1
  right.output.select(1, 0).fill_(20.0);
  right.output.select(1, 1).fill_(-3.0);  // weight exp(-30 (sigmoid(-1) - 0.5))
  const double w = std::exp(-30.0 * (1.0 / (1.0 + std::exp(1.0)) - 0.5));
  const TiledPrediction merged = MergeTiles(config, {left, right}, 64, 192);
  EXPECT_NEAR(merged.prediction[0][0][5][10].item<double>(), 10.0, 1e-5);
  EXPECT_NEAR(merged.prediction[0][0][5][100].item<double>(), (10.0 + 20.0 * w) / (1.0 + w), 1e-4);
  EXPECT_NEAR(merged.prediction[0][0][5][150].item<double>(), 20.0, 1e-4);
  EXPECT_NEAR(merged.scale[0][5][100].item<double>(), (-3.0 * w) / (1.0 + w), 1e-4);
}

TEST(Tiling, TiledInferenceIsTheMergeOfEachWindowsForwardAndRescalesSmallImages) {
  torch::manual_seed(1);
  CrocoDownstream model(SmallConfig(Task::kFlow));
  model->eval();
  torch::NoGradGuard no_grad;
  TilingOptions tiling;
  tiling.tile_height = 64;
  tiling.tile_width = 128;
  tiling.overlap = 0.5;
  tiling.batch = 3;
  const torch::Tensor a = torch::randn({1, 3, 100, 200}), b = torch::randn({1, 3, 100, 200});
  const TiledPrediction tiled = TiledInference(model, a, b, tiling);
  std::vector<TileOutput> tiles;
  for (int64_t y : TileOffsets(100, 64, 0.5))
    for (int64_t x : TileOffsets(200, 128, 0.5)) {
      using torch::indexing::Slice;
      tiles.push_back(
          {y, x,
           model->forward(a.index({Slice(), Slice(), Slice(y, y + 64), Slice(x, x + 128)}),
                          b.index({Slice(), Slice(), Slice(y, y + 64), Slice(x, x + 128)}))});
    }
  const TiledPrediction expected = MergeTiles(model->config, tiles, 100, 200);
  EXPECT_EQ(tiled.tiles, static_cast<int>(tiles.size()));
  EXPECT_LT((tiled.prediction - expected.prediction).abs().max().item<double>(), 1e-5);
  // A 40 x 60 image: upscaled by max(128 / 60, 64 / 40) to 85 x 128, predicted, resized back.
  const TiledPrediction small = TiledInference(model, a.slice(2, 0, 40).slice(3, 0, 60),
                                               b.slice(2, 0, 40).slice(3, 0, 60), tiling);
  EXPECT_EQ(small.prediction.sizes(), (std::vector<int64_t>{1, 2, 40, 60}));
  EXPECT_EQ(small.scale.sizes(), (std::vector<int64_t>{1, 40, 60}));
}

// The state dict both ways: Python's torch.load reads xvc's file with naver/croco's duplicate
// names, and a file with only naver's alias names (as a strict naver load needs both, xvc writes
// both) loads into xvc and predicts the same.
TEST(DownstreamStateDict, PythonReadsItAndAliasOnlyFilesLoad) {
  test::TempDir dir;
  torch::manual_seed(2);
  CrocoDownstream model(SmallConfig(Task::kStereo));
  SaveDownstreamStateDict(model, dir.File("stereo.pt"));
  test::WriteText(dir.File("check.py"), R"(
import sys, torch
sd = torch.load(sys.argv[1])
for k in ['head.dpt.act_1_postprocess.0.weight', 'head.dpt.act_postprocess.0.0.weight',
          'head.dpt.scratch.layer4_rn.weight', 'head.dpt.scratch.layer_rn.3.weight']:
    assert k in sd, k
assert torch.equal(sd['head.dpt.act_1_postprocess.0.weight'], sd['head.dpt.act_postprocess.0.0.weight'])
assert 'mask_token' not in sd
# Only the alias names, as a file could hold them.
out = {k: v for k, v in sd.items() if '_postprocess.' not in k or 'act_postprocess' in k}
out = {k: v for k, v in out.items() if '_rn.' not in k or 'layer_rn' in k}
torch.save({'model': out, 'epoch': 3}, sys.argv[2])
print(len(sd), len(out))
)");
  const test::CommandResult python =
      test::RunCommand("/usr/bin/python3 " + dir.File("check.py") + " " + dir.File("stereo.pt") +
                       " " + dir.File("alias.pt"));
  ASSERT_EQ(python.exit_code, 0) << python.output;
  torch::manual_seed(99);
  CrocoDownstream loaded(SmallConfig(Task::kStereo));
  EXPECT_EQ(LoadDownstreamWeights(loaded, dir.File("alias.pt")).kind, "downstream");
  torch::NoGradGuard no_grad;
  const torch::Tensor a = torch::randn({1, 3, 64, 128}), b = torch::randn({1, 3, 64, 128});
  EXPECT_TRUE(torch::allclose(model->forward(a, b), loaded->forward(a, b)));

  // A pre-training state dict: the encoder and decoder load, the head keeps its initialisation.
  CrocoNet pretrained(CrocoConfig::Preset("tiny"));
  SaveStateDict(pretrained, dir.File("pretrain.pt"));
  CrocoDownstream fresh(SmallConfig(Task::kStereo));
  const LoadedWeights weights = LoadDownstreamWeights(fresh, dir.File("pretrain.pt"));
  EXPECT_EQ(weights.kind, "pretraining");
  EXPECT_TRUE(
      torch::equal(fresh->backbone->enc_blocks->ptr(1)->named_parameters()["attn.qkv.weight"],
                   pretrained->enc_blocks->ptr(1)->named_parameters()["attn.qkv.weight"]));
  // A state dict of another configuration names the mismatches.
  CrocoDownstream flow(SmallConfig(Task::kFlow));
  try {
    LoadDownstreamWeights(flow, dir.File("stereo.pt"));
    ADD_FAILURE() << "a stereo head loaded into a flow model";
  } catch (const std::runtime_error& error) {
    EXPECT_NE(std::string(error.what()).find("shape of head.dpt.head.4.weight"), std::string::npos)
        << error.what();
  }
}

std::string StereoFixtures() { return test::FixturesDir() + "/stereo"; }

// xvc-evaluate on the seven real pairs with an untrained small model: it writes a PFM prediction
// per pair and metrics.json, whose figures numpy recomputes from those files and the ground
// truth; a second run reuses the predictions.
TEST(EvaluateProgram, RealPairsMetricsEqualARecomputationFromItsPredictions) {
  test::TempDir dir;
  for (const auto& [benchmark, root] : std::vector<std::pair<std::string, std::string>>{
           {"middlebury", StereoFixtures() + "/Middlebury"},
           {"eth3d", StereoFixtures() + "/ETH3D"}}) {
    SCOPED_TRACE(benchmark);
    const std::string out = dir.File(benchmark);
    const std::vector<std::string> args = {"--benchmark",
                                           benchmark,
                                           "--root",
                                           root,
                                           "--preset",
                                           "tiny",
                                           "--head-features",
                                           "32",
                                           "--head-layers",
                                           "16",
                                           "32",
                                           "64",
                                           "128",
                                           "--tile",
                                           "128x256",
                                           "--overlap",
                                           "0.5",
                                           "--tile-batch",
                                           "4",
                                           "--out",
                                           out};
    const test::CommandResult run = test::RunStage("evaluate", args);
    ASSERT_EQ(run.exit_code, 0) << run.output;
    const nlohmann::json metrics = nlohmann::json::parse(ReadFileToString(out + "/metrics.json"));
    const size_t expected_pairs = benchmark == "middlebury" ? 3 : 4;
    ASSERT_EQ(metrics["pairs"].size(), expected_pairs);
    EXPECT_EQ(metrics["counts"]["evaluated"], expected_pairs);
    test::WriteText(dir.File("check.py"), R"(
import sys, json, os, numpy as np
from PIL import Image
def pfm(path):
    with open(path, 'rb') as f:
        kind = f.readline().strip(); w, h = map(int, f.readline().split()); scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype='<f4' if scale < 0 else '>f4')
    return np.flipud(data[:w * h].reshape(h, w))
doc = json.load(open(sys.argv[1])); out = os.path.dirname(sys.argv[1]); worst = 0.0; errors = []
for pair in doc['pairs']:
    pred = pfm(os.path.join(out, pair['prediction'])).astype(np.float64)
    gt = pfm(pair['ground_truth']).astype(np.float64)
    mask = np.asarray(Image.open(os.path.join(os.path.dirname(pair['ground_truth']), 'mask0nocc.png')).convert('L'))
    valid = np.isfinite(gt) & (gt > 0)
    for subset, sel in (('all', valid), ('noc', valid & (mask == 255))):
        err = np.abs(pred - gt)[sel]
        ours = pair['metrics'][subset]
        assert ours['pixels'] == err.size, (pair['name'], subset, ours['pixels'], err.size)
        for key, value in (('avgerr', err.mean()), ('rmse', np.sqrt((err ** 2).mean())), ('bad@1.0', (err > 1).mean() * 100),
                           ('bad@3.0', (err > 3).mean() * 100)):
            worst = max(worst, abs(ours[key] - value) / max(1.0, abs(value)))
    errors.append(np.abs(pred - gt)[valid])
allerr = np.concatenate(errors)
worst = max(worst, abs(doc['overall']['all']['avgerr'] - allerr.mean()) / allerr.mean())
print(worst)
assert worst < 1e-9, worst
)");
    const test::CommandResult check = test::RunCommand("/usr/bin/python3 " + dir.File("check.py") +
                                                       " " + out + "/metrics.json 2>&1");
    EXPECT_EQ(check.exit_code, 0) << check.output;
    std::printf(
        "[ figures ] %s, untrained tiny model (small head, 128x256 tiles): avgerr %.2f px, "
        "bad@1.0 %.1f %%\n",
        benchmark.c_str(), metrics["overall"]["all"]["avgerr"].get<double>(),
        metrics["overall"]["all"]["bad@1.0"].get<double>());
    // Killed or not, a rerun of the same model reuses what it wrote.
    const test::CommandResult again = test::RunStage("evaluate", args);
    ASSERT_EQ(again.exit_code, 0) << again.output;
    const nlohmann::json second = nlohmann::json::parse(ReadFileToString(out + "/metrics.json"));
    EXPECT_EQ(second["counts"]["reused"], expected_pairs);
    EXPECT_EQ(second["overall"], metrics["overall"]);
  }
  // Bad input: a pair whose ground truth is damaged is recorded as failed, the others go on (exit
  // 3).
  const std::string copy = dir.File("damaged");
  fs::copy(StereoFixtures() + "/Middlebury", copy, fs::copy_options::recursive);
  for (auto& entry : fs::recursive_directory_iterator(copy))
    fs::permissions(entry.path(), fs::perms::owner_write, fs::perm_options::add);
  const std::string truncated = copy + "/MiddEval3/trainingQ/Teddy/disp0GT.pfm";
  const std::string bytes = ReadFileToString(truncated);
  test::WriteText(truncated, bytes.substr(0, bytes.size() / 2));
  const test::CommandResult damaged =
      test::RunStage("evaluate", {"--benchmark", "middlebury", "--root", copy, "--head-features",
                                  "32", "--head-layers", "16", "32", "64", "128", "--tile",
                                  "128x256", "--overlap", "0", "--out", dir.File("damaged-out")});
  EXPECT_EQ(damaged.exit_code, 3) << damaged.output;
  const nlohmann::json record =
      nlohmann::json::parse(ReadFileToString(dir.File("damaged-out/metrics.json")));
  EXPECT_EQ(record["counts"]["failed"], 1);
  EXPECT_EQ(record["counts"]["evaluated"], 2);
  bool named = false;
  for (const auto& pair : record["pairs"])
    named = named || (pair["status"] == "failed" &&
                      pair["error"].get<std::string>().find("Teddy/disp0GT.pfm: truncated") !=
                          std::string::npos);
  EXPECT_TRUE(named) << record.dump(1);
  const test::CommandResult wrong =
      test::RunStage("evaluate", {"--benchmark", "sintel", "--root", copy, "--out", dir.File("x")});
  EXPECT_EQ(wrong.exit_code, 2);
  EXPECT_NE(wrong.output.find("no sintel pair found"), std::string::npos) << wrong.output;
}

// Parity with naver/croco's stereoflow code (CC BY-NC-SA; not shipped: CROCO_SRC names a checkout,
// as for scripts/croco-pretrain-check). Same weights, same inputs: naver's CroCoDownstreamBinocular
// with PixelwiseTaskWithDPT loads xvc's state dict strictly and gives the same output, the same
// LaplacianLossBounded2 / LaplacianLossBounded loss, and its tiled_pred the same merged prediction.
TEST(NaverParity, SameOutputLossAndTiledPredictionAsNaverCroco) {
  const char* croco = std::getenv("CROCO_SRC");
  if (!croco || !fs::exists(fs::path(croco) / "models/croco_downstream.py"))
    GTEST_SKIP() << "set CROCO_SRC to a naver/croco checkout to run the parity check";
  test::TempDir dir;
  for (Task task : {Task::kStereo, Task::kFlow}) {
    SCOPED_TRACE(benchmarks::TaskName(task));
    torch::manual_seed(5);
    DownstreamConfig config = SmallConfig(task);
    CrocoDownstream model(config);
    model->eval();
    SaveDownstreamStateDict(model, dir.File("model.pt"));
    const float inf = std::numeric_limits<float>::infinity();
    torch::Tensor a = torch::randn({2, 3, 64, 128}), b = torch::randn({2, 3, 64, 128});
    torch::Tensor truth = torch::randn({2, config.PredictionChannels(), 64, 128}) * 3;
    truth.index_put_({0, torch::indexing::Slice(), 5, torch::indexing::Slice(0, 40)}, inf);
    const torch::Tensor big1 = torch::randn({1, 3, 100, 200}),
                        big2 = torch::randn({1, 3, 100, 200});
    WriteStateDict({{"a", a}, {"b", b}, {"truth", truth}, {"big1", big1}, {"big2", big2}},
                   dir.File("inputs.pt"));
    torch::Tensor output, loss;
    TiledPrediction tiled;
    {
      torch::NoGradGuard no_grad;
      output = model->forward(a, b);
      loss = DownstreamLossValue(config, output, truth);
      TilingOptions tiling;
      tiling.tile_height = 64;
      tiling.tile_width = 128;
      tiling.overlap = 0.7;
      tiled = TiledInference(model, big1, big2, tiling);
    }
    test::WriteText(dir.File("shim/einops.py"), R"(
def rearrange(x, pattern, nh, nw):
    assert pattern == 'b (nh nw) c -> b c nh nw', pattern
    return x.transpose(1, 2).reshape(x.shape[0], x.shape[2], nh, nw)
def repeat(*args, **kwargs):
    raise NotImplementedError
)");
    test::WriteText(dir.File("shim/torchvision.py"),
                    "# stand-in: engine.py imports it, tiled_pred does not use it\n");
    test::WriteText(dir.File("parity.py"), R"(
import sys, torch
croco, folder, task = sys.argv[1], sys.argv[2], sys.argv[3]
sys.path.insert(0, croco); sys.path.insert(1, folder + '/shim')
from models.croco_downstream import CroCoDownstreamBinocular
from models.head_downstream import PixelwiseTaskWithDPT
from stereoflow.criterion import LaplacianLossBounded2, LaplacianLossBounded
from stereoflow.engine import tiled_pred
head = PixelwiseTaskWithDPT(hooks_idx=[0, 1, 2, 3], layer_dims=[16, 32, 64, 128])  # naver's step table has no depth 2
head.num_channels = 2 if task == 'stereo' else 3
model = CroCoDownstreamBinocular(head, img_size=(64, 128), enc_embed_dim=96, enc_depth=2, enc_num_heads=3,
                                 dec_embed_dim=64, dec_depth=2, dec_num_heads=2, pos_embed='RoPE100')
# The narrow head of the test (feature 32, last 8): rebuild naver's DPT with those widths.
from models.dpt_block import DPTOutputAdapter
model.head.dpt = DPTOutputAdapter(num_channels=head.num_channels, hooks=model.head.hooks_idx, layer_dims=[16, 32, 64, 128],
                                  feature_dim=32, last_dim=8, dim_tokens_enc=None)
model.head.dpt.init(dim_tokens_enc=[96, 96, 64, 64])
sd = torch.load(folder + '/model.pt')
model.load_state_dict(sd, strict=True)
model.eval()
x = torch.load(folder + '/inputs.pt')
with torch.no_grad():
    out = model(x['a'], x['b'])
    c = out.size(1) - 1
    criterion = LaplacianLossBounded2() if task == 'stereo' else LaplacianLossBounded()
    loss = criterion(out[:, :c], x['truth'], out[:, c:])
    pred, _, conf = tiled_pred(model, None, x['big1'], x['big2'], None, overlap=0.7, crop=(64, 128),
                               conf_mode='conf_expsigmoid_15_3' if task == 'stereo' else 'conf_expsigmoid_10_5', with_conf=True)
torch.save({'output': out, 'loss': loss.reshape(1), 'tiled': pred, 'scale': conf}, folder + '/naver.pt')
print('hooks', model.head.hooks_idx)
)");
    const test::CommandResult python =
        test::RunCommand("/usr/bin/python3 " + dir.File("parity.py") + " " + croco + " " +
                         dir.path().string() + " " + benchmarks::TaskName(task) + " 2>&1");
    ASSERT_EQ(python.exit_code, 0) << python.output;
    const std::map<std::string, torch::Tensor> naver = ReadStateDict(dir.File("naver.pt"));
    auto relative = [](const torch::Tensor& ours, const torch::Tensor& theirs) {
      return ((ours - theirs).abs().max() / theirs.abs().max().clamp_min(1e-12)).item<double>();
    };
    EXPECT_LT(relative(output, naver.at("output")), 1e-5);
    EXPECT_LT(relative(loss.reshape({1}), naver.at("loss")), 1e-5);
    EXPECT_LT(relative(tiled.prediction, naver.at("tiled")), 1e-5);
    EXPECT_LT(relative(tiled.scale, naver.at("scale")), 1e-5);
    std::printf(
        "[ figures ] %s parity with naver/croco: output %.2e, loss %.2e, tiled %.2e (relative)\n",
        benchmarks::TaskName(task).c_str(), relative(output, naver.at("output")),
        relative(loss.reshape({1}), naver.at("loss")),
        relative(tiled.prediction, naver.at("tiled")));
  }
}

}  // namespace
}  // namespace xvc::croco
