#include "cropping/correspondence.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <unordered_map>

#include "geometry/epipolar.h"
#include "geometry/error.h"
#include "geometry/render.h"

namespace xvc {
namespace {

// Keypoints at one spot (within kSameSpotPx of the strongest, matched pixels) are one point seen
// in several of the affine simulations: they share a spot id. Without simulations every keypoint is
// its own spot.
constexpr double kSameSpotPx = 1.5;

std::vector<int> SpotsOf(const std::vector<cv::KeyPoint>& keypoints, bool cluster) {
  std::vector<int> spot(keypoints.size());
  if (!cluster) {
    for (size_t k = 0; k < spot.size(); ++k) spot[k] = static_cast<int>(k);
    return spot;
  }
  std::vector<int> order(keypoints.size());
  for (size_t k = 0; k < order.size(); ++k) order[k] = static_cast<int>(k);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return keypoints[a].response > keypoints[b].response; });
  auto key = [](int cx, int cy) {
    return (static_cast<int64_t>(cy) << 32) ^ static_cast<int64_t>(static_cast<uint32_t>(cx));
  };
  std::unordered_map<int64_t, std::vector<int>> centres;  // spot representatives by cell
  int spots = 0;
  for (int k : order) {
    const cv::Point2f p = keypoints[k].pt;
    const int cx = static_cast<int>(std::floor(p.x / kSameSpotPx));
    const int cy = static_cast<int>(std::floor(p.y / kSameSpotPx));
    int found = -1;
    for (int dy = -1; dy <= 1 && found < 0; ++dy) {
      for (int dx = -1; dx <= 1 && found < 0; ++dx) {
        const auto cell = centres.find(key(cx + dx, cy + dy));
        if (cell == centres.end()) continue;
        for (int r : cell->second) {
          const cv::Point2f q = keypoints[r].pt;
          if (std::hypot(p.x - q.x, p.y - q.y) <= kSameSpotPx) {
            found = spot[r];
            break;
          }
        }
      }
    }
    if (found >= 0) {
      spot[k] = found;
    } else {
      spot[k] = spots++;
      centres[key(cx, cy)].push_back(k);
    }
  }
  return spot;
}

// The keypoints (indices) of the strongest spots of each grid cell, cell by cell, strongest spot
// first; a spot's strength is its strongest keypoint's response, and a kept spot keeps all its
// keypoints (without simulations: the strongest keypoints of each cell).
std::vector<int> SpreadOverGrid(const std::vector<cv::KeyPoint>& keypoints,
                                const std::vector<int>& spot, int width, int height,
                                const ImageMatchingOptions& options) {
  const int num_spots = spot.empty() ? 0 : *std::max_element(spot.begin(), spot.end()) + 1;
  std::vector<std::vector<int>> members(num_spots);
  for (size_t k = 0; k < keypoints.size(); ++k) members[spot[k]].push_back(static_cast<int>(k));
  std::vector<int> strongest(num_spots);
  for (int s = 0; s < num_spots; ++s)
    strongest[s] = *std::max_element(members[s].begin(), members[s].end(), [&](int a, int b) {
      return keypoints[a].response < keypoints[b].response;
    });
  std::vector<std::vector<int>> cells(options.grid_cols * options.grid_rows);
  for (int s = 0; s < num_spots; ++s) {
    const cv::KeyPoint& k = keypoints[strongest[s]];
    const int cx =
        std::clamp(static_cast<int>(k.pt.x * options.grid_cols / width), 0, options.grid_cols - 1);
    const int cy =
        std::clamp(static_cast<int>(k.pt.y * options.grid_rows / height), 0, options.grid_rows - 1);
    cells[cy * options.grid_cols + cx].push_back(s);
  }
  std::vector<int> kept;
  for (auto& cell : cells) {
    std::sort(cell.begin(), cell.end(), [&](int a, int b) {
      return keypoints[strongest[a]].response > keypoints[strongest[b]].response;
    });
    if (static_cast<int>(cell.size()) > options.max_keypoints_per_cell)
      cell.resize(options.max_keypoints_per_cell);
    for (int s : cell) kept.insert(kept.end(), members[s].begin(), members[s].end());
  }
  return kept;
}

cv::Mat Grey(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat grey;
  cv::cvtColor(image, grey, image.channels() == 4 ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGR2GRAY);
  return grey;
}

