// Training throughput of the CroCo v2 network against the machine's matrix-product rate measured in
// the same run: images/s, achieved GFLOP/s (model FLOPs counted from the architecture, forward x 3
// for forward + backward), the share of the machine's fastest large product (torch::mm or oneDNN's
// sgemm), the time RoPE takes per step, and the data loader alone.
//
//   build/bench/bench_train [--preset vitb_small --batch 8 --batch 16] [--steps 3] [--profile P]
//                           [--no-reference] [--catalogue demo-output/catalogue.sqlite]
//
// By default each configuration is timed twice, steps interleaved: with xvc's runtime (caching
// allocator, fused CPU kernels) and with the reference (LibTorch's default allocator, ATen's
// composite attention and GELU), so that the speed-up is a same-run ratio.
#include <torch/csrc/autograd/profiler_legacy.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>

#include "stages/catalogue/catalogue.h"
#include "training/cpu_kernels.h"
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

// One configuration of the CPU runtime: xvc's (caching allocator, fused kernels) or the
// reference (LibTorch's default allocator, ATen's composite operators).
struct Runtime {
  const char* name;
  bool optimised;
  void Apply() const {
    UseCachingCpuAllocator(optimised);
    UseFusedCpuKernels(optimised);
  }
};

// The faster of torch::mm and the oneDNN sgemm xvc's kernels use (torch_runtime.h).
double PeakGflops() { return MeasurePeakGemmGflops(8); }

