#pragma once
// Camera-frustum overlap (CroCo v2 Sec. 3.1, IndoorVL): the overlap of two images is the
// intersection over union of their view frustums cut at a far distance.
//
// Computed by Monte Carlo with one shared sample per scene: a Poisson process of one uniform
// density over the union of all frustums (drawn cell by cell over a grid covering the frustums'
// bounding boxes, keeping the points inside at least one frustum), and an image's "visible set" is
// the sample points inside its frustum. The IoU of two such sets estimates
// the volume IoU without bias; with N sample points in the union of two frustums its standard error
// is sqrt(IoU (1 - IoU) / N) (about 0.011 at IoU 0.5 and the default density of 2,000 points per
// median frustum), and frustums that do not meet share no point, so their IoU is exactly 0. Frustum
// bounds come from the pinhole part of the camera (distortion is ignored for the bounds). The sets
// feed the same inverted-index overlap stage as the other models, which also bounds candidates to
// frustums that meet.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <random>
#include <string>
#include <vector>

#include "geometry/ball_visibility.h"

namespace xvc {

struct FrustumOptions {
  double far_m = 50.0;  // frustums are cut at this distance (model units); see docs/stages.md
  double samples_per_frustum =
      2000;  // sample density: this many points in a frustum of the median volume
  uint64_t seed = 1;
  int num_threads = 0;  // 0 = all cores; the result does not depend on it

  std::string Check() const;
};

class Frustum {
 public:
  Frustum(const CameraView& view, double far);
  bool Contains(const Eigen::Vector3d& point_in_world) const;
  const Eigen::AlignedBox3d& Box() const { return box_; }
  double Volume() const;

 private:
  Eigen::Matrix3d cam_from_world_rotation_;
  Eigen::Vector3d cam_from_world_translation_, apex_;
  double x_lo_, x_hi_, y_lo_, y_hi_;  // bounds of x/z and y/z
  double far_;
  Eigen::AlignedBox3d box_;
};

// Per view, the sorted indices of the scene sample's points inside its frustum (see the header
// comment).
std::vector<std::vector<uint32_t>> FrustumSampleSets(const std::vector<CameraView>& views,
                                                     const FrustumOptions& options,
                                                     size_t* num_samples = nullptr);

// Reference: volume IoU of two frustums by brute-force Monte Carlo in their joint bounding box.
double FrustumIouMonteCarlo(const Frustum& a, const Frustum& b, int samples, uint64_t seed);

}  // namespace xvc