// A similarity (pixel2 = s R pixel1 + t) fitted by least squares to a few correspondences
// (Umeyama's closed form in 2D); returns false when degenerate.
struct Similarity2d {
  Eigen::Matrix2d scaled_rotation = Eigen::Matrix2d::Identity();
  Eigen::Vector2d translation = Eigen::Vector2d::Zero();
  Eigen::Vector2d operator()(const Eigen::Vector2d& p) const {
    return scaled_rotation * p + translation;
  }
};
bool FitSimilarity(const std::vector<Eigen::Vector2d>& from, const std::vector<Eigen::Vector2d>& to,
                   Similarity2d* similarity) {
  const size_t n = from.size();
  if (n < 2) return false;
  Eigen::Vector2d mean_from = Eigen::Vector2d::Zero(), mean_to = Eigen::Vector2d::Zero();
  for (size_t k = 0; k < n; ++k) {
    mean_from += from[k];
    mean_to += to[k];
  }
  mean_from /= static_cast<double>(n);
  mean_to /= static_cast<double>(n);
  double a = 0, b = 0, norm = 0;
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector2d p = from[k] - mean_from, q = to[k] - mean_to;
    a += p.dot(q);
    b += p.x() * q.y() - p.y() * q.x();
    norm += p.squaredNorm();
  }
  if (!(norm > 1e-9)) return false;
  similarity->scaled_rotation << a / norm, -b / norm, b / norm, a / norm;
  similarity->translation = mean_to - similarity->scaled_rotation * mean_from;
  return similarity->scaled_rotation.allFinite();
}

// Which keypoints a match joins and how far apart their descriptors are (for its twins).
struct MatchIndex {
  int i = -1, j = -1;
  float distance = 0;
};

// The image-2 keypoints among `neighbours` (the nearest descriptors of a match's image-1 keypoint)
// that lie farther than `window_px` from its image-2 keypoint j with a descriptor distance below
// distance / twin_ratio: where they are, the same pattern repeats (at most `max_twins`).
int CountTwins(const std::vector<cv::DMatch>& neighbours, const MatchIndex& match,
               const std::vector<cv::KeyPoint>& keypoints2, double window_px, double twin_ratio,
               int max_twins) {
  const cv::Point2f at = keypoints2[match.j].pt;
  int twins = 0;
  for (const cv::DMatch& m : neighbours) {
    if (m.trainIdx == match.j) continue;
    // As close as the match or closer is a twin; farther, only within the ratio.
    if (m.distance > match.distance && m.distance * twin_ratio >= match.distance) continue;
    const cv::Point2f p = keypoints2[m.trainIdx].pt;
    if (std::hypot(p.x - at.x, p.y - at.y) <= window_px) continue;
    ++twins;
  }
  return std::min(twins, max_twins);
}

// The verified matches and the SfM tracks (matched-image pixels) that predict where the other
// points of image 1 go, for the densification and the quasi-dense propagation.
struct VerifiedNeighbours {
  std::vector<Eigen::Vector2d> in1, in2;

  // The k nearest to p1 in image 1 (squared distance, index), nearest first; false when there
  // are fewer than k or the k-th lies farther than radius_px.
  bool Nearest(const Eigen::Vector2d& p1, int k, double radius_px,
               std::vector<std::pair<double, int>>* nearest) const {
    if (static_cast<int>(in1.size()) < k) return false;
    nearest->clear();
    for (size_t a = 0; a < in1.size(); ++a)
      nearest->emplace_back((in1[a] - p1).squaredNorm(), static_cast<int>(a));
    std::partial_sort(nearest->begin(), nearest->begin() + k, nearest->end());
    return (*nearest)[k - 1].first <= radius_px * radius_px;
  }
};

