#include "cropping/crops.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <sstream>

#include "geometry/error.h"

namespace xvc {
namespace {

double Median(std::vector<double> values) {
  if (values.empty()) return 0;
  const size_t mid = values.size() / 2;
  std::nth_element(values.begin(), values.begin() + mid, values.end());
  return values[mid];
}

// The value where the cumulative weight in sorted order first exceeds half the total: Median's
// element when every weight is 1.
double WeightedMedian(const std::vector<double>& values, const std::vector<double>& weights) {
  if (values.empty()) return 0;
  std::vector<size_t> order(values.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return values[a] < values[b]; });
  const double half = 0.5 * std::accumulate(weights.begin(), weights.end(), 0.0);
  double cumulative = 0;
  for (size_t k : order) {
    cumulative += weights[k];
    if (cumulative > half) return values[k];
  }
  return values[order.back()];
}

// Wraps an angle to (-180, 180] degrees.
double WrapDeg(double angle_deg) {
  double a = std::fmod(angle_deg, 360.0);
  if (a <= -180) a += 360;
  if (a > 180) a -= 360;
  return a;
}

// Residual of one correspondence for the crop model pixel2 = centre2 + exp(log_scale) R(angle) d1,
// where d1 is the offset of pixel1 from the centre of crop 1 (pixels) and R turns +x towards +y
// (y down) for a positive angle (radians).
struct CropModelResidual {
  CropModelResidual(const Eigen::Vector2d& offset1, const Eigen::Vector2d& pixel2)
      : offset_(offset1), pixel2_(pixel2) {}
  template <typename T>
  bool operator()(const T* centre2, const T* log_scale, const T* angle, T* residual) const {
    const T scale = exp(log_scale[0]);
    const T c = cos(angle[0]), s = sin(angle[0]);
    residual[0] = centre2[0] + scale * (c * T(offset_.x()) - s * T(offset_.y())) - T(pixel2_.x());
    residual[1] = centre2[1] + scale * (s * T(offset_.x()) + c * T(offset_.y())) - T(pixel2_.y());
    return true;
  }
  Eigen::Vector2d offset_, pixel2_;
};

bool IsVerifiedEvidence(const Correspondence& c) { return c.kind != MatchKind::kDensified; }

}  // namespace

std::string CropOptions::Check() const {
  std::ostringstream problem;
  if (crop_size_px < 0) problem << "crop_size_px must be >= 0 (0 = crop_share of the short side); ";
  if (crop_shares.empty() && crop_size_px == 0)
    problem << "crop_shares must list at least one share (or set crop_size_px); ";
  for (double share : crop_shares)
    if (!(share > 0 && share <= 1)) problem << "crop_shares must be in (0, 1]; ";
  if (!(grid_stride_share > 0 && grid_stride_share <= 1))
    problem << "grid_stride_share must be in (0, 1]; ";
  if (smallest_crop_px < 0) problem << "smallest_crop_px must be >= 0 (0 = the shares only); ";
  if (packing != "fewest-conflicts" && packing != "consistency")
    problem << "packing must be fewest-conflicts or consistency (got '" << packing << "'); ";
  if (size_preference != "larger" && size_preference != "smallest-unscaled")
    problem << "size_preference must be smallest-unscaled or larger (got '" << size_preference
            << "'); ";
  if (!(loss_scale_share > 0)) problem << "loss_scale_share must be > 0; ";
  if (!(inlier_threshold_share > 0 && inlier_threshold_share < 1))
    problem << "inlier_threshold_share must be in (0, 1); ";
  if (min_support < 3) problem << "min_support must be >= 3; ";
  if (!(min_inlier_share >= 0 && min_inlier_share <= 1))
    problem << "min_inlier_share must be in [0, 1]; ";
  if (!(max_scale_change >= 1)) problem << "max_scale_change must be >= 1; ";
  if (!(max_shift_share >= 0 && max_shift_share < 0.5))
    problem << "max_shift_share must be in [0, 0.5); ";
  if (min_verified_correspondences < 0) problem << "min_verified_correspondences must be >= 0; ";
  if (min_pair_correspondences < 3) problem << "min_pair_correspondences must be >= 3; ";
  if (max_crops_per_pair < 0) problem << "max_crops_per_pair must be >= 0; ";
  if (max_fit_correspondences < 10) problem << "max_fit_correspondences must be >= 10; ";
  if (!(max_second_placement_share >= 0 && max_second_placement_share <= 1))
    problem << "max_second_placement_share must be in [0, 1] (0 = no ambiguity test); ";
  return JoinedProblems(problem);
}

