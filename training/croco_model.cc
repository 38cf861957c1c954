#include "training/croco_model.h"

#include <dlfcn.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "training/cpu_kernels.h"
#include "training/torch_file.h"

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

// A B x heads attention over token-major activations: q rows (B x n, at q_row floats apart, head
// h at column h * d), k and v rows (B x m), RoPE rows B x T x d (null: none).
struct AttentionLayout {
  int64_t batch = 0, heads = 0, n = 0, m = 0, d = 0;
  const float *q = nullptr, *k = nullptr, *v = nullptr;
  int64_t q_row = 0, k_row = 0, v_row = 0;
  const float *q_cos = nullptr, *q_sin = nullptr, *k_cos = nullptr, *k_sin = nullptr;

  kernels::AttentionSlice Slice(int64_t index) const {
    const int64_t b = index / heads, h = index % heads;
    kernels::AttentionSlice s;
    s.n = static_cast<int>(n), s.m = static_cast<int>(m), s.d = static_cast<int>(d);
    s.scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(d)));
    s.q = q + b * n * q_row + h * d, s.q_stride = q_row;
    s.k = k + b * m * k_row + h * d, s.k_stride = k_row;
    s.v = v + b * m * v_row + h * d, s.v_stride = v_row;
    if (q_cos != nullptr) {
      s.q_cos = q_cos + b * n * d, s.q_sin = q_sin + b * n * d;
      s.k_cos = k_cos + b * m * d, s.k_sin = k_sin + b * m * d;
    }
    return s;
  }
};

// RoPE tables go into the autograd functions as empty tensors when absent (LibTorch 1.13's custom
// functions cannot take undefined inputs).
const float* DataOrNull(const torch::Tensor& t) {
  return t.numel() > 0 ? t.data_ptr<float>() : nullptr;
}

// Runs f(slice index, workspace) over every (batch, head) slice, slices in parallel on ATen's
// threads, each call's sgemm single-threaded.
template <typename F>
void ForEachSlice(const AttentionLayout& layout, F f) {
  const int64_t floats = kernels::AttentionWorkspaceFloats(
      static_cast<int>(layout.n), static_cast<int>(layout.m), static_cast<int>(layout.d));
  SingleThreadedBlas single;
  at::parallel_for(0, layout.batch * layout.heads, 1, [&](int64_t begin, int64_t end) {
    const std::unique_ptr<float[]> workspace(new float[floats]);  // every use writes it first
    for (int64_t i = begin; i < end; ++i) f(i, workspace.get());
  });
}

// Forward of all slices: returns (out B x n x heads*d, p slices x n x m).
std::pair<torch::Tensor, torch::Tensor> AttentionForward(const AttentionLayout& layout,
                                                         const torch::TensorOptions& options) {
  const int64_t c = layout.heads * layout.d;
  torch::Tensor out = torch::empty({layout.batch, layout.n, c}, options);
  torch::Tensor p = torch::empty({layout.batch * layout.heads, layout.n, layout.m}, options);
  float *od = out.data_ptr<float>(), *pd = p.data_ptr<float>();
  ForEachSlice(layout, [&](int64_t i, float* workspace) {
    const int64_t b = i / layout.heads, h = i % layout.heads;
    kernels::AttentionSliceForward(layout.Slice(i), pd + i * layout.n * layout.m,
                                   od + b * layout.n * c + h * layout.d, c, workspace);
  });
  return {out, p};
}

// Backward of all slices into dq, dk, dv given as row-major buffers with their row strides.
void AttentionBackward(const AttentionLayout& layout, const torch::Tensor& p,
                       const torch::Tensor& dout, float* dq, int64_t dq_row, float* dk,
                       int64_t dk_row, float* dv, int64_t dv_row) {
  const int64_t c = layout.heads * layout.d, n = layout.n, m = layout.m, d = layout.d;
  const float *pd = p.data_ptr<float>(), *god = dout.data_ptr<float>();
  ForEachSlice(layout, [&](int64_t i, float* workspace) {
    const int64_t b = i / layout.heads, h = i % layout.heads;
    kernels::AttentionSliceBackward(layout.Slice(i), pd + i * n * m, god + b * n * c + h * d, c,
                                    dq + b * n * dq_row + h * d, dq_row,
                                    dk + b * m * dk_row + h * d, dk_row,
                                    dv + b * m * dv_row + h * d, dv_row, workspace);
  });
}

