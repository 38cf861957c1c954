#include "training/croco_model.h"

#include <dlfcn.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>
#include <stdexcept>

namespace xvc::croco {
namespace {

torch::nn::LayerNorm Norm(int dim) {
  return torch::nn::LayerNorm(torch::nn::LayerNormOptions({dim}).eps(1e-6));
}

torch::nn::Linear Linear(int in, int out) {
  return torch::nn::Linear(torch::nn::LinearOptions(in, out).bias(true));
}

// B x N x C -> B x heads x N x C/heads
torch::Tensor SplitHeads(const torch::Tensor& x, int heads) {
  const auto b = x.size(0), n = x.size(1), c = x.size(2);
  return x.view({b, n, heads, c / heads}).transpose(1, 2);
}

torch::Tensor AttendAndMerge(const torch::Tensor& q, const torch::Tensor& k,
                             const torch::Tensor& v) {
  const torch::Tensor out = AttentionCore(q, k, v);  // B x h x N x d
  return out.transpose(1, 2).reshape({q.size(0), q.size(2), q.size(1) * q.size(3)});
}

// ---- fused CPU attention ----

// The loaded BLAS's Fortran sgemm and OpenBLAS's thread control, looked up once (libtorch links
// the system BLAS, so the symbols are in the process; nullptr when absent).
using SgemmFn = void (*)(const char*, const char*, const int*, const int*, const int*, const float*,
                         const float*, const int*, const float*, const int*, const float*, float*,
                         const int*);
SgemmFn Sgemm() {
  static const SgemmFn f = reinterpret_cast<SgemmFn>(dlsym(RTLD_DEFAULT, "sgemm_"));
  return f;
}

// OpenBLAS single-threaded for the guard's lifetime: the slices are parallel already.
class SingleThreadedBlas {
 public:
  SingleThreadedBlas() {
    using Set = void (*)(int);
    using Get = int (*)();
    static const Set set = reinterpret_cast<Set>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"));
    static const Get get = reinterpret_cast<Get>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
    if (set && get && (previous_ = get()) > 1) {
      set_ = set;
      set(1);
    }
  }
  ~SingleThreadedBlas() {
    if (set_) set_(previous_);
  }
  SingleThreadedBlas(const SingleThreadedBlas&) = delete;
  SingleThreadedBlas& operator=(const SingleThreadedBlas&) = delete;

