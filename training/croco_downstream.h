#pragma once
// CroCo-Stereo and CroCo-Flow (CroCo v2 paper, Sec. 4 and appendix): the pre-trained encoder and
// decoder without masking, both images through the encoder, the decoder on image 1's tokens with
// cross-attention to image 2's, and a DPT head on four of the blocks' features. Reimplemented from
// the paper and the checkpoint layout; module and parameter names follow naver/croco's
// CroCoDownstreamBinocular with PixelwiseTaskWithDPT (`head.dpt.scratch.refinenet1.out_conv...`)
// so that a stereoflow checkpoint moves between the two unchanged.
//
// The head (DPT, Ranftl et al. 2021): the four blocks' tokens (B x N x C) become B x C x h x w
// maps, a 1 x 1 convolution projects each to its layer width, and they are resampled to 1/4
// (transposed 4 x 4 / 4), 1/8 (transposed 2 x 2 / 2), 1/16 (as is) and 1/32 (3 x 3 / 2) of the
// image; 3 x 3 convolutions bring them to the feature width, four fusion blocks (two residual
// units each, bilinear x2) merge them from the coarsest up, and a last head (3 x 3, bilinear x2,
// 3 x 3, ReLU, 1 x 1) gives the output at full resolution: stereo disparity + scale, or flow
// (u, v) + scale, the scale channel last, without activation.

#include <torch/torch.h>

#include <array>
#include <map>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "training/benchmarks/layouts.h"
#include "training/croco_model.h"

namespace xvc::croco {

using benchmarks::Task;

// How the loss reads the scale channel (paper Sec. 4, naver/croco's stereoflow criteria).
enum class DownstreamLoss {
  kLaplacianBounded,    // stereo: d = exp(2a(sigmoid(c / b) - 0.5)), a = b = 3;
                        // flow: d = (b - a) sigmoid(c) + a, a = 1/4, b = 4
  kLaplacianUnbounded,  // d = exp(c) (the ETH3D model)
  kL1,                  // no scale channel: mean |error| (the ablation baseline)
};
DownstreamLoss ParseDownstreamLoss(const std::string& name);  // laplacian, laplacian_unbounded, l1
std::string DownstreamLossName(DownstreamLoss loss);

struct DptHeadConfig {
  int feature_dim = 256;                                // naver/croco's default
  std::array<int, 4> layer_dims = {96, 192, 384, 768};  // the four resampled maps' widths
  int last_dim = 32;
  std::string Check() const;
};

struct DownstreamConfig {
  CrocoConfig backbone;  // its img_size is set to the larger tile side (the RoPE grid)
  Task task = Task::kStereo;
  DownstreamLoss loss = DownstreamLoss::kLaplacianBounded;
  DptHeadConfig head;
  int tile_height = 352, tile_width = 704;  // the training crop (stereo 352 x 704, flow 320 x 384)

