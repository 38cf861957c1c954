// Training throughput of the CroCo v2 network against the machine's matrix-product rate measured in
// the same run: images/s, achieved GFLOP/s (model FLOPs counted from the architecture, forward x 3
// for forward + backward), the share of the large-torch::mm rate, the time RoPE takes per step,
// and the data loader alone.
//
//   build/bench/bench_train [--preset vitb_small --batch 8 --batch 16] [--steps 3] [--profile P]
//                           [--catalogue demo-output/catalogue.sqlite]
#include <torch/csrc/autograd/profiler_legacy.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>

#include "training/croco_model.h"
#include "training/torch_runtime.h"
#include "training/trainer.h"

using namespace xvc;
using namespace xvc::croco;

namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// Forward multiply-add FLOPs (x2) per pair: linears, attention products, patch embedding, head.
double ForwardFlopsPerPair(const CrocoConfig& c) {
  const double n = c.NumPatches(), visible = n - c.NumMasked(),
               patch = 3.0 * c.patch_size * c.patch_size;
  const double ce = c.enc_dim, cd = c.dec_dim;
  auto encoder = [&](double tokens) {
    return c.enc_depth * (24 * tokens * ce * ce + 4 * tokens * tokens * ce) + 2 * n * patch * ce;
  };
  const double decoder =
      c.dec_depth * (28 * n * cd * cd + 4 * n * cd * cd + 4 * n * n * cd + 4 * n * n * cd);
  return encoder(visible) + encoder(n) + 2 * (visible + n) * ce * cd + decoder + 2 * n * cd * patch;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> presets = {"vitb_small", "tiny"};
  std::vector<int> batches = {8, 16};
  int steps = 3;
  std::string catalogue;
  CLI::App app("Training benchmark");
  app.add_option("--preset", presets);
  app.add_option("--batch", batches);
  app.add_option("--steps", steps, "Timed steps per configuration (after one warm-up step)");
  app.add_option("--catalogue", catalogue,
                 "Also time the data loader alone on this catalogue's crops");
  TorchThreadOptions threads;
  app.add_option("--torch-threads", threads.intra_op_threads, "ATen threads (0 = all cores)");
  app.add_option("--blas-threads", threads.blas_threads, "OpenBLAS threads (0 = all cores)");
  std::string profile;
  app.add_option("--profile", profile,
                 "Write a chrome://tracing file of one timed step of each configuration (ATen's "
                 "profiler) to PROFILE.<preset>.<batch>.json; bench/profile_summary.py sums it "
                 "by operator");
  CLI11_PARSE(app, argc, argv);
  ConfigureTorchThreads(threads);
  const double peak = MeasureMatmulGflops(2048, 5);
  std::printf(
      "machine: %d torch threads, %d BLAS threads (0 = all cores), %s BLAS, torch::mm 2048 peak "
      "%.1f "
      "GFLOP/s\n",
      torch::get_num_threads(), threads.blas_threads, BlasKind().c_str(), peak);
  for (const std::string& preset : presets) {
    for (int batch : batches) {
      torch::manual_seed(0);
      CrocoNet net(CrocoConfig::Preset(preset));
      torch::optim::AdamW optimizer(net->parameters(),
                                    torch::optim::AdamWOptions(1e-4).betas({0.9, 0.95}));
      const torch::Tensor img1 = torch::randn({batch, 3, 224, 224}),
                          img2 = torch::randn({batch, 3, 224, 224});
      double total = 0;
      for (int s = 0; s <= steps; ++s) {
        const torch::Tensor mask = net->RandomMask(batch);
        std::unique_ptr<torch::autograd::profiler::RecordProfile> recording;
        if (!profile.empty() && s == steps)  // the last step, not timed
          recording = std::make_unique<torch::autograd::profiler::RecordProfile>(
              profile + "." + preset + "." + std::to_string(batch) + ".json");
        const double start = Now();
        const CrocoOutput out = net->forward(img1, img2, mask);
        const torch::Tensor loss = MaskedMseLoss(out.prediction, out.mask, out.target);
        optimizer.zero_grad();
        loss.backward();
        optimizer.step();
        if (s > 0 && !recording) total += Now() - start;
      }
      const double per_step = total / (profile.empty() ? steps : steps - 1);
      const double flops = 3 * ForwardFlopsPerPair(net->config) * batch;
      // RoPE alone: the same Apply calls a forward makes (q and k of every attention), timed on
      // tensors of the same shapes; the backward of an elementwise op costs about the same again.
      double rope = 0;
      if (net->config.UsesRope()) {
        torch::NoGradGuard no_grad;
        const CrocoConfig& c = net->config;
        const int n = c.NumPatches(), visible = n - c.NumMasked();
        Rope2d enc(c.enc_dim / c.enc_heads, c.GridSize(), c.RopeBase());
        Rope2d dec(c.dec_dim / c.dec_heads, c.GridSize(), c.RopeBase());
        auto time_apply = [&](const Rope2d& r, int heads, int dim, int tokens, int calls) {
          const torch::Tensor index =
              torch::arange(tokens).unsqueeze(0).expand({batch, tokens}).contiguous();
          const auto [cos, sin] = r.Gather(index);
          const torch::Tensor t = torch::randn({batch, heads, tokens, dim / heads});
          const double start = Now();
          for (int k = 0; k < calls; ++k) Rope2d::Apply(t, cos, sin);
          return Now() - start;
        };
        rope = time_apply(enc, c.enc_heads, c.enc_dim, visible, 2 * c.enc_depth) +
               time_apply(enc, c.enc_heads, c.enc_dim, n, 2 * c.enc_depth) +
               time_apply(dec, c.dec_heads, c.dec_dim, n, 4 * c.dec_depth);
      }
      std::printf(
          "%s batch %d: %.2f s/step, %.1f images/s (2 per pair), %.1f model GFLOP/step, %.1f "
          "GFLOP/s = %.0f%% "
          "of torch::mm; RoPE forward %.1f ms/step (%.1f%%, about twice that with its backward)\n",
          preset.c_str(), batch, per_step, 2.0 * batch / per_step, flops / 1e9,
          flops / per_step / 1e9, 100 * flops / per_step / 1e9 / peak, 1000 * rope,
          100 * rope / per_step);
      std::fflush(stdout);
    }
  }
  if (!catalogue.empty()) {
    DataOptions data;
    data.catalogue = catalogue;
    const auto pairs = CollectPairs(data);
    std::printf("data loader alone on %zu pairs: %.1f images/s with 2 workers\n", pairs.size(),
                MeasureLoaderImagesPerSecond(pairs, data, 16, 20, 2));
  }
  return 0;
}