 private:
  void (*set_)(int) = nullptr;
  int previous_ = 1;
};

// Row-major C (rows x cols) = alpha op(A) op(B) + beta C with leading dimensions (row strides):
// column-major sgemm on the transposes, C^T = op(B)^T op(A)^T.
void RowMajorGemm(bool trans_a, bool trans_b, int rows, int cols, int inner, float alpha,
                  const float* a, int lda, const float* b, int ldb, float beta, float* c, int ldc) {
  const char ta = trans_a ? 'T' : 'N', tb = trans_b ? 'T' : 'N';
  Sgemm()(&tb, &ta, &cols, &rows, &inner, &alpha, b, &ldb, a, &lda, &beta, c, &ldc);
}

torch::Tensor Slice2d(float* data, int64_t rows, int64_t cols) {
  return torch::from_blob(data, {rows, cols}, torch::TensorOptions().dtype(torch::kFloat32));
}

class FusedAttention : public torch::autograd::Function<FusedAttention> {
 public:
  // q: S x N x d, k, v: S x M x d, contiguous float32 (S = batch x heads).
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& q,
                               const torch::Tensor& k, const torch::Tensor& v) {
    const int64_t slices = q.size(0);
    const int n = static_cast<int>(q.size(1)), m = static_cast<int>(k.size(1)),
              d = static_cast<int>(q.size(2));
    const float scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(d)));
    torch::Tensor p = torch::empty({slices, n, m}, q.options());
    torch::Tensor out = torch::empty({slices, n, d}, q.options());
    const float *qd = q.data_ptr<float>(), *kd = k.data_ptr<float>(), *vd = v.data_ptr<float>();
    float *pd = p.data_ptr<float>(), *od = out.data_ptr<float>();
    {
      SingleThreadedBlas single;
      at::parallel_for(0, slices, 1, [&](int64_t begin, int64_t end) {
        torch::Tensor scores = torch::empty({n, m}, q.options());
        float* sd = scores.data_ptr<float>();
        for (int64_t i = begin; i < end; ++i) {
          const float *qi = qd + i * n * d, *ki = kd + i * m * d, *vi = vd + i * m * d;
          float* pi = pd + i * n * m;
          RowMajorGemm(false, true, n, m, d, scale, qi, d, ki, d, 0.0f, sd, m);  // scale q k^T
          torch::Tensor p_slice = Slice2d(pi, n, m);
          at::_softmax_out(p_slice, scores, 1, false);
          RowMajorGemm(false, false, n, d, m, 1.0f, pi, m, vi, d, 0.0f, od + i * n * d, d);
        }
      });
    }
    ctx->save_for_backward({q, k, v, p});
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &q = saved[0], &k = saved[1], &v = saved[2], &p = saved[3];
    const torch::Tensor grad_out = grads[0].contiguous();
    const int64_t slices = q.size(0);
    const int n = static_cast<int>(q.size(1)), m = static_cast<int>(k.size(1)),
              d = static_cast<int>(q.size(2));
    const float scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(d)));
    torch::Tensor dq = torch::empty_like(q), dk = torch::empty_like(k), dv = torch::empty_like(v);
    const float *qd = q.data_ptr<float>(), *kd = k.data_ptr<float>(), *vd = v.data_ptr<float>(),
                *pd = p.data_ptr<float>(), *god = grad_out.data_ptr<float>();
    float *dqd = dq.data_ptr<float>(), *dkd = dk.data_ptr<float>(), *dvd = dv.data_ptr<float>();
    {
      SingleThreadedBlas single;
      at::parallel_for(0, slices, 1, [&](int64_t begin, int64_t end) {
        torch::Tensor dp = torch::empty({n, m}, q.options()),
                      ds = torch::empty({n, m}, q.options());
        float *dpd = dp.data_ptr<float>(), *dsd = ds.data_ptr<float>();
        for (int64_t i = begin; i < end; ++i) {
          const float *qi = qd + i * n * d, *ki = kd + i * m * d, *vi = vd + i * m * d,
                      *pi = pd + i * n * m, *goi = god + i * n * d;
          RowMajorGemm(true, false, m, d, n, 1.0f, pi, m, goi, d, 0.0f, dvd + i * m * d, d);
          RowMajorGemm(false, true, n, m, d, 1.0f, goi, d, vi, d, 0.0f, dpd, m);  // dP = dO V^T
          // dS = P * (dP - rowsum(dP * P)), ATen's vectorised softmax backward on the slice.
          at::_softmax_backward_data_out(ds, dp, Slice2d(const_cast<float*>(pi), n, m), 1,
                                         torch::kFloat32);
          RowMajorGemm(false, false, n, d, m, scale, dsd, m, ki, d, 0.0f, dqd + i * n * d, d);
          RowMajorGemm(true, false, m, d, n, scale, dsd, m, qi, d, 0.0f, dkd + i * m * d, d);
        }
      });
    }
    return {dq, dk, dv};
  }
};

}  // namespace

torch::Tensor AttentionCore(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                            bool use_fused) {
  const auto b = q.size(0), heads = q.size(1), n = q.size(2), d = q.size(3), m = k.size(2);
  const bool fusable = use_fused && Sgemm() && q.device().is_cpu() &&
                       q.scalar_type() == torch::kFloat32 && k.scalar_type() == torch::kFloat32 &&
                       v.scalar_type() == torch::kFloat32 && n * m * d < (int64_t{1} << 31);
  if (!fusable) {
    const double scale = 1.0 / std::sqrt(static_cast<double>(d));
    const torch::Tensor weights = torch::softmax(torch::matmul(q * scale, k.transpose(-2, -1)), -1);
    return torch::matmul(weights, v);
  }
  const torch::Tensor out = FusedAttention::apply(q.reshape({b * heads, n, d}).contiguous(),
                                                  k.reshape({b * heads, m, d}).contiguous(),
                                                  v.reshape({b * heads, m, d}).contiguous());
  return out.view({b, heads, n, d});
}

