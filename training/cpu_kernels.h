#pragma once
// Elementwise CPU kernels for the CroCo network's hot memory-bound operations, written as plain
// loops the compiler vectorises (no library calls inside the loops).
//
// Why: Debian's ATen 1.13 evaluates the exact (erf) GELU at about 15 ns per element on one core
// here, 20 times its exp; a vitb_small step at batch 16 spends over 3 s in GELU forward and
// backward (docs/benchmarks.md). These kernels compute the same function from one exp per
// element.

#include <cstdint>

namespace xvc::croco::kernels {

// y = x * Phi(x), Phi the standard normal CDF (exact GELU, PyTorch's nn.GELU() default), for n
// floats. Absolute error below 3e-7 * max(1, |x|) (erf from Abramowitz & Stegun 7.1.26, |e| <=
// 1.5e-7, and a degree-6 exp).
void GeluForward(const float* x, float* y, int64_t n);

// dx = dy * (Phi(x) + x * phi(x)), phi the standard normal density.
void GeluBackward(const float* x, const float* dy, float* dx, int64_t n);

// ---- attention ----
//
// One (batch, head) slice of O = softmax(scale * R(q) R(k)^T) v, R the RoPE 2D rotation of each
// row by its token's position (none when the tables are null). Rows are d floats at a row stride
// (the heads of a B x N x C activation are d-column bands of it, stride C, or 3C inside a fused
// qkv), so no head is copied out. The rotation of a row x with tables c, s (signed sines) is
// y[j] = c[j] x[j] + s[j] x[p(j)], p swapping the two quarters of each half of the head
// (naver/croco's rotate-half layout, as Rope2d).
struct AttentionSlice {
  int n = 0, m = 0, d = 0;  // query rows, key rows, head width (RoPE: a multiple of 4)
  float scale = 1;
  const float *q = nullptr, *k = nullptr, *v = nullptr;
  int64_t q_stride = 0, k_stride = 0, v_stride = 0;
  // RoPE rows of this slice's tokens, n x d and m x d contiguous (cos, signed sin), or null.
  const float *q_cos = nullptr, *q_sin = nullptr, *k_cos = nullptr, *k_sin = nullptr;
};

// Floats of workspace one slice needs (rotated q and k, their gradients, a score matrix).
int64_t AttentionWorkspaceFloats(int n, int m, int d);

// p (n x m, contiguous): the softmax weights, kept for the backward; out: n rows at out_stride.
// The products use the process's BLAS sgemm single-threaded per call (HaveSgemm).
void AttentionSliceForward(const AttentionSlice& slice, float* p, float* out, int64_t out_stride,
                           float* workspace);

// Gradients of q, k, v (at their own row strides, e.g. bands of one d(qkv) buffer) from those of
// out (rows at dout_stride) and the forward's p.
void AttentionSliceBackward(const AttentionSlice& slice, const float* p, const float* dout,
                            int64_t dout_stride, float* dq, int64_t dq_stride, float* dk,
                            int64_t dk_stride, float* dv, int64_t dv_stride, float* workspace);

// y = R(x) for `rows` rows of d floats (x at x_stride, y contiguous), cos and sin rows x d
// contiguous.
void RotateRows(const float* x, int64_t x_stride, const float* cos, const float* sin, int rows,
                int d, float* y);

// Whether the loaded BLAS exports sgemm_ (looked up once; libtorch links the system BLAS).
bool HaveSgemm();
// Whether the products go through oneDNN's dnnl_sgemm (Debian's libtorch loads libdnnl; on this
// machine's shapes it beat OpenBLAS by 10-40 % on the attention slices and the small linears);
// XVC_NO_DNNL_SGEMM=1 keeps them on sgemm_.
bool HaveDnnlSgemm();

// Row-major C (rows x cols) = alpha op(A) op(B) + beta C, row strides lda, ldb, ldc: dnnl_sgemm
// when loaded (threads: OpenMP's, one inside a parallel region), else sgemm_ (HaveSgemm must hold).
void Gemm(bool trans_a, bool trans_b, int rows, int cols, int inner, float alpha, const float* a,
          int64_t lda, const float* b, int64_t ldb, float beta, float* c, int64_t ldc);

// Row-wise softmax of an n x m matrix in place, and its backward: ds = p * (dp - rowsum(dp * p))
// (in place in dp). Exposed for their tests.
void SoftmaxRows(float* x, int n, int m);
void SoftmaxRowsBackward(const float* p, float* dp, int n, int m);

// exp(a) for a <= 0 (clamped below at -87, where exp underflows float), relative error < 2e-7.
// Exposed for its test.
float ExpNonPositive(float a);

}  // namespace xvc::croco::kernels