double EstimateInPlaneRotationDeg(const std::vector<Correspondence>& correspondences) {
  if (correspondences.size() < 3) return 0;
  std::vector<cv::Point2f> from, to;
  from.reserve(correspondences.size());
  to.reserve(correspondences.size());
  for (const Correspondence& c : correspondences) {
    from.emplace_back(c.pixel1.x(), c.pixel1.y());
    to.emplace_back(c.pixel2.x(), c.pixel2.y());
  }
  cv::setRNGSeed(1);
  const cv::Mat similarity = cv::estimateAffinePartial2D(from, to, cv::noArray(), cv::RANSAC, 8.0);
  if (similarity.empty()) return 0;
  return std::atan2(similarity.at<double>(1, 0), similarity.at<double>(0, 0)) * 180.0 / M_PI;
}

int NearestQuarterTurnDeg(double angle_deg) {
  if (!std::isfinite(angle_deg)) return 0;
  const long quarter = std::lround(WrapDeg(angle_deg) / 90.0);
  return static_cast<int>(((quarter % 4) + 4) % 4) * 90;
}

std::vector<int> CropSidesPx(const CropOptions& options, int width1, int height1) {
  const int short_side = std::min(width1, height1);
  std::vector<int> sides;
  auto add = [&](double side) {
    sides.push_back(std::clamp(static_cast<int>(std::lround(side)), 1, std::max(1, short_side)));
  };
  if (options.crop_size_px > 0) {
    add(options.crop_size_px);
  } else {
    double smallest = short_side;
    for (double share : options.crop_shares) {
      add(share * short_side);
      smallest = std::min(smallest, share * short_side);
    }
    // Down to smallest_crop_px in steps of at most 1/0.7 (log-spaced, the last one exactly it).
    const double floor_px = options.smallest_crop_px;
    if (floor_px > 0 && smallest > 1.2 * floor_px) {
      const int steps =
          static_cast<int>(std::ceil(std::log(smallest / floor_px) / std::log(1 / 0.7) - 1e-9));
      const double ratio = std::pow(floor_px / smallest, 1.0 / steps);
      for (int k = 1; k <= steps; ++k) add(smallest * std::pow(ratio, k));
    }
  }
  std::sort(sides.begin(), sides.end(), std::greater<int>());
  sides.erase(std::unique(sides.begin(), sides.end()), sides.end());
  return sides;
}

