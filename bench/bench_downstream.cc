// CroCo-Stereo / CroCo-Flow speed: one fine-tuning step (forward, Laplacian loss, backward, AdamW)
// on random tiles, and the tiled inference of one random pair of a given size. Run by
// bench/bench_downstream_peer.py against naver/croco's code; figures in docs/benchmarks.md.
//
//   bench_downstream [--preset tiny] [--task stereo] [--tile 352x704] [--batch 2] [--steps 2]
//       [--image 540x960] [--overlap 0.7] [--head-features 256] [--threads 0]
//       [--no-caching-allocator]
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>

#include "training/cpu_kernels.h"
#include "training/croco_downstream.h"
#include "training/downstream_inference.h"
#include "training/torch_runtime.h"

namespace {

double Seconds(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// Forward FLOPs (a multiply-add counts 2) of one pair of tiles: patch embedding, encoder blocks on
// both images, decoder blocks on image 1 (self- and cross-attention, MLP), and every convolution of
// the DPT head at its resolution. Bilinear upsampling, norms and activations are left out.
double ForwardFlops(const xvc::croco::DownstreamConfig& c) {
  const double n = static_cast<double>(c.tile_height / 16) * (c.tile_width / 16);
  const double e = c.backbone.enc_dim, d = c.backbone.dec_dim;
  double flops = 2 * 2 * n * 768 * e;                                // patch embedding, two images
  flops += 2 * n * c.backbone.enc_depth * (24 * e * e + 4 * n * e);  // encoder, two images
  flops += 2 * 2 * n * e * d;                                        // decoder embedding
  flops += n * c.backbone.dec_depth * (32 * d * d + 8 * n * d);      // decoder on image 1
  const double h = c.tile_height, w = c.tile_width, f = c.head.feature_dim;
  auto conv = [](double cin, double cout, double k, double out_pixels) {
    return 2 * cin * cout * k * k * out_pixels;
  };
  const auto& l = c.head.layer_dims;
  const std::array<int, 4> hooks = c.Hooks();
  std::array<double, 4> tokens;
  for (int k = 0; k < 4; ++k) tokens[k] = hooks[k] < c.backbone.enc_depth ? e : d;
  const double p16 = n, p4 = p16 * 16, p8 = p16 * 4, p32 = p16 / 4;
  flops += conv(tokens[0], l[0], 1, p16) + conv(l[0], l[0], 4, p16);  // to 1/4 (transposed 4x4/4)
  flops += conv(tokens[1], l[1], 1, p16) + conv(l[1], l[1], 2, p16);  // to 1/8
  flops += conv(tokens[2], l[2], 1, p16);                             // 1/16
  flops += conv(tokens[3], l[3], 1, p16) + conv(l[3], l[3], 3, p32);  // to 1/32
  flops +=
      conv(l[0], f, 3, p4) + conv(l[1], f, 3, p8) + conv(l[2], f, 3, p16) + conv(l[3], f, 3, p32);
  // Fusion blocks: refinenet4 one residual unit at 1/32, the others two at their lateral's scale;
  // each ends with a 1 x 1 projection at twice its resolution.
  flops += 2 * conv(f, f, 3, p32) + conv(f, f, 1, p16);
  flops += 4 * conv(f, f, 3, p16) + conv(f, f, 1, p8);
  flops += 4 * conv(f, f, 3, p8) + conv(f, f, 1, p4);
  flops += 4 * conv(f, f, 3, p4) + conv(f, f, 1, p4 * 4);
  flops += conv(f, f / 2, 3, h * w / 4) + conv(f / 2, c.head.last_dim, 3, h * w) +
           conv(c.head.last_dim, c.OutputChannels(), 1, h * w);
  return flops;
}

bool ParseSize(const std::string& text, int* height, int* width) {
  return std::sscanf(text.c_str(), "%dx%d", height, width) == 2 && *height > 0 && *width > 0;
}

}  // namespace

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);
  using namespace xvc::croco;
  CLI::App app("CroCo-Stereo / CroCo-Flow fine-tuning step and tiled inference times");
  std::string preset = "tiny", task_name = "stereo", tile = "352x704", image = "540x960";
  int batch = 2, steps = 2, head_features = 256, threads = 0;
  double overlap = 0.7;
  app.add_option("--preset", preset);
  app.add_option("--task", task_name);
  app.add_option("--tile", tile);
  app.add_option("--batch", batch);
  app.add_option("--steps", steps, "timed steps after one warm-up step");
  app.add_option("--image", image, "HxW of the pair of the tiled inference");
  app.add_option("--overlap", overlap);
  app.add_option("--head-features", head_features);
  app.add_option("--threads", threads);
  bool caching_allocator = true;
  app.add_flag("!--no-caching-allocator", caching_allocator,
               "LibTorch's own CPU allocator (page faults)");
  CLI11_PARSE(app, argc, argv);
  xvc::TorchThreadOptions thread_options;
  thread_options.intra_op_threads = threads;
  xvc::ConfigureTorchThreads(thread_options);
  xvc::UseCachingCpuAllocator(caching_allocator);
  const Task task = task_name == "flow" ? Task::kFlow : Task::kStereo;
  DownstreamConfig config = DownstreamConfig::ForTask(task, preset);
  config.head.feature_dim = head_features;
  int image_height = 0, image_width = 0;
  if (!ParseSize(tile, &config.tile_height, &config.tile_width) ||
      !ParseSize(image, &image_height, &image_width)) {
    std::fprintf(stderr, "--tile and --image are HxW\n");
    return 2;
  }
  config.backbone.img_size = std::max(config.tile_height, config.tile_width);
  const double peak = xvc::MeasurePeakGemmGflops(3);
  torch::manual_seed(0);
  CrocoDownstream model(config);
  std::vector<torch::Tensor> decay, no_decay;
  for (const auto& item : model->named_parameters())
    (item.value().dim() <= 1 ? no_decay : decay).push_back(item.value());
  torch::optim::AdamW optimizer(
      {torch::optim::OptimizerParamGroup(decay), torch::optim::OptimizerParamGroup(no_decay)},
      torch::optim::AdamWOptions(3e-5).betas({0.9, 0.95}).weight_decay(0.05));
  const torch::Tensor img1 = torch::randn({batch, 3, config.tile_height, config.tile_width});
  const torch::Tensor img2 = torch::randn({batch, 3, config.tile_height, config.tile_width});
  const torch::Tensor truth =
      torch::randn({batch, config.PredictionChannels(), config.tile_height, config.tile_width}) * 5;
  model->train();
  double total = 0, fastest = 1e30, loss_value = 0;
  for (int step = 0; step <= steps; ++step) {
    const auto start = std::chrono::steady_clock::now();
    const torch::Tensor loss = DownstreamLossValue(config, model->forward(img1, img2), truth);
    optimizer.zero_grad();
    loss.backward();
    optimizer.step();
    loss_value = loss.item<double>();
    const double seconds = Seconds(start);
    if (step > 0) {
      total += seconds;
      fastest = std::min(fastest, seconds);
    }
  }
  std::printf("machine: %d torch threads, peak %.1f GFLOP/s (the faster of torch::mm and %s)\n",
              torch::get_num_threads(), peak, kernels::HaveDnnlSgemm() ? "oneDNN sgemm" : "sgemm_");
  const double step_flops = 3 * batch * ForwardFlops(config);  // forward + backward (2x)
  std::printf(
      "%s %s finetune step: %.4f s/step (batch %d, tile %dx%d, head %d), fastest %.4f s, loss "
      "%.4f, "
      "%.1f GFLOP/step, %.1f GFLOP/s = %.0f%% of the peak\n",
      preset.c_str(), task_name.c_str(), total / steps, batch, config.tile_height,
      config.tile_width, head_features, fastest, loss_value, step_flops / 1e9,
      step_flops / (total / steps) / 1e9, 100 * step_flops / (total / steps) / 1e9 / peak);
  TilingOptions tiling;
  tiling.tile_height = config.tile_height;
  tiling.tile_width = config.tile_width;
  tiling.overlap = overlap;
  const torch::Tensor pair1 = torch::randn({1, 3, image_height, image_width});
  const torch::Tensor pair2 = torch::randn({1, 3, image_height, image_width});
  TiledInference(model, pair1, pair2, tiling);  // warm-up
  const auto start = std::chrono::steady_clock::now();
  const TiledPrediction tiled = TiledInference(model, pair1, pair2, tiling);
  const double seconds = Seconds(start), tiled_flops = tiled.tiles * ForwardFlops(config);
  std::printf(
      "%s %s tiled inference: %.4f s for %dx%d, %d tiles (overlap %.2f), %.1f GFLOP, %.0f%% of the "
      "peak\n",
      preset.c_str(), task_name.c_str(), seconds, image_height, image_width, tiled.tiles, overlap,
      tiled_flops / 1e9, 100 * tiled_flops / seconds / 1e9 / peak);
  return 0;
}