// Guided densification (matched-image pixels, OpenCV convention): each unmatched keypoint of image
// 1 is predicted in image 2 by a similarity fitted to its nearest verified neighbours (verified
// matches and SfM tracks), and matched only among the unused keypoints of image 2 that lie both
// near that prediction and near its epipolar line; the best descriptor must pass a ratio test
// among those candidates and an absolute distance. Verified neighbours that disagree among
// themselves (a discontinuity, a repeated structure) predict nothing, and nothing is added there.
void Densify(const std::vector<cv::KeyPoint>& keypoints1, const cv::Mat& descriptors1,
             const std::vector<cv::KeyPoint>& keypoints2, const cv::Mat& descriptors2,
             const Eigen::Matrix3d& fundamental, const VerifiedNeighbours& neighbours,
             int max_side2, const ImageMatchingOptions& options, const std::vector<int>& spot1,
             const std::vector<int>& spot2, std::vector<char>* used_spot1,
             std::vector<char>* used_spot2, std::vector<Correspondence>* result,
             std::vector<MatchIndex>* indices, ImageMatchingStats* stats) {
  if (static_cast<int>(neighbours.in1.size()) < options.local_neighbours) return;
  const double search_px = std::max(4.0, options.guided_radius_share * max_side2);
  // Image-2 keypoints bucketed on a grid of search-radius cells.
  std::unordered_map<int64_t, std::vector<int>> cells2;
  auto cell_key = [&](double x, double y) {
    return (static_cast<int64_t>(std::floor(y / search_px)) << 32) ^
           static_cast<int64_t>(
               static_cast<uint32_t>(static_cast<int32_t>(std::floor(x / search_px))));
  };
  for (size_t j = 0; j < keypoints2.size(); ++j)
    cells2[cell_key(keypoints2[j].pt.x, keypoints2[j].pt.y)].push_back(static_cast<int>(j));

  const int k_neighbours = options.local_neighbours;
  std::vector<std::pair<double, int>> nearest;
  std::vector<Eigen::Vector2d> from, to;
  std::vector<std::pair<float, int>> candidates;  // descriptor distance, image-2 keypoint
  for (size_t i = 0; i < keypoints1.size(); ++i) {
    if ((*used_spot1)[spot1[i]]) continue;
    const Eigen::Vector2d p1(keypoints1[i].pt.x, keypoints1[i].pt.y);
    if (!neighbours.Nearest(p1, k_neighbours, options.local_radius_share * max_side2, &nearest))
      continue;
    from.clear();
    to.clear();
    for (int k = 0; k < k_neighbours; ++k) {
      from.push_back(neighbours.in1[nearest[k].second]);
      to.push_back(neighbours.in2[nearest[k].second]);
    }
    Similarity2d local;
    if (!FitSimilarity(from, to, &local)) continue;
    double worst = 0;
    for (int k = 0; k < k_neighbours; ++k) worst = std::max(worst, (local(from[k]) - to[k]).norm());
    if (worst > 2 * search_px) continue;  // the neighbours disagree: no reliable prediction
    const Eigen::Vector2d predicted = local(p1);
    const Eigen::Vector3d line = fundamental * Eigen::Vector3d(p1.x(), p1.y(), 1.0);
    const double norm = std::hypot(line.x(), line.y());
    if (!(norm > 0)) continue;
    candidates.clear();
    const cv::Mat d1 = descriptors1.row(static_cast<int>(i));
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        const auto bucket =
            cells2.find(cell_key(predicted.x() + dx * search_px, predicted.y() + dy * search_px));
        if (bucket == cells2.end()) continue;
        for (int j : bucket->second) {
          if ((*used_spot2)[spot2[j]]) continue;
          const Eigen::Vector2d p2(keypoints2[j].pt.x, keypoints2[j].pt.y);
          if ((p2 - predicted).norm() > search_px) continue;
          if (std::abs(line.dot(Eigen::Vector3d(p2.x(), p2.y(), 1.0))) / norm >
              options.guided_epipolar_px)
            continue;
          candidates.emplace_back(
              static_cast<float>(cv::norm(d1, descriptors2.row(j), cv::NORM_L2)), j);
        }
      }
    }
    // The best candidate, and for the ratio the best at another spot (not the same point seen in
    // another affine simulation).
    size_t best_k = candidates.size();
    for (size_t k = 0; k < candidates.size(); ++k)
      if (best_k == candidates.size() || candidates[k].first < candidates[best_k].first) best_k = k;
    if (best_k == candidates.size()) continue;
    const float best = candidates[best_k].first;
    const int best_j = candidates[best_k].second;
    float second = std::numeric_limits<float>::max();
    for (size_t k = 0; k < candidates.size(); ++k)
      if (k != best_k && spot2[candidates[k].second] != spot2[best_j])
        second = std::min(second, candidates[k].first);
    if (best > options.guided_max_descriptor_distance) continue;
    if (second != std::numeric_limits<float>::max() && best >= options.guided_ratio * second)
      continue;
    (*used_spot2)[spot2[best_j]] = 1;
    (*used_spot1)[spot1[i]] = 1;
    result->push_back({Eigen::Vector2f(keypoints1[i].pt.x, keypoints1[i].pt.y),
                       Eigen::Vector2f(keypoints2[best_j].pt.x, keypoints2[best_j].pt.y),
                       MatchKind::kDensified});
    indices->push_back({static_cast<int>(i), best_j, best});
    ++stats->densified;
  }
}