// ---- configuration ----

CrocoConfig CrocoConfig::Preset(const std::string& name) {
  CrocoConfig c;
  c.preset = name;
  if (name == "vitb_small") return c;
  if (name == "croco_v1") {
    c.pos_embed = "cosine";
    return c;
  }
  if (name == "vitb_base") {
    c.dec_dim = 768;
    c.dec_depth = 12;
    c.dec_heads = 12;
    return c;
  }
  if (name == "vitl_base") {
    c.enc_dim = 1024;
    c.enc_depth = 24;
    c.enc_heads = 16;
    c.dec_dim = 768;
    c.dec_depth = 12;
    c.dec_heads = 12;
    return c;
  }
  if (name == "tiny") {
    c.enc_dim = 96;
    c.enc_depth = 2;
    c.enc_heads = 3;
    c.dec_dim = 64;
    c.dec_depth = 2;
    c.dec_heads = 2;
    return c;
  }
  std::string names;
  for (const std::string& n : PresetNames()) names += (names.empty() ? "" : ", ") + n;
  throw std::invalid_argument("unknown model preset '" + name + "' (known: " + names + ")");
}

std::vector<std::string> CrocoConfig::PresetNames() {
  return {"tiny", "vitb_small", "vitb_base", "vitl_base", "croco_v1"};
}

double CrocoConfig::RopeBase() const {
  if (!UsesRope()) return 0;
  return std::stod(pos_embed.substr(4));
}

std::string CrocoConfig::Check() const {
  std::ostringstream problem;
  if (patch_size < 1 || img_size % patch_size != 0)
    problem << "img_size must be a multiple of patch_size; ";
  if (enc_heads < 1 || enc_dim % enc_heads != 0)
    problem << "enc_dim must be a multiple of enc_heads; ";
  if (dec_heads < 1 || dec_dim % dec_heads != 0)
    problem << "dec_dim must be a multiple of dec_heads; ";
  if (UsesRope()) {
    double base = 0;
    try {
      base = RopeBase();
    } catch (const std::exception&) {
    }
    if (!(base > 0)) problem << "pos_embed RoPE<base> needs a positive base (e.g. RoPE100); ";
    if ((enc_dim / std::max(1, enc_heads)) % 4 != 0 || (dec_dim / std::max(1, dec_heads)) % 4 != 0)
      problem << "RoPE 2D needs head widths that are multiples of 4; ";
  } else if (pos_embed != "cosine") {
    problem << "pos_embed must be RoPE<base> or cosine; ";
  } else if (enc_dim % 4 != 0 || dec_dim % 4 != 0) {
    problem << "cosine embeddings need widths that are multiples of 4; ";
  }
  if (!(mask_ratio >= 0 && mask_ratio < 1)) problem << "mask_ratio must be in [0, 1); ";
  if (enc_depth < 1 || dec_depth < 1) problem << "depths must be >= 1; ";
  std::string text = problem.str();
  if (!text.empty()) text.resize(text.size() - 2);
  return text;
}

// ---- RoPE 2D ----

