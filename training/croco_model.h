#pragma once
// The CroCo v2 network in LibTorch (paper Sec. 3.2-3.3), reimplemented from the paper and the
// documented checkpoint layout: module and parameter names follow naver/croco's CroCoNet so that a
// state dict moves between the two unchanged (`enc_blocks.0.attn.qkv.weight`,
// `dec_blocks.0.cross_attn.projq.weight`, `mask_token`, `prediction_head.weight`, ...).
//
// Image tensors are B x 3 x H x W, normalised; tokens are B x N x C in row-major patch order;
// positions are (y, x) patch coordinates. A patch's pixel vector is ordered (row, column, channel)
// within the patch, as naver/croco's patchify.

#include <torch/torch.h>

#include <map>
#include <string>
#include <vector>

namespace xvc::croco {

struct CrocoConfig {
  std::string preset = "vitb_small";
  int img_size = 224, patch_size = 16;
  int enc_dim = 768, enc_depth = 12, enc_heads = 12;
  int dec_dim = 512, dec_depth = 8, dec_heads = 16;
  double mlp_ratio = 4.0;
  std::string pos_embed = "RoPE100";  // RoPE<base frequency> (CroCo v2) or cosine (CroCo v1)
  double mask_ratio = 0.9;
  bool norm_im2_in_dec = true;  // LayerNorm on the second image's tokens in cross-attention

  // tiny (tests), mini (CPU experiments), vitb_small, vitb_base, vitl_base, croco_v1 (vitb_small
  // with cosine embeddings).
  static CrocoConfig Preset(const std::string& name);
  static std::vector<std::string> PresetNames();
  std::string Check() const;
  int GridSize() const { return img_size / patch_size; }
  int NumPatches() const { return GridSize() * GridSize(); }
  int NumMasked() const { return static_cast<int>(mask_ratio * NumPatches()); }  // floor, as CroCo
  bool UsesRope() const { return pos_embed.rfind("RoPE", 0) == 0; }
  double RopeBase() const;
};

// RoPE 2D tables for one head width on the model's patch grid: half of each head's channels are
// rotated by the y position, half by x, with base frequency `base` (relative positions only). The
// tables are built once; Gather picks the rows of the given token positions once per forward. The
// fused attention kernels rotate q and k inside the attention (no extra pass); Apply is the
// reference (two multiplies, one flip and one add), used off the fused path.
class Rope2d {
 public:
  Rope2d() = default;
  Rope2d(int head_dim, int grid_size, double base);
  // cos and signed sin for tokens at patch indices `index` (B x N, int64; index = y * grid + x):
  // both B x 1 x N x head_dim.
  std::pair<torch::Tensor, torch::Tensor> Gather(const torch::Tensor& index) const;
  // tokens B x heads x N x head_dim.
  static torch::Tensor Apply(const torch::Tensor& tokens, const torch::Tensor& cos,
                             const torch::Tensor& sin_signed);
  bool defined() const { return cos_.defined(); }
  void To(const torch::Device& device);