// Quasi-dense propagation (matched-image pixels): on a grid of image-1 points (every
// `quasi_dense_stride_px`, textured, with no match in their cell yet), the local affine map fitted
// to the nearest verified neighbours (verified matches and SfM tracks, which must agree among
// themselves) predicts the point in image 2; the match is searched along its epipolar line around
// that prediction by normalised cross-correlation of a patch warped by the local map, and kept
// when the best correlation is high and unique along the line.
void PropagateByCorrelation(const cv::Mat& grey1, const cv::Mat& grey2,
                            const Eigen::Matrix3d& fundamental,
                            const VerifiedNeighbours& neighbours,
                            const ImageMatchingOptions& options,
                            std::vector<Correspondence>* result, ImageMatchingStats* stats) {
  const int k_neighbours = options.local_neighbours;
  if (static_cast<int>(neighbours.in1.size()) < k_neighbours) return;
  const int stride = options.quasi_dense_stride_px;
  const int half = options.quasi_dense_half_window_px;
  const int max_side2 = std::max(grey2.cols, grey2.rows);
  const double search_px = std::max(4.0, options.guided_radius_share * max_side2);
  const double radius = options.local_radius_share * max_side2;
  // Cells that already hold a match in image 1.
  std::vector<char> occupied(
      static_cast<size_t>((grey1.cols / stride + 1) * (grey1.rows / stride + 1)), 0);
  const int cells_x = grey1.cols / stride + 1;
  for (const Correspondence& c : *result) {
    const int cx = static_cast<int>(c.pixel1.x()) / stride,
              cy = static_cast<int>(c.pixel1.y()) / stride;
    if (cx >= 0 && cy >= 0 && cx < cells_x && cy <= grey1.rows / stride)
      occupied[cy * cells_x + cx] = 1;
  }
  auto sample2 = [&](double x, double y, float* value) {
    if (!(x >= 0 && y >= 0 && x < grey2.cols - 1 && y < grey2.rows - 1)) return false;
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const double fx = x - x0, fy = y - y0;
    const uchar* r0 = grey2.ptr<uchar>(y0);
    const uchar* r1 = grey2.ptr<uchar>(y0 + 1);
    *value = static_cast<float>((1 - fy) * ((1 - fx) * r0[x0] + fx * r0[x0 + 1]) +
                                fy * ((1 - fx) * r1[x0] + fx * r1[x0 + 1]));
    return true;
  };
  const int n = (2 * half + 1) * (2 * half + 1);
  std::vector<float> patch1(n), patch2(n);
  std::vector<std::pair<double, int>> nearest;
  std::vector<double> scores;
  for (int y = half + stride / 2; y < grey1.rows - half; y += stride) {
    for (int x = half + stride / 2; x < grey1.cols - half; x += stride) {
      if (occupied[(y / stride) * cells_x + x / stride]) continue;
      // Textured enough for a correlation to mean something.
      double sum = 0, sum2 = 0;
      for (int v = -half, k = 0; v <= half; ++v)
        for (int u = -half; u <= half; ++u, ++k) {
          patch1[k] = grey1.at<uchar>(y + v, x + u);
          sum += patch1[k];
          sum2 += patch1[k] * patch1[k];
        }
      const double mean1 = sum / n, var1 = sum2 / n - mean1 * mean1;
      if (var1 < options.quasi_dense_min_std * options.quasi_dense_min_std) continue;
      const Eigen::Vector2d p1(x, y);
      if (!neighbours.Nearest(p1, k_neighbours, radius, &nearest)) continue;
      // Least squares: in2 = linear * (in1 - p1) + predicted, by the normal equations.
      Eigen::Matrix3d normal = Eigen::Matrix3d::Zero();
      Eigen::Matrix<double, 3, 2> right = Eigen::Matrix<double, 3, 2>::Zero();
      for (int k = 0; k < k_neighbours; ++k) {
        const Eigen::Vector2d d = neighbours.in1[nearest[k].second] - p1;
        const Eigen::Vector3d row(d.x(), d.y(), 1.0);
        normal += row * row.transpose();
        right += row * neighbours.in2[nearest[k].second].transpose();
      }
      if (!(std::abs(normal.determinant()) > 1e-9)) continue;
      const Eigen::Matrix<double, 3, 2> map = normal.inverse() * right;
      if (!map.allFinite()) continue;
      const Eigen::Matrix2d linear = map.topRows(2).transpose();
      const Eigen::Vector2d predicted = map.row(2).transpose();
      double worst = 0;
      for (int k = 0; k < k_neighbours; ++k) {
        const Eigen::Vector2d d = neighbours.in1[nearest[k].second] - p1;
        worst =
            std::max(worst, (linear * d + predicted - neighbours.in2[nearest[k].second]).norm());
      }
      if (worst > search_px) continue;  // the neighbours disagree
      const double det = linear.determinant();
      if (!(det > 0.1 && det < 10)) continue;
      const Eigen::Vector3d line = fundamental * Eigen::Vector3d(x, y, 1.0);
      const double norm = std::hypot(line.x(), line.y());
      if (!(norm > 0)) continue;
      // The prediction's foot on the epipolar line, and the line's direction.
      const double offset = line.dot(Eigen::Vector3d(predicted.x(), predicted.y(), 1.0)) / norm;
      const Eigen::Vector2d foot = predicted - offset * Eigen::Vector2d(line.x(), line.y()) / norm;
      if (std::abs(offset) > search_px) continue;
      const Eigen::Vector2d along(-line.y() / norm, line.x() / norm);
      const int steps = static_cast<int>(std::ceil(search_px));
      scores.assign(2 * steps + 1, -2.0);
      int best = -1;
      for (int t = -steps; t <= steps; ++t) {
        const Eigen::Vector2d q = foot + t * along;
        double s2 = 0, s22 = 0, s12 = 0;
        bool inside = true;
        for (int v = -half, k = 0; v <= half && inside; ++v)
          for (int u = -half; u <= half; ++u, ++k) {
            const Eigen::Vector2d at = q + linear * Eigen::Vector2d(u, v);
            if (!sample2(at.x(), at.y(), &patch2[k])) {
              inside = false;
              break;
            }
            s2 += patch2[k];
            s22 += patch2[k] * patch2[k];
            s12 += patch1[k] * patch2[k];
          }
        if (!inside) continue;
        const double mean2 = s2 / n, var2 = s22 / n - mean2 * mean2;
        if (var2 <= 1e-6) continue;
        const double zncc = (s12 / n - mean1 * mean2) / std::sqrt(var1 * var2);
        scores[t + steps] = zncc;
        if (best < 0 || zncc > scores[best]) best = t + steps;
      }
      if (best < 0 || scores[best] < options.quasi_dense_min_zncc) continue;
      // Unique along the line: nothing else as good a few pixels away.
      double second = -2;
      for (int k = 0; k < static_cast<int>(scores.size()); ++k)
        if (std::abs(k - best) >= 3) second = std::max(second, scores[k]);
      if (second > scores[best] - options.quasi_dense_min_margin) continue;
      const Eigen::Vector2d q = foot + (best - steps) * along;
      result->push_back({Eigen::Vector2f(static_cast<float>(x), static_cast<float>(y)),
                         Eigen::Vector2f(static_cast<float>(q.x()), static_cast<float>(q.y())),
                         MatchKind::kDensified});
      ++stats->propagated;
    }
  }
}

}  // namespace

