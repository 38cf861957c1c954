#include "training/cpu_kernels.h"

#include <dlfcn.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <string>

namespace xvc::croco::kernels {
namespace {

constexpr float kLog2e = 1.44269504088896341f;
// ln 2 split so that n * kLn2Hi is exact for |n| < 2^11 (Cody-Waite reduction).
constexpr float kLn2Hi = 0.693145751953125f;
constexpr float kLn2Lo = 1.42860676533018710e-6f;
constexpr float kInvSqrt2 = 0.70710678118654752f;
constexpr float kInvSqrt2Pi = 0.39894228040143268f;

// exp(a), a <= 0: a = n ln2 + r with |r| <= ln2 / 2, e^r by its degree-7 Taylor polynomial
// (truncation below 6e-9), 2^n by building the exponent bits. Clamped at -87 so that 2^n stays a
// normal float (n >= -126). Branch-free so that the loops calling it vectorise.
inline float ExpNeg(float a) {
  a = a < -87.0f ? -87.0f : a;
  const float n = std::nearbyint(a * kLog2e);  // vectorises (roundps); floor does not
  const float r = (a - n * kLn2Hi) - n * kLn2Lo;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const float scale = std::bit_cast<float>((static_cast<int32_t>(n) + 127) << 23);
  return p * scale;
}

// The standard normal CDF Phi(x) and density phi(x) from one exp: Phi(-|x|) = erfc(|x| / sqrt 2)
// / 2 with erfc(z) = t (a1 + t (a2 + ...)) e^{-z^2}, t = 1 / (1 + p z) (Abramowitz & Stegun
// 7.1.26, absolute error <= 1.5e-7), and e^{-z^2} = e^{-x^2/2} is also the density's exponential.
struct Normal {
  float cdf, pdf;
};
inline Normal StandardNormal(float x) {
  constexpr float p = 0.3275911f, a1 = 0.254829592f, a2 = -0.284496736f, a3 = 1.421413741f,
                  a4 = -1.453152027f, a5 = 1.061405429f;
  const float e = ExpNeg(-0.5f * x * x);
  const float t = 1.0f / (1.0f + p * (std::fabs(x) * kInvSqrt2));
  const float tail = 0.5f * e * (t * (a1 + t * (a2 + t * (a3 + t * (a4 + t * a5)))));
  return {x >= 0.0f ? 1.0f - tail : tail, e * kInvSqrt2Pi};
}

// ---- BLAS ----

using SgemmFn = void (*)(const char*, const char*, const int*, const int*, const int*, const float*,
                         const float*, const int*, const float*, const int*, const float*, float*,
                         const int*);
SgemmFn Sgemm() {
  static const SgemmFn f = reinterpret_cast<SgemmFn>(dlsym(RTLD_DEFAULT, "sgemm_"));
  return f;
}

// oneDNN's row-major sgemm (dnnl.h; status 0 = success), when the process has loaded libdnnl.
using DnnlSgemmFn = int (*)(char, char, int64_t, int64_t, int64_t, float, const float*, int64_t,
                            const float*, int64_t, float, float*, int64_t);
DnnlSgemmFn DnnlSgemm() {
  static const DnnlSgemmFn f = [] {
    const char* off = std::getenv("XVC_NO_DNNL_SGEMM");
    return off && *off && std::string(off) != "0"
               ? nullptr
               : reinterpret_cast<DnnlSgemmFn>(dlsym(RTLD_DEFAULT, "dnnl_sgemm"));
  }();
  return f;
}

// dx = R^T(dy): dx[j] = c[j] dy[j] + s[p(j)] dy[p(j)] (dy contiguous, dx at dx_stride).
void RotateRowsTransposed(const float* dy, const float* cos, const float* sin, int rows, int d,
                          float* dx, int64_t dx_stride) {
  const int quarter = d / 4;
  for (int i = 0; i < rows; ++i) {
    const float* gi = dy + static_cast<int64_t>(i) * d;
    const float *ci = cos + static_cast<int64_t>(i) * d, *si = sin + static_cast<int64_t>(i) * d;
    float* xi = dx + i * dx_stride;
    for (int half = 0; half < d; half += 2 * quarter) {
      const int a = half, b = half + quarter;
#pragma omp simd
      for (int r = 0; r < quarter; ++r) {
        xi[a + r] = ci[a + r] * gi[a + r] + si[b + r] * gi[b + r];
        xi[b + r] = ci[b + r] * gi[b + r] + si[a + r] * gi[a + r];
      }
    }
  }
}

}  // namespace

void RotateRows(const float* x, int64_t x_stride, const float* cos, const float* sin, int rows,
                int d, float* y) {
  const int quarter = d / 4;
  for (int i = 0; i < rows; ++i) {
    const float* xi = x + i * x_stride;
    const float *ci = cos + static_cast<int64_t>(i) * d, *si = sin + static_cast<int64_t>(i) * d;
    float* yi = y + static_cast<int64_t>(i) * d;
    for (int half = 0; half < d; half += 2 * quarter) {
      const int a = half, b = half + quarter;
#pragma omp simd
      for (int r = 0; r < quarter; ++r) {
        yi[a + r] = ci[a + r] * xi[a + r] + si[a + r] * xi[b + r];
        yi[b + r] = ci[b + r] * xi[b + r] + si[b + r] * xi[a + r];
      }
    }
  }
}

bool HaveSgemm() { return Sgemm() != nullptr; }
bool HaveDnnlSgemm() { return DnnlSgemm() != nullptr; }

void Gemm(bool trans_a, bool trans_b, int rows, int cols, int inner, float alpha, const float* a,
          int64_t lda, const float* b, int64_t ldb, float beta, float* c, int64_t ldc) {
  const char ta = trans_a ? 'T' : 'N', tb = trans_b ? 'T' : 'N';
  if (const DnnlSgemmFn dnnl = DnnlSgemm();
      dnnl && dnnl(ta, tb, rows, cols, inner, alpha, a, lda, b, ldb, beta, c, ldc) == 0)
    return;
  // Column-major sgemm on the transposes, C^T = op(B)^T op(A)^T.
  const int la = static_cast<int>(lda), lb = static_cast<int>(ldb), lc = static_cast<int>(ldc);
  Sgemm()(&tb, &ta, &cols, &rows, &inner, &alpha, b, &lb, a, &la, &beta, c, &lc);
}

void SoftmaxRows(float* x, int n, int m) {
  for (int i = 0; i < n; ++i) {
    float* xi = x + static_cast<int64_t>(i) * m;
    float top = xi[0];
#pragma omp simd reduction(max : top)
    for (int j = 0; j < m; ++j) top = std::max(top, xi[j]);
    float sum = 0;
#pragma omp simd reduction(+ : sum)
    for (int j = 0; j < m; ++j) {
      xi[j] = ExpNeg(xi[j] - top);
      sum += xi[j];
    }
    const float inv = 1.0f / sum;
#pragma omp simd
    for (int j = 0; j < m; ++j) xi[j] *= inv;
  }
}

void SoftmaxRowsBackward(const float* p, float* dp, int n, int m) {
  for (int i = 0; i < n; ++i) {
    const float* pi = p + static_cast<int64_t>(i) * m;
    float* gi = dp + static_cast<int64_t>(i) * m;
    float dot = 0;
#pragma omp simd reduction(+ : dot)
    for (int j = 0; j < m; ++j) dot += pi[j] * gi[j];
#pragma omp simd
    for (int j = 0; j < m; ++j) gi[j] = pi[j] * (gi[j] - dot);
  }
}

int64_t AttentionWorkspaceFloats(int n, int m, int d) {
  return 2 * (static_cast<int64_t>(n) + m) * d + static_cast<int64_t>(n) * m;
}

void AttentionSliceForward(const AttentionSlice& s, float* p, float* out, int64_t out_stride,
                           float* workspace) {
  const float *q = s.q, *k = s.k;
  int64_t q_stride = s.q_stride, k_stride = s.k_stride;
  float* qr = workspace;
  float* kr = qr + static_cast<int64_t>(s.n) * s.d;
  if (s.q_cos != nullptr) {
    RotateRows(s.q, s.q_stride, s.q_cos, s.q_sin, s.n, s.d, qr);
    RotateRows(s.k, s.k_stride, s.k_cos, s.k_sin, s.m, s.d, kr);
    q = qr, k = kr, q_stride = k_stride = s.d;
  }
  Gemm(false, true, s.n, s.m, s.d, s.scale, q, q_stride, k, k_stride, 0.0f, p, s.m);
  SoftmaxRows(p, s.n, s.m);
  Gemm(false, false, s.n, s.d, s.m, 1.0f, p, s.m, s.v, s.v_stride, 0.0f, out, out_stride);
}

void AttentionSliceBackward(const AttentionSlice& s, const float* p, const float* dout,
                            int64_t dout_stride, float* dq, int64_t dq_stride, float* dk,
                            int64_t dk_stride, float* dv, int64_t dv_stride, float* workspace) {
  const int64_t nd = static_cast<int64_t>(s.n) * s.d, md = static_cast<int64_t>(s.m) * s.d;
  float *qr = workspace, *kr = qr + nd, *dqr = kr + md, *dkr = dqr + nd, *ds = dkr + md;
  const float *q = s.q, *k = s.k;
  int64_t q_stride = s.q_stride, k_stride = s.k_stride;
  const bool rope = s.q_cos != nullptr;
  if (rope) {
    RotateRows(s.q, s.q_stride, s.q_cos, s.q_sin, s.n, s.d, qr);
    RotateRows(s.k, s.k_stride, s.k_cos, s.k_sin, s.m, s.d, kr);
    q = qr, k = kr, q_stride = k_stride = s.d;
  }
  // dV = P^T dO; dP = dO V^T; dS = softmax backward; dQr = scale dS Kr; dKr = scale dS^T Qr.
  Gemm(true, false, s.m, s.d, s.n, 1.0f, p, s.m, dout, dout_stride, 0.0f, dv, dv_stride);
  Gemm(false, true, s.n, s.m, s.d, 1.0f, dout, dout_stride, s.v, s.v_stride, 0.0f, ds, s.m);
  SoftmaxRowsBackward(p, ds, s.n, s.m);
  if (!rope) {
    Gemm(false, false, s.n, s.d, s.m, s.scale, ds, s.m, k, k_stride, 0.0f, dq, dq_stride);
    Gemm(true, false, s.m, s.d, s.n, s.scale, ds, s.m, q, q_stride, 0.0f, dk, dk_stride);
    return;
  }
  Gemm(false, false, s.n, s.d, s.m, s.scale, ds, s.m, kr, s.d, 0.0f, dqr, s.d);
  Gemm(true, false, s.m, s.d, s.n, s.scale, ds, s.m, qr, s.d, 0.0f, dkr, s.d);
  RotateRowsTransposed(dqr, s.q_cos, s.q_sin, s.n, s.d, dq, dq_stride);
  RotateRowsTransposed(dkr, s.k_cos, s.k_sin, s.m, s.d, dk, dk_stride);
}

float ExpNonPositive(float a) { return ExpNeg(a); }

void GeluForward(const float* __restrict x, float* __restrict y, int64_t n) {
#pragma omp simd
  for (int64_t i = 0; i < n; ++i) y[i] = x[i] * StandardNormal(x[i]).cdf;
}

void GeluBackward(const float* __restrict x, const float* __restrict dy, float* __restrict dx,
                  int64_t n) {
#pragma omp simd
  for (int64_t i = 0; i < n; ++i) {
    const Normal normal = StandardNormal(x[i]);
    dx[i] = dy[i] * (normal.cdf + x[i] * normal.pdf);
  }
}

}  // namespace xvc::croco::kernels
