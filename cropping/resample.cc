#include "cropping/resample.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#if defined(__AVX2__)
#include <immintrin.h>
#endif
#include <vector>

#include "geometry/error.h"

namespace xvc {
namespace {

constexpr int kPrecisionBits = 32 - 8 - 2;  // 8-bit results, two bits of headroom for the lobes

double Bicubic(double x) {
  constexpr double a = -0.5;
  x = std::abs(x);
  if (x < 1.0) return ((a + 2.0) * x - (a + 3.0)) * x * x + 1;
  if (x < 2.0) return (((x - 5) * x + 8) * x - 4) * a;
  return 0.0;
}

double Sinc(double x) {
  if (x == 0.0) return 1.0;
  x *= M_PI;
  return std::sin(x) / x;
}

double Lanczos(double x) { return (-3.0 <= x && x < 3.0) ? Sinc(x) * Sinc(x / 3) : 0.0; }

// Per output sample: the first input sample, how many follow, and their fixed-point weights.
struct Kernel {
  int taps = 0;  // weights per output sample (the widest)
  std::vector<int> first, count;
  std::vector<int32_t> weights;  // out_size x taps
};

Kernel Coefficients(int in_size, float in0, float in1, int out_size, ResampleFilter filter) {
  const double support_unit = filter == ResampleFilter::kBicubic ? 2.0 : 3.0;
  const double scale = static_cast<double>(in1 - in0) / out_size;
  const double filter_scale = std::max(scale, 1.0);
  const double support = support_unit * filter_scale;
  Kernel kernel;
  kernel.taps = static_cast<int>(std::ceil(support)) * 2 + 1;
  kernel.first.resize(out_size);
  kernel.count.resize(out_size);
  kernel.weights.assign(static_cast<size_t>(out_size) * kernel.taps, 0);
  std::vector<double> w(kernel.taps);
  for (int xx = 0; xx < out_size; ++xx) {
    const double center = in0 + (xx + 0.5) * scale;
    // Truncation toward zero, as in the C original.
    const int lo = std::max(0, static_cast<int>(center - support + 0.5));
    const int hi = std::min(in_size, static_cast<int>(center + support + 0.5));
    const int n = std::max(0, std::min(hi - lo, kernel.taps));
    double sum = 0;
    for (int x = 0; x < n; ++x) {
      const double t = (x + lo - center + 0.5) / filter_scale;
      w[x] = filter == ResampleFilter::kBicubic ? Bicubic(t) : Lanczos(t);
      sum += w[x];
    }
    for (int x = 0; x < n; ++x) {
      const double v = (sum != 0.0 ? w[x] / sum : w[x]) * (1 << kPrecisionBits);
      kernel.weights[static_cast<size_t>(xx) * kernel.taps + x] =
          static_cast<int32_t>(v < 0 ? v - 0.5 : v + 0.5);
    }
    kernel.first[xx] = lo;
    kernel.count[xx] = n;
  }
  return kernel;
}

inline uint8_t Clip8(int32_t value) {
  const int32_t v = value >> kPrecisionBits;
  return static_cast<uint8_t>(v < 0 ? 0 : (v > 255 ? 255 : v));
}

constexpr int kChunk = 64;  // bytes of a row per multiply-add sweep

// dst[0, n) = Clip8(rounding + sum over taps of weights[t] * sources[t][offset + i]), n <= kChunk.
inline void MultiplyAddScalar(const uint8_t* const* sources, const int32_t* weights, int taps,
                              int offset, int n, uint8_t* dst) {
  int32_t acc[kChunk];
  for (int i = 0; i < n; ++i) acc[i] = 1 << (kPrecisionBits - 1);
  for (int t = 0; t < taps; ++t)
    for (int i = 0; i < n; ++i) acc[i] += static_cast<int32_t>(sources[t][offset + i]) * weights[t];
  for (int i = 0; i < n; ++i) dst[i] = Clip8(acc[i]);
}

// dst[0, 64) = Clip8(rounding + sum over taps of weights[t] * sources[t][offset + i]).
#if defined(__AVX2__)
// Eight 8-lane accumulators stay in registers across the taps (GCC does not keep a plain
// array there, nor widen bytes in vector registers from generic code).
inline void MultiplyAddChunk(const uint8_t* const* sources, const int32_t* weights, int taps,
                             int offset, uint8_t* dst) {
  __m256i acc[8];
  for (__m256i& a : acc) a = _mm256_set1_epi32(1 << (kPrecisionBits - 1));
  for (int t = 0; t < taps; ++t) {
    const uint8_t* src = sources[t] + offset;
    const __m256i w = _mm256_set1_epi32(weights[t]);
    for (int q = 0; q < 8; ++q) {
      const __m128i bytes = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(src + 8 * q));
      acc[q] = _mm256_add_epi32(acc[q], _mm256_mullo_epi32(_mm256_cvtepu8_epi32(bytes), w));
    }
  }
  for (int q = 0; q < 8; q += 2) {
    const __m256i a = _mm256_srai_epi32(acc[q], kPrecisionBits);
    const __m256i b = _mm256_srai_epi32(acc[q + 1], kPrecisionBits);
    // Saturating packs (the clamp to 0..255) work per 128-bit lane: put the lanes back in order.
    const __m256i words = _mm256_permute4x64_epi64(_mm256_packs_epi32(a, b), 0xD8);
    const __m256i bytes = _mm256_permute4x64_epi64(_mm256_packus_epi16(words, words), 0xD8);
    _mm_storeu_si128(reinterpret_cast<__m128i*>(dst + 8 * q), _mm256_castsi256_si128(bytes));
  }
}
#else
inline void MultiplyAddChunk(const uint8_t* const* sources, const int32_t* weights, int taps,
                             int offset, uint8_t* dst) {
  MultiplyAddScalar(sources, weights, taps, offset, kChunk, dst);
}
#endif

// out row r = sum over taps of kernel weights x rows of `in`: the vertical pass. Each output row
// is a multiply-add sweep over contiguous input rows in 64-byte chunks; the horizontal pass runs
// it on the transposed image.
void VerticalPass(const cv::Mat& in, int row_offset, const Kernel& kernel, cv::Mat* out) {
  const int width = in.cols * in.channels();
  const int rows = static_cast<int>(kernel.first.size());
  out->create(rows, in.cols, in.type());
  std::vector<const uint8_t*> sources(kernel.taps);
  for (int r = 0; r < rows; ++r) {
    const int32_t* weights = &kernel.weights[static_cast<size_t>(r) * kernel.taps];
    const int taps = kernel.count[r];
    for (int t = 0; t < taps; ++t) sources[t] = in.ptr<uint8_t>(kernel.first[r] + t - row_offset);
    uint8_t* __restrict dst = out->ptr<uint8_t>(r);
    if (width < kChunk) {
      MultiplyAddScalar(sources.data(), weights, taps, 0, width, dst);
      continue;
    }
    // Whole chunks; the last one ends at the row's end and overlaps the one before (the same
    // values are written twice).
    for (int i0 = 0;; i0 += kChunk) {
      i0 = std::min(i0, width - kChunk);
      MultiplyAddChunk(sources.data(), weights, taps, i0, dst + i0);
      if (i0 + kChunk == width) break;
    }
  }
}

template <int kBytes>
void TransposeBlocks(const cv::Mat& in, cv::Mat* out) {
  constexpr int kBlock = 16;
  const size_t in_step = in.step[0], out_step = out->step[0];
  const uint8_t* in_data = in.data;
  uint8_t* out_data = out->data;
  for (int x0 = 0; x0 < in.cols; x0 += kBlock)
    for (int y0 = 0; y0 < in.rows; y0 += kBlock) {
      const int y1 = std::min(in.rows, y0 + kBlock), x1 = std::min(in.cols, x0 + kBlock);
      // Four-byte moves for 3-byte pixels: the extra byte read is the next pixel's, the extra
      // byte written is pixel y + 1's, written after this one; neither leaves its row.
      const bool wide = kBytes == 3 && y1 < in.rows && x1 < in.cols;
      for (int x = x0; x < x1; ++x) {
        uint8_t* dst = out_data + x * out_step + y0 * kBytes;
        const uint8_t* src = in_data + y0 * in_step + x * kBytes;
        if (wide) {
          for (int y = y0; y < y1; ++y, src += in_step, dst += 3) {
            uint32_t v;
            std::memcpy(&v, src, 4);
            std::memcpy(dst, &v, 4);
          }
        } else {
          for (int y = y0; y < y1; ++y, src += in_step, dst += kBytes)
            std::memcpy(dst, src, kBytes);
        }
      }
    }
}

}  // namespace