cv::Mat RenderDepthMap(const EmbreeScene& scene, const PinholeCamera& camera,
                       const Rigid3d& cam_from_world) {
  RenderOptions options;
  options.num_threads = 1;  // callers parallelise over pairs
  const SurfaceShader flat = [](uint32_t, float, float, const Eigen::Vector3f&) {
    return Eigen::Vector3f(0, 0, 0);
  };
  return RenderFrame(scene, flat, camera, cam_from_world, options).depth_m;
}

std::string DepthCorrespondenceOptions::Check() const {
  std::ostringstream problem;
  if (stride_px < 1) problem << "stride_px must be >= 1; ";
  if (!(relative_tolerance > 0 && relative_tolerance < 1))
    problem << "relative_tolerance must be in (0, 1); ";
  return JoinedProblems(problem);
}

bool TrueMatch(const cv::Mat& depth1_m, const PinholeCamera& camera1,
               const Eigen::Matrix3d& rotation21, const Eigen::Vector3d& translation21,
               const cv::Mat& depth2_m, const PinholeCamera& camera2, int x, int y,
               double relative_tolerance, Eigen::Vector2f* pixel2) {
  const float d1 = depth1_m.at<float>(y, x);
  if (!(d1 > 0)) return false;
  const Eigen::Vector3d p1 = camera1.RayInCam(Eigen::Vector2d(x + 0.5, y + 0.5)) * d1;
  const Eigen::Vector3d p2 = rotation21 * p1 + translation21;
  const auto pixel = camera2.Project(p2);
  if (!pixel || !camera2.Contains(*pixel)) return false;
  const float d2 = depth2_m.at<float>(static_cast<int>(pixel->y()), static_cast<int>(pixel->x()));
  if (!(d2 > 0) || std::abs(d2 - p2.z()) > relative_tolerance * p2.z()) return false;
  *pixel2 = pixel->cast<float>();
  return true;
}

std::vector<Correspondence> DepthCorrespondences(
    const cv::Mat& depth1_m, const PinholeCamera& camera1, const Rigid3d& cam1_from_world,
    const cv::Mat& depth2_m, const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
    const DepthCorrespondenceOptions& options) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  std::vector<Correspondence> result;
  const int offset = options.stride_px / 2;
  for (int y = offset; y < depth1_m.rows; y += options.stride_px) {
    for (int x = offset; x < depth1_m.cols; x += options.stride_px) {
      Eigen::Vector2f pixel2;
      if (TrueMatch(depth1_m, camera1, rotation, cam2_from_cam1.translation, depth2_m, camera2, x,
                    y, options.relative_tolerance, &pixel2)) {
        result.push_back({Eigen::Vector2f(x + 0.5f, y + 0.5f), pixel2, MatchKind::kDepth});
      }
    }
  }
  return result;
}

double TrueCropShare(const cv::Mat& depth1_m, const PinholeCamera& camera1,
                     const Rigid3d& cam1_from_world, const cv::Mat& depth2_m,
                     const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
                     const CropRect& rect1, const CropRect& rect2, int stride,
                     double relative_tolerance) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  int64_t total = 0, inside = 0;
  const int top = std::max(0, rect1.top), bottom = std::min(depth1_m.rows, rect1.bottom);
  const int left = std::max(0, rect1.left), right = std::min(depth1_m.cols, rect1.right);
  for (int y = top; y < bottom; y += stride) {
    for (int x = left; x < right; x += stride) {
      ++total;
      Eigen::Vector2f pixel2;
      if (TrueMatch(depth1_m, camera1, rotation, cam2_from_cam1.translation, depth2_m, camera2, x,
                    y, relative_tolerance, &pixel2) &&
          rect2.Contains(pixel2))
        ++inside;
    }
  }
  return total > 0 ? static_cast<double>(inside) / total : 0.0;
}

