#include "cropping/crops.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <sstream>

namespace xvc {
namespace {

Eigen::Matrix2d RotationY(int rotation_deg) {
  // pixel2 = R pixel1 with y down: a positive angle turns +x towards +y (clockwise on screen).
  const double a = rotation_deg * M_PI / 180.0;
  Eigen::Matrix2d r;
  r << std::round(std::cos(a)), -std::round(std::sin(a)), std::round(std::sin(a)),
      std::round(std::cos(a));
  return r;
}

double Median(std::vector<double> values) {
  if (values.empty()) return 0;
  const size_t mid = values.size() / 2;
  std::nth_element(values.begin(), values.begin() + mid, values.end());
  return values[mid];
}

// Residual of one correspondence for the crop model pixel2 = centre2 + exp(log_scale) R d1, where
// d1 is the offset of pixel1 from the centre of crop 1 (pixels).
struct CropModelResidual {
  CropModelResidual(const Eigen::Vector2d& rotated_offset1, const Eigen::Vector2d& pixel2)
      : offset_(rotated_offset1), pixel2_(pixel2) {}
  template <typename T>
  bool operator()(const T* centre2, const T* log_scale, T* residual) const {
    const T scale = exp(log_scale[0]);
    residual[0] = centre2[0] + scale * T(offset_.x()) - T(pixel2_.x());
    residual[1] = centre2[1] + scale * T(offset_.y()) - T(pixel2_.y());
    return true;
  }
  Eigen::Vector2d offset_, pixel2_;
};

}  // namespace

std::string CropOptions::Check() const {
  std::ostringstream problem;
  if (crop_size_px < 0) problem << "crop_size_px must be >= 0 (0 = crop_share of the short side); ";
  if (!(crop_share > 0 && crop_share <= 1)) problem << "crop_share must be in (0, 1]; ";
  if (!(grid_stride_share > 0 && grid_stride_share <= 1))
    problem << "grid_stride_share must be in (0, 1]; ";
  if (!(loss_scale_share > 0)) problem << "loss_scale_share must be > 0; ";
  if (!(inlier_threshold_share > 0 && inlier_threshold_share < 1))
    problem << "inlier_threshold_share must be in (0, 1); ";
  if (min_support < 3) problem << "min_support must be >= 3; ";
  if (!(min_inlier_share >= 0 && min_inlier_share <= 1))
    problem << "min_inlier_share must be in [0, 1]; ";
  if (!(max_scale_change >= 1)) problem << "max_scale_change must be >= 1; ";
  if (min_pair_correspondences < 3) problem << "min_pair_correspondences must be >= 3; ";
  if (max_crops_per_pair < 0) problem << "max_crops_per_pair must be >= 0; ";
  if (max_fit_correspondences < 10) problem << "max_fit_correspondences must be >= 10; ";
  std::string text = problem.str();
  if (!text.empty()) text.resize(text.size() - 2);
  return text;
}

int SnapRotationDeg(double angle_deg) {
  if (!std::isfinite(angle_deg)) return 0;
  if (angle_deg >= -60 && angle_deg <= 60) return 0;
  const long quarter = std::lround(angle_deg / 90.0);
  return static_cast<int>(((quarter % 4) + 4) % 4) * 90;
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

int CropSidePx(const CropOptions& options, int width1, int height1) {
  const int short_side = std::min(width1, height1);
  const int side = options.crop_size_px > 0
                       ? options.crop_size_px
                       : static_cast<int>(std::lround(options.crop_share * short_side));
  return std::clamp(side, 1, std::max(1, short_side));
}

bool FitMatchingCrop(const std::vector<Correspondence>& inside, const CropRect& rect1,
                     int rotation_deg, int width2, int height2, const CropOptions& options,
                     CropPair* crop, std::string* reason) {
  const int n = static_cast<int>(inside.size());
  if (n < options.min_support) {
    *reason = "support";
    return false;
  }
  const Eigen::Vector2d centre1(0.5 * (rect1.left + rect1.right), 0.5 * (rect1.top + rect1.bottom));
  const double side1 = rect1.width();
  const Eigen::Matrix2d rotation = RotationY(rotation_deg);
  std::vector<Eigen::Vector2d> offsets(n), pixels2(n);
  for (int i = 0; i < n; ++i) {
    offsets[i] = rotation * (inside[i].pixel1.cast<double>() - centre1);
    pixels2[i] = inside[i].pixel2.cast<double>();
  }
  // Robust start: the median distance ratio over spread-out pairs, then the median centre.
  std::vector<double> ratios;
  const int step = std::max(1, n / 2);
  for (int i = 0; i < n; ++i) {
    const int j = (i + step) % n;
    const double d1 = (offsets[i] - offsets[j]).norm();
    if (d1 > 0.05 * side1) ratios.push_back((pixels2[i] - pixels2[j]).norm() / d1);
  }
  double scale = ratios.empty() ? 1.0 : std::clamp(Median(ratios), 1e-3, 1e3);
  std::vector<double> cx, cy;
  for (int i = 0; i < n; ++i) {
    cx.push_back(pixels2[i].x() - scale * offsets[i].x());
    cy.push_back(pixels2[i].y() - scale * offsets[i].y());
  }
  double centre2[2] = {Median(cx), Median(cy)};
  double log_scale[1] = {std::clamp(std::log(scale), -std::log(1.9 * options.max_scale_change),
                                    std::log(1.9 * options.max_scale_change))};

  // The fit uses an evenly spread subset (a dense geometric source gives thousands per crop; a few
  // hundred determine three parameters as well); the inlier share below counts all of them.
  const int fit_step =
      std::max(1, (n + options.max_fit_correspondences - 1) / options.max_fit_correspondences);
  ceres::Problem problem;
  for (int i = 0; i < n; i += fit_step) {
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<CropModelResidual, 2, 2, 1>(
                                 new CropModelResidual(offsets[i], pixels2[i])),
                             new ceres::CauchyLoss(options.loss_scale_share * side1 * scale),
                             centre2, log_scale);
  }
  // The size change is bounded a little beyond what is accepted, which also keeps exp() finite.
  const double log_bound = std::log(2.0 * options.max_scale_change);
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

  crop->rect1 = rect1;
  crop->rotation_deg = rotation_deg;
  crop->support = n;
  crop->scale = scale;
  if (!std::isfinite(scale) || scale > options.max_scale_change ||
      scale < 1.0 / options.max_scale_change) {
    *reason = "scale";
    return false;
  }
  const int side2 = std::max(1, static_cast<int>(std::lround(side1 * scale)));
  crop->rect2.left = static_cast<int>(std::lround(centre2[0] - 0.5 * side2));
  crop->rect2.top = static_cast<int>(std::lround(centre2[1] - 0.5 * side2));
  crop->rect2.right = crop->rect2.left + side2;
  crop->rect2.bottom = crop->rect2.top + side2;
  int inliers = 0;
  const double threshold = options.inlier_threshold_share * side2;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d predicted(centre2[0] + scale * offsets[i].x(),
                                    centre2[1] + scale * offsets[i].y());
    if ((predicted - pixels2[i]).norm() < threshold) ++inliers;
  }
  crop->quality = static_cast<double>(inliers) / n;
  if (!crop->rect2.InsideImage(width2, height2)) {
    *reason = "outside";
    return false;
  }
  if (crop->quality < options.min_inlier_share) {
    *reason = "inliers";
    return false;
  }
  return true;
}

