#include "cropping/deep_matching.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <unordered_map>

#include "geometry/error.h"

namespace xvc {
namespace {

constexpr int kBins = 9;                        // 8 orientations and the flat bin
constexpr int kPatch = 4;                       // atomic patch side
constexpr int kDims = kBins * kPatch * kPatch;  // atomic patch descriptor
constexpr int kStep2 = 2;                       // level-0 positions in image 2
// A 3x3 window's offsets, its centre first (so that the centre wins ties).
constexpr int kCentreFirst[9][2] = {{0, 0}, {-1, -1}, {0, -1}, {1, -1}, {-1, 0},
                                    {1, 0}, {-1, 1},  {0, 1},  {1, 1}};

// The grey image at matching size, as float, and the scale (matching pixels per input pixel).
cv::Mat Reduced(const cv::Mat& grey, int max_side, double* scale) {
  cv::Mat image;
  grey.convertTo(image, CV_32F);
  const int side = std::max(image.cols, image.rows);
  *scale = 1;
  if (side > max_side) {
    *scale = static_cast<double>(max_side) / side;
    cv::resize(image, image, cv::Size(), *scale, *scale, cv::INTER_AREA);
  }
  return image;
}

// Per pixel: the 8 half-rectified gradient projections smoothed, and the flat bin, unit length.
std::vector<cv::Mat> PixelHistograms(const cv::Mat& image, double flat_share) {
  cv::Mat smooth, dx, dy;
  cv::GaussianBlur(image, smooth, cv::Size(0, 0), 1.0);
  cv::Sobel(smooth, dx, CV_32F, 1, 0, 3, 1.0 / 8);
  cv::Sobel(smooth, dy, CV_32F, 0, 1, 3, 1.0 / 8);
  cv::Mat magnitude;
  cv::magnitude(dx, dy, magnitude);
  const float flat = static_cast<float>(flat_share * cv::mean(magnitude)[0] + 1e-6);
  std::vector<cv::Mat> bins(kBins);
  for (int o = 0; o < 8; ++o) {
    const double angle = 2 * M_PI * o / 8;
    cv::Mat projection = std::cos(angle) * dx + std::sin(angle) * dy;
    cv::max(projection, 0.0, projection);
    cv::GaussianBlur(projection, bins[o], cv::Size(0, 0), 1.0);
  }
  bins[8] = cv::Mat(image.size(), CV_32F, cv::Scalar(flat));
  cv::Mat norm2 = cv::Mat::zeros(image.size(), CV_32F);
  for (const cv::Mat& b : bins) norm2 += b.mul(b);
  cv::Mat norm;
  cv::sqrt(norm2, norm);
  for (cv::Mat& b : bins) cv::divide(b, norm, b);
  return bins;
}

// The descriptor (kDims, unit length) of the 4x4 patch with top-left pixel (x, y).
void PatchDescriptor(const std::vector<cv::Mat>& bins, int x, int y, float* out) {
  int k = 0;
  for (int v = 0; v < kPatch; ++v)
    for (int u = 0; u < kPatch; ++u)
      for (int b = 0; b < kBins; ++b) out[k++] = bins[b].at<float>(y + v, x + u) / kPatch;
}

// One level of the pyramid: a grid of image-1 patches (centres origin1 + 4 * (i, j), matching
// pixels) and, per patch, a map over image-2 cells (centres 1.5 + 2^max(1, level) * (u, v)).
struct Level {
  int nx = 0, ny = 0;
  Eigen::Vector2d origin1;
  int mw = 0, mh = 0;
  int child_step = 0;       // children at indices (i + a * child_step, j + b * child_step) below
  bool subsampled = false;  // its maps come from the level below subsampled by 2
  std::vector<float> maps;  // (j * nx + i) * mh * mw + v * mw + u
  float* Map(int i, int j) { return maps.data() + (static_cast<size_t>(j) * nx + i) * mh * mw; }
  const float* Map(int i, int j) const {
    return maps.data() + (static_cast<size_t>(j) * nx + i) * mh * mw;
  }
};

// 3x3 max pooling of one map (w x h) into out (ow x oh), sampling every `step` cells.
void MaxPool(const float* in, int w, int h, int step, float* out, int ow, int oh) {
  for (int v = 0; v < oh; ++v)
    for (int u = 0; u < ow; ++u) {
      const int cu = u * step, cv_ = v * step;
      float best = 0;
      for (int dv = -1; dv <= 1; ++dv) {
        const int y = cv_ + dv;
        if (y < 0 || y >= h) continue;
        for (int du = -1; du <= 1; ++du) {
          const int x = cu + du;
          if (x < 0 || x >= w) continue;
          best = std::max(best, in[y * w + x]);
        }
      }
      out[v * ow + u] = best;
    }
}

// The parent maps: mean of the four pooled children maps shifted by their quadrant, rectified.
void Aggregate(const std::vector<float>& pooled, int child_nx, int pw, int ph, double power,
               Level* level) {
  const size_t cells = static_cast<size_t>(pw) * ph;
  for (int j = 0; j < level->ny; ++j)
    for (int i = 0; i < level->nx; ++i) {
      float* out = level->Map(i, j);
      std::fill(out, out + cells, 0.0f);
      for (int b = 0; b < 2; ++b)
        for (int a = 0; a < 2; ++a) {
          const int ci = i + a * level->child_step, cj = j + b * level->child_step;
          const float* in = pooled.data() + (static_cast<size_t>(cj) * child_nx + ci) * cells;
          const int su = 2 * a - 1, sv = 2 * b - 1;
          for (int v = std::max(0, -sv); v < std::min(ph, ph - sv); ++v) {
            const float* row = in + (v + sv) * pw;
            float* dst = out + v * pw;
            for (int u = std::max(0, -su); u < std::min(pw, pw - su); ++u) dst[u] += row[u + su];
          }
        }
      const float p = static_cast<float>(power);
      for (size_t c = 0; c < cells; ++c) out[c] = std::pow(0.25f * out[c], p);
    }
}

}  // namespace

std::string DeepMatchingOptions::Check() const {
  std::ostringstream problem;
  // The maps take about 12 bytes per pair of cells (DeepMatch): ~0.45 GB at 256 px, ~2.3 GB at 384.
  if (max_side_px < 32 || max_side_px > 384)
    problem << "max_side_px must be in [32, 384] (memory grows as its fourth power); ";
  if (levels < 2 || levels > 7) problem << "levels must be in [2, 7]; ";
  if (!(rectification >= 1)) problem << "rectification must be >= 1; ";
  if (!(flat_share > 0)) problem << "flat_share must be > 0; ";
  if (!(min_score >= 0 && min_score < 1)) problem << "min_score must be in [0, 1); ";
  if (!(reciprocal_cells >= 0)) problem << "reciprocal_cells must be >= 0 (0 = no reverse pass); ";
  return JoinedProblems(problem);
}

namespace {

// One direction: image 1's level-1 patches to image 2.
std::vector<DenseMatch> MatchOneWay(const cv::Mat& grey1, const cv::Mat& grey2,
                                    const DeepMatchingOptions& options, double* scale1_out,
                                    double* scale2_out) {
  double scale1 = 1, scale2 = 1;
  const cv::Mat image1 = Reduced(grey1, options.max_side_px, &scale1);
  const cv::Mat image2 = Reduced(grey2, options.max_side_px, &scale2);
  const std::vector<cv::Mat> bins1 = PixelHistograms(image1, options.flat_share);
  const std::vector<cv::Mat> bins2 = PixelHistograms(image2, options.flat_share);

  // Level 0: atomic patches of image 1 every 4 px against 4x4 patches of image 2 every 2 px.
  Level level0;
  level0.nx = image1.cols / kPatch;
  level0.ny = image1.rows / kPatch;
  level0.origin1 = Eigen::Vector2d(1.5, 1.5);
  level0.mw = (image2.cols - kPatch) / kStep2 + 1;
  level0.mh = (image2.rows - kPatch) / kStep2 + 1;
  if (level0.nx < 4 || level0.ny < 4 || level0.mw < 4 || level0.mh < 4) return {};
  cv::Mat d1(level0.nx * level0.ny, kDims, CV_32F), d2(level0.mw * level0.mh, kDims, CV_32F);
  for (int j = 0; j < level0.ny; ++j)
    for (int i = 0; i < level0.nx; ++i)
      PatchDescriptor(bins1, i * kPatch, j * kPatch, d1.ptr<float>(j * level0.nx + i));
  for (int v = 0; v < level0.mh; ++v)
    for (int u = 0; u < level0.mw; ++u)
      PatchDescriptor(bins2, u * kStep2, v * kStep2, d2.ptr<float>(v * level0.mw + u));
  cv::Mat correlation;
  cv::gemm(d1, d2, 1.0, cv::noArray(), 0.0, correlation, cv::GEMM_2_T);
  // The descriptors stay for the final refinement (a few MB; the maps are what is large).
  // Level 0's maps pooled (level 1 keeps their resolution), then dropped.
  const int w0 = level0.mw, h0 = level0.mh;
  std::vector<float> pooled(static_cast<size_t>(correlation.rows) * w0 * h0);
  for (int r = 0; r < correlation.rows; ++r)
    MaxPool(correlation.ptr<float>(r), w0, h0, 1, pooled.data() + static_cast<size_t>(r) * w0 * h0,
            w0, h0);
  correlation.release();

  std::vector<Level> levels(options.levels + 1);  // index 0 unused (not kept)
  {
    Level& l1 = levels[1];
    l1.nx = level0.nx - 1;
    l1.ny = level0.ny - 1;
    l1.origin1 = level0.origin1 + Eigen::Vector2d(2, 2);
    l1.mw = w0;
    l1.mh = h0;
    l1.child_step = 1;
    l1.maps.resize(static_cast<size_t>(l1.nx) * l1.ny * w0 * h0);
    Aggregate(pooled, level0.nx, w0, h0, options.rectification, &l1);
  }
  int top = 1;
  for (int k = 2; k <= options.levels; ++k) {
    const Level& below = levels[k - 1];
    const int d = 1 << (k - 2);  // quadrant offset, in 4-px steps
    if (below.nx <= 2 * d || below.ny <= 2 * d || below.mw < 3 || below.mh < 3) break;
    Level& l = levels[k];
    l.nx = below.nx - 2 * d;
    l.ny = below.ny - 2 * d;
    l.origin1 = below.origin1 + Eigen::Vector2d(4.0 * d, 4.0 * d);
    l.mw = (below.mw + 1) / 2;
    l.mh = (below.mh + 1) / 2;
    l.child_step = 2 * d;
    l.subsampled = true;
    const size_t cells = static_cast<size_t>(l.mw) * l.mh;
    pooled.assign(static_cast<size_t>(below.nx) * below.ny * cells, 0.0f);
    for (int j = 0; j < below.ny; ++j)
      for (int i = 0; i < below.nx; ++i)
        MaxPool(below.Map(i, j), below.mw, below.mh, 2,
                pooled.data() + (static_cast<size_t>(j) * below.nx + i) * cells, l.mw, l.mh);
    l.maps.resize(static_cast<size_t>(l.nx) * l.ny * cells);
    Aggregate(pooled, below.nx, l.mw, l.mh, options.rectification, &l);
    top = k;
  }
  pooled = {};

  // Back down from each top-level patch's best cell: per child, the best cell of its own map in
  // the 3x3 window its pooled cell covered.
  const Level& l1 = levels[1];
  std::vector<float> best_score(static_cast<size_t>(l1.nx) * l1.ny, -1.0f);
  std::vector<int> best_cell(best_score.size(), -1);
  struct Node {
    int level, i, j, u, v;
  };
  std::vector<Node> stack;
  const Level& lt = levels[top];
  for (int j = 0; j < lt.ny; ++j)
    for (int i = 0; i < lt.nx; ++i) {
      const float* map = lt.Map(i, j);
      const size_t cells = static_cast<size_t>(lt.mw) * lt.mh;
      const size_t at = std::max_element(map, map + cells) - map;
      const float score = map[at];
      if (!(score > 0) || score < options.min_score) continue;
      // Max pooling spreads a peak over 3x3 cells, so where the quadrants agree exactly (a view
      // warped onto the other) the top map has a plateau of equal maxima: take its centre (the
      // tied cells within 2 of the first), not its upper-left cell.
      int top_u = static_cast<int>(at % lt.mw), top_v = static_cast<int>(at / lt.mw);
      {
        int sum_u = 0, sum_v = 0, tied = 0;
        for (int v = std::max(0, top_v - 2); v <= std::min(lt.mh - 1, top_v + 2); ++v)
          for (int u = std::max(0, top_u - 2); u <= std::min(lt.mw - 1, top_u + 2); ++u)
            if (map[v * lt.mw + u] == score) {
              sum_u += u;
              sum_v += v;
              ++tied;
            }
        top_u = static_cast<int>(std::lround(static_cast<double>(sum_u) / tied));
        top_v = static_cast<int>(std::lround(static_cast<double>(sum_v) / tied));
      }
      stack.push_back({top, i, j, top_u, top_v});
      while (!stack.empty()) {
        const Node n = stack.back();
        stack.pop_back();
        if (n.level == 1) {
          const size_t p = static_cast<size_t>(n.j) * l1.nx + n.i;
          if (score > best_score[p]) {
            best_score[p] = score;
            best_cell[p] = n.v * l1.mw + n.u;
          }
          continue;
        }
        const Level& l = levels[n.level];
        const Level& c = levels[n.level - 1];
        for (int b = 0; b < 2; ++b)
          for (int a = 0; a < 2; ++a) {
            const int pu = n.u + 2 * a - 1, pv = n.v + 2 * b - 1;
            if (pu < 0 || pv < 0 || pu >= l.mw || pv >= l.mh) continue;
            const int ci = n.i + a * l.child_step, cj = n.j + b * l.child_step;
            const int wu = l.subsampled ? 2 * pu : pu, wv = l.subsampled ? 2 * pv : pv;
            const float* map = c.Map(ci, cj);
            // The window's centre first, so that it wins ties (plateaus of the pooling).
            int bu = -1, bv = -1;
            float bs = -1;
            for (const auto& [du, dv] : kCentreFirst) {
              const int x = wu + du, y = wv + dv;
              if (x < 0 || y < 0 || x >= c.mw || y >= c.mh) continue;
              if (map[y * c.mw + x] > bs) {
                bs = map[y * c.mw + x];
                bu = x;
                bv = y;
              }
            }
            if (bu >= 0) stack.push_back({n.level - 1, ci, cj, bu, bv});
          }
      }
    }

  // Refinement: the level-1 maps are pooled, so a match is only known to a plateau of cells (where
  // the quadrants agree exactly, as on a view warped onto the other, to one cell of 2 px); within
  // 3x3 cells of it, the position where the four atomic patches' own (unpooled) correlations add
  // up the most (the centre on ties).
  auto unpooled = [&](int i, int j, int u, int v) {
    float sum = 0;
    for (int b = 0; b < 2; ++b)
      for (int a = 0; a < 2; ++a) {
        const int x = u + 2 * a - 1, y = v + 2 * b - 1;
        if (x < 0 || y < 0 || x >= level0.mw || y >= level0.mh) continue;
        const float* f1 = d1.ptr<float>((j + b) * level0.nx + i + a);
        const float* f2 = d2.ptr<float>(y * level0.mw + x);
        for (int k = 0; k < kDims; ++k) sum += f1[k] * f2[k];
      }
    return sum;
  };
  std::vector<DenseMatch> matches;
  for (int j = 0; j < l1.ny; ++j)
    for (int i = 0; i < l1.nx; ++i) {
      const size_t p = static_cast<size_t>(j) * l1.nx + i;
      if (best_cell[p] < 0) continue;
      int bu = best_cell[p] % l1.mw, bv = best_cell[p] / l1.mw;
      {
        const int cu = bu, cv_ = bv;
        float best = -1;
        for (const auto& [du, dv] : kCentreFirst) {
          const int u = cu + du, v = cv_ + dv;
          if (u < 0 || v < 0 || u >= l1.mw || v >= l1.mh) continue;
          const float score = unpooled(i, j, u, v);
          if (score > best) {
            best = score;
            bu = u;
            bv = v;
          }
        }
      }
      const Eigen::Vector2d m1 = l1.origin1 + Eigen::Vector2d(4.0 * i, 4.0 * j);
      const Eigen::Vector2d m2(1.5 + kStep2 * bu, 1.5 + kStep2 * bv);
      DenseMatch m;
      m.pixel1 = ((m1.array() + 0.5) / scale1 - 0.5).cast<float>();
      m.pixel2 = ((m2.array() + 0.5) / scale2 - 0.5).cast<float>();
      m.score = best_score[p];
      matches.push_back(m);
    }
  *scale1_out = scale1;
  *scale2_out = scale2;
  return matches;
}

}  // namespace

std::vector<DenseMatch> DeepMatch(const cv::Mat& grey1, const cv::Mat& grey2,
                                  const DeepMatchingOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  for (const cv::Mat* grey : {&grey1, &grey2})
    if (grey->type() != CV_8UC1)
      throw std::invalid_argument("DeepMatch needs 8-bit grey images (got OpenCV type " +
                                  std::to_string(grey->type()) + ")");
  double scale1 = 1, scale2 = 1;
  std::vector<DenseMatch> forward = MatchOneWay(grey1, grey2, options, &scale1, &scale2);
  if (options.reciprocal_cells <= 0 || forward.empty()) return forward;
  // The reverse pass: a forward match is kept when the image-2 patch nearest its end (level-1
  // patches every 4 px at the matching size) comes back within reciprocal_cells of those 4 px.
  double back1 = 1, back2 = 1;
  const std::vector<DenseMatch> backward = MatchOneWay(grey2, grey1, options, &back2, &back1);
  const double cell2 = 4 / scale2, cell1 = 4 / scale1;  // input pixels
  std::unordered_map<int64_t, const DenseMatch*> by_cell;
  auto key = [&](const Eigen::Vector2f& p) {
    return (static_cast<int64_t>(std::floor(p.y() / cell2)) << 32) ^
           static_cast<int64_t>(static_cast<uint32_t>(std::floor(p.x() / cell2)));
  };
  for (const DenseMatch& m : backward) by_cell[key(m.pixel1)] = &m;
  std::vector<DenseMatch> kept;
  for (const DenseMatch& m : forward) {
    const DenseMatch* nearest = nullptr;
    double best = std::numeric_limits<double>::max();
    const int cx = static_cast<int>(std::floor(m.pixel2.x() / cell2)),
              cy = static_cast<int>(std::floor(m.pixel2.y() / cell2));
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const Eigen::Vector2f at((cx + dx + 0.5f) * cell2, (cy + dy + 0.5f) * cell2);
        const auto it = by_cell.find(key(at));
        if (it == by_cell.end()) continue;
        const double d = (it->second->pixel1 - m.pixel2).norm();
        if (d < best) {
          best = d;
          nearest = it->second;
        }
      }
    if (!nearest || best > cell2) continue;
    if ((nearest->pixel2 - m.pixel1).norm() <= options.reciprocal_cells * cell1) kept.push_back(m);
  }
  return kept;
}