// Self-attention from a fused qkv projection: qkv B x N x 3C (q, k, v bands of C columns),
// RoPE rows cos, sin B x 1 x N x d (empty: none). Returns B x N x C; d(qkv) in one buffer.
class FusedSelfAttention : public torch::autograd::Function<FusedSelfAttention> {
 public:
  static AttentionLayout Layout(const torch::Tensor& qkv, const torch::Tensor& cos,
                                const torch::Tensor& sin, int64_t heads) {
    AttentionLayout l;
    const int64_t c = qkv.size(2) / 3;
    l.batch = qkv.size(0), l.heads = heads, l.n = l.m = qkv.size(1), l.d = c / heads;
    const float* base = qkv.data_ptr<float>();
    l.q = base, l.k = base + c, l.v = base + 2 * c;
    l.q_row = l.k_row = l.v_row = 3 * c;
    l.q_cos = l.k_cos = DataOrNull(cos);
    l.q_sin = l.k_sin = DataOrNull(sin);
    return l;
  }

  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& qkv,
                               const torch::Tensor& cos, const torch::Tensor& sin, int64_t heads) {
    auto [out, p] = AttentionForward(Layout(qkv, cos, sin, heads), qkv.options());
    ctx->save_for_backward({qkv, cos, sin, p});
    ctx->saved_data["heads"] = heads;
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const AttentionLayout layout =
        Layout(saved[0], saved[1], saved[2], ctx->saved_data["heads"].toInt());
    torch::Tensor dqkv = torch::empty_like(saved[0]);
    float* g = dqkv.data_ptr<float>();
    const int64_t c = layout.heads * layout.d;
    AttentionBackward(layout, saved[3], grads[0].contiguous(), g, 3 * c, g + c, 3 * c, g + 2 * c,
                      3 * c);
    return {dqkv, torch::Tensor(), torch::Tensor(), torch::Tensor()};
  }
};

// Attention of q (B x N x C) over k, v (B x M x C), RoPE rows B x 1 x N x d and B x 1 x M x d
// (empty: none). Returns B x N x C.
class FusedCrossAttention : public torch::autograd::Function<FusedCrossAttention> {
 public:
  static AttentionLayout Layout(const torch::autograd::variable_list& t, int64_t heads) {
    AttentionLayout l;
    const int64_t c = t[0].size(2);
    l.batch = t[0].size(0), l.heads = heads, l.n = t[0].size(1), l.m = t[1].size(1),
    l.d = c / heads;
    l.q = t[0].data_ptr<float>(), l.k = t[1].data_ptr<float>(), l.v = t[2].data_ptr<float>();
    l.q_row = l.k_row = l.v_row = c;
    l.q_cos = DataOrNull(t[3]), l.q_sin = DataOrNull(t[4]);
    l.k_cos = DataOrNull(t[5]), l.k_sin = DataOrNull(t[6]);
    return l;
  }

  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& q,
                               const torch::Tensor& k, const torch::Tensor& v,
                               const torch::Tensor& q_cos, const torch::Tensor& q_sin,
                               const torch::Tensor& k_cos, const torch::Tensor& k_sin,
                               int64_t heads) {
    const torch::autograd::variable_list inputs = {q, k, v, q_cos, q_sin, k_cos, k_sin};
    auto [out, p] = AttentionForward(Layout(inputs, heads), q.options());
    torch::autograd::variable_list saved = inputs;
    saved.push_back(p);
    ctx->save_for_backward(saved);
    ctx->saved_data["heads"] = heads;
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const AttentionLayout layout = Layout(saved, ctx->saved_data["heads"].toInt());
    torch::Tensor dq = torch::empty_like(saved[0]), dk = torch::empty_like(saved[1]),
                  dv = torch::empty_like(saved[2]);
    const int64_t c = layout.heads * layout.d;
    AttentionBackward(layout, saved[7], grads[0].contiguous(), dq.data_ptr<float>(), c,
                      dk.data_ptr<float>(), c, dv.data_ptr<float>(), c);
    return {dq, dk, dv, {}, {}, {}, {}, {}};
  }
};