Rope2d::Rope2d(int head_dim, int grid_size, double base) {
  // Each half of the head (D = head_dim / 2 channels) is a 1D RoPE: frequencies base^(-2i/D) for
  // i < D/2, each used twice (rotate-half layout). First half: y; second half: x.
  const int d = head_dim / 2;
  const torch::Tensor inv_freq =
      1.0 / torch::pow(base, torch::arange(0, d, 2, torch::kFloat64) / static_cast<double>(d));
  const torch::Tensor t = torch::arange(grid_size, torch::kFloat64);
  torch::Tensor freqs = torch::outer(t, inv_freq);  // grid x D/2
  freqs = torch::cat({freqs, freqs}, -1);           // grid x D
  const torch::Tensor ys = torch::arange(grid_size).repeat_interleave(grid_size);
  const torch::Tensor xs = torch::arange(grid_size).repeat({grid_size});
  const torch::Tensor angle =
      torch::cat({freqs.index_select(0, ys), freqs.index_select(0, xs)}, -1);
  cos_ = angle.cos().to(torch::kFloat32).contiguous();  // grid^2 x head_dim
  // rotate_half(v) = (-v2, v1) in each D-chunk: flipping the two quarter-halves of a chunk and
  // multiplying by (-sin, +sin) gives the same, with the sign folded into the table.
  torch::Tensor sin = angle.sin().to(torch::kFloat32).view({grid_size * grid_size, 2, 2, d / 2});
  sin.select(2, 0).neg_();
  sin_signed_ = sin.view({grid_size * grid_size, head_dim}).contiguous();
}

void Rope2d::To(const torch::Device& device) {
  cos_ = cos_.to(device);
  sin_signed_ = sin_signed_.to(device);
}

std::pair<torch::Tensor, torch::Tensor> Rope2d::Gather(const torch::Tensor& index) const {
  const auto b = index.size(0), n = index.size(1);
  const torch::Tensor flat = index.reshape({-1});
  return {cos_.index_select(0, flat).view({b, 1, n, -1}),
          sin_signed_.index_select(0, flat).view({b, 1, n, -1})};
}

torch::Tensor Rope2d::Apply(const torch::Tensor& tokens, const torch::Tensor& cos,
                            const torch::Tensor& sin_signed) {
  const auto sizes = tokens.sizes();
  const int64_t head_dim = sizes.back();
  std::vector<int64_t> split(sizes.begin(), sizes.end() - 1);
  split.insert(split.end(), {2, 2, head_dim / 4});
  const torch::Tensor swapped = tokens.reshape(split).flip({-2}).reshape(sizes);
  return torch::addcmul(tokens * cos, swapped, sin_signed);
}

// ---- modules ----

PatchEmbedImpl::PatchEmbedImpl(int patch_size, int dim) {
  proj = register_module(
      "proj", torch::nn::Conv2d(torch::nn::Conv2dOptions(3, dim, patch_size).stride(patch_size)));
}

torch::Tensor PatchEmbedImpl::forward(const torch::Tensor& images) {
  return proj(images).flatten(2).transpose(1, 2);
}