bool FitMatchingCrop(const std::vector<Correspondence>& inside, const CropRect& rect1,
                     double rotation_prior_deg, int width2, int height2, const CropOptions& options,
                     CropPair* crop, std::string* reason) {
  const int n = static_cast<int>(inside.size());
  crop->rect1 = rect1;
  crop->support = n;
  // Repeated-pattern matches count less (Correspondence::weight) in the support, the fit, the
  // inlier share and the second placement.
  double weight_sum = 0;
  bool weighted = false;
  for (const Correspondence& c : inside) {
    weight_sum += c.weight;
    weighted |= c.weight != 1.0f;
  }
  // Medians of the robust start, weighted where some weights are not 1.
  auto median = [&](const std::vector<double>& values, const std::vector<double>& weights) {
    return weighted ? WeightedMedian(values, weights) : Median(values);
  };
  crop->weighted_support = weight_sum;
  if (weight_sum < options.min_support) {
    *reason = "support";
    return false;
  }
  const Eigen::Vector2d centre1(0.5 * (rect1.left + rect1.right), 0.5 * (rect1.top + rect1.bottom));
  const double side1 = rect1.width();
  std::vector<Eigen::Vector2d> offsets(n), pixels2(n);
  for (int i = 0; i < n; ++i) {
    offsets[i] = inside[i].pixel1.cast<double>() - centre1;
    pixels2[i] = inside[i].pixel2.cast<double>();
  }
  // Robust start: median distance ratio and median direction change over spread-out pairs of
  // correspondences (angles taken relative to the pair's rotation, so a wrap never splits them),
  // then the median centre.
  const double prior = WrapDeg(std::isfinite(rotation_prior_deg) ? rotation_prior_deg : 0.0);
  std::vector<double> ratios, turns, pair_weights;
  const int step = std::max(1, n / 2);
  for (int i = 0; i < n; ++i) {
    const int j = (i + step) % n;
    const Eigen::Vector2d d1 = offsets[i] - offsets[j], d2 = pixels2[i] - pixels2[j];
    if (d1.norm() <= 0.05 * side1 || d2.norm() <= 0) continue;
    ratios.push_back(d2.norm() / d1.norm());
    const double turn = (std::atan2(d2.y(), d2.x()) - std::atan2(d1.y(), d1.x())) * 180.0 / M_PI;
    turns.push_back(WrapDeg(turn - prior));
    pair_weights.push_back(static_cast<double>(inside[i].weight) * inside[j].weight);
  }
  double scale = ratios.empty() ? 1.0 : std::clamp(median(ratios, pair_weights), 1e-3, 1e3);
  double angle[1] = {(prior + (turns.empty() ? 0.0 : median(turns, pair_weights))) * M_PI / 180.0};
  auto mapped = [&](const Eigen::Vector2d& offset, double s, double a) {
    const double c = std::cos(a), si = std::sin(a);
    return Eigen::Vector2d(s * (c * offset.x() - si * offset.y()),
                           s * (si * offset.x() + c * offset.y()));
  };
  std::vector<double> cx, cy, weights;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d m = mapped(offsets[i], scale, angle[0]);
    cx.push_back(pixels2[i].x() - m.x());
    cy.push_back(pixels2[i].y() - m.y());
    weights.push_back(inside[i].weight);
  }
  double centre2[2] = {median(cx, weights), median(cy, weights)};
  const double log_bound = std::log(2.0 * options.max_scale_change);
  double log_scale[1] = {std::clamp(std::log(scale), -0.95 * log_bound, 0.95 * log_bound)};

  // The fit uses an evenly spread subset (a dense geometric source gives thousands per crop; a few
  // hundred determine four parameters as well); the inlier share below counts all of them.
  const int fit_step =
      std::max(1, (n + options.max_fit_correspondences - 1) / options.max_fit_correspondences);
  ceres::Problem problem;
  for (int i = 0; i < n; i += fit_step) {
    ceres::LossFunction* loss = new ceres::CauchyLoss(options.loss_scale_share * side1 * scale);
    if (inside[i].weight != 1.0f)
      loss = new ceres::ScaledLoss(loss, inside[i].weight, ceres::TAKE_OWNERSHIP);
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<CropModelResidual, 2, 2, 1, 1>(
                                 new CropModelResidual(offsets[i], pixels2[i])),
                             loss, centre2, log_scale, angle);
  }
  // The size change is bounded a little beyond what is accepted, which also keeps exp() finite.
  problem.SetParameterLowerBound(log_scale, 0, -log_bound);
  problem.SetParameterUpperBound(log_scale, 0, log_bound);
  ceres::Solver::Options solver;
  solver.linear_solver_type = ceres::DENSE_QR;
  solver.max_num_iterations = 50;
  solver.num_threads = 1;
  solver.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(solver, &problem, &summary);
  scale = std::exp(log_scale[0]);
  crop->scale = scale;
  crop->angle_deg = WrapDeg(angle[0] * 180.0 / M_PI);
  crop->rotation_deg = NearestQuarterTurnDeg(crop->angle_deg);
  if (!std::isfinite(scale) || !std::isfinite(centre2[0]) || !std::isfinite(centre2[1]) ||
      scale > options.max_scale_change || scale < 1.0 / options.max_scale_change) {
    *reason = "scale";
    return false;
  }
  const int side2 = std::max(1, static_cast<int>(std::lround(side1 * scale)));
  int left = static_cast<int>(std::lround(centre2[0] - 0.5 * side2));
  int top = static_cast<int>(std::lround(centre2[1] - 0.5 * side2));
  // A crop 2 that leaves image 2 by a little is moved inside (its content shifts by that much).
  const int max_shift = static_cast<int>(std::floor(options.max_shift_share * side2));
  auto shift_into = [&](int* start, int extent) {
    if (side2 > extent) return;
    if (*start < 0 && -*start <= max_shift) *start = 0;
    if (*start + side2 > extent && *start + side2 - extent <= max_shift) *start = extent - side2;
  };
  shift_into(&left, width2);
  shift_into(&top, height2);
  crop->rect2 = {left, top, left + side2, top + side2};
  double inliers = 0, outlier_weight = 0;  // weighted
  const double threshold = options.inlier_threshold_share * side2;
  std::vector<Correspondence> outliers;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d predicted =
        Eigen::Vector2d(centre2[0], centre2[1]) + mapped(offsets[i], scale, angle[0]);
    if ((predicted - pixels2[i]).norm() < threshold) {
      inliers += inside[i].weight;
    } else {
      outliers.push_back(inside[i]);
      outlier_weight += inside[i].weight;
    }
  }
  crop->quality = inliers / weight_sum;
  if (!crop->rect2.InsideImage(width2, height2)) {
    *reason = "outside";
    return false;
  }
  if (crop->quality < options.min_inlier_share) {
    *reason = "inliers";
    return false;
  }
  // Repeated structure: the correspondences the fit leaves out may place crop 2 elsewhere (the
  // other dome, the next window). A second placement explaining at least
  // `max_second_placement_share` of the first's inliers, centred at least half a crop side away,
  // makes the crop ambiguous.
  if (options.max_second_placement_share > 0 && outlier_weight >= options.min_support &&
      outlier_weight >= options.max_second_placement_share * inliers) {
    CropOptions second_options = options;
    second_options.max_second_placement_share = 0;
    second_options.min_inlier_share = 0;
    CropPair second;
    std::string second_reason;
    FitMatchingCrop(outliers, rect1, rotation_prior_deg, width2, height2, second_options, &second,
                    &second_reason);
    const double second_inliers = second.quality * outlier_weight;
    const Eigen::Vector2d first_centre(0.5 * (crop->rect2.left + crop->rect2.right),
                                       0.5 * (crop->rect2.top + crop->rect2.bottom));
    const Eigen::Vector2d second_centre(0.5 * (second.rect2.left + second.rect2.right),
                                        0.5 * (second.rect2.top + second.rect2.bottom));
    if ((second_reason.empty() || second_reason == "outside") &&
        second_inliers >= options.max_second_placement_share * inliers &&
        (second_centre - first_centre).norm() >= 0.5 * side2) {
      *reason = "ambiguous";
      return false;
    }
  }
  return true;
}

