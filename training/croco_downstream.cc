#include "training/croco_downstream.h"

#include <spdlog/spdlog.h>

#include <cmath>
#include <sstream>
#include <stdexcept>

#include "geometry/error.h"

namespace xvc::croco {
namespace F = torch::nn::functional;
namespace {

torch::nn::Conv2d Conv(int in, int out, int kernel, int stride, int padding, bool bias) {
  return torch::nn::Conv2d(
      torch::nn::Conv2dOptions(in, out, kernel).stride(stride).padding(padding).bias(bias));
}

torch::nn::ConvTranspose2d ConvTranspose(int channels, int kernel) {
  return torch::nn::ConvTranspose2d(
      torch::nn::ConvTranspose2dOptions(channels, channels, kernel).stride(kernel).bias(true));
}

torch::Tensor UpsampleTwice(const torch::Tensor& x) {
  return F::interpolate(x, F::InterpolateFuncOptions()
                               .scale_factor(std::vector<double>{2.0, 2.0})
                               .mode(torch::kBilinear)
                               .align_corners(true));
}

// naver/croco's alias names of the modules DptAdapter registers once: (xvc's prefix, alias).
const std::vector<std::pair<std::string, std::string>>& AliasPrefixes() {
  static const std::vector<std::pair<std::string, std::string>> aliases = {
      {"head.dpt.act_1_postprocess.", "head.dpt.act_postprocess.0."},
      {"head.dpt.act_2_postprocess.", "head.dpt.act_postprocess.1."},
      {"head.dpt.act_3_postprocess.", "head.dpt.act_postprocess.2."},
      {"head.dpt.act_4_postprocess.", "head.dpt.act_postprocess.3."},
      {"head.dpt.scratch.layer1_rn.", "head.dpt.scratch.layer_rn.0."},
      {"head.dpt.scratch.layer2_rn.", "head.dpt.scratch.layer_rn.1."},
      {"head.dpt.scratch.layer3_rn.", "head.dpt.scratch.layer_rn.2."},
      {"head.dpt.scratch.layer4_rn.", "head.dpt.scratch.layer_rn.3."},
  };
  return aliases;
}

// The alias of a key, or "" when it has none.
std::string AliasOf(const std::string& key) {
  for (const auto& [own, alias] : AliasPrefixes())
    if (key.rfind(own, 0) == 0) return alias + key.substr(own.size());
  return "";
}

bool IsAlias(const std::string& key) {
  for (const auto& prefix : AliasPrefixes())
    if (key.rfind(prefix.second, 0) == 0) return true;
  return false;
}

}  // namespace

DownstreamLoss ParseDownstreamLoss(const std::string& name) {
  if (name == "laplacian") return DownstreamLoss::kLaplacianBounded;
  if (name == "laplacian_unbounded") return DownstreamLoss::kLaplacianUnbounded;
  if (name == "l1") return DownstreamLoss::kL1;
  throw std::invalid_argument("unknown loss '" + name + "' (laplacian, laplacian_unbounded or l1)");
}

std::string DownstreamLossName(DownstreamLoss loss) {
  switch (loss) {
    case DownstreamLoss::kLaplacianBounded:
      return "laplacian";
    case DownstreamLoss::kLaplacianUnbounded:
      return "laplacian_unbounded";
    case DownstreamLoss::kL1:
      return "l1";
  }
  return "";
}

std::string DptHeadConfig::Check() const {
  std::ostringstream problems;
  if (feature_dim < 2 || feature_dim % 2 != 0)
    problems << "head feature_dim must be even and >= 2; ";
  for (int dim : layer_dims)
    if (dim < 1) problems << "head layer_dims must be positive; ";
  if (last_dim < 1) problems << "head last_dim must be positive; ";
  return JoinedProblems(problems);
}

DownstreamConfig DownstreamConfig::ForTask(Task task, const std::string& preset) {
  DownstreamConfig config;
  config.backbone = CrocoConfig::Preset(preset);
  config.task = task;
  config.tile_height = task == Task::kStereo ? 352 : 320;
  config.tile_width = task == Task::kStereo ? 704 : 384;
  config.backbone.img_size = std::max(config.tile_height, config.tile_width);
  return config;
}

std::array<int, 4> DownstreamConfig::Hooks() const {
  const int dec = backbone.dec_depth, enc = backbone.enc_depth;
  const int step = dec == 8 ? 3 : dec == 12 ? 4 : dec == 24 ? 8 : (dec + 2) / 3;
  std::array<int, 4> hooks;
  for (int i = 3; i >= 0; --i) hooks[3 - i] = enc + dec - 1 - i * step;
  return hooks;
}

std::string DownstreamConfig::Check() const {
  std::ostringstream problems;
  if (const std::string backbone_problem = backbone.Check(); !backbone_problem.empty())
    problems << backbone_problem << "; ";
  if (const std::string head_problem = head.Check(); !head_problem.empty())
    problems << head_problem << "; ";
  if (backbone.patch_size != 16) problems << "the DPT head's resampling assumes 16-pixel patches; ";
  if (tile_height < 32 || tile_width < 32 || tile_height % 32 != 0 || tile_width % 32 != 0)
    problems << "tile sides must be positive multiples of 32 (the head's 1/32 map); ";
  if (backbone.img_size < std::max(tile_height, tile_width))
    problems << "the backbone's img_size (position grid) must cover the tile's larger side; ";
  for (int hook : Hooks())
    if (hook < 0)
      problems << "the decoder is too deep for the encoder's blocks to give four hooks; ";
  return JoinedProblems(problems);
}

void SetTile(const std::string& text, DownstreamConfig* config) {
  int height = 0, width = 0;
  size_t used = 0;
  const size_t x = text.find('x');
  bool ok = x != std::string::npos && x > 0;
  try {
    ok = ok && (height = std::stoi(text.substr(0, x), &used)) > 0 && used == x;
    ok = ok && (width = std::stoi(text.substr(x + 1), &used)) > 0 && used == text.size() - x - 1;
  } catch (const std::exception&) {
    ok = false;
  }
  if (!ok) throw std::invalid_argument("--tile must be HxW (e.g. 352x704), not '" + text + "'");
  config->tile_height = height;
  config->tile_width = width;
  config->backbone.img_size = std::max(height, width);
}

ResidualConvUnitImpl::ResidualConvUnitImpl(int features) {
  conv1 = register_module("conv1", Conv(features, features, 3, 1, 1, true));
  conv2 = register_module("conv2", Conv(features, features, 3, 1, 1, true));
}

torch::Tensor ResidualConvUnitImpl::forward(const torch::Tensor& x) {
  return conv2(torch::relu(conv1(torch::relu(x)))) + x;
}

FusionBlockImpl::FusionBlockImpl(int features) {
  out_conv = register_module("out_conv", Conv(features, features, 1, 1, 0, true));
  resConfUnit1 = register_module("resConfUnit1", ResidualConvUnit(features));
  resConfUnit2 = register_module("resConfUnit2", ResidualConvUnit(features));
}

torch::Tensor FusionBlockImpl::forward(const torch::Tensor& path, const torch::Tensor& lateral) {
  torch::Tensor x = lateral.defined() ? path + resConfUnit1(lateral) : path;
  return out_conv(UpsampleTwice(resConfUnit2(x)));
}

DptAdapterImpl::DptAdapterImpl(const DptHeadConfig& config, const std::array<int, 4>& token_dims,
                               int output_channels, int patch_size_in)
    : patch_size(patch_size_in) {
  const auto& dims = config.layer_dims;
  // Order of registration as naver/croco's (scratch, refinenets, head, then the postprocess).
  scratch = register_module("scratch", std::make_shared<torch::nn::Module>());
  for (int k = 0; k < 4; ++k) {
    layer_rn[k] = scratch->register_module("layer" + std::to_string(k + 1) + "_rn",
                                           Conv(dims[k], config.feature_dim, 3, 1, 1, false));
  }
  for (int k = 0; k < 4; ++k) {
    refinenet[k] = scratch->register_module("refinenet" + std::to_string(k + 1),
                                            FusionBlock(config.feature_dim));
  }
  head = register_module(
      "head", torch::nn::Sequential(Conv(config.feature_dim, config.feature_dim / 2, 3, 1, 1, true),
                                    torch::nn::Functional(UpsampleTwice),
                                    Conv(config.feature_dim / 2, config.last_dim, 3, 1, 1, true),
                                    torch::nn::ReLU(),
                                    Conv(config.last_dim, output_channels, 1, 1, 0, true)));
  act_postprocess[0] =
      torch::nn::Sequential(Conv(token_dims[0], dims[0], 1, 1, 0, true), ConvTranspose(dims[0], 4));
  act_postprocess[1] =
      torch::nn::Sequential(Conv(token_dims[1], dims[1], 1, 1, 0, true), ConvTranspose(dims[1], 2));
  act_postprocess[2] = torch::nn::Sequential(Conv(token_dims[2], dims[2], 1, 1, 0, true));
  act_postprocess[3] = torch::nn::Sequential(Conv(token_dims[3], dims[3], 1, 1, 0, true),
                                             Conv(dims[3], dims[3], 3, 2, 1, true));
  for (int k = 0; k < 4; ++k)
    register_module("act_" + std::to_string(k + 1) + "_postprocess", act_postprocess[k]);
}

torch::Tensor DptAdapterImpl::forward(const std::array<torch::Tensor, 4>& tokens, int64_t grid_rows,
                                      int64_t grid_cols) {
  std::array<torch::Tensor, 4> layers;
  for (int k = 0; k < 4; ++k) {
    const torch::Tensor& t = tokens[k];  // B x N x C, row-major patches
    const torch::Tensor map =
        t.transpose(1, 2).reshape({t.size(0), t.size(2), grid_rows, grid_cols});
    layers[k] = layer_rn[k](act_postprocess[k]->forward(map));
  }
  torch::Tensor path = refinenet[3](layers[3]);
  path = refinenet[2](path, layers[2]);
  path = refinenet[1](path, layers[1]);
  path = refinenet[0](path, layers[0]);
  return head->forward(path);
}

CrocoDownstreamImpl::CrocoDownstreamImpl(const DownstreamConfig& config_in) : config(config_in) {
  if (const std::string problem = config.Check(); !problem.empty())
    throw std::invalid_argument("downstream model configuration: " + problem);
  backbone = CrocoNet(config.backbone);
  // The encoder and decoder under CroCoNet's names; its mask token and pre-training prediction
  // head stay out (naver/croco's downstream model has neither).
  register_module("patch_embed", backbone->patch_embed);
  register_module("enc_blocks", backbone->enc_blocks);
  register_module("enc_norm", backbone->enc_norm);
  register_module("decoder_embed", backbone->decoder_embed);
  register_module("dec_blocks", backbone->dec_blocks);
  register_module("dec_norm", backbone->dec_norm);
  if (backbone->enc_pos_embed.defined()) {
    register_buffer("enc_pos_embed", backbone->enc_pos_embed);
    register_buffer("dec_pos_embed", backbone->dec_pos_embed);
  }
  const std::array<int, 4> hooks = config.Hooks();
  std::array<int, 4> token_dims;
  for (int k = 0; k < 4; ++k)
    token_dims[k] =
        hooks[k] < config.backbone.enc_depth ? config.backbone.enc_dim : config.backbone.dec_dim;
  head_holder = register_module("head", std::make_shared<torch::nn::Module>());
  dpt = head_holder->register_module(
      "dpt",
      DptAdapter(config.head, token_dims, config.OutputChannels(), config.backbone.patch_size));
}

torch::Tensor CrocoDownstreamImpl::forward(const torch::Tensor& img1, const torch::Tensor& img2) {
  XVC_CHECK(img1.sizes() == img2.sizes(), "both images of a pair must have one size");
  const int64_t b = img1.size(0), p = config.backbone.patch_size;
  const int64_t rows = img1.size(2) / p, cols = img1.size(3) / p;
  if (img1.size(2) % 32 != 0 || img1.size(3) % 32 != 0) {
    throw std::invalid_argument("downstream input of " + std::to_string(img1.size(2)) + " x " +
                                std::to_string(img1.size(3)) +
                                " px: both sides must be multiples of 32 (use tiles)");
  }
  // Both images through the encoder as one batch (naver/croco's encode_image_pairs).
  std::vector<torch::Tensor> encoder_blocks;
  const auto [features, index] =
      backbone->Encode(torch::cat({img1, img2}, 0), torch::Tensor(), &encoder_blocks);
  const torch::Tensor features2 = features.slice(0, b, 2 * b);
  std::vector<torch::Tensor> blocks;
  for (const torch::Tensor& block : encoder_blocks) blocks.push_back(block.slice(0, 0, b));
  std::vector<torch::Tensor> decoder_blocks;
  backbone->Decode(blocks.back(), index.slice(0, 0, b), features2, &decoder_blocks);
  blocks.insert(blocks.end(), decoder_blocks.begin(), decoder_blocks.end());
  const std::array<int, 4> hooks = config.Hooks();
  std::array<torch::Tensor, 4> tokens;
  for (int k = 0; k < 4; ++k) tokens[k] = blocks.at(hooks[k]);
  return dpt(tokens, rows, cols);
}

int64_t CrocoDownstreamImpl::HeadParameterCount() const {
  int64_t count = 0;
  for (const auto& parameter : dpt->parameters()) count += parameter.numel();
  return count;
}

torch::Tensor DownstreamLossValue(const DownstreamConfig& config, const torch::Tensor& predictions,
                                  const torch::Tensor& truth) {
  const int64_t c = config.PredictionChannels();
  XVC_CHECK(predictions.size(1) == config.OutputChannels() && truth.size(1) == c,
            "predictions carry the task's channels (and the scale), the truth the task's");
  const torch::Tensor prediction = predictions.slice(1, 0, c);
  // A pixel counts when all its channels are finite (a flow pixel is unknown in u and v together).
  const torch::Tensor valid = torch::isfinite(truth).all(1);  // B x H x W
  const torch::Tensor safe_truth =
      torch::where(torch::isfinite(truth), truth, torch::zeros_like(truth));
  const torch::Tensor count = valid.sum();
  if (count.item<int64_t>() == 0) return (predictions * 0).sum();
  if (config.loss == DownstreamLoss::kL1) {
    const torch::Tensor error = (safe_truth - prediction).abs() * valid.unsqueeze(1);
    return error.sum() / (count * c);
  }
  const torch::Tensor error = (safe_truth - prediction).abs().sum(1);  // B x H x W
  const torch::Tensor raw = predictions.select(1, c);
  torch::Tensor per_pixel;
  if (config.loss == DownstreamLoss::kLaplacianUnbounded) {
    per_pixel = error / torch::exp(raw) + raw;
  } else if (config.task == Task::kStereo) {
    const double a = 3.0, b = 3.0;
    const torch::Tensor log_scale = 2.0 * a * (torch::sigmoid(raw / b) - 0.5);
    per_pixel = error / torch::exp(log_scale) + log_scale;
  } else {
    const double a = 0.25, b = 4.0;
    const torch::Tensor scale = (b - a) * torch::sigmoid(raw) + a;
    per_pixel = error / scale + torch::log(scale);
  }
  return (per_pixel * valid).sum() / count;
}

torch::Tensor TileWeights(const DownstreamConfig& config, const torch::Tensor& scale_channel) {
  switch (config.loss) {
    case DownstreamLoss::kL1:
      return torch::ones_like(scale_channel);
    case DownstreamLoss::kLaplacianUnbounded:
      return torch::exp(-3.0 * scale_channel);
    case DownstreamLoss::kLaplacianBounded:
      break;
  }
  const double beta = config.task == Task::kStereo ? 15.0 : 10.0;
  const double beta_sigmoid = config.task == Task::kStereo ? 3.0 : 5.0;
  return torch::exp(-beta * 2.0 * (torch::sigmoid(scale_channel / beta_sigmoid) - 0.5));
}

void SaveDownstreamStateDict(CrocoDownstream& model, const std::string& path) {
  std::map<std::string, torch::Tensor> tensors;
  for (const auto& item : model->named_parameters()) tensors[item.key()] = item.value();
  for (const auto& item : model->named_buffers()) tensors[item.key()] = item.value();
  std::map<std::string, torch::Tensor> aliases;
  for (const auto& [key, tensor] : tensors)
    if (const std::string alias = AliasOf(key); !alias.empty()) aliases[alias] = tensor;
  tensors.insert(aliases.begin(), aliases.end());
  WriteStateDict(tensors, path);
}

LoadedWeights LoadDownstreamWeights(CrocoDownstream& model, const std::string& path) {
  std::map<std::string, torch::Tensor> loaded = ReadStateDict(path);
  // naver/croco's duplicates: take the alias's value where only it is present.
  for (const auto& [key, tensor] : std::map<std::string, torch::Tensor>(loaded)) {
    if (!IsAlias(key)) continue;
    for (const auto& [own, alias] : AliasPrefixes()) {
      if (key.rfind(alias, 0) == 0) {
        loaded.emplace(own + key.substr(alias.size()), tensor);
        break;
      }
    }
    loaded.erase(key);
  }
  std::map<std::string, torch::Tensor> targets;
  for (const auto& item : model->named_parameters()) targets[item.key()] = item.value();
  for (const auto& item : model->named_buffers()) targets[item.key()] = item.value();
  bool has_head = false;
  for (const auto& entry : loaded) has_head = has_head || entry.first.rfind("head.", 0) == 0;
  LoadedWeights result;
  result.kind = has_head ? "downstream" : "pretraining";
  std::vector<std::string> problems;
  for (const auto& [key, tensor] : targets) {
    const bool head_key = key.rfind("head.", 0) == 0;
    const auto it = loaded.find(key);
    if (it == loaded.end()) {
      if (has_head || !head_key) problems.push_back("missing " + key);
    } else if (it->second.sizes() != tensor.sizes()) {
      std::ostringstream text;
      text << "shape of " << key << " is " << it->second.sizes() << ", the model has "
           << tensor.sizes();
      problems.push_back(text.str());
    }
  }
  for (const auto& [key, tensor] : loaded) {
    // What a pre-training file has and the downstream model has not (naver/croco's strict=False).
    if (!has_head && (key == "mask_token" || key.rfind("prediction_head.", 0) == 0)) continue;
    if (!targets.count(key)) problems.push_back("unexpected " + key);
  }
  if (!problems.empty()) {
    std::string text;
    for (size_t k = 0; k < problems.size() && k < 12; ++k) text += (k ? "; " : "") + problems[k];
    if (problems.size() > 12) text += "; ... (" + std::to_string(problems.size()) + " problems)";
    throw std::runtime_error(path + ": " + (has_head ? "stereo/flow" : "pre-training") +
                             " state dict does not fit the " + model->config.backbone.preset +
                             " model: " + text);
  }
  torch::NoGradGuard no_grad;
  for (auto& [key, tensor] : targets) {
    const auto it = loaded.find(key);
    if (it == loaded.end()) continue;
    tensor.copy_(it->second);
    ++result.tensors;
  }
  SPDLOG_INFO("{}: {} weights loaded ({})", path, result.tensors, result.kind);
  return result;
}

torch::Tensor NormalizedImageTensor(const cv::Mat& bgr) {
  XVC_CHECK(bgr.type() == CV_8UC3, "an 8-bit BGR image");
  const cv::Mat contiguous = bgr.isContinuous() ? bgr : bgr.clone();
  torch::Tensor image = torch::from_blob(const_cast<uchar*>(contiguous.data),
                                         {contiguous.rows, contiguous.cols, 3}, torch::kUInt8)
                            .flip(2)  // BGR -> RGB
                            .permute({2, 0, 1})
                            .to(torch::kFloat32)
                            .div(255.0);
  const torch::Tensor mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const torch::Tensor std = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  return ((image - mean) / std).unsqueeze(0).contiguous();
}

}  // namespace xvc::croco
