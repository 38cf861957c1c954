// The CroCo v2 network: the paper's parameter counts, naver/croco's state-dict names, masking,
// RoPE 2D against a direct transcription of its definition, the loss, and a short overfit.
#include "training/croco_model.h"

#include <dlfcn.h>
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <map>
#include <nlohmann/json.hpp>

#include "geometry/file_util.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"
#include "training/cpu_kernels.h"

namespace xvc::croco {
namespace {

double Millions(int64_t count) { return std::round(count / 1e5) / 10.0; }

// Paper, table of model sizes: encoder 85.6M (ViT-B) / 303.1M (ViT-L); decoder 34.0M (Small),
// 114.0M (Base after ViT-B), 114.2M (Base after ViT-L). mini is xvc's CPU-sized preset.
TEST(CrocoNet, PresetsHaveThePapersParameterCounts) {
  torch::NoGradGuard no_grad;
  const std::map<std::string, std::pair<double, double>> expected = {{"vitb_small", {85.6, 34.0}},
                                                                     {"vitb_base", {85.6, 114.0}},
                                                                     {"vitl_base", {303.1, 114.2}},
                                                                     {"croco_v1", {85.6, 34.0}},
                                                                     {"mini", {4.9, 3.6}}};
  for (const auto& [preset, counts] : expected) {
    CrocoNet net(CrocoConfig::Preset(preset));
    EXPECT_EQ(Millions(net->EncoderParameterCount()), counts.first) << preset;
    EXPECT_EQ(Millions(net->DecoderParameterCount()), counts.second) << preset;
  }
  EXPECT_THROW(CrocoConfig::Preset("vitz"), std::invalid_argument);
}

TEST(CrocoNet, StateDictUsesCrocoNetNamesAndShapes) {
  torch::NoGradGuard no_grad;
  CrocoNet net(CrocoConfig::Preset("vitb_small"));
  std::map<std::string, std::vector<int64_t>> shapes;
  for (const auto& item : net->named_parameters()) shapes[item.key()] = item.value().sizes().vec();
  const std::map<std::string, std::vector<int64_t>> expected = {
      {"patch_embed.proj.weight", {768, 3, 16, 16}},
      {"patch_embed.proj.bias", {768}},
      {"enc_blocks.0.norm1.weight", {768}},
      {"enc_blocks.0.attn.qkv.weight", {2304, 768}},
      {"enc_blocks.0.attn.qkv.bias", {2304}},
      {"enc_blocks.11.attn.proj.weight", {768, 768}},
      {"enc_blocks.0.mlp.fc1.weight", {3072, 768}},
      {"enc_blocks.0.mlp.fc2.weight", {768, 3072}},
      {"enc_norm.weight", {768}},
      {"mask_token", {1, 1, 512}},
      {"decoder_embed.weight", {512, 768}},
      {"dec_blocks.0.attn.qkv.weight", {1536, 512}},
      {"dec_blocks.0.cross_attn.projq.weight", {512, 512}},
      {"dec_blocks.0.cross_attn.projk.bias", {512}},
      {"dec_blocks.0.cross_attn.projv.weight", {512, 512}},
      {"dec_blocks.7.cross_attn.proj.weight", {512, 512}},
      {"dec_blocks.0.norm2.weight", {512}},
      {"dec_blocks.0.norm3.bias", {512}},
      {"dec_blocks.0.norm_y.weight", {512}},
      {"dec_norm.weight", {512}},
      {"prediction_head.weight", {768, 512}},
      {"prediction_head.bias", {768}}};
  for (const auto& [key, shape] : expected) {
    ASSERT_TRUE(shapes.count(key)) << key;
    EXPECT_EQ(shapes[key], shape) << key;
  }
  // patch embedding 2, encoder blocks 12 x 12, norm 2, mask token 1, projection 2, decoder blocks
  // 8 x 24, norm 2, head 2.
  EXPECT_EQ(shapes.size(), 2u + 12 * 12 + 2 + 1 + 2 + 8 * 24 + 2 + 2);
  // CroCo v1: cosine embeddings as buffers, as naver/croco registers them.
  CrocoNet v1(CrocoConfig::Preset("croco_v1"));
  std::map<std::string, std::vector<int64_t>> buffers;
  for (const auto& item : v1->named_buffers()) buffers[item.key()] = item.value().sizes().vec();
  EXPECT_EQ(buffers["enc_pos_embed"], (std::vector<int64_t>{196, 768}));
  EXPECT_EQ(buffers["dec_pos_embed"], (std::vector<int64_t>{196, 512}));
}

// Without a mask the encoder and decoder serve downstream heads; every block's output is available.
TEST(CrocoNet, UnmaskedEncodingExposesEveryBlock) {
  torch::NoGradGuard no_grad;
  CrocoNet net(CrocoConfig::Preset("tiny"));
  const torch::Tensor images = torch::randn({1, 3, 224, 224});
  std::vector<torch::Tensor> blocks;
  const auto [features, index] = net->Encode(images, torch::Tensor(), &blocks);
  ASSERT_EQ(blocks.size(), 2u);
  EXPECT_EQ(features.sizes(), (std::vector<int64_t>{1, 196, 96}));
  EXPECT_TRUE(torch::equal(blocks.back(), features));
  std::vector<torch::Tensor> decoded;
  const torch::Tensor out = net->Decode(features, index, features, &decoded);
  ASSERT_EQ(decoded.size(), 2u);
  EXPECT_EQ(out.sizes(), (std::vector<int64_t>{1, 196, 64}));
}

TEST(CrocoNet, MaskHasExactly176TokensPerSampleDrawnIndependently) {
  CrocoNet net(CrocoConfig::Preset("tiny"));
  EXPECT_EQ(net->config.NumMasked(), 176);
  torch::manual_seed(3);
  const torch::Tensor mask = net->RandomMask(8);
  ASSERT_EQ(mask.sizes(), (std::vector<int64_t>{8, 196}));
  for (int b = 0; b < 8; ++b) EXPECT_EQ(mask[b].sum().item<int64_t>(), 176);
  EXPECT_FALSE(torch::equal(mask[0], mask[1]));
}

// naver/croco's RoPE 2D written out directly: per half (y then x) a 1D rotation with rotate_half.
torch::Tensor ReferenceRope(const torch::Tensor& tokens, const torch::Tensor& yx, double base) {
  const int64_t d = tokens.size(-1) / 2;
  auto rope1d = [&](const torch::Tensor& t, const torch::Tensor& pos) {
    const torch::Tensor inv = 1.0 / torch::pow(base, torch::arange(0, d, 2, torch::kFloat64) / d);
    torch::Tensor freqs = torch::outer(pos.to(torch::kFloat64), inv);
    freqs = torch::cat({freqs, freqs}, -1).to(torch::kFloat32);  // N x d
    const torch::Tensor t1 = t.narrow(-1, 0, d / 2), t2 = t.narrow(-1, d / 2, d / 2);
    return t * freqs.cos() + torch::cat({-t2, t1}, -1) * freqs.sin();
  };
  const torch::Tensor y = tokens.narrow(-1, 0, d), x = tokens.narrow(-1, d, d);
  return torch::cat({rope1d(y, yx.select(1, 0)), rope1d(x, yx.select(1, 1))}, -1);
}

TEST(Rope2d, MatchesTheDefinitionAndDependsOnRelativePositionsOnly) {
  const int head_dim = 32, grid = 14;
  Rope2d rope(head_dim, grid, 100.0);
  torch::manual_seed(1);
  const torch::Tensor index = torch::randint(0, grid * grid, {1, 50}, torch::kLong);
  const torch::Tensor tokens = torch::randn({1, 2, 50, head_dim});
  const auto [cos, sin] = rope.Gather(index);
  const torch::Tensor fast = Rope2d::Apply(tokens, cos, sin);
  const torch::Tensor yx = torch::stack({torch::div(index[0], grid, "floor"), index[0] % grid}, 1);
  const torch::Tensor slow = ReferenceRope(tokens, yx, 100.0);
  EXPECT_LT((fast - slow).abs().max().item<float>(), 1e-5);
  // q at p, k at p' : the dot product is the same after shifting both by (2, 3).
  const torch::Tensor q = torch::randn({1, 1, 1, head_dim}), k = torch::randn({1, 1, 1, head_dim});
  auto at = [&](const torch::Tensor& t, int y, int x) {
    const auto [c, s] = rope.Gather(torch::full({1, 1}, y * grid + x, torch::kLong));
    return Rope2d::Apply(t, c, s);
  };
  const float d1 = (at(q, 4, 5) * at(k, 1, 9)).sum().item<float>();
  const float d2 = (at(q, 6, 8) * at(k, 3, 12)).sum().item<float>();
  const float d3 = (at(q, 4, 5) * at(k, 2, 9)).sum().item<float>();
  EXPECT_NEAR(d1, d2, 1e-4);
  EXPECT_GT(std::abs(d1 - d3), 1e-3);
  EXPECT_LT((at(q, 0, 0) - q).abs().max().item<float>(), 1e-6);  // position 0: identity
}

// The fused CPU attention (per-slice sgemm, softmax and their backward, slices in parallel) gives
// the composite matmul/softmax's output and gradients, for self- and cross-attention shapes and
// permuted (non-contiguous) inputs, and leaves OpenBLAS's thread count as it found it.
TEST(AttentionCore, FusedEqualsCompositeForwardAndBackward) {
  torch::manual_seed(3);
  using Shape = std::array<int64_t, 5>;  // batch, heads, N, M, d
  for (const Shape& shape :
       {Shape{2, 3, 7, 11, 8}, Shape{2, 12, 196, 196, 64}, Shape{3, 4, 196, 20, 32}}) {
    const auto [b, h, n, m, d] = shape;
    // B x N x h x d permuted to B x h x N x d, as the model's heads are.
    const torch::Tensor q0 = torch::randn({b, n, h, d}), k0 = torch::randn({b, m, h, d}),
                        v0 = torch::randn({b, m, h, d}), g = torch::randn({b, h, n, d});
    torch::Tensor grads[2][3], outs[2];
    for (const bool fused : {false, true}) {
      const torch::Tensor q = q0.clone().requires_grad_(), k = k0.clone().requires_grad_(),
                          v = v0.clone().requires_grad_();
      const torch::Tensor out = AttentionCore(q.permute({0, 2, 1, 3}), k.permute({0, 2, 1, 3}),
                                              v.permute({0, 2, 1, 3}), fused);
      ASSERT_EQ(out.sizes(), torch::IntArrayRef({b, h, n, d}));
      (out * g).sum().backward();
      outs[fused] = out.detach();
      grads[fused][0] = q.grad();
      grads[fused][1] = k.grad();
      grads[fused][2] = v.grad();
    }
    EXPECT_TRUE(torch::allclose(outs[1], outs[0], 1e-4, 1e-5)) << n << "x" << m;
    for (int t = 0; t < 3; ++t)
      EXPECT_TRUE(torch::allclose(grads[1][t], grads[0][t], 1e-3, 1e-4))
          << "gradient " << t << ", " << n << "x" << m << ": max difference "
          << (grads[1][t] - grads[0][t]).abs().max().item<double>();
  }
  using Get = int (*)();
  if (auto get = reinterpret_cast<Get>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"))) {
    const int before = get();
    AttentionCore(torch::randn({1, 2, 16, 8}), torch::randn({1, 2, 16, 8}),
                  torch::randn({1, 2, 16, 8}));
    EXPECT_EQ(get(), before);
  }
}

// The fused attention modules (RoPE, products, softmax and their backward in one function per
// attention, heads read in place from the projections) against the reference path (Rope2d::Apply,
// head split, composite attention): outputs and the gradients of the inputs and of every
// parameter, for self-attention on a masked sequence and for cross-attention between sequences
// of different lengths, RoPE and none.
TEST(AttentionModules, FusedEqualsReferenceWithRope) {
  torch::manual_seed(5);
  const int dim = 96, heads = 3, grid = 14;
  const Rope2d rope(dim / heads, grid, 100.0);
  const int64_t b = 2, n = 37, m = 196;
  const torch::Tensor index_n = torch::randperm(grid * grid).narrow(0, 0, n).repeat({b, 1});
  const torch::Tensor index_m = torch::arange(m).repeat({b, 1});
  const auto [cos_n, sin_n] = rope.Gather(index_n);
  const auto [cos_m, sin_m] = rope.Gather(index_m);
  Attention self(dim, heads);
  CrossAttention cross(dim, heads);
  const torch::Tensor x0 = torch::randn({b, n, dim}), y0 = torch::randn({b, m, dim});
  const torch::Tensor g = torch::randn({b, n, dim});
  for (const bool with_rope : {true, false}) {
    const RopeRows rows_n = with_rope ? RopeRows{cos_n, sin_n} : RopeRows{};
    const RopeRows rows_m = with_rope ? RopeRows{cos_m, sin_m} : RopeRows{};
    std::map<std::string, torch::Tensor> results[2];
    for (const bool fused : {false, true}) {
      UseFusedCpuKernels(fused);
      const torch::Tensor x = x0.clone().requires_grad_(), y = y0.clone().requires_grad_();
      for (auto& p : self->parameters()) p.mutable_grad() = torch::Tensor();
      for (auto& p : cross->parameters()) p.mutable_grad() = torch::Tensor();
      const torch::Tensor a = self(x, rows_n);
      const torch::Tensor c = cross(a, y, rows_n, rows_m);
      ((a + c) * g).sum().backward();
      auto& r = results[fused];
      r["self out"] = a.detach();
      r["cross out"] = c.detach();
      r["dx"] = x.grad();
      r["dy"] = y.grad();
      for (const auto& item : self->named_parameters())
        r["self." + item.key()] = item.value().grad();
      for (const auto& item : cross->named_parameters())
        r["cross." + item.key()] = item.value().grad();
    }
    UseFusedCpuKernels(true);
    for (const auto& [name, reference] : results[0]) {
      const torch::Tensor& value = results[1].at(name);
      ASSERT_TRUE(value.defined()) << name;
      const double scale = reference.abs().max().item<double>();
      EXPECT_LT((value - reference).abs().max().item<double>(), 2e-5 * std::max(1.0, scale))
          << name << (with_rope ? " (RoPE)" : " (no RoPE)");
    }
  }
}

// ApplyLinear's fused function against the module's own forward: 2D, 3D and non-contiguous
// inputs, the gradients of input, weight and bias, and an input that needs no gradient.
TEST(ApplyLinear, FusedEqualsModuleForwardAndBackward) {
  torch::manual_seed(8);
  torch::nn::Linear layer(torch::nn::LinearOptions(48, 80));
  const std::vector<torch::Tensor> inputs = {torch::randn({33, 48}), torch::randn({3, 17, 48}),
                                             torch::randn({3, 48, 17}).transpose(1, 2)};
  for (size_t k = 0; k < inputs.size(); ++k) {
    for (const bool input_grad : {true, false}) {
      std::vector<torch::Tensor> outputs, grads;
      for (const bool fused : {false, true}) {
        UseFusedCpuKernels(fused);
        layer->zero_grad();
        const torch::Tensor x = inputs[k].clone().requires_grad_(input_grad);
        const torch::Tensor y = ApplyLinear(layer, x);
        const torch::Tensor g = torch::linspace(-1, 1, y.numel()).view(y.sizes());
        (y * g).sum().backward();
        outputs.push_back(y.detach());
        grads.push_back(input_grad ? x.grad() : torch::zeros({1}));
        grads.push_back(layer->weight.grad().clone());
        grads.push_back(layer->bias.grad().clone());
      }
      UseFusedCpuKernels(true);
      ASSERT_EQ(outputs[1].sizes(), outputs[0].sizes()) << k;
      EXPECT_LT((outputs[1] - outputs[0]).abs().max().item<double>(), 1e-5) << k;
      for (int j = 0; j < 3; ++j) {
        const torch::Tensor &ref = grads[j], &value = grads[3 + j];
        ASSERT_TRUE(value.defined()) << k << " " << j;
        EXPECT_LT((value - ref).abs().max().item<double>(),
                  2e-5 * std::max(1.0, ref.abs().max().item<double>()))
            << "input " << k << ", gradient " << j << (input_grad ? "" : " (x needs none)");
      }
    }
  }
}

// The whole tiny network, forward and backward, fused against reference: same loss, same
// gradients of every parameter.
TEST(CrocoNet, FusedKernelsGiveTheReferenceLossAndGradients) {
  torch::manual_seed(6);
  CrocoNet net(CrocoConfig::Preset("tiny"));
  const torch::Tensor img1 = torch::randn({2, 3, 224, 224}), img2 = torch::randn({2, 3, 224, 224});
  const torch::Tensor mask = net->RandomMask(2);
  std::map<std::string, torch::Tensor> grads[2];
  double losses[2];
  for (const bool fused : {false, true}) {
    UseFusedCpuKernels(fused);
    net->zero_grad();
    const CrocoOutput out = net->forward(img1, img2, mask);
    const torch::Tensor loss = MaskedMseLoss(out.prediction, out.mask, out.target);
    loss.backward();
    losses[fused] = loss.item<double>();
    for (const auto& item : net->named_parameters())
      grads[fused][item.key()] = item.value().grad().clone();
  }
  UseFusedCpuKernels(true);
  EXPECT_NEAR(losses[1], losses[0], 1e-5 * losses[0]);
  for (const auto& [name, reference] : grads[0]) {
    const double scale = reference.abs().max().item<double>();
    EXPECT_LT((grads[1].at(name) - reference).abs().max().item<double>(),
              1e-4 * std::max(scale, 1e-3))
        << name;
  }
}

// Row softmax and its backward against ATen's, with large and very negative scores (exp
// underflow) in the rows.
TEST(CpuKernels, SoftmaxRowsMatchAten) {
  torch::manual_seed(7);
  torch::Tensor x = torch::randn({13, 197}) * 20;
  x.index_put_({0, 5}, 500.0f);
  const torch::Tensor expected = torch::softmax(x, 1);
  torch::Tensor p = x.clone();
  kernels::SoftmaxRows(p.data_ptr<float>(), 13, 197);
  EXPECT_TRUE(torch::allclose(p, expected, 1e-5, 1e-7));
  const torch::Tensor dp = torch::randn({13, 197});
  const torch::Tensor expected_ds = at::_softmax_backward_data(dp, expected, 1, torch::kFloat32);
  torch::Tensor ds = dp.clone();
  kernels::SoftmaxRowsBackward(p.data_ptr<float>(), ds.data_ptr<float>(), 13, 197);
  EXPECT_TRUE(torch::allclose(ds, expected_ds, 1e-5, 1e-6));
}

// The vectorised exp and GELU kernels against double-precision references, over the range
// activations take (and the tails, where erf saturates and exp underflows), forward and
// backward, through the autograd function and with the reference switch.
TEST(Gelu, KernelsMatchDoublePrecisionForwardAndBackward) {
  for (float a = -90.0f; a <= 0.0f; a += 0.0137f) {
    const double truth = std::exp(static_cast<double>(std::max(a, -87.0f)));
    ASSERT_NEAR(kernels::ExpNonPositive(a), truth, 2.5e-7 * truth) << a;
  }
  torch::manual_seed(4);
  const torch::Tensor special =
      torch::tensor({0.0f, 1e-8f, -1e-8f, 0.5f, -0.5f, 3.0f, -3.0f, 6.0f, -6.0f, 10.0f, -10.0f,
                     14.0f, -14.0f, 40.0f, -40.0f, 1e4f, -1e4f});
  const torch::Tensor x0 = torch::cat({torch::randn({200003}) * 3, special});
  const torch::Tensor g = torch::randn({x0.numel()});
  // The reference: exact GELU and its derivative in double precision.
  const torch::Tensor xd = x0.to(torch::kFloat64).requires_grad_();
  const torch::Tensor yd = torch::gelu(xd);
  (yd * g.to(torch::kFloat64)).sum().backward();
  const torch::Tensor scale = x0.abs().clamp_min(1).to(torch::kFloat64);
  for (const bool fused : {true, false}) {
    UseFusedCpuKernels(fused);
    const torch::Tensor x = x0.clone().requires_grad_();
    const torch::Tensor y = Gelu(x);
    (y * g).sum().backward();
    const double forward_error = ((y.to(torch::kFloat64) - yd) / scale).abs().max().item<double>();
    const double backward_error =
        ((x.grad().to(torch::kFloat64) - xd.grad()) / (g.abs().clamp_min(1).to(torch::kFloat64)))
            .abs()
            .max()
            .item<double>();
    EXPECT_LT(forward_error, 5e-7) << (fused ? "fused" : "reference");
    EXPECT_LT(backward_error, 1e-6) << (fused ? "fused" : "reference");
  }
  UseFusedCpuKernels(true);
  // Non-contiguous input takes ATen's path and agrees.
  const torch::Tensor m = torch::randn({64, 48}).t();
  EXPECT_TRUE(torch::allclose(Gelu(m), torch::gelu(m), 1e-5, 1e-6));
}

TEST(CrocoNet, PatchLayoutAndMaskedNormalisedLoss) {
  CrocoNet net(CrocoConfig::Preset("tiny"));
  torch::manual_seed(2);
  const torch::Tensor images = torch::randn({2, 3, 224, 224});
  const torch::Tensor patches = net->Patchify(images);
  ASSERT_EQ(patches.sizes(), (std::vector<int64_t>{2, 196, 768}));
  // Patch 1 is columns 16..31 of rows 0..15; its vector is (row, column, channel).
  EXPECT_EQ(patches[0][1][0].item<float>(), images[0][0][0][16].item<float>());
  EXPECT_EQ(patches[0][1][1].item<float>(), images[0][1][0][16].item<float>());
  EXPECT_EQ(patches[0][1][3].item<float>(), images[0][0][0][17].item<float>());
  EXPECT_EQ(patches[1][15][48].item<float>(), images[1][0][17][16].item<float>());  // row 1, col 1
  EXPECT_TRUE(torch::equal(net->Unpatchify(patches), images));

  const torch::Tensor mask = net->RandomMask(2);
  // A perfect prediction of the normalised target has zero loss; visible tokens do not count.
  torch::Tensor target = patches;
  const torch::Tensor normalised =
      (target - target.mean(-1, true)) / torch::sqrt(target.var(-1, true, true) + 1e-6);
  torch::Tensor prediction = normalised.clone();
  EXPECT_LT(MaskedMseLoss(prediction, mask, target).item<float>(), 1e-10);
  prediction.masked_fill_(torch::logical_not(mask).unsqueeze(-1), 5.0);
  EXPECT_LT(MaskedMseLoss(prediction, mask, target).item<float>(), 1e-10);
  prediction.masked_fill_(mask.unsqueeze(-1), 0.0);
  EXPECT_NEAR(MaskedMseLoss(prediction, mask, target).item<float>(), 1.0 * 767 / 768, 1e-3);
  EXPECT_NEAR(MaskedMseLoss(prediction, mask, target, false).item<float>(),
              patches.pow(2).mean(-1).masked_select(mask).mean().item<float>(), 1e-5);
}

// The tiny preset learns a fixed pair quickly: the masked loss halves in 150 AdamW steps. The
// second image is the first shifted by one patch, so the decoder can copy through cross-attention.
TEST(CrocoNet, TinyPresetOverfitsAFixedPair) {
  torch::manual_seed(5);
  torch::set_num_threads(2);
  CrocoNet net(CrocoConfig::Preset("tiny"));
  torch::Tensor base = torch::nn::functional::interpolate(
      torch::randn({2, 3, 30, 30}), torch::nn::functional::InterpolateFuncOptions()
                                        .size(std::vector<int64_t>{240, 240})
                                        .mode(torch::kBilinear)
                                        .align_corners(false));
  const torch::Tensor img1 = base.narrow(2, 0, 224).narrow(3, 0, 224).contiguous();
  const torch::Tensor img2 = base.narrow(2, 16, 224).narrow(3, 16, 224).contiguous();
  const torch::Tensor mask = net->RandomMask(2);
  torch::optim::AdamW optimizer(
      net->parameters(), torch::optim::AdamWOptions(2e-3).betas({0.9, 0.95}).weight_decay(0.05));
  float first = 0, last = 0;
  for (int step = 0; step < 150; ++step) {
    const CrocoOutput out = net->forward(img1, img2, mask);
    const torch::Tensor loss = MaskedMseLoss(out.prediction, out.mask, out.target);
    if (step == 0) first = loss.item<float>();
    last = loss.item<float>();
    optimizer.zero_grad();
    loss.backward();
    if (step == 0) {
      ASSERT_TRUE(net->mask_token.grad().defined());
      EXPECT_GT(net->mask_token.grad().abs().sum().item<float>(), 0);
    }
    optimizer.step();
  }
  EXPECT_LT(last, 0.5 * first) << "first " << first << ", last " << last;
  std::printf("tiny overfit: masked loss %.4f -> %.4f in 150 steps\n", first, last);
}

// Both directions with Debian's python3-torch: Python's torch.load reads the export as a plain dict
// of tensors with CroCoNet's names and the same values; a dict saved by Python's torch.save loads
// back into the C++ model.
TEST(StateDict, PythonTorchReadsTheExportAndWritesWhatWeLoad) {
  test::TempDir dir;
  torch::manual_seed(9);
  CrocoNet net(CrocoConfig::Preset("tiny"));
  SaveStateDict(net, dir.File("export.pt"));
  test::WriteText(dir.File("check.py"), R"py(
import json, sys, torch
sd = torch.load(sys.argv[1])
assert isinstance(sd, dict), type(sd)
out = {k: [list(v.shape), float(v.double().sum()), str(v.dtype)] for k, v in sd.items()}
torch.save({k: v * 2 for k, v in sd.items()}, sys.argv[2])
json.dump(out, open(sys.argv[3], "w"))
)py");
  const test::CommandResult python =
      test::RunCommand("/usr/bin/python3 " + dir.File("check.py") + " " + dir.File("export.pt") +
                       " " + dir.File("doubled.pt") + " " + dir.File("summary.json"));
  ASSERT_EQ(python.exit_code, 0)
      << "Debian's python3-torch must be installed (scripts/setup does): " << python.output;
  const nlohmann::json summary = nlohmann::json::parse(ReadFileToString(dir.File("summary.json")));
  size_t compared = 0;
  for (const auto& item : net->named_parameters()) {
    ASSERT_TRUE(summary.contains(item.key())) << item.key();
    const auto& entry = summary[item.key()];
    EXPECT_EQ(entry[0].get<std::vector<int64_t>>(), item.value().sizes().vec()) << item.key();
    EXPECT_NEAR(entry[1].get<double>(), item.value().to(torch::kFloat64).sum().item<double>(), 1e-6)
        << item.key();
    EXPECT_EQ(entry[2], "torch.float32");
    ++compared;
  }
  EXPECT_EQ(compared, summary.size());
  EXPECT_TRUE(summary.contains("dec_blocks.1.cross_attn.projq.weight"));

  CrocoNet back(CrocoConfig::Preset("tiny"));
  LoadStateDict(back, dir.File("doubled.pt"));
  for (const auto& item : net->named_parameters()) {
    EXPECT_TRUE(torch::equal(back->named_parameters()[item.key()], item.value() * 2)) << item.key();
  }
  // A model of another shape is refused with the keys named.
  CrocoConfig other = CrocoConfig::Preset("tiny");
  other.dec_depth = 1;
  CrocoNet smaller(other);
  try {
    LoadStateDict(smaller, dir.File("export.pt"));
    ADD_FAILURE() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("unexpected dec_blocks.1."), std::string::npos)
        << e.what();
    EXPECT_NE(std::string(e.what()).find("export.pt"), std::string::npos) << e.what();
  }
  EXPECT_THROW(LoadStateDict(back, dir.File("missing.pt")), std::runtime_error);
}

// scripts/croco-checkpoint-to-state-dict on a checkpoint in naver/croco's layout (a dict with
// 'model', an argparse 'args', 'epoch' and an optimiser state, written by Python's torch.save):
// the plain state dict it writes loads into the network with the checkpoint's tensors; a file
// without a model state dict is refused with its name.
TEST(StateDict, CheckpointScriptReSavesNaverLayout) {
  test::TempDir dir;
  torch::manual_seed(10);
  CrocoNet net(CrocoConfig::Preset("tiny"));
  SaveStateDict(net, dir.File("export.pt"));
  test::WriteText(dir.File("make.py"), R"py(
import argparse, sys, torch
sd = torch.load(sys.argv[1])
args = argparse.Namespace(model="CroCoNet(enc_embed_dim=96, dec_embed_dim=64)", lr=1.5e-4)
torch.save({"model": {k: v * 3 for k, v in sd.items()}, "args": args, "epoch": 5,
            "optimizer": {"state": {}, "param_groups": []}}, sys.argv[2])
torch.save({"epoch": 5, "note": "no model here"}, sys.argv[3])
)py");
  const test::CommandResult made =
      test::RunCommand("/usr/bin/python3 " + dir.File("make.py") + " " + dir.File("export.pt") +
                       " " + dir.File("checkpoint.pth") + " " + dir.File("not-a-checkpoint.pth"));
  ASSERT_EQ(made.exit_code, 0) << made.output;
  const std::string script = test::SourceDir() + "/scripts/croco-checkpoint-to-state-dict";
  const test::CommandResult converted =
      test::RunCommand(script + " " + dir.File("checkpoint.pth") + " " + dir.File("plain.pt"));
  ASSERT_EQ(converted.exit_code, 0) << converted.output;
  EXPECT_NE(converted.output.find("args:"), std::string::npos) << converted.output;
  CrocoNet back(CrocoConfig::Preset("tiny"));
  LoadStateDict(back, dir.File("plain.pt"));
  for (const auto& item : net->named_parameters()) {
    EXPECT_TRUE(torch::allclose(back->named_parameters()[item.key()], item.value() * 3))
        << item.key();
  }
  const test::CommandResult refused =
      test::RunCommand(script + " " + dir.File("not-a-checkpoint.pth") + " " + dir.File("x.pt"));
  EXPECT_NE(refused.exit_code, 0);
  EXPECT_NE(refused.output.find("not-a-checkpoint.pth"), std::string::npos) << refused.output;
}

// The error LoadStateDict gives for a file, loaded into the tiny preset ("no error" when none).
std::string TinyLoadError(const std::string& path) {
  CrocoNet net(CrocoConfig::Preset("tiny"));
  try {
    LoadStateDict(net, path);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "no error";
}

// What Python saves, read directly: the OrderedDict state_dict() returns (with its _metadata), a
// {'model': ...} wrapper, naver/croco's full checkpoint (optimiser state, argparse args, epoch,
// scaler), DistributedDataParallel's 'module.' prefix, float16 and non-contiguous tensors. A file
// of the pre-1.6 format is refused with the command that re-saves it. (LibTorch's own unpickler
// failed on all but the plain dict.)
TEST(StateDict, ReadsWhatPythonSavesAsItIs) {
  test::TempDir dir;
  torch::manual_seed(12);
  CrocoNet net(CrocoConfig::Preset("tiny"));
  SaveStateDict(net, dir.File("export.pt"));
  test::WriteText(dir.File("make.py"), R"py(
import argparse, collections, os, sys, torch
out = sys.argv[2]
sd = torch.load(sys.argv[1])
od = collections.OrderedDict((k, v * 2) for k, v in sd.items())
od._metadata = collections.OrderedDict([("", {"version": 1}), ("enc_blocks.0", {"version": 1})])
torch.save(od, os.path.join(out, "ordered.pt"))
torch.save({"model": od}, os.path.join(out, "wrapped.pt"))
params = [torch.nn.Parameter(v.clone()) for v in list(sd.values())[:3]]
opt = torch.optim.AdamW(params, lr=1e-3, betas=(0.9, 0.95))
sum((p ** 2).sum() for p in params).backward()
opt.step()
args = argparse.Namespace(model="CroCoNet(enc_embed_dim=96)", lr=1.5e-4, betas=(0.9, 0.95), amp=True)
torch.save({"model": od, "optimizer": opt.state_dict(), "args": args, "epoch": 3,
            "scaler": {"scale": 65536.0, "growth_factor": 2.0}}, os.path.join(out, "full.pth"))
torch.save({"module." + k: v for k, v in od.items()}, os.path.join(out, "ddp.pt"))
torch.save({k: v.half() for k, v in od.items()}, os.path.join(out, "half.pt"))
torch.save({k: (v.t().contiguous().t() if v.dim() == 2 else v) for k, v in od.items()},
           os.path.join(out, "strided.pt"))
torch.save(od, os.path.join(out, "legacy.pt"), _use_new_zipfile_serialization=False)
torch.save({"epoch": 3, "note": "no weights"}, os.path.join(out, "empty.pth"))
)py");
  const test::CommandResult made = test::RunCommand(
      "/usr/bin/python3 " + dir.File("make.py") + " " + dir.File("export.pt") + " " + dir.File(""));
  ASSERT_EQ(made.exit_code, 0) << made.output;
  for (const char* name : {"ordered.pt", "wrapped.pt", "full.pth", "ddp.pt", "strided.pt"}) {
    CrocoNet back(CrocoConfig::Preset("tiny"));
    ASSERT_NO_THROW(LoadStateDict(back, dir.File(name))) << name;
    for (const auto& item : net->named_parameters())
      EXPECT_TRUE(torch::equal(back->named_parameters()[item.key()], item.value() * 2))
          << name << " " << item.key();
  }
  CrocoNet half(CrocoConfig::Preset("tiny"));
  LoadStateDict(half, dir.File("half.pt"));
  for (const auto& item : net->named_parameters())
    EXPECT_TRUE(torch::allclose(half->named_parameters()[item.key()], item.value() * 2, 2e-3, 2e-3))
        << item.key();
  auto error_of = [&](const std::string& name) { return TinyLoadError(dir.File(name)); };
  EXPECT_NE(error_of("legacy.pt").find("legacy torch.save file (PyTorch < 1.6"), std::string::npos)
      << error_of("legacy.pt");
  EXPECT_NE(error_of("empty.pth")
                .find("neither a state dict (name -> tensor) nor a checkpoint with "
                      "a 'model' state dict; it holds a dict of 2 entries (epoch, "
                      "note)"),
            std::string::npos)
      << error_of("empty.pth");
}

// Hostile or damaged weights, as users download them: a tensor whose storage offset lies far
// beyond its storage (10^6, 2^55: xvc-infer and --init segfaulted), a storage cut to 4 bytes (it
// loaded and read out of bounds), a cut archive, a non-float tensor. Each is an error naming the
// file; nothing is read outside the file's bytes.
TEST(StateDict, HostileAndDamagedFilesAreNamedErrors) {
  test::TempDir dir;
  test::WriteText(dir.File("make.py"), R"py(
import collections, io, os, pickle, sys, zipfile, torch
out = sys.argv[1]
class Storage:
    def __init__(self, key, numel, kind=torch.FloatStorage):
        self.key, self.numel, self.kind = key, numel, kind
class Fake:
    def __init__(self, storage, offset, size, stride):
        self.args = (storage, offset, size, stride, False, collections.OrderedDict())
    def __reduce__(self):
        return (torch._utils._rebuild_tensor_v2, self.args)
def write(name, tensors, storages):
    buffer = io.BytesIO()
    pickler = pickle.Pickler(buffer, protocol=2)
    pickler.persistent_id = lambda o: (("storage", o.kind, o.key, "cpu", o.numel)
                                       if isinstance(o, Storage) else None)
    pickler.dump(collections.OrderedDict(tensors))
    with zipfile.ZipFile(os.path.join(out, name), "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", buffer.getvalue())
        for key, data in storages.items():
            z.writestr("archive/data/" + key, data)
        z.writestr("archive/version", "3\n")
four = bytes(16)
write("offset-1e6.pt", {"mask_token": Fake(Storage("0", 4), 10 ** 6, (1, 1, 4), (4, 4, 1))}, {"0": four})
write("offset-2p55.pt", {"mask_token": Fake(Storage("0", 4), 2 ** 55, (1, 1, 4), (4, 4, 1))}, {"0": four})
write("cut-storage.pt", {"mask_token": Fake(Storage("0", 96), 0, (1, 1, 96), (96, 96, 1))}, {"0": bytes(4)})
write("negative.pt", {"mask_token": Fake(Storage("0", 4), 0, (1, 1, 4), (4, 4, -1))}, {"0": four})
write("ints.pt", {"mask_token": Fake(Storage("0", 4, torch.LongStorage), 0, (1, 1, 4), (4, 4, 1))},
      {"0": bytes(32)})
write("missing.pt", {"mask_token": Fake(Storage("7", 4), 0, (1, 1, 4), (4, 4, 1))}, {"0": four})
good = os.path.join(out, "good.pt")
torch.save({"mask_token": torch.zeros(1, 1, 96)}, good)
data = open(good, "rb").read()
open(os.path.join(out, "truncated.pt"), "wb").write(data[: len(data) // 2])
)py");
  const test::CommandResult made =
      test::RunCommand("/usr/bin/python3 " + dir.File("make.py") + " " + dir.File(""));
  ASSERT_EQ(made.exit_code, 0) << made.output;
  auto error_of = [&](const std::string& name) { return TinyLoadError(dir.File(name)); };
  const std::vector<std::pair<std::string, std::string>> expected = {
      {"offset-1e6.pt",
       "reaches element 1000003 (storage offset 1000000) of a storage of 4 elements"},
      {"offset-2p55.pt", "reaches element 36028797018963971 (storage offset 36028797018963968)"},
      {"cut-storage.pt", "storage 0 declares 96 float32 elements but its zip entry holds 4 bytes"},
      {"negative.pt", "negative size or stride"},
      {"ints.pt", "mask_token holds int64 values; the model's weights are floating point"},
      {"missing.pt", "storage 7 is not in the archive"},
      {"truncated.pt", "not a torch.save file (no zip end-of-directory record)"},
      // A well-formed file of the wrong content still gets the key-by-key comparison.
      {"good.pt", "state dict does not fit the tiny model: missing "}};
  for (const auto& [name, message] : expected) {
    const std::string error = error_of(name);
    EXPECT_EQ(error.rfind(dir.File(name) + ": ", 0), 0u) << name << ": " << error;
    EXPECT_NE(error.find(message), std::string::npos) << name << ": " << error;
  }
}

}  // namespace
}  // namespace xvc::croco