 private:
  torch::Tensor cos_, sin_signed_;  // grid^2 x head_dim
};

// The attention core softmax(q k^T / sqrt(d)) v for q: B x heads x N x d and k, v: B x heads x M x
// d (any strides), returned B x heads x N x d. On CPU float32 it runs the fused kernels (below);
// elsewhere, with use_fused = false or with the reference kernels selected (UseFusedCpuKernels),
// it is the composite of matmul and softmax (the reference).
//
// The attention modules call the fused kernels directly on their projections (no head split, no
// copies): one autograd function per attention whose forward and backward run each (batch, head)
// slice's RoPE rotation, products (BLAS sgemm, single-threaded), softmax and softmax backward
// while the slice is in cache, the slices in parallel on ATen's threads (training/cpu_kernels.h).
// ATen's bmm runs these 196 x 64 products one after another with multi-threaded BLAS and RoPE as
// separate multiplies, flips and adds; together they cost a fifth of a vitb_small step
// (docs/benchmarks.md).
torch::Tensor AttentionCore(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                            bool use_fused = true);

// Exact (erf) GELU. On contiguous CPU float32 it is one autograd function over the vectorised
// kernels of training/cpu_kernels.h (ATen 1.13's GELU costs 15 ns per element here, over 3 s of a
// vitb_small step); elsewhere, or with the reference kernels selected, torch::gelu.
torch::Tensor Gelu(const torch::Tensor& x);

// Process-wide choice between the fused CPU kernels (AttentionCore's fused path, Gelu's kernels;
// the default) and ATen's composite operators (the reference, for tests and same-run
// benchmarks). Results agree to float rounding (tests/training/croco_model_test.cc).
void UseFusedCpuKernels(bool enable);
bool FusedCpuKernelsEnabled();

// layer(x) for the network's linear layers: on CPU float32 with the fused kernels selected, one
// autograd function whose products go through kernels::Gemm (oneDNN's sgemm when loaded);
// otherwise the module's own forward.
torch::Tensor ApplyLinear(torch::nn::Linear layer, const torch::Tensor& x);

// Per-forward RoPE rows for a token sequence (undefined tensors for cosine embeddings).
struct RopeRows {
  torch::Tensor cos, sin;
};

struct PatchEmbedImpl : torch::nn::Module {
  PatchEmbedImpl(int patch_size, int dim);
  torch::Tensor forward(const torch::Tensor& images);  // B x N x dim
  torch::nn::Conv2d proj{nullptr};
};
TORCH_MODULE(PatchEmbed);

struct MlpImpl : torch::nn::Module {
  MlpImpl(int dim, int hidden);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Mlp);

struct AttentionImpl : torch::nn::Module {
  AttentionImpl(int dim, int heads);
  torch::Tensor forward(const torch::Tensor& x, const RopeRows& rope);
  int heads;
  torch::nn::Linear qkv{nullptr}, proj{nullptr};
};
TORCH_MODULE(Attention);

struct CrossAttentionImpl : torch::nn::Module {
  CrossAttentionImpl(int dim, int heads);
  torch::Tensor forward(const torch::Tensor& query, const torch::Tensor& memory,
                        const RopeRows& query_rope, const RopeRows& memory_rope);
  int heads;
  torch::nn::Linear projq{nullptr}, projk{nullptr}, projv{nullptr}, proj{nullptr};
};
TORCH_MODULE(CrossAttention);

struct BlockImpl : torch::nn::Module {
  BlockImpl(int dim, int heads, double mlp_ratio);
  torch::Tensor forward(const torch::Tensor& x, const RopeRows& rope);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr};
  Attention attn{nullptr};
  Mlp mlp{nullptr};
};
TORCH_MODULE(Block);

struct DecoderBlockImpl : torch::nn::Module {
  DecoderBlockImpl(int dim, int heads, double mlp_ratio, bool norm_memory);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& memory, const RopeRows& rope,
                        const RopeRows& memory_rope);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr}, norm3{nullptr}, norm_y{nullptr};
  Attention attn{nullptr};
  CrossAttention cross_attn{nullptr};
  Mlp mlp{nullptr};
};
TORCH_MODULE(DecoderBlock);

struct CrocoOutput {
  torch::Tensor prediction;  // B x N x patch^2*3, for every token (only masked ones are trained)
  torch::Tensor mask;        // B x N bool, true = masked
  torch::Tensor target;      // B x N x patch^2*3, patchify(img1)
};

struct CrocoNetImpl : torch::nn::Module {
  explicit CrocoNetImpl(const CrocoConfig& config);