std::string ImageMatchingOptions::Check() const {
  std::ostringstream problem;
  if (grid_cols < 1 || grid_rows < 1) problem << "grid_cols and grid_rows must be >= 1; ";
  if (max_keypoints_per_cell < 1) problem << "max_keypoints_per_cell must be >= 1; ";
  if (!(ratio > 0 && ratio <= 1)) problem << "ratio must be in (0, 1]; ";
  if (!(guided_ratio > 0 && guided_ratio <= 1)) problem << "guided_ratio must be in (0, 1]; ";
  if (!(ransac_threshold_px > 0)) problem << "ransac_threshold_px must be > 0; ";
  if (!(guided_epipolar_px > 0)) problem << "guided_epipolar_px must be > 0; ";
  if (max_image_side_px < 64) problem << "max_image_side_px must be >= 64; ";
  if (local_neighbours < 3) problem << "local_neighbours must be >= 3; ";
  if (!(local_radius_share > 0)) problem << "local_radius_share must be > 0; ";
  if (!(guided_radius_share > 0 && guided_radius_share < 1))
    problem << "guided_radius_share must be in (0, 1); ";
  if (!(guided_max_descriptor_distance > 0))
    problem << "guided_max_descriptor_distance must be > 0; ";
  if (!(twin_ratio >= 0 && twin_ratio <= 1)) problem << "twin_ratio must be in [0, 1] (0 = off); ";
  if (twin_neighbours < 0) problem << "twin_neighbours must be >= 0; ";
  if (quasi_dense_stride_px < 0) problem << "quasi_dense_stride_px must be >= 0 (0 = off); ";
  if (quasi_dense_half_window_px < 1) problem << "quasi_dense_half_window_px must be >= 1; ";
  if (!(quasi_dense_min_std >= 0)) problem << "quasi_dense_min_std must be >= 0; ";
  if (!(quasi_dense_min_zncc > 0 && quasi_dense_min_zncc <= 1))
    problem << "quasi_dense_min_zncc must be in (0, 1]; ";
  if (!(quasi_dense_min_margin >= 0)) problem << "quasi_dense_min_margin must be >= 0; ";
  if (deep_matching) {
    if (const std::string p = deep.Check(); !p.empty()) problem << "deep: " << p << "; ";
  }
  if (!(deep_epipolar_share > 0)) problem << "deep_epipolar_share must be > 0; ";
  if (!(deep_align_min_rotation_deg >= 0 && deep_align_min_rotation_deg <= 180))
    problem << "deep_align_min_rotation_deg must be in [0, 180]; ";
  if (!(deep_align_min_scale_change >= 1)) problem << "deep_align_min_scale_change must be >= 1; ";
  if (!deep_matching && (deep_align || deep_model_epipolar))
    problem << "deep_align and deep_model_epipolar refine DeepMatching: they need deep_matching; ";
  if (affine_max_tilt < 0 || affine_max_tilt > 5)
    problem << "affine_max_tilt must be in [0, 5] (0 = no affine simulations); ";
  return JoinedProblems(problem);
}

