#pragma once
// 3D Street View (Zamir et al., ECCV 2016): file names, the `d`-line metadata, a local metric frame
// and the pseudo point cloud CroCo v2 builds per target building (paper Sec. 3.1: a 10 x 6 m grid
// of 7 x 11 balls in the plane of the target point and normal).
//
// Facts from ../shared/reference/datasets.md §3: images are 640x640 JPEGs named with four
// 7-digit fields `<DatasetID>_<ImageID>_<ViewID>_<TargetID>`; the `.txt` beside each starts with a
// `d` line of 17 numbers: dataset, target, patch and street-view ids; target latitude, longitude
// (degrees), height (m); target surface normal; camera latitude, longitude, height; distance to the
// target (m); heading (degrees, 0 = north, clockwise), pitch (0 = horizontal, +90 = sky) and roll
// (always 0) of a camera that sees the target at its centre.
//
// Frames (documented choices where the dataset is silent): positions go to East-North-Up metres
// around an origin per dataset folder (exact WGS84 -> ECEF -> ENU). The normal is given "in a
// global coordinate system (WebMercator)", whose axes are east, north and up: it is used as an ENU
// vector and turned to face the camera (its sign convention is not documented). Intrinsics are not
// given: a pinhole with a horizontal field of view `fov_deg` (default 60, an assumption) centred in
// the image.

#include <Eigen/Core>
#include <string>
#include <vector>

#include "geometry/pose.h"

namespace xvc {

struct StreetViewName {
  int dataset_id = 0, image_id = 0, view_id = 0, target_id = 0;
};
// Parses a file stem of four 7-digit fields joined by '_'. False when it is not one.
bool ParseStreetViewName(const std::string& stem, StreetViewName* name);

struct StreetViewRecord {
  int dataset_id = 0, target_id = 0, patch_id = 0, view_id = 0;
  Eigen::Vector3d target_lla = Eigen::Vector3d::Zero();  // latitude, longitude (deg), height (m)
  Eigen::Vector3d target_normal = Eigen::Vector3d::Zero();
  Eigen::Vector3d camera_lla = Eigen::Vector3d::Zero();
  double distance_m = 0, heading_deg = 0, pitch_deg = 0, roll_deg = 0;
};
// Reads the `d` line (an optional `a` line is ignored). Throws DataError naming the file and line:
// no `d` line, a wrong count, a non-number, a non-finite value, latitude outside [-90, 90], a zero
// normal.
StreetViewRecord ReadStreetViewMetadata(const std::string& path);

// WGS84 geodetic -> Earth-centred Earth-fixed metres.
Eigen::Vector3d GeodeticToEcef(const Eigen::Vector3d& lla);

// East-North-Up metres around an origin.
class EnuFrame {
 public:
  explicit EnuFrame(const Eigen::Vector3d& origin_lla);
  Eigen::Vector3d FromGeodetic(const Eigen::Vector3d& lla) const;
  const Eigen::Vector3d& origin_lla() const { return origin_lla_; }

 private:
  Eigen::Vector3d origin_lla_, origin_ecef_;
  Eigen::Matrix3d enu_from_ecef_;
};

// The camera's pose (OpenCV axes: x right, y down, z forward) from its ENU position and heading,
// pitch, roll (degrees; heading clockwise from north, pitch up, roll about the viewing direction).
Rigid3d StreetViewCamFromWorld(const Eigen::Vector3d& camera_enu, double heading_deg,
                               double pitch_deg, double roll_deg);

struct PseudoCloudOptions {
  double width_m = 10, height_m = 6;  // the grid's extent along the facade and upwards
  int columns = 11, rows = 7;         // 7 x 11 balls (1 m apart at the defaults)
  std::string Check() const;
};
// The grid of points centred on the target point, in the plane with the given normal: columns along
// the horizontal direction of the facade, rows along its up direction (for a horizontal normal,
// world up).
std::vector<Eigen::Vector3f> PseudoPointCloud(const Eigen::Vector3d& target_enu,
                                              const Eigen::Vector3d& normal,
                                              const PseudoCloudOptions& options);

}  // namespace xvc