// Whether the fused kernels take these activations (CPU float32, BLAS found, int-sized slices).
bool FusedAttentionApplies(const torch::Tensor& x, int64_t n, int64_t m, int64_t d) {
  return FusedCpuKernelsEnabled() && kernels::HaveSgemm() && x.device().is_cpu() &&
         x.scalar_type() == torch::kFloat32 && n * m < (int64_t{1} << 31) &&
         n * d < (int64_t{1} << 31);
}

torch::Tensor ContiguousOrEmpty(const torch::Tensor& t) {
  return t.defined() ? t.contiguous() : torch::empty({0});
}

class GeluFunction : public torch::autograd::Function<GeluFunction> {
 public:
  static constexpr int64_t kGrain = 1 << 15;

  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x) {
    torch::Tensor y = torch::empty_like(x);
    const float* xd = x.data_ptr<float>();
    float* yd = y.data_ptr<float>();
    at::parallel_for(0, x.numel(), kGrain, [&](int64_t begin, int64_t end) {
      kernels::GeluForward(xd + begin, yd + begin, end - begin);
    });
    ctx->save_for_backward({x});
    return y;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const torch::Tensor x = ctx->get_saved_variables()[0];
    const torch::Tensor dy = grads[0].contiguous();
    torch::Tensor dx = torch::empty_like(x);
    const float *xd = x.data_ptr<float>(), *dyd = dy.data_ptr<float>();
    float* dxd = dx.data_ptr<float>();
    at::parallel_for(0, x.numel(), kGrain, [&](int64_t begin, int64_t end) {
      kernels::GeluBackward(xd + begin, dyd + begin, dxd + begin, end - begin);
    });
    return {dx};
  }
};

// y = x W^T + b, x of any leading shape (contiguous), W out x in, b out, with the three products
// of forward and backward through kernels::Gemm (oneDNN's sgemm when loaded): on this machine's
// CroCo shapes it beats ATen's OpenBLAS mm, most on the small ones (masked image 1 through the
// encoder, the decoder).
class LinearFunction : public torch::autograd::Function<LinearFunction> {
 public:
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& weight, const torch::Tensor& bias) {
    const int64_t in = weight.size(1), out = weight.size(0), rows = x.numel() / in;
    std::vector<int64_t> sizes = x.sizes().vec();
    sizes.back() = out;
    torch::Tensor y = torch::empty({rows, out}, x.options());
    kernels::Gemm(false, true, static_cast<int>(rows), static_cast<int>(out), static_cast<int>(in),
                  1.0f, x.data_ptr<float>(), in, weight.data_ptr<float>(), in, 0.0f,
                  y.data_ptr<float>(), out);
    y.add_(bias);
    ctx->save_for_backward({x, weight});
    return y.view(sizes);
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &x = saved[0], &weight = saved[1];
    const int64_t in = weight.size(1), out = weight.size(0), rows = x.numel() / in;
    const torch::Tensor dy = grads[0].contiguous();
    torch::Tensor dx, dweight, dbias;
    if (ctx->needs_input_grad(0)) {
      dx = torch::empty_like(x);
      kernels::Gemm(false, false, static_cast<int>(rows), static_cast<int>(in),
                    static_cast<int>(out), 1.0f, dy.data_ptr<float>(), out,
                    weight.data_ptr<float>(), in, 0.0f, dx.data_ptr<float>(), in);
    }
    if (ctx->needs_input_grad(1)) {
      dweight = torch::empty_like(weight);
      kernels::Gemm(true, false, static_cast<int>(out), static_cast<int>(in),
                    static_cast<int>(rows), 1.0f, dy.data_ptr<float>(), out, x.data_ptr<float>(),
                    in, 0.0f, dweight.data_ptr<float>(), in);
    }
    if (ctx->needs_input_grad(2)) dbias = dy.view({rows, out}).sum(0);
    return {dx, dweight, dbias};
  }
};