std::vector<Correspondence> MatchImages(const cv::Mat& image1, const cv::Mat& image2,
                                        const ImageMatchingOptions& options,
                                        ImageMatchingStats* stats,
                                        const std::vector<Correspondence>* anchors,
                                        const Eigen::Matrix3d* model_fundamental) {
  ImageMatchingStats local;
  if (!stats) stats = &local;
  *stats = {};
  cv::setNumThreads(1);  // callers parallelise over pairs
  cv::setRNGSeed(7);
  const cv::Ptr<cv::SIFT> sift = cv::SIFT::create(0, 3, 0.02, 10, 1.6);
  // Affine simulations (ASIFT): SIFT on the image tilted by sqrt(2)^k, k = 1..affine_max_tilt, at
  // several rolls each, keypoints mapped back; a point found in several views keeps each
  // descriptor (that is what matches a view seen obliquely) and they share a spot.
  const bool simulate = options.affine_max_tilt > 0;
  const cv::Ptr<cv::AffineFeature> affine =
      simulate ? cv::AffineFeature::create(sift, options.affine_max_tilt, 0) : nullptr;

  struct View {
    cv::Mat grey;
    double scale = 1;  // original pixels per matched pixel
    std::vector<cv::KeyPoint> keypoints;
    cv::Mat descriptors;
    std::vector<int> spot;  // per keypoint (see SpotsOf)
    int num_spots = 0;
  };
  auto prepare = [&](const cv::Mat& image) {
    View view;
    view.grey = Grey(image);
    const int side = std::max(view.grey.cols, view.grey.rows);
    if (side > options.max_image_side_px) {
      view.scale = static_cast<double>(side) / options.max_image_side_px;
      cv::resize(view.grey, view.grey, cv::Size(), 1 / view.scale, 1 / view.scale, cv::INTER_AREA);
    }
    std::vector<cv::KeyPoint> all;
    cv::Mat all_descriptors;
    if (simulate)
      affine->detectAndCompute(view.grey, cv::noArray(), all, all_descriptors);
    else
      sift->detect(view.grey, all);
    const std::vector<int> all_spots = SpotsOf(all, simulate);
    const std::vector<int> kept =
        SpreadOverGrid(all, all_spots, view.grey.cols, view.grey.rows, options);
    std::unordered_map<int, int> renumbered;
    for (int k : kept) {
      view.keypoints.push_back(all[k]);
      const auto [at, added] =
          renumbered.emplace(all_spots[k], static_cast<int>(renumbered.size()));
      view.spot.push_back(at->second);
    }
    view.num_spots = static_cast<int>(renumbered.size());
    if (simulate) {
      view.descriptors.create(static_cast<int>(kept.size()), all_descriptors.cols,
                              all_descriptors.type());
      for (size_t r = 0; r < kept.size(); ++r)
        all_descriptors.row(kept[r]).copyTo(view.descriptors.row(static_cast<int>(r)));
    } else if (!view.keypoints.empty()) {
      sift->compute(view.grey, view.keypoints, view.descriptors);
      if (view.keypoints.size() != view.spot.size()) {  // SIFT dropped some: one spot each
        view.spot = SpotsOf(view.keypoints, false);
        view.num_spots = static_cast<int>(view.spot.size());
      }
    }
    return view;
  };
  View v1 = prepare(image1), v2 = prepare(image2);
  stats->keypoints1 = static_cast<int>(v1.keypoints.size());
  stats->keypoints2 = static_cast<int>(v2.keypoints.size());
  if (v1.keypoints.size() < 8 || v2.keypoints.size() < 8) return {};

  cv::BFMatcher matcher(cv::NORM_L2);
  std::vector<std::vector<cv::DMatch>> forward, backward;
  // The nearest two for Lowe's ratio, as many as the twin count needs besides the match itself.
  const bool weigh_twins = options.twin_ratio > 0 && options.twin_neighbours > 0;
  matcher.knnMatch(v1.descriptors, v2.descriptors, forward,
                   std::max(2, weigh_twins ? options.twin_neighbours + 1 : 2));
  matcher.knnMatch(v2.descriptors, v1.descriptors, backward, 1);
  std::vector<MatchIndex> mutual;
  for (const auto& m : forward) {
    if (m.size() < 2) continue;
    const int i = m[0].queryIdx, j = m[0].trainIdx;
    // Lowe's ratio against the nearest descriptor at another spot of image 2 (without simulations,
    // the second nearest); a point whose nearest all lie at one spot passes.
    const cv::DMatch* second = nullptr;
    for (size_t k = 1; k < m.size() && !second; ++k)
      if (v2.spot[m[k].trainIdx] != v2.spot[j]) second = &m[k];
    if (second && m[0].distance >= options.ratio * second->distance) continue;
    if (backward[j].empty() || v1.spot[backward[j][0].trainIdx] != v1.spot[i]) continue;  // mutual
    mutual.push_back({i, j, m[0].distance});
  }
  // One match per spot pair: with simulations a point may match in several views (the closest
  // descriptors first); without, mutual matches are already one per keypoint.
  if (simulate)
    std::stable_sort(mutual.begin(), mutual.end(), [](const MatchIndex& a, const MatchIndex& b) {
      return a.distance < b.distance;
    });
  std::vector<char> used_spot1(v1.num_spots, 0), used_spot2(v2.num_spots, 0);
  std::vector<cv::Point2f> pts1, pts2;
  std::vector<int> idx1, idx2;
  {
    std::vector<char> taken1(v1.num_spots, 0), taken2(v2.num_spots, 0);
    for (const MatchIndex& m : mutual) {
      if (taken1[v1.spot[m.i]] || taken2[v2.spot[m.j]]) continue;
      taken1[v1.spot[m.i]] = taken2[v2.spot[m.j]] = 1;
      pts1.push_back(v1.keypoints[m.i].pt);
      pts2.push_back(v2.keypoints[m.j].pt);
      idx1.push_back(m.i);
      idx2.push_back(m.j);
    }
  }
  stats->ratio_matches = static_cast<int>(pts1.size());
  if (pts1.size() < 8) return {};
  std::vector<uchar> inlier_mask;
  const cv::Mat f = cv::findFundamentalMat(pts1, pts2, cv::FM_RANSAC, options.ransac_threshold_px,
                                           0.999, 2000, inlier_mask);
  if (f.rows != 3 || f.cols != 3) return {};
  const Eigen::Matrix3d fundamental = [&] {
    Eigen::Matrix3d m;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) m(r, c) = f.at<double>(r, c);
    return m;
  }();

  std::vector<Correspondence> result;
  std::vector<MatchIndex> indices;
  for (size_t k = 0; k < pts1.size(); ++k) {
    if (!inlier_mask[k]) continue;
    used_spot1[v1.spot[idx1[k]]] = 1;
    used_spot2[v2.spot[idx2[k]]] = 1;
    result.push_back({Eigen::Vector2f(pts1[k].x, pts1[k].y), Eigen::Vector2f(pts2[k].x, pts2[k].y),
                      MatchKind::kVerified});
    indices.push_back({idx1[k], idx2[k], forward[idx1[k]][0].distance});
  }
  stats->verified = static_cast<int>(result.size());
  VerifiedNeighbours neighbours;
  for (const Correspondence& c : result) {
    neighbours.in1.push_back(c.pixel1.cast<double>());
    neighbours.in2.push_back(c.pixel2.cast<double>());
  }
  if (anchors) {
    for (const Correspondence& c : *anchors) {
      neighbours.in1.push_back(c.pixel1.cast<double>() / v1.scale - Eigen::Vector2d(0.5, 0.5));
      neighbours.in2.push_back(c.pixel2.cast<double>() / v2.scale - Eigen::Vector2d(0.5, 0.5));
    }
  }
  const int max_side2 = std::max(v2.grey.cols, v2.grey.rows);
  if (options.densify)
    Densify(v1.keypoints, v1.descriptors, v2.keypoints, v2.descriptors, fundamental, neighbours,
            max_side2, options, v1.spot, v2.spot, &used_spot1, &used_spot2, &result, &indices,
            stats);
  if (weigh_twins) {
    // Twins outside the window the densification searched (those inside it it has ranked).
    const double window_px = std::max(4.0, options.guided_radius_share * max_side2);
    for (size_t k = 0; k < result.size(); ++k) {
      const int twins = CountTwins(forward[indices[k].i], indices[k], v2.keypoints, window_px,
                                   options.twin_ratio, options.twin_neighbours);
      result[k].weight = 1.0f / static_cast<float>(1 + twins);
      stats->with_twins += twins > 0;
    }
  }
  // DeepMatching's matches near their epipolar line (after the densification, whose keypoints they
  // do not use; the propagation skips the cells they fill).
  if (options.deep_matching) {
    const double tolerance = options.deep_epipolar_share * max_side2;
    std::vector<Eigen::Matrix<double, 2, 3>> warps = {Eigen::Matrix<double, 2, 3>::Identity()};
    if (options.deep_align && neighbours.in1.size() >= 8) {
      // The verified matches and the anchors (matching pixels).
      std::vector<cv::Point2f> from1, to2;
      for (size_t k = 0; k < neighbours.in1.size(); ++k) {
        from1.emplace_back(neighbours.in1[k].x(), neighbours.in1[k].y());
        to2.emplace_back(neighbours.in2[k].x(), neighbours.in2[k].y());
      }
      const cv::Mat similarity = cv::estimateAffinePartial2D(from1, to2, cv::noArray(), cv::RANSAC,
                                                             0.03 * max_side2, 2000, 0.99);
      if (similarity.rows == 2 && similarity.cols == 3) {
        Eigen::Matrix<double, 2, 3> warp;
        for (int r = 0; r < 2; ++r)
          for (int c = 0; c < 3; ++c) warp(r, c) = similarity.at<double>(r, c);
        // A similarity's first column is scale (cos, sin) of its angle.
        const double scale = std::hypot(warp(0, 0), warp(1, 0));
        const double angle_deg = std::atan2(warp(1, 0), warp(0, 0)) * 180.0 / M_PI;
        const bool far = std::abs(angle_deg) >= options.deep_align_min_rotation_deg ||
                         std::max(scale, 1 / scale) >= options.deep_align_min_scale_change;
        if (warp.allFinite() && scale > 1e-3 && far) warps.push_back(warp);
      }
    }
    const std::vector<DenseMatch> deep =
        warps.size() == 1 ? DeepMatch(v1.grey, v2.grey, options.deep)
                          : DeepMatchWarped(v1.grey, v2.grey, warps, options.deep);
    // The model's matrix in matching pixels: x_original = S x_matching, S = scale (x + 0.5).
    Eigen::Matrix3d epipolar = fundamental;
    if (model_fundamental && options.deep_model_epipolar) {
      auto to_original = [](double scale) {
        Eigen::Matrix3d m;
        m << scale, 0, 0.5 * scale, 0, scale, 0.5 * scale, 0, 0, 1;
        return m;
      };
      epipolar = to_original(v2.scale).transpose() * *model_fundamental * to_original(v1.scale);
    }
    for (const DenseMatch& m : deep) {
      if (!(EpipolarDistancePx(epipolar, m.pixel1.cast<double>(), m.pixel2.cast<double>()) <=
            tolerance))
        continue;
      result.push_back({m.pixel1, m.pixel2, MatchKind::kDensified});
      ++stats->deep;
    }
  }
  if (options.quasi_dense_stride_px > 0)
    PropagateByCorrelation(v1.grey, v2.grey, fundamental, neighbours, options, &result, stats);
  // Back to original pixels (OpenCV keypoint coordinates put pixel centres at integers: +0.5).
  for (Correspondence& c : result) {
    c.pixel1 = (c.pixel1.array() + 0.5f) * static_cast<float>(v1.scale);
    c.pixel2 = (c.pixel2.array() + 0.5f) * static_cast<float>(v2.scale);
  }
  return result;
}

}  // namespace xvc