std::string PairCrops::CandidateCounts() const {
  std::ostringstream text;
  text << candidates << " candidates: " << rejected_support << " short of support, "
       << rejected_inliers << " inconsistent, " << rejected_ambiguous
       << " ambiguous (a second placement), " << rejected_scale
       << " with too large a scale change, " << rejected_outside << " leaving image 2, "
       << overlapping << " overlapping a better crop, ";
  for (const auto& [reason, count] : vetoed) text << count << " vetoed (" << reason << "), ";
  text << crops.size() << " kept";
  return text.str();
}

PairCrops GenerateCrops(const std::vector<Correspondence>& correspondences, int width1, int height1,
                        int width2, int height2, const CropOptions& options, const CropVeto& veto) {
  PairCrops result;
  result.num_correspondences = static_cast<int>(correspondences.size());
  std::vector<Correspondence> verified;
  for (const Correspondence& c : correspondences)
    if (IsVerifiedEvidence(c)) verified.push_back(c);
  result.num_verified = static_cast<int>(verified.size());
  if (result.num_correspondences < options.min_pair_correspondences) {
    result.skip_reason = "too few correspondences";
    return result;
  }
  if (result.num_verified < options.min_verified_correspondences) {
    result.skip_reason = "too few verified correspondences";
    return result;
  }
  result.rotation_estimate_deg =
      EstimateInPlaneRotationDeg(verified.size() >= 8 ? verified : correspondences);

  // Correspondences by image-1 row, so each candidate takes its band with a binary search.
  std::vector<Correspondence> by_row = correspondences;
  std::sort(by_row.begin(), by_row.end(), [](const Correspondence& a, const Correspondence& b) {
    return a.pixel1.y() < b.pixel1.y();
  });
  std::vector<CropPair> accepted;
  std::vector<Correspondence> inside;
  for (const int side : CropSidesPx(options, width1, height1)) {
    const int stride = std::max(1, static_cast<int>(std::lround(side * options.grid_stride_share)));
    auto positions = [&](int extent) {
      const int room = extent - side;
      const int count = room / stride + 1;
      const int offset = (room - (count - 1) * stride) / 2;
      std::vector<int> p(count);
      for (int k = 0; k < count; ++k) p[k] = offset + k * stride;
      return p;
    };
    for (int top : positions(height1)) {
      const auto first =
          std::lower_bound(by_row.begin(), by_row.end(), static_cast<float>(top),
                           [](const Correspondence& c, float y) { return c.pixel1.y() < y; });
      for (int left : positions(width1)) {
        const CropRect rect1{left, top, left + side, top + side};
        inside.clear();
        for (auto it = first; it != by_row.end() && it->pixel1.y() < rect1.bottom; ++it)
          if (rect1.Contains(it->pixel1)) inside.push_back(*it);
        ++result.candidates;
        CropPair crop;
        std::string reason;
        if (FitMatchingCrop(inside, rect1, result.rotation_estimate_deg, width2, height2, options,
                            &crop, &reason)) {
          accepted.push_back(crop);
        } else if (reason == "support") {
          ++result.rejected_support;
        } else if (reason == "inliers") {
          ++result.rejected_inliers;
        } else if (reason == "scale") {
          ++result.rejected_scale;
        } else if (reason == "ambiguous") {
          ++result.rejected_ambiguous;
        } else {
          ++result.rejected_outside;
        }
      }
    }
  }
  // Most consistent first, in bands of 0.1 of inlier share (small crops with a handful of
  // matches would otherwise beat large ones on noise); then the side by `size_preference`, then
  // `packing`, the better support, the grid position (deterministic).
  const bool unscaled_first = options.size_preference == "smallest-unscaled";
  auto size_rank = [&](int side) {  // lower wins
    if (!unscaled_first) return -side;
    return side >= options.smallest_crop_px ? side : (1 << 20) - side;
  };
  auto band = [](const CropPair& c) { return static_cast<int>(std::floor(c.quality * 10 + 1e-9)); };
  // Ties in band and side: `packing` "fewest-conflicts" takes first the candidate that overlaps the
  // fewest candidates still open (a greedy maximum independent set: crops at the edge of the
  // overlap leave room for more), "consistency" the more consistent one.
  const bool pack = options.packing == "fewest-conflicts";
  auto before = [&](const CropPair& a, const CropPair& b, int conflicts_a, int conflicts_b) {
    if (band(a) != band(b)) return band(a) > band(b);
    if (a.rect1.width() != b.rect1.width())
      return size_rank(a.rect1.width()) < size_rank(b.rect1.width());
    if (pack && conflicts_a != conflicts_b) return conflicts_a < conflicts_b;
    if (a.quality != b.quality) return a.quality > b.quality;
    if (a.weighted_support != b.weighted_support) return a.weighted_support > b.weighted_support;
    if (a.support != b.support) return a.support > b.support;
    if (a.rect1.top != b.rect1.top) return a.rect1.top < b.rect1.top;
    return a.rect1.left < b.rect1.left;
  };
  const size_t n = accepted.size();
  std::vector<std::vector<int>> conflicting(n);  // candidates overlapping in image 1
  if (pack) {
    for (size_t i = 0; i < n; ++i)
      for (size_t j = i + 1; j < n; ++j)
        if (accepted[i].rect1.Overlaps(accepted[j].rect1)) {
          conflicting[i].push_back(static_cast<int>(j));
          conflicting[j].push_back(static_cast<int>(i));
        }
  }
  std::vector<int> conflicts(n, 0);
  for (size_t i = 0; i < n; ++i) conflicts[i] = static_cast<int>(conflicting[i].size());
  std::vector<char> open(n, 1);  // neither kept, vetoed nor overlapping a kept crop
  auto close = [&](size_t i) {
    open[i] = 0;
    for (int j : conflicting[i]) --conflicts[j];
  };
  // Without packing the order is fixed: sorted once, then walked (n log n on large photos).
  std::vector<int> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = static_cast<int>(i);
  if (!pack)
    std::sort(order.begin(), order.end(),
              [&](int a, int b) { return before(accepted[a], accepted[b], 0, 0); });
  for (size_t step = 0; step < n; ++step) {
    size_t next = n;
    if (pack) {
      for (size_t i = 0; i < n; ++i)
        if (open[i] &&
            (next == n || before(accepted[i], accepted[next], conflicts[i], conflicts[next])))
          next = i;
      if (next == n) break;
    } else {
      next = static_cast<size_t>(order[step]);
    }
    const CropPair& crop = accepted[next];
    if (options.max_crops_per_pair > 0 &&
        static_cast<int>(result.crops.size()) >= options.max_crops_per_pair) {
      ++result.overlapping;
      if (pack) close(next);
      continue;
    }
    const bool overlaps =
        std::any_of(result.crops.begin(), result.crops.end(),
                    [&](const CropPair& kept) { return kept.rect1.Overlaps(crop.rect1); });
    if (overlaps) {  // (with packing, closed when the crop it overlaps was kept)
      ++result.overlapping;
      continue;
    }
    if (veto) {
      const std::string reason = veto(crop);
      if (!reason.empty()) {
        ++result.vetoed[reason];
        if (pack) close(next);
        continue;
      }
    }
    result.crops.push_back(crop);
    if (pack) {
      close(next);
      for (int j : conflicting[next])
        if (open[j]) {
          close(static_cast<size_t>(j));
          ++result.overlapping;
        }
    }
  }
  std::map<int, int> turns;
  for (const CropPair& crop : result.crops) ++turns[crop.rotation_deg];
  result.rotation_deg = NearestQuarterTurnDeg(result.rotation_estimate_deg);
  int most = 0;
  for (const auto& [turn, count] : turns)
    if (count > most) {
      most = count;
      result.rotation_deg = turn;
    }
  if (result.crops.empty()) {
    result.skip_reason = "no consistent crop";
    int most_vetoed = 0;
    for (const auto& [reason, count] : result.vetoed)
      if (count > most_vetoed) {
        most_vetoed = count;
        result.skip_reason = "every crop vetoed: " + reason;
      }
  }
  return result;
}

}  // namespace xvc