std::vector<DenseMatch> DeepMatchWarped(
    const cv::Mat& grey1, const cv::Mat& grey2,
    const std::vector<Eigen::Matrix<double, 2, 3>>& image2_from_image1,
    const DeepMatchingOptions& options) {
  if (image2_from_image1.empty()) throw std::invalid_argument("DeepMatchWarped needs a warp");
  for (const Eigen::Matrix<double, 2, 3>& warp : image2_from_image1)
    if (!warp.allFinite() || !(std::abs(warp.leftCols<2>().determinant()) > 1e-6))
      throw std::invalid_argument("DeepMatchWarped: a warp is not finite or not invertible");
  // (DeepMatch checks the images: a warped image keeps image 2's type.)
  // Best match per image-1 position (the image-1 grid is the same for every warp).
  std::unordered_map<int64_t, DenseMatch> best;
  std::vector<int64_t> order;
  for (const Eigen::Matrix<double, 2, 3>& warp : image2_from_image1) {
    const bool identity = warp == Eigen::Matrix<double, 2, 3>::Identity();
    cv::Mat warped = grey2;
    if (!identity) {
      cv::Mat map(2, 3, CV_64F);
      for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c) map.at<double>(r, c) = warp(r, c);
      cv::warpAffine(grey2, warped, map, grey1.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                     cv::BORDER_CONSTANT, cv::Scalar(0));
    }
    for (DenseMatch m : DeepMatch(grey1, warped, options)) {
      const Eigen::Vector2d p2 = warp.leftCols<2>() * m.pixel2.cast<double>() + warp.col(2);
      if (!(p2.x() >= -0.5 && p2.y() >= -0.5 && p2.x() < grey2.cols - 0.5 &&
            p2.y() < grey2.rows - 0.5))
        continue;
      m.pixel2 = p2.cast<float>();
      const int64_t key =
          (static_cast<int64_t>(std::lround(4 * m.pixel1.y())) << 32) ^
          static_cast<int64_t>(static_cast<uint32_t>(std::lround(4 * m.pixel1.x())));
      const auto [it, inserted] = best.try_emplace(key, m);
      if (inserted)
        order.push_back(key);
      else if (m.score > it->second.score)
        it->second = m;
    }
  }
  std::vector<DenseMatch> matches;
  matches.reserve(order.size());
  for (const int64_t key : order) matches.push_back(best.at(key));
  return matches;
}

}  // namespace xvc