MlpImpl::MlpImpl(int dim, int hidden) {
  fc1 = register_module("fc1", Linear(dim, hidden));
  fc2 = register_module("fc2", Linear(hidden, dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) { return fc2(torch::gelu(fc1(x))); }

AttentionImpl::AttentionImpl(int dim, int heads_in) : heads(heads_in) {
  qkv = register_module("qkv", Linear(dim, 3 * dim));
  proj = register_module("proj", Linear(dim, dim));
}

torch::Tensor AttentionImpl::forward(const torch::Tensor& x, const RopeRows& rope) {
  const auto b = x.size(0), n = x.size(1), c = x.size(2);
  const torch::Tensor qkv_heads = qkv(x).view({b, n, 3, heads, c / heads}).permute({2, 0, 3, 1, 4});
  torch::Tensor q = qkv_heads[0], k = qkv_heads[1];
  const torch::Tensor v = qkv_heads[2];
  if (rope.cos.defined()) {
    q = Rope2d::Apply(q, rope.cos, rope.sin);
    k = Rope2d::Apply(k, rope.cos, rope.sin);
  }
  return proj(AttendAndMerge(q, k, v));
}

CrossAttentionImpl::CrossAttentionImpl(int dim, int heads_in) : heads(heads_in) {
  projq = register_module("projq", Linear(dim, dim));
  projk = register_module("projk", Linear(dim, dim));
  projv = register_module("projv", Linear(dim, dim));
  proj = register_module("proj", Linear(dim, dim));
}

torch::Tensor CrossAttentionImpl::forward(const torch::Tensor& query, const torch::Tensor& memory,
                                          const RopeRows& query_rope, const RopeRows& memory_rope) {
  torch::Tensor q = SplitHeads(projq(query), heads), k = SplitHeads(projk(memory), heads);
  const torch::Tensor v = SplitHeads(projv(memory), heads);
  if (query_rope.cos.defined()) {
    q = Rope2d::Apply(q, query_rope.cos, query_rope.sin);
    k = Rope2d::Apply(k, memory_rope.cos, memory_rope.sin);
  }
  return proj(AttendAndMerge(q, k, v));
}

BlockImpl::BlockImpl(int dim, int heads, double mlp_ratio) {
  norm1 = register_module("norm1", Norm(dim));
  attn = register_module("attn", Attention(dim, heads));
  norm2 = register_module("norm2", Norm(dim));
  mlp = register_module("mlp", Mlp(dim, static_cast<int>(dim * mlp_ratio)));
}

torch::Tensor BlockImpl::forward(const torch::Tensor& x_in, const RopeRows& rope) {
  torch::Tensor x = x_in + attn(norm1(x_in), rope);
  return x + mlp(norm2(x));
}

DecoderBlockImpl::DecoderBlockImpl(int dim, int heads, double mlp_ratio, bool norm_memory) {
  norm1 = register_module("norm1", Norm(dim));
  attn = register_module("attn", Attention(dim, heads));
  cross_attn = register_module("cross_attn", CrossAttention(dim, heads));
  norm2 = register_module("norm2", Norm(dim));
  norm3 = register_module("norm3", Norm(dim));
  mlp = register_module("mlp", Mlp(dim, static_cast<int>(dim * mlp_ratio)));
  if (norm_memory) norm_y = register_module("norm_y", Norm(dim));
}

torch::Tensor DecoderBlockImpl::forward(const torch::Tensor& x_in, const torch::Tensor& memory,
                                        const RopeRows& rope, const RopeRows& memory_rope) {
  torch::Tensor x = x_in + attn(norm1(x_in), rope);
  const torch::Tensor y = norm_y ? norm_y(memory) : memory;
  x = x + cross_attn(norm2(x), y, rope, memory_rope);
  return x + mlp(norm3(x));
}

// ---- the network ----

torch::Tensor SinCosPositionEmbedding(int dim, int grid_size) {
  // MAE's layout: the first half of the channels encodes the x (column) coordinate, the second the
  // y (row) coordinate; each half is [sin(p * w_i), cos(p * w_i)] with w_i = 10000^(-i / (D/4)).
  auto one_d = [](int d, const torch::Tensor& pos) {
    torch::Tensor omega = torch::arange(d / 2, torch::kFloat64) / (d / 2.0);
    omega = 1.0 / torch::pow(10000.0, omega);
    const torch::Tensor out = torch::outer(pos.to(torch::kFloat64), omega);
    return torch::cat({out.sin(), out.cos()}, 1);
  };
  const torch::Tensor ys = torch::arange(grid_size).repeat_interleave(grid_size);
  const torch::Tensor xs = torch::arange(grid_size).repeat({grid_size});
  return torch::cat({one_d(dim / 2, xs), one_d(dim / 2, ys)}, 1).to(torch::kFloat32);
}

CrocoNetImpl::CrocoNetImpl(const CrocoConfig& config_in) : config(config_in) {
  if (const std::string problem = config.Check(); !problem.empty())
    throw std::invalid_argument("model configuration: " + problem);
  patch_embed = register_module("patch_embed", PatchEmbed(config.patch_size, config.enc_dim));
  enc_blocks = register_module("enc_blocks", torch::nn::ModuleList());
  for (int k = 0; k < config.enc_depth; ++k)
    enc_blocks->push_back(Block(config.enc_dim, config.enc_heads, config.mlp_ratio));
  enc_norm = register_module("enc_norm", Norm(config.enc_dim));
  mask_token = register_parameter("mask_token", torch::zeros({1, 1, config.dec_dim}));
  decoder_embed = register_module("decoder_embed", Linear(config.enc_dim, config.dec_dim));
  dec_blocks = register_module("dec_blocks", torch::nn::ModuleList());
  for (int k = 0; k < config.dec_depth; ++k) {
    dec_blocks->push_back(
        DecoderBlock(config.dec_dim, config.dec_heads, config.mlp_ratio, config.norm_im2_in_dec));
  }
  dec_norm = register_module("dec_norm", Norm(config.dec_dim));
  prediction_head = register_module(
      "prediction_head", Linear(config.dec_dim, config.patch_size * config.patch_size * 3));
  if (config.UsesRope()) {
    enc_rope_ = Rope2d(config.enc_dim / config.enc_heads, config.GridSize(), config.RopeBase());
    dec_rope_ = Rope2d(config.dec_dim / config.dec_heads, config.GridSize(), config.RopeBase());
  } else {
    enc_pos_embed = register_buffer("enc_pos_embed",
                                    SinCosPositionEmbedding(config.enc_dim, config.GridSize()));
    dec_pos_embed = register_buffer("dec_pos_embed",
                                    SinCosPositionEmbedding(config.dec_dim, config.GridSize()));
  }
  // Initialisation as CroCo (after MAE and JAX ViT): Xavier-uniform linears and patch projection
  // (as a matrix), zero biases, unit LayerNorms, mask token N(0, 0.02).
  torch::NoGradGuard no_grad;
  for (auto& module : modules(/*include_self=*/false)) {
    if (auto* linear = module->as<torch::nn::Linear>()) {
      torch::nn::init::xavier_uniform_(linear->weight);
      torch::nn::init::zeros_(linear->bias);
    } else if (auto* norm = module->as<torch::nn::LayerNorm>()) {
      torch::nn::init::ones_(norm->weight);
      torch::nn::init::zeros_(norm->bias);
    }
  }
  torch::Tensor w = patch_embed->proj->weight;
  torch::nn::init::xavier_uniform_(w.view({w.size(0), -1}));
  torch::nn::init::zeros_(patch_embed->proj->bias);
  torch::nn::init::normal_(mask_token, 0.0, 0.02);
}

void CrocoNetImpl::EnsureRopeDevice(const torch::Device& device) {
  if (!config.UsesRope() || device == rope_device_) return;
  enc_rope_.To(device);
  dec_rope_.To(device);
  rope_device_ = device;
}

torch::Tensor CrocoNetImpl::RandomMask(int64_t batch, torch::Generator* generator) const {
  const int64_t n = config.NumPatches();
  const torch::Tensor noise =
      generator ? torch::rand({batch, n}, *generator) : torch::rand({batch, n});
  const torch::Tensor rank = torch::argsort(torch::argsort(noise, /*dim=*/int64_t{1}), int64_t{1});
  return rank < config.NumMasked();
}

std::pair<torch::Tensor, torch::Tensor> CrocoNetImpl::Encode(
    const torch::Tensor& images, const torch::Tensor& mask,
    std::vector<torch::Tensor>* block_outputs) {
  EnsureRopeDevice(images.device());
  torch::Tensor x = patch_embed(images);  // B x N x C
  const auto b = x.size(0), n = x.size(1), c = x.size(2);
  if (enc_pos_embed.defined()) x = x + enc_pos_embed.unsqueeze(0);
  torch::Tensor index;
  if (mask.defined()) {
    // Kept patches in increasing order, as CroCo's x[~mask].view(B, -1, C).
    const torch::Tensor kept = torch::logical_not(mask.to(x.device()));
    const int64_t visible = kept[0].sum().item<int64_t>();
    index = kept.nonzero().select(1, 1).view({b, visible});
    x = torch::gather(x, 1, index.unsqueeze(-1).expand({b, visible, c}));
  } else {
    index = torch::arange(n, torch::TensorOptions().dtype(torch::kLong).device(x.device()))
                .unsqueeze(0)
                .expand({b, n});
  }
  RopeRows rope;
  if (config.UsesRope()) std::tie(rope.cos, rope.sin) = enc_rope_.Gather(index);
  for (const auto& block : *enc_blocks) {
    x = block->as<Block>()->forward(x, rope);
    if (block_outputs) block_outputs->push_back(x);
  }
  x = enc_norm(x);
  if (block_outputs) block_outputs->back() = x;
  return {x, index};
}

torch::Tensor CrocoNetImpl::Decode(const torch::Tensor& visible1, const torch::Tensor& index1,
                                   const torch::Tensor& features2,
                                   std::vector<torch::Tensor>* block_outputs) {
  const torch::Tensor v1 = decoder_embed(visible1);
  torch::Tensor f2 = decoder_embed(features2);
  const auto b = v1.size(0), c = v1.size(2);
  const int64_t n = config.NumPatches();
  torch::Tensor f1;
  if (v1.size(1) == n) {
    f1 = v1;
  } else {
    f1 = mask_token.to(v1.dtype())
             .expand({b, n, c})
             .scatter(1, index1.unsqueeze(-1).expand({b, v1.size(1), c}), v1);
  }
  if (dec_pos_embed.defined()) {
    f1 = f1 + dec_pos_embed.unsqueeze(0);
    f2 = f2 + dec_pos_embed.unsqueeze(0);
  }
  RopeRows rope;
  if (config.UsesRope()) {
    const torch::Tensor all =
        torch::arange(n, torch::TensorOptions().dtype(torch::kLong).device(v1.device()))
            .unsqueeze(0)
            .expand({b, n});
    std::tie(rope.cos, rope.sin) = dec_rope_.Gather(all);
  }
  torch::Tensor x = f1;
  for (const auto& block : *dec_blocks) {
    x = block->as<DecoderBlock>()->forward(x, f2, rope, rope);
    if (block_outputs) block_outputs->push_back(x);
  }
  x = dec_norm(x);
  if (block_outputs) block_outputs->back() = x;
  return x;
}

CrocoOutput CrocoNetImpl::forward(const torch::Tensor& img1, const torch::Tensor& img2,
                                  const torch::Tensor& mask) {
  const auto [visible1, index1] = Encode(img1, mask);
  const auto [features2, index2] = Encode(img2, torch::Tensor());
  CrocoOutput out;
  out.prediction = prediction_head(Decode(visible1, index1, features2));
  out.mask = mask;
  out.target = Patchify(img1);
  return out;
}

torch::Tensor CrocoNetImpl::Patchify(const torch::Tensor& images) const {
  const int64_t p = config.patch_size, b = images.size(0), h = images.size(2) / p,
                w = images.size(3) / p;
  return images.reshape({b, 3, h, p, w, p})
      .permute({0, 2, 4, 3, 5, 1})
      .reshape({b, h * w, p * p * 3});
}

torch::Tensor CrocoNetImpl::Unpatchify(const torch::Tensor& patches) const {
  const int64_t p = config.patch_size, b = patches.size(0), g = config.GridSize();
  return patches.reshape({b, g, g, p, p, 3})
      .permute({0, 5, 1, 3, 2, 4})
      .reshape({b, 3, g * p, g * p});
}

int64_t CrocoNetImpl::EncoderParameterCount() const {
  int64_t count = 0;
  for (const auto& item : named_parameters()) {
    const std::string& key = item.key();
    if (key.rfind("patch_embed.", 0) == 0 || key.rfind("enc_blocks.", 0) == 0 ||
        key.rfind("enc_norm.", 0) == 0)
      count += item.value().numel();
  }
  return count;
}

int64_t CrocoNetImpl::DecoderParameterCount() const {
  int64_t count = 0;
  for (const auto& item : named_parameters()) {
    const std::string& key = item.key();
    if (key.rfind("decoder_embed.", 0) == 0 || key.rfind("dec_blocks.", 0) == 0 ||
        key.rfind("dec_norm.", 0) == 0)
      count += item.value().numel();
  }
  return count;
}

torch::Tensor MaskedMseLoss(const torch::Tensor& prediction, const torch::Tensor& mask,
                            const torch::Tensor& target_in, bool normalize_targets) {
  torch::Tensor target = target_in;
  if (normalize_targets) {
    const torch::Tensor mean = target.mean(-1, /*keepdim=*/true);
    const torch::Tensor var = target.var(-1, /*unbiased=*/true, /*keepdim=*/true);
    target = (target - mean) / torch::sqrt(var + 1e-6);
  }
  const torch::Tensor per_patch = (prediction - target).pow(2).mean(-1);
  const torch::Tensor weights = mask.to(per_patch.dtype());
  return (per_patch * weights).sum() / weights.sum();
}

void SaveStateDict(CrocoNet& net, const std::string& path) {
  c10::Dict<std::string, torch::Tensor> dict;
  for (const auto& item : net->named_parameters())
    dict.insert(item.key(), item.value().detach().cpu().contiguous());
  for (const auto& item : net->named_buffers())
    dict.insert(item.key(), item.value().detach().cpu().contiguous());
  const std::vector<char> bytes = torch::pickle_save(c10::IValue(dict));
  const std::filesystem::path target(path);
  if (target.has_parent_path()) std::filesystem::create_directories(target.parent_path());
  const std::string temporary = path + ".tmp." + std::to_string(::getpid());
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.flush();
    if (!out) throw std::runtime_error(temporary + ": write failed");
  }
  std::filesystem::rename(temporary, target);
}

void LoadStateDict(CrocoNet& net, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot open the state dict");
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)),
                                std::istreambuf_iterator<char>());
  c10::IValue value;
  try {
    value = torch::pickle_load(bytes);
  } catch (const std::exception& error) {
    throw std::runtime_error(path + ": not a torch.save / pickle_save file: " +
                             std::string(error.what()).substr(0, 300));
  }
  if (!value.isGenericDict()) throw std::runtime_error(path + ": expected a dict of tensors");
  c10::Dict<c10::IValue, c10::IValue> dict = value.toGenericDict();
  if (dict.contains(c10::IValue(std::string("model"))) &&
      !dict.contains(c10::IValue(std::string("mask_token"))))
    dict = dict.at(c10::IValue(std::string("model"))).toGenericDict();
  std::map<std::string, torch::Tensor> loaded;
  for (const auto& entry : dict) {
    if (!entry.key().isString() || !entry.value().isTensor())
      throw std::runtime_error(path + ": expected a dict of name -> tensor");
    loaded[entry.key().toStringRef()] = entry.value().toTensor();
  }
  std::vector<std::string> problems;
  std::map<std::string, torch::Tensor> targets;
  for (const auto& item : net->named_parameters()) targets[item.key()] = item.value();
  for (const auto& item : net->named_buffers()) targets[item.key()] = item.value();
  for (const auto& [key, tensor] : targets) {
    const auto it = loaded.find(key);
    if (it == loaded.end()) {
      problems.push_back("missing " + key);
    } else if (it->second.sizes() != tensor.sizes()) {
      std::ostringstream text;
      text << "shape of " << key << " is " << it->second.sizes() << ", the model has "
           << tensor.sizes();
      problems.push_back(text.str());
    }
  }
  for (const auto& [key, tensor] : loaded)
    if (!targets.count(key)) problems.push_back("unexpected " + key);
  if (!problems.empty()) {
    std::string text;
    for (size_t k = 0; k < problems.size() && k < 12; ++k) text += (k ? "; " : "") + problems[k];
    if (problems.size() > 12) text += "; ... (" + std::to_string(problems.size()) + " problems)";
    throw std::runtime_error(path + ": state dict does not fit the " + net->config.preset +
                             " model: " + text);
  }
  torch::NoGradGuard no_grad;
  for (auto& [key, tensor] : targets) tensor.copy_(loaded.at(key));
}

}  // namespace xvc::croco