  // The paper's configuration of a task on a pre-training preset (tiny ... vitl_base): its tiles,
  // the bounded Laplacian loss, naver/croco's head.
  static DownstreamConfig ForTask(Task task, const std::string& preset);
  int PredictionChannels() const { return task == Task::kStereo ? 1 : 2; }
  int OutputChannels() const {
    return PredictionChannels() + (loss == DownstreamLoss::kL1 ? 0 : 1);
  }
  // The blocks the head reads, counted over encoder then decoder blocks: naver/croco's
  // enc_depth + dec_depth - 1 - i * step, i = 3 ... 0, step = {8: 3, 12: 4, 24: 8}[dec_depth] and
  // ceil(dec_depth / 3) for other depths (the last encoder block and three decoder blocks for
  // ViT-L + Base: 23, 27, 31, 35).
  std::array<int, 4> Hooks() const;
  std::string Check() const;  // "" when consistent
};

// Sets the tile from "HxW" (e.g. "352x704"), and the backbone's position grid to cover it. Throws
// std::invalid_argument naming the text when it is not two positive whole numbers.
void SetTile(const std::string& text, DownstreamConfig* config);

struct ResidualConvUnitImpl : torch::nn::Module {
  explicit ResidualConvUnitImpl(int features);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
};
TORCH_MODULE(ResidualConvUnit);

struct FusionBlockImpl : torch::nn::Module {
  explicit FusionBlockImpl(int features);
  // The coarser path (and the lateral map when given), refined, upsampled x2, projected.
  torch::Tensor forward(const torch::Tensor& path, const torch::Tensor& lateral = torch::Tensor());
  ResidualConvUnit resConfUnit1{nullptr}, resConfUnit2{nullptr};
  torch::nn::Conv2d out_conv{nullptr};
};
TORCH_MODULE(FusionBlock);

struct DptAdapterImpl : torch::nn::Module {
  DptAdapterImpl(const DptHeadConfig& config, const std::array<int, 4>& token_dims,
                 int output_channels, int patch_size);
  // Four block outputs B x N x C_i on an h x w patch grid -> B x output_channels x 16h x 16w.
  torch::Tensor forward(const std::array<torch::Tensor, 4>& tokens, int64_t grid_rows,
                        int64_t grid_cols);
  int patch_size;
  // naver/croco registers each of these twice (act_1_postprocess and act_postprocess.0,
  // scratch.layer1_rn and scratch.layer_rn.0); xvc registers them once and writes and reads both
  // names in state dicts (DownstreamStateDictAliases).
  std::array<torch::nn::Sequential, 4> act_postprocess;
  std::shared_ptr<torch::nn::Module> scratch;
  std::array<torch::nn::Conv2d, 4> layer_rn = {nullptr, nullptr, nullptr, nullptr};
  std::array<FusionBlock, 4> refinenet = {nullptr, nullptr, nullptr, nullptr};  // refinenet1..4
  torch::nn::Sequential head{nullptr};
};
TORCH_MODULE(DptAdapter);

struct CrocoDownstreamImpl : torch::nn::Module {
  explicit CrocoDownstreamImpl(const DownstreamConfig& config);
  // img1, img2: B x 3 x H x W normalised with ImageNet's mean and std, H and W multiples of 32
  // within the tile's grid. Returns B x OutputChannels() x H x W (the raw scale channel last).
  torch::Tensor forward(const torch::Tensor& img1, const torch::Tensor& img2);

  int64_t HeadParameterCount() const;

  DownstreamConfig config;
  CrocoNet backbone{nullptr};  // its encoder and decoder are registered here under their own names
  std::shared_ptr<torch::nn::Module> head_holder;  // "head", holding "dpt"
  DptAdapter dpt{nullptr};
};
TORCH_MODULE(CrocoDownstream);

// The loss of a batch: predictions B x OutputChannels() x H x W, truth B x PredictionChannels() x
// H x W with non-finite values where there is no ground truth (those pixels never enter it).
// The Laplacian losses are the mean over valid pixels of |error|_1 / d + log d (the constant
// log 2 left out), as naver/croco's criteria; L1 is the mean over valid values. A batch without a
// valid pixel gives 0 (with a gradient of zeros), not NaN.
torch::Tensor DownstreamLossValue(const DownstreamConfig& config, const torch::Tensor& predictions,
                                  const torch::Tensor& truth);

// The tile weights of the scale channel c for merging overlapping tiles: bounded stereo
// exp(-30 (sigmoid(c / 3) - 0.5)), bounded flow exp(-20 (sigmoid(c / 5) - 0.5)), unbounded
// exp(-3c) (naver/croco's conf_expsigmoid_15_3, conf_expsigmoid_10_5, conf_expbeta3), and 1 for
// L1 models (no scale channel).
torch::Tensor TileWeights(const DownstreamConfig& config, const torch::Tensor& scale_channel);

// Saves the model as a state dict (naver/croco's duplicate names included, so that its
// load_state_dict takes the file strictly); Python's torch.load reads it.
void SaveDownstreamStateDict(CrocoDownstream& model, const std::string& path);
// What a weights file held, for the log and the run record.
struct LoadedWeights {
  std::string kind;  // "downstream" (a head included) or "pretraining" (encoder + decoder only)
  int tensors = 0;
};
// Loads an xvc or naver/croco stereoflow state dict (or checkpoint holding one under 'model'),
// or a pre-training state dict / CroCo checkpoint: then the encoder and decoder only, the head
// keeping its initialisation (naver/croco's strict=False load, which skips mask_token and
// prediction_head). Throws std::runtime_error naming the file and every mismatch.
LoadedWeights LoadDownstreamWeights(CrocoDownstream& model, const std::string& path);

// ImageNet normalisation of an 8-bit BGR image into 1 x 3 x H x W float32 RGB.
torch::Tensor NormalizedImageTensor(const cv::Mat& bgr);

}  // namespace xvc::croco