PairCrops GenerateCrops(const std::vector<Correspondence>& correspondences, int width1, int height1,
                        int width2, int height2, const CropOptions& options) {
  PairCrops result;
  result.num_correspondences = static_cast<int>(correspondences.size());
  if (result.num_correspondences < options.min_pair_correspondences) {
    result.skip_reason = "too few correspondences";
    return result;
  }
  result.rotation_estimate_deg = EstimateInPlaneRotationDeg(correspondences);
  result.rotation_deg = SnapRotationDeg(result.rotation_estimate_deg);

  const int side = CropSidePx(options, width1, height1);
  const int stride = std::max(1, static_cast<int>(std::lround(side * options.grid_stride_share)));
  auto positions = [&](int extent) {
    const int room = extent - side;
    const int count = room / stride + 1;
    const int offset = (room - (count - 1) * stride) / 2;
    std::vector<int> p(count);
    for (int k = 0; k < count; ++k) p[k] = offset + k * stride;
    return p;
  };
  std::vector<CropPair> accepted;
  std::vector<Correspondence> inside;
  for (int top : positions(height1)) {
    for (int left : positions(width1)) {
      const CropRect rect1{left, top, left + side, top + side};
      inside.clear();
      for (const Correspondence& c : correspondences)
        if (rect1.Contains(c.pixel1)) inside.push_back(c);
      CropPair crop;
      std::string reason;
      if (FitMatchingCrop(inside, rect1, result.rotation_deg, width2, height2, options, &crop,
                          &reason)) {
        accepted.push_back(crop);
      } else if (reason == "support") {
        ++result.rejected_support;
      } else if (reason == "inliers") {
        ++result.rejected_inliers;
      } else if (reason == "scale") {
        ++result.rejected_scale;
      } else {
        ++result.rejected_outside;
      }
    }
  }
  // Most consistent first; ties by support, then grid position (deterministic).
  std::sort(accepted.begin(), accepted.end(), [](const CropPair& a, const CropPair& b) {
    if (a.quality != b.quality) return a.quality > b.quality;
    if (a.support != b.support) return a.support > b.support;
    if (a.rect1.top != b.rect1.top) return a.rect1.top < b.rect1.top;
    return a.rect1.left < b.rect1.left;
  });
  for (const CropPair& crop : accepted) {
    if (options.max_crops_per_pair > 0 &&
        static_cast<int>(result.crops.size()) >= options.max_crops_per_pair)
      break;
    const bool overlaps =
        std::any_of(result.crops.begin(), result.crops.end(),
                    [&](const CropPair& kept) { return kept.rect1.Overlaps(crop.rect1); });
    if (!overlaps) result.crops.push_back(crop);
  }
  if (result.crops.empty()) result.skip_reason = "no consistent crop";
  return result;
}

}  // namespace xvc