std::atomic<bool> g_fused_cpu_kernels{true};

}  // namespace

torch::Tensor ApplyLinear(torch::nn::Linear layer, const torch::Tensor& x) {
  const torch::Tensor &weight = layer->weight, &bias = layer->bias;
  constexpr int64_t kIntMax = (int64_t{1} << 31) - 1;
  if (!FusedCpuKernelsEnabled() || !(kernels::HaveDnnlSgemm() || kernels::HaveSgemm()) ||
      !x.device().is_cpu() || x.scalar_type() != torch::kFloat32 || !bias.defined() ||
      !weight.is_contiguous() || x.dim() < 1 || x.size(-1) != weight.size(1) ||
      x.numel() / std::max<int64_t>(1, weight.size(1)) > kIntMax || weight.numel() > kIntMax)
    return layer(x);
  return LinearFunction::apply(x.contiguous(), weight, bias);
}

void UseFusedCpuKernels(bool enable) { g_fused_cpu_kernels = enable; }
bool FusedCpuKernelsEnabled() { return g_fused_cpu_kernels; }

torch::Tensor Gelu(const torch::Tensor& x) {
  if (!FusedCpuKernelsEnabled() || !x.device().is_cpu() || x.scalar_type() != torch::kFloat32 ||
      !x.is_contiguous())
    return torch::gelu(x);
  return GeluFunction::apply(x);
}

