#include "geometry/streetview.h"

#include <Eigen/Geometry>
#include <cmath>
#include <sstream>

#include "geometry/error.h"
#include "geometry/file_util.h"

namespace xvc {
namespace {

constexpr double kWgs84A = 6378137.0;
constexpr double kWgs84F = 1.0 / 298.257223563;

double Radians(double degrees) { return degrees * M_PI / 180.0; }

}  // namespace

bool ParseStreetViewName(const std::string& stem, StreetViewName* name) {
  const std::vector<std::string> fields = SplitTokens(stem, "_");
  if (fields.size() != 4 || stem.size() != 4 * 7 + 3) return false;
  int values[4];
  for (int k = 0; k < 4; ++k) {
    if (fields[k].size() != 7) return false;
    for (char c : fields[k])
      if (c < '0' || c > '9') return false;
    values[k] = std::stoi(fields[k]);
  }
  *name = {values[0], values[1], values[2], values[3]};
  return true;
}

StreetViewRecord ReadStreetViewMetadata(const std::string& path) {
  const std::vector<std::string> lines = ReadLines(path);
  for (size_t k = 0; k < lines.size(); ++k) {
    const std::vector<std::string> tokens = SplitTokens(lines[k]);
    if (tokens.empty() || tokens[0] != "d") continue;
    const std::string where = "line " + std::to_string(k + 1);
    if (tokens.size() != 18)
      throw DataError(
          path, where,
          "the d line needs 17 numbers after 'd', found " + std::to_string(tokens.size() - 1));
    double v[18];
    for (size_t i = 1; i < tokens.size(); ++i) {
      if (!ParseDouble(tokens[i], &v[i]) || !std::isfinite(v[i]))
        throw DataError(
            path, where,
            "field " + std::to_string(i) + " '" + tokens[i] + "' is not a finite number");
    }
    StreetViewRecord r;
    r.dataset_id = static_cast<int>(v[1]);
    r.target_id = static_cast<int>(v[2]);
    r.patch_id = static_cast<int>(v[3]);
    r.view_id = static_cast<int>(v[4]);
    r.target_lla = {v[5], v[6], v[7]};
    r.target_normal = {v[8], v[9], v[10]};
    r.camera_lla = {v[11], v[12], v[13]};
    r.distance_m = v[14];
    r.heading_deg = v[15];
    r.pitch_deg = v[16];
    r.roll_deg = v[17];
    for (const Eigen::Vector3d* lla : {&r.target_lla, &r.camera_lla}) {
      if (std::abs(lla->x()) > 90 || std::abs(lla->y()) > 360)
        throw DataError(path, where, "latitude or longitude out of range");
    }
    if (!(r.target_normal.norm() > 1e-6)) throw DataError(path, where, "the target normal is zero");
    return r;
  }
  throw DataError(path, "", "no 'd' metadata line");
}

Eigen::Vector3d GeodeticToEcef(const Eigen::Vector3d& lla) {
  const double lat = Radians(lla.x()), lon = Radians(lla.y()), h = lla.z();
  const double e2 = kWgs84F * (2 - kWgs84F);
  const double n = kWgs84A / std::sqrt(1 - e2 * std::sin(lat) * std::sin(lat));
  return {(n + h) * std::cos(lat) * std::cos(lon), (n + h) * std::cos(lat) * std::sin(lon),
          (n * (1 - e2) + h) * std::sin(lat)};
}

EnuFrame::EnuFrame(const Eigen::Vector3d& origin_lla)
    : origin_lla_(origin_lla), origin_ecef_(GeodeticToEcef(origin_lla)) {
  const double lat = Radians(origin_lla.x()), lon = Radians(origin_lla.y());
  enu_from_ecef_ << -std::sin(lon), std::cos(lon), 0,                                 //
      -std::sin(lat) * std::cos(lon), -std::sin(lat) * std::sin(lon), std::cos(lat),  //
      std::cos(lat) * std::cos(lon), std::cos(lat) * std::sin(lon), std::sin(lat);
}

Eigen::Vector3d EnuFrame::FromGeodetic(const Eigen::Vector3d& lla) const {
  return enu_from_ecef_ * (GeodeticToEcef(lla) - origin_ecef_);
}

Rigid3d StreetViewCamFromWorld(const Eigen::Vector3d& camera_enu, double heading_deg,
                               double pitch_deg, double roll_deg) {
  const double h = Radians(heading_deg), p = Radians(pitch_deg);
  const Eigen::Vector3d forward(std::sin(h) * std::cos(p), std::cos(h) * std::cos(p), std::sin(p));
  Eigen::Vector3d right(std::cos(h), -std::sin(h), 0);
  Eigen::Vector3d down = forward.cross(right);
  if (roll_deg != 0) {
    const Eigen::AngleAxisd roll(Radians(roll_deg), forward);
    right = roll * right;
    down = roll * down;
  }
  Eigen::Matrix3d world_from_cam;
  world_from_cam.col(0) = right;
  world_from_cam.col(1) = down;
  world_from_cam.col(2) = forward;
  const Eigen::Matrix3d cam_from_world = world_from_cam.transpose();
  return Rigid3d(Eigen::Quaterniond(cam_from_world), -(cam_from_world * camera_enu));
}

std::string PseudoCloudOptions::Check() const {
  std::ostringstream problem;
  if (!(width_m > 0 && height_m > 0)) problem << "grid width and height must be > 0; ";
  if (columns < 1 || rows < 1) problem << "grid columns and rows must be >= 1; ";
  return JoinedProblems(problem);
}

std::vector<Eigen::Vector3f> PseudoPointCloud(const Eigen::Vector3d& target_enu,
                                              const Eigen::Vector3d& normal_in,
                                              const PseudoCloudOptions& options) {
  const Eigen::Vector3d normal = normal_in.normalized();
  const Eigen::Vector3d up(0, 0, 1);
  Eigen::Vector3d along = up.cross(normal);
  if (along.norm() < 1e-6) along = Eigen::Vector3d(1, 0, 0);  // a horizontal surface (roof, ground)
  along.normalize();
  const Eigen::Vector3d facade_up = normal.cross(along).normalized();
  std::vector<Eigen::Vector3f> points;
  points.reserve(static_cast<size_t>(options.rows) * options.columns);
  for (int r = 0; r < options.rows; ++r) {
    const double v = options.rows == 1 ? 0 : (r / (options.rows - 1.0) - 0.5) * options.height_m;
    for (int c = 0; c < options.columns; ++c) {
      const double u =
          options.columns == 1 ? 0 : (c / (options.columns - 1.0) - 0.5) * options.width_m;
      points.push_back((target_enu + u * along + v * facade_up).cast<float>());
    }
  }
  return points;
}

}  // namespace xvc