// Nanoseconds per element of the GELU kernels on one thread (best of 5 over 1M elements in
// [-4, 4]): about 1 ns forward when the loops are vectorised, several times that when a compiler
// or flag change has left them scalar, which this line is here to show.
std::pair<double, double> GeluKernelNanoseconds() {
  const int64_t n = 1 << 20;
  const torch::Tensor x = torch::rand({n}) * 8 - 4, dy = torch::randn({n});
  torch::Tensor y = torch::empty({n}), dx = torch::empty({n});
  double forward = 1e30, backward = 1e30;
  for (int r = 0; r < 5; ++r) {
    double start = Now();
    kernels::GeluForward(x.data_ptr<float>(), y.data_ptr<float>(), n);
    forward = std::min(forward, Now() - start);
    start = Now();
    kernels::GeluBackward(x.data_ptr<float>(), dy.data_ptr<float>(), dx.data_ptr<float>(), n);
    backward = std::min(backward, Now() - start);
  }
  return {1e9 * forward / n, 1e9 * backward / n};
}

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);  // first: it may re-execute the program
  std::vector<std::string> presets = {"vitb_small", "tiny"};
  std::vector<int> batches = {8, 16};
  int steps = 3;
  bool reference = true;
  std::string catalogue;
  CLI::App app("Training benchmark");
  app.add_option("--preset", presets);
  app.add_option("--batch", batches);
  app.add_option("--steps", steps, "Timed steps per configuration (after one warm-up step)")
      ->check(CLI::PositiveNumber);
  app.add_flag("--reference,!--no-reference", reference,
               "Also time the reference runtime (default allocator, ATen's composite attention "
               "and GELU), its steps interleaved with xvc's, for a same-run ratio");
  app.add_option("--catalogue", catalogue,
                 "Also time the data loader alone on this catalogue's crops");
  TorchThreadOptions threads;
  app.add_option("--torch-threads", threads.intra_op_threads, "ATen threads (0 = all cores)");
  app.add_option("--blas-threads", threads.blas_threads, "OpenBLAS threads (0 = all cores)");
  std::string profile;
  app.add_option("--profile", profile,
                 "Write a chrome://tracing file of one more step of each configuration (ATen's "
                 "profiler, xvc's runtime) to PROFILE.<preset>.<batch>.json; "
                 "bench/profile_summary.py sums it by operator");
  CLI11_PARSE(app, argc, argv);
  ConfigureTorchThreads(threads);
  std::vector<Runtime> runtimes = {{"xvc", true}};
  if (reference) runtimes.insert(runtimes.begin(), Runtime{"reference", false});
  // The peak: the best of 2048^2 and 3072^2 products (into a preallocated output), before and
  // after the training steps; the larger is used.
  UseCachingCpuAllocator(true);
  const double peak_before = PeakGflops();
  std::printf(
      "machine: %d torch threads, %d BLAS threads (0 = all cores), %s BLAS, GEMM peak "
      "%.1f GFLOP/s before the steps\n",
      torch::get_num_threads(), threads.blas_threads, BlasKind().c_str(), peak_before);
  const auto [gelu_forward_ns, gelu_backward_ns] = GeluKernelNanoseconds();
  std::printf("GELU kernels: %.2f ns forward, %.2f ns backward per element on one thread\n",
              gelu_forward_ns, gelu_backward_ns);
  std::printf("xvc's linears and attention products: %s\n",
              croco::kernels::HaveDnnlSgemm()
                  ? "oneDNN dnnl_sgemm"
                  : "BLAS sgemm_ (no dnnl_sgemm, or XVC_NO_DNNL_SGEMM)");
  struct Result {
    std::string label;
    int batch;
    double seconds_per_step, fastest_step, flops;
  };
  std::vector<Result> results;
  for (const std::string& preset : presets) {
    for (int batch : batches) {
      torch::manual_seed(0);
      CrocoNet net(CrocoConfig::Preset(preset));
      torch::optim::AdamW optimizer(net->parameters(),
                                    torch::optim::AdamWOptions(1e-4).betas({0.9, 0.95}));
      const torch::Tensor img1 = torch::randn({batch, 3, 224, 224}),
                          img2 = torch::randn({batch, 3, 224, 224});
      auto step = [&] {
        const torch::Tensor mask = net->RandomMask(batch);
        const double start = Now();
        const CrocoOutput out = net->forward(img1, img2, mask);
        const torch::Tensor loss = MaskedMseLoss(out.prediction, out.mask, out.target);
        optimizer.zero_grad();
        loss.backward();
        optimizer.step();
        return Now() - start;
      };
      // The runtimes one after the other, each after its own warm-up step and with the caching
      // allocator's free lists emptied first (interleaving their steps slowed both).
      std::vector<double> total(runtimes.size(), 0), fastest(runtimes.size(), 1e30);
      for (size_t r = 0; r < runtimes.size(); ++r) {
        ReleaseCachedCpuMemory();
        runtimes[r].Apply();
        for (int s = 0; s <= steps; ++s) {
          const double seconds = step();
          if (s == 0) continue;
          total[r] += seconds;
          fastest[r] = std::min(fastest[r], seconds);
        }
      }
      if (!profile.empty()) {
        runtimes.back().Apply();
        torch::autograd::profiler::RecordProfile recording(profile + "." + preset + "." +
                                                           std::to_string(batch) + ".json");
        step();
      }
      const double flops = 3 * ForwardFlopsPerPair(net->config) * batch;
      for (size_t r = 0; r < runtimes.size(); ++r) {
        results.push_back({preset + " batch " + std::to_string(batch) + " " + runtimes[r].name,
                           batch, total[r] / steps, fastest[r], flops});
      }
      // RoPE: the rotations the fused attention makes in a forward (q and k of every attention,
      // every (batch, head) slice), timed alone on rows of the same shapes with the same threads.
      // The backward recomputes them and rotates the gradients back, about twice that again.
      double rope = 0;
      if (net->config.UsesRope()) {
        const CrocoConfig& c = net->config;
        const int64_t n = c.NumPatches(), visible = n - c.NumMasked();
        auto time_rotations = [&](int heads, int dim, int64_t slice_rows, int calls) {
          const int d = dim / heads;
          const int64_t slices = int64_t{batch} * heads;
          const torch::Tensor x = torch::randn({slices * slice_rows, d}),
                              cos = torch::randn({slice_rows, d}),
                              sin = torch::randn({slice_rows, d});
          torch::Tensor y = torch::empty({slices * slice_rows, d});
          const double start = Now();
          for (int k = 0; k < calls; ++k) {
            at::parallel_for(0, slices, 1, [&](int64_t begin, int64_t end) {
              for (int64_t i = begin; i < end; ++i)
                kernels::RotateRows(x.data_ptr<float>() + i * slice_rows * d, d,
                                    cos.data_ptr<float>(), sin.data_ptr<float>(),
                                    static_cast<int>(slice_rows), d,
                                    y.data_ptr<float>() + i * slice_rows * d);
            });
          }
          return Now() - start;
        };
        // Per layer: encoder self-attention on image 1's visible and image 2's tokens (q and k);
        // decoder self-attention (q, k) and cross-attention (q, and k of the memory).
        rope = time_rotations(c.enc_heads, c.enc_dim, visible, 2 * c.enc_depth) +
               time_rotations(c.enc_heads, c.enc_dim, n, 2 * c.enc_depth) +
               time_rotations(c.dec_heads, c.dec_dim, n, 4 * c.dec_depth);
      }
      std::printf(
          "%s batch %d: RoPE rotations %.1f ms per forward (%.1f%% of xvc's step; the backward "
          "about twice that again)\n",
          preset.c_str(), batch, 1000 * rope, 100 * rope / (total.back() / steps));
      std::fflush(stdout);
    }
  }
  const double peak = std::max(peak_before, PeakGflops());
  std::printf(
      "GEMM peak %.1f GFLOP/s (the faster of torch::mm and oneDNN's sgemm; the larger of before "
      "and after "
      "the steps)\n",
      peak);
  for (size_t i = 0; i < results.size(); ++i) {
    const Result& r = results[i];
    std::printf(
        "%s: %.2f s/step, %.1f images/s (2 per pair), %.1f model GFLOP/step, %.1f GFLOP/s = "
        "%.0f%% of the GEMM peak",
        r.label.c_str(), r.seconds_per_step, 2.0 * r.batch / r.seconds_per_step, r.flops / 1e9,
        r.flops / r.seconds_per_step / 1e9, 100 * r.flops / r.seconds_per_step / 1e9 / peak);
    std::printf(" (fastest step %.2f s)", r.fastest_step);
    if (reference && i % 2 == 1)
      std::printf("; %.2fx the reference's speed",
                  results[i - 1].seconds_per_step / r.seconds_per_step);
    std::printf("\n");
  }
  if (!catalogue.empty()) {
    DataOptions data;
    data.catalogue = catalogue;
    data.catalogue_reader = [](const std::string& path, double min_quality) {
      Catalogue opened(path, Catalogue::OpenMode::kExisting);
      std::vector<PairSample> pairs;
      for (ExtractedCropPair& p : opened.ExtractedCropPairs(min_quality))
        pairs.push_back({std::move(p.path1), std::move(p.path2), std::move(p.dataset)});
      return pairs;
    };
    const auto pairs = CollectPairs(data);
    std::printf("data loader alone on %zu pairs: %.1f images/s with 2 workers\n", pairs.size(),
                MeasureLoaderImagesPerSecond(pairs, data, 16, 20, 2));
  }
  return 0;
}