torch::Tensor AttentionCore(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                            bool use_fused) {
  const auto b = q.size(0), heads = q.size(1), n = q.size(2), d = q.size(3), m = k.size(2);
  if (!use_fused || !FusedAttentionApplies(q, n, m, d) || k.scalar_type() != torch::kFloat32 ||
      v.scalar_type() != torch::kFloat32) {
    const double scale = 1.0 / std::sqrt(static_cast<double>(d));
    const torch::Tensor weights = torch::softmax(torch::matmul(q * scale, k.transpose(-2, -1)), -1);
    return torch::matmul(weights, v);
  }
  // Token-major B x T x (heads * d), the layout the fused kernels read.
  auto tokens = [&](const torch::Tensor& t) {
    return t.transpose(1, 2).contiguous().view({b, t.size(2), heads * d});
  };
  const torch::Tensor none = torch::empty({0});
  const torch::Tensor out =
      FusedCrossAttention::apply(tokens(q), tokens(k), tokens(v), none, none, none, none, heads);
  return out.view({b, n, heads, d}).transpose(1, 2);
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
  // Between tiny and vitb_small, for CPU experiments that must learn something in minutes (the
  // pre-training ablation, bench/pretraining-ablation): a 256-wide, 6-block encoder (4 heads of 64)
  // and a 192-wide, 6-block decoder (3 heads of 64), 4.9M + 3.6M parameters, about 1/14 of
  // vitb_small's; with 6 decoder blocks the DPT head reads blocks 5, 7, 9 and 11: the last
  // encoder block and decoder blocks 1, 3 and 5.
  if (name == "mini") {
    c.enc_dim = 256;
    c.enc_depth = 6;
    c.enc_heads = 4;
    c.dec_dim = 192;
    c.dec_depth = 6;
    c.dec_heads = 3;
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
  return {"tiny", "mini", "vitb_small", "vitb_base", "vitl_base", "croco_v1"};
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
  return JoinedProblems(problem);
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

torch::Tensor MlpImpl::forward(const torch::Tensor& x) {
  return ApplyLinear(fc2, Gelu(ApplyLinear(fc1, x)));
}

AttentionImpl::AttentionImpl(int dim, int heads_in) : heads(heads_in) {
  qkv = register_module("qkv", Linear(dim, 3 * dim));
  proj = register_module("proj", Linear(dim, dim));
}

torch::Tensor AttentionImpl::forward(const torch::Tensor& x, const RopeRows& rope) {
  const auto b = x.size(0), n = x.size(1), c = x.size(2);
  if (FusedAttentionApplies(x, n, n, c / heads)) {
    return ApplyLinear(proj, FusedSelfAttention::apply(ApplyLinear(qkv, x).contiguous(),
                                                       ContiguousOrEmpty(rope.cos),
                                                       ContiguousOrEmpty(rope.sin), heads));
  }
  const torch::Tensor qkv_heads =
      ApplyLinear(qkv, x).view({b, n, 3, heads, c / heads}).permute({2, 0, 3, 1, 4});
  torch::Tensor q = qkv_heads[0], k = qkv_heads[1];
  const torch::Tensor v = qkv_heads[2];
  if (rope.cos.defined()) {
    q = Rope2d::Apply(q, rope.cos, rope.sin);
    k = Rope2d::Apply(k, rope.cos, rope.sin);
  }
  return ApplyLinear(proj, AttendAndMerge(q, k, v));
}

CrossAttentionImpl::CrossAttentionImpl(int dim, int heads_in) : heads(heads_in) {
  projq = register_module("projq", Linear(dim, dim));
  projk = register_module("projk", Linear(dim, dim));
  projv = register_module("projv", Linear(dim, dim));
  proj = register_module("proj", Linear(dim, dim));
}

torch::Tensor CrossAttentionImpl::forward(const torch::Tensor& query, const torch::Tensor& memory,
                                          const RopeRows& query_rope, const RopeRows& memory_rope) {
  if (FusedAttentionApplies(query, query.size(1), memory.size(1), query.size(2) / heads)) {
    return ApplyLinear(
        proj, FusedCrossAttention::apply(
                  ApplyLinear(projq, query).contiguous(), ApplyLinear(projk, memory).contiguous(),
                  ApplyLinear(projv, memory).contiguous(), ContiguousOrEmpty(query_rope.cos),
                  ContiguousOrEmpty(query_rope.sin), ContiguousOrEmpty(memory_rope.cos),
                  ContiguousOrEmpty(memory_rope.sin), heads));
  }
  torch::Tensor q = SplitHeads(ApplyLinear(projq, query), heads),
                k = SplitHeads(ApplyLinear(projk, memory), heads);
  const torch::Tensor v = SplitHeads(ApplyLinear(projv, memory), heads);
  if (query_rope.cos.defined()) {
    q = Rope2d::Apply(q, query_rope.cos, query_rope.sin);
    k = Rope2d::Apply(k, memory_rope.cos, memory_rope.sin);
  }
  return ApplyLinear(proj, AttendAndMerge(q, k, v));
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
  const int64_t rows = images.size(2) / config.patch_size,
                cols = images.size(3) / config.patch_size;
  const int64_t grid = config.GridSize();
  if (rows > grid || cols > grid) {
    throw std::invalid_argument("image of " + std::to_string(images.size(2)) + " x " +
                                std::to_string(images.size(3)) + " px exceeds the model's " +
                                std::to_string(config.img_size) + " px position grid");
  }
  // Patch indices y * grid + x on the model's square grid: a rectangular image (the stereo and
  // flow tiles) uses the rows and columns it covers.
  const torch::Tensor full_index =
      rows == grid && cols == grid
          ? torch::arange(n, torch::TensorOptions().dtype(torch::kLong).device(x.device()))
          : (torch::arange(rows, torch::TensorOptions().dtype(torch::kLong).device(x.device()))
                     .unsqueeze(1) *
                 grid +
             torch::arange(cols, torch::TensorOptions().dtype(torch::kLong).device(x.device())))
                .flatten();
  if (enc_pos_embed.defined()) {
    x = x +
        (rows == grid && cols == grid ? enc_pos_embed : enc_pos_embed.index_select(0, full_index))
            .unsqueeze(0);
  }
  torch::Tensor index;
  if (mask.defined()) {
    // Kept patches in increasing order, as CroCo's x[~mask].view(B, -1, C).
    const torch::Tensor kept = torch::logical_not(mask.to(x.device()));
    const int64_t visible = kept[0].sum().item<int64_t>();
    index = kept.nonzero().select(1, 1).view({b, visible});
    x = torch::gather(x, 1, index.unsqueeze(-1).expand({b, visible, c}));
  } else {
    index = full_index.unsqueeze(0).expand({b, n});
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
  const torch::Tensor v1 = ApplyLinear(decoder_embed, visible1);
  torch::Tensor f2 = ApplyLinear(decoder_embed, features2);
  const auto b = v1.size(0), c = v1.size(2);
  // Image 1 whole (the downstream tasks, any grid: index1 holds its patch indices), or its visible
  // tokens of the square grid with mask tokens in the others (pre-training).
  const bool whole = v1.size(1) == f2.size(1);
  const int64_t n = f2.size(1);
  torch::Tensor f1, index;
  if (whole) {
    f1 = v1;
    index = index1;
  } else {
    XVC_CHECK(n == config.NumPatches(), "a masked image 1 needs the whole square grid for image 2");
    f1 = mask_token.to(v1.dtype())
             .expand({b, n, c})
             .scatter(1, index1.unsqueeze(-1).expand({b, v1.size(1), c}), v1);
    index = torch::arange(n, torch::TensorOptions().dtype(torch::kLong).device(v1.device()))
                .unsqueeze(0)
                .expand({b, n});
  }
  if (dec_pos_embed.defined()) {
    const torch::Tensor table = whole ? dec_pos_embed.index_select(0, index[0]) : dec_pos_embed;
    f1 = f1 + table.unsqueeze(0);
    f2 = f2 + table.unsqueeze(0);
  }
  RopeRows rope;
  if (config.UsesRope()) std::tie(rope.cos, rope.sin) = dec_rope_.Gather(index);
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
  out.prediction = ApplyLinear(prediction_head, Decode(visible1, index1, features2));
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
  std::map<std::string, torch::Tensor> tensors;
  for (const auto& item : net->named_parameters()) tensors[item.key()] = item.value();
  for (const auto& item : net->named_buffers()) tensors[item.key()] = item.value();
  WriteStateDict(tensors, path);
}

void WriteStateDict(const std::map<std::string, torch::Tensor>& tensors, const std::string& path) {
  c10::Dict<std::string, torch::Tensor> dict;
  for (const auto& [key, tensor] : tensors) dict.insert(key, tensor.detach().cpu().contiguous());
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

namespace {

// A checked tensor of the file as a LibTorch tensor (copied out of the file's bytes).
torch::Tensor ToTorch(const StoredTensor& stored, const std::string& path, const std::string& key) {
  c10::ScalarType type;
  switch (stored.type) {
    case StoredType::kFloat32:
      type = torch::kFloat32;
      break;
    case StoredType::kFloat64:
      type = torch::kFloat64;
      break;
    case StoredType::kFloat16:
      type = torch::kFloat16;
      break;
    case StoredType::kBFloat16:
      type = torch::kBFloat16;
      break;
    default:
      throw std::runtime_error(path + ": " + key + " holds " + StoredTypeName(stored.type) +
                               " values; the model's weights are floating point");
  }
  const torch::Tensor storage = torch::from_blob(
      const_cast<char*>(stored.data), {stored.storage_numel}, torch::TensorOptions().dtype(type));
  return storage.as_strided(stored.sizes, stored.strides, stored.storage_offset)
      .to(torch::kFloat32, /*non_blocking=*/false, /*copy=*/true);
}

}  // namespace

std::map<std::string, torch::Tensor> ReadStateDict(const std::string& path) {
  // Read without LibTorch's unpickler: it cannot read an OrderedDict or a checkpoint with an
  // argparse.Namespace, and it trusts storage offsets (a hostile file read out of bounds).
  std::string used;
  const std::map<std::string, StoredTensor> stored =
      StateDictTensors(ReadTorchFile(path), path, &used);
  std::map<std::string, torch::Tensor> loaded;
  for (const auto& [key, tensor] : stored) loaded[key] = ToTorch(tensor, path, key);
  SPDLOG_INFO("{}: {} tensors from {}", path, loaded.size(), used);
  return loaded;
}

void LoadStateDict(CrocoNet& net, const std::string& path) {
  const std::map<std::string, torch::Tensor> loaded = ReadStateDict(path);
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