cv::Mat TransposePixels(const cv::Mat& image) {
  XVC_CHECK(image.depth() == CV_8U && image.channels() >= 1 && image.channels() <= 4,
            "TransposePixels takes 8-bit images of 1 to 4 channels");
  cv::Mat out(image.cols, image.rows, image.type());
  switch (image.channels()) {
    case 1:
      TransposeBlocks<1>(image, &out);
      break;
    case 2:
      TransposeBlocks<2>(image, &out);
      break;
    case 3:
      TransposeBlocks<3>(image, &out);
      break;
    default:
      TransposeBlocks<4>(image, &out);
      break;
  }
  return out;
}

cv::Mat ResampleLikePil(const cv::Mat& image, const cv::Rect2d& box, cv::Size size,
                        ResampleFilter filter, const cv::Mat* transposed) {
  XVC_CHECK(image.depth() == CV_8U && image.channels() >= 1 && image.channels() <= 4,
            "ResampleLikePil takes 8-bit images of 1 to 4 channels");
  XVC_CHECK(size.width > 0 && size.height > 0, "output size must be positive");
  XVC_CHECK(box.x >= 0 && box.y >= 0 && box.width > 0 && box.height > 0 &&
                box.x + box.width <= image.cols + 1e-9 && box.y + box.height <= image.rows + 1e-9,
            "resampling box outside the image");
  const Kernel horizontal = Coefficients(image.cols, static_cast<float>(box.x),
                                         static_cast<float>(box.x + box.width), size.width, filter);
  const Kernel vertical = Coefficients(image.rows, static_cast<float>(box.y),
                                       static_cast<float>(box.y + box.height), size.height, filter);
  // Only the rows the vertical pass reads go through the horizontal one; only the columns the
  // horizontal pass reads are transposed.
  const int row_lo = vertical.first.front();
  const int row_hi = vertical.first.back() + vertical.count.back();
  const int col_lo = horizontal.first.front();
  const int col_hi = horizontal.first.back() + horizontal.count.back();
  cv::Mat band_transposed;  // (columns) x (rows)
  if (transposed != nullptr) {
    XVC_CHECK(transposed->rows == image.cols && transposed->cols == image.rows &&
                  transposed->type() == image.type(),
              "the transposed image does not match the image");
    band_transposed = (*transposed)(cv::Range(col_lo, col_hi), cv::Range(row_lo, row_hi));
  } else {
    band_transposed = TransposePixels(image(cv::Range(row_lo, row_hi), cv::Range(col_lo, col_hi)));
  }
  cv::Mat narrowed, out;
  VerticalPass(band_transposed, col_lo, horizontal, &narrowed);  // size.width x (rows)
  VerticalPass(TransposePixels(narrowed), row_lo, vertical, &out);
  return out;
}

}  // namespace xvc
