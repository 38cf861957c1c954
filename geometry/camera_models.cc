#include "geometry/camera_models.h"

#include <cmath>
#include <limits>

namespace xvc {
namespace {

const std::vector<CameraModelInfo> kModels = {{0, "SIMPLE_PINHOLE", 3},
                                              {1, "PINHOLE", 4},
                                              {2, "SIMPLE_RADIAL", 4},
                                              {3, "RADIAL", 5},
                                              {4, "OPENCV", 8},
                                              {5, "OPENCV_FISHEYE", 8},
                                              {6, "FULL_OPENCV", 12},
                                              {7, "FOV", 5},
                                              {8, "SIMPLE_RADIAL_FISHEYE", 4},
                                              {9, "RADIAL_FISHEYE", 5},
                                              {10, "THIN_PRISM_FISHEYE", 12}};

// Fisheye models distort the angle theta = atan(r) instead of r.
double FisheyeTheta(double r) { return std::atan(r); }

}  // namespace

const CameraModelInfo* FindCameraModel(const std::string& name) {
  for (const auto& m : kModels)
    if (name == m.name) return &m;
  return nullptr;
}

const CameraModelInfo* FindCameraModel(int id) {
  for (const auto& m : kModels)
    if (id == m.id) return &m;
  return nullptr;
}

const std::vector<CameraModelInfo>& AllCameraModels() { return kModels; }

std::string CameraIntrinsics::Check() const {
  const CameraModelInfo* info = FindCameraModel(model);
  if (!info) return "unknown camera model '" + model + "'";
  if (static_cast<int>(params.size()) != info->num_params)
    return model + " takes " + std::to_string(info->num_params) + " parameters, got " +
           std::to_string(params.size());
  for (double p : params)
    if (!std::isfinite(p)) return model + " has a non-finite parameter";
  if (width <= 0 || height <= 0) return "image size must be positive";
  const Eigen::Vector4d pinhole = PinholePart();
  if (!(pinhole[0] > 0 && pinhole[1] > 0)) return "focal length must be positive";
  return "";
}

Eigen::Vector4d CameraIntrinsics::PinholePart() const {
  const auto& p = params;
  // Models with a single focal length: SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, the simple/radial
  // fisheyes.
  const bool single_focal = model == "SIMPLE_PINHOLE" || model == "SIMPLE_RADIAL" ||
                            model == "RADIAL" || model == "SIMPLE_RADIAL_FISHEYE" ||
                            model == "RADIAL_FISHEYE";
  // Too few parameters (Check() names that): NaN rather than a read past the end.
  if (p.size() < (single_focal ? 3u : 4u)) return Eigen::Vector4d::Constant(std::nan(""));
  if (single_focal) return {p[0], p[0], p[1], p[2]};
  return {p[0], p[1], p[2], p[3]};
}

Eigen::Vector2d CameraIntrinsics::Distort(const Eigen::Vector2d& normalized) const {
  const double u = normalized.x(), v = normalized.y();
  const auto& p = params;
  const double u2 = u * u, v2 = v * v, uv = u * v, r2 = u2 + v2;
  if (model == "SIMPLE_PINHOLE" || model == "PINHOLE") return normalized;
  if (model == "SIMPLE_RADIAL") return normalized * (1 + p[3] * r2);
  if (model == "RADIAL") return normalized * (1 + p[3] * r2 + p[4] * r2 * r2);
  if (model == "OPENCV") {
    const double radial = 1 + p[4] * r2 + p[5] * r2 * r2;
    return {u * radial + 2 * p[6] * uv + p[7] * (r2 + 2 * u2),
            v * radial + 2 * p[7] * uv + p[6] * (r2 + 2 * v2)};
  }
  if (model == "FULL_OPENCV") {
    const double r4 = r2 * r2, r6 = r4 * r2;
    const double radial =
        (1 + p[4] * r2 + p[5] * r4 + p[8] * r6) / (1 + p[9] * r2 + p[10] * r4 + p[11] * r6);
    return {u * radial + 2 * p[6] * uv + p[7] * (r2 + 2 * u2),
            v * radial + 2 * p[7] * uv + p[6] * (r2 + 2 * v2)};
  }
  const double r = std::sqrt(r2);
  if (model == "OPENCV_FISHEYE" || model == "SIMPLE_RADIAL_FISHEYE" || model == "RADIAL_FISHEYE" ||
      model == "THIN_PRISM_FISHEYE") {
    if (r < 1e-12) return normalized;
    const double theta = FisheyeTheta(r), t2 = theta * theta, t4 = t2 * t2, t6 = t4 * t2,
                 t8 = t4 * t4;
    double thetad = theta;
    if (model == "OPENCV_FISHEYE")
      thetad = theta * (1 + p[4] * t2 + p[5] * t4 + p[6] * t6 + p[7] * t8);
    if (model == "SIMPLE_RADIAL_FISHEYE") thetad = theta * (1 + p[3] * t2);
    if (model == "RADIAL_FISHEYE") thetad = theta * (1 + p[3] * t2 + p[4] * t4);
    if (model == "THIN_PRISM_FISHEYE") {
      // fx fy cx cy k1 k2 p1 p2 k3 k4 sx1 sy1: radial on theta, then tangential and thin prism on
      // the result.
      thetad = theta * (1 + p[4] * t2 + p[5] * t4 + p[8] * t6 + p[9] * t8);
      const double su = u * thetad / r, sv = v * thetad / r;
      const double su2 = su * su, sv2 = sv * sv, suv = su * sv, sr2 = su2 + sv2;
      return {su + 2 * p[6] * suv + p[7] * (sr2 + 2 * su2) + p[10] * sr2,
              sv + 2 * p[7] * suv + p[6] * (sr2 + 2 * sv2) + p[11] * sr2};
    }
    return normalized * (thetad / r);
  }
  if (model == "FOV") {
    const double omega = p[4];
    if (std::abs(omega) < 1e-12 || r < 1e-12) return normalized;
    const double factor = std::atan(r * 2 * std::tan(omega / 2)) / (r * omega);
    return normalized * factor;
  }
  return normalized;
}

double CameraIntrinsics::MaxNormalizedRadius() const {
  constexpr double kInfinity = std::numeric_limits<double>::infinity();
  if (model == "SIMPLE_PINHOLE" || model == "PINHOLE") return kInfinity;
  const Eigen::Vector2d directions[3] = {{1, 0}, {0, 1}, {std::sqrt(0.5), std::sqrt(0.5)}};
  constexpr double kStepRad = 0.025 * M_PI / 180, kLastRad = 89.95 * M_PI / 180;
  double previous_radius = 0;
  double previous[3] = {0, 0, 0};
  for (double theta = kStepRad; theta <= kLastRad; theta += kStepRad) {
    const double radius = std::tan(theta);
    for (int d = 0; d < 3; ++d) {
      const double distorted = Distort(directions[d] * radius).norm();
      if (!(distorted > previous[d])) return previous_radius;
      previous[d] = distorted;
    }
    previous_radius = radius;
  }
  return kInfinity;
}

std::optional<Eigen::Vector2d> CameraIntrinsics::Project(
    const Eigen::Vector3d& point_in_cam) const {
  return Project(point_in_cam, MaxNormalizedRadius());
}

std::optional<Eigen::Vector2d> CameraIntrinsics::Project(const Eigen::Vector3d& point_in_cam,
                                                         double max_normalized_radius) const {
  if (!(point_in_cam.z() > 1e-12)) return std::nullopt;
  if (point_in_cam.head<2>().squaredNorm() >
      max_normalized_radius * max_normalized_radius * point_in_cam.z() * point_in_cam.z())
    return std::nullopt;
  const Eigen::Vector2d distorted = Distort(point_in_cam.head<2>() / point_in_cam.z());
  const Eigen::Vector4d k = PinholePart();
  return Eigen::Vector2d(k[0] * distorted.x() + k[2], k[1] * distorted.y() + k[3]);
}

}  // namespace xvc