  // B x N bool with exactly NumMasked() true per row, uniformly at random.
  torch::Tensor RandomMask(int64_t batch, torch::Generator* generator = nullptr) const;
  // Encodes images, keeping the tokens where `mask` is false (all when mask is undefined).
  // Returns B x N_visible x enc_dim after the encoder norm, and the kept patch indices B x
  // N_visible.
  // With `block_outputs`, every block's output is appended to it (the last one after the encoder
  // norm), for heads that read intermediate features (stereo / flow fine-tuning, as CroCo's
  // return_all_blocks).
  std::pair<torch::Tensor, torch::Tensor> Encode(
      const torch::Tensor& images, const torch::Tensor& mask,
      std::vector<torch::Tensor>* block_outputs = nullptr);
  // Decoder features B x N x dec_dim for the first image from its visible features, and the
  // second image's features (all tokens).
  torch::Tensor Decode(const torch::Tensor& visible1, const torch::Tensor& index1,
                       const torch::Tensor& features2,
                       std::vector<torch::Tensor>* block_outputs = nullptr);
  // The pre-training forward: img1 masked by `mask`, img2 whole.
  CrocoOutput forward(const torch::Tensor& img1, const torch::Tensor& img2,
                      const torch::Tensor& mask);

  torch::Tensor Patchify(const torch::Tensor& images) const;     // B x N x p^2*3
  torch::Tensor Unpatchify(const torch::Tensor& patches) const;  // B x 3 x H x W

  int64_t EncoderParameterCount() const;  // patch embedding, blocks, norm
  int64_t DecoderParameterCount() const;  // projection, blocks, norm

  CrocoConfig config;
  PatchEmbed patch_embed{nullptr};
  torch::nn::ModuleList enc_blocks{nullptr};
  torch::nn::LayerNorm enc_norm{nullptr};
  torch::Tensor mask_token;
  torch::nn::Linear decoder_embed{nullptr};
  torch::nn::ModuleList dec_blocks{nullptr};
  torch::nn::LayerNorm dec_norm{nullptr};
  torch::nn::Linear prediction_head{nullptr};
  torch::Tensor enc_pos_embed, dec_pos_embed;  // cosine only (buffers)

 private:
  Rope2d enc_rope_, dec_rope_;
  torch::Device rope_device_ = torch::kCPU;
  void EnsureRopeDevice(const torch::Device& device);
};
TORCH_MODULE(CrocoNet);

// A plain state dict (name -> tensor, parameters and buffers) in the file format Python's
// `torch.load` reads (a dict of tensors, like `torch.save(model.state_dict())`), written through a
// temporary file and a rename.
void SaveStateDict(CrocoNet& net, const std::string& path);
// Loads a state dict into `net`: xvc's export, Python's torch.save of a dict or an OrderedDict
// (state_dict()), or a checkpoint holding one under 'model' (naver/croco's layout, with its
// optimiser and argparse args), read by training/torch_file.h without executing the pickle and with
// every tensor's bounds checked. Throws std::runtime_error naming the file and the problem: every
// missing key, unexpected key or shape mismatch, a non-float tensor, a damaged or hostile file.
void LoadStateDict(CrocoNet& net, const std::string& path);
// The state dict of a file LoadStateDict reads, every tensor converted to float32 (the reader
// under LoadStateDict, for models other than CrocoNet: the stereo and flow networks).
std::map<std::string, torch::Tensor> ReadStateDict(const std::string& path);
// Writes name -> tensor as SaveStateDict does (a dict Python's torch.load reads), atomically.
void WriteStateDict(const std::map<std::string, torch::Tensor>& tensors, const std::string& path);

// Mean squared error over the masked patches; with `normalize_targets`, each target patch is
// normalised by its mean and unbiased variance: (x - mean) / sqrt(var + 1e-6).
torch::Tensor MaskedMseLoss(const torch::Tensor& prediction, const torch::Tensor& mask,
                            const torch::Tensor& target, bool normalize_targets = true);

// 2D sine-cosine absolute embedding (CroCo v1 / MAE): grid^2 x dim.
torch::Tensor SinCosPositionEmbedding(int dim, int grid_size);

}  // namespace xvc::croco
