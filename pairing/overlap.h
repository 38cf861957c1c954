#pragma once
// Pair candidates and their CroCo v2 scores (Sec. 3.1) from per-image visible sets.
//
// IoU(i, j) = |V_i ∩ V_j| / |V_i ∪ V_j| over the visible point (or mesh vertex) ids; the viewpoint
// angle alpha is the angle between the optical axes; the score is s = IoU * 4 cos(alpha) (1 -
// cos(alpha)), which peaks at alpha = 60 degrees and is <= 0 beyond 90 degrees.

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace xvc {

using VisibleSet = std::vector<uint32_t>;  // sorted, unique point ids

struct PairCandidate {
  uint32_t image1 = 0;  // index into the scene's image list; image1 < image2
  uint32_t image2 = 0;
  float iou = 0;
  float angle_deg = 0;
  float score = 0;
};

struct OverlapOptions {
  double min_iou =
      0.05;  // candidates below this IoU are not kept (they could never be selected usefully)
  uint32_t min_shared = 1;  // and pairs sharing fewer points than this
  int num_threads = 0;      // 0 = all cores
  // > 0: candidates only between images whose camera centres are at most this far apart (model
  // units), found with a kd-tree over the centres (see ComputeCandidatePairsNearby); 0: every pair
  // that shares a point (inverted index).
  double max_camera_distance = 0;

  std::string Check() const;
};

// CroCo v2's score for an IoU and a viewpoint angle in degrees.
double CrocoScore(double iou, double angle_deg);

// Candidate pairs through an inverted index (point -> images that see it): for each image i, the
// shared counts with every j > i are accumulated in a dense counter row from the index lists, so
// the cost is O(sum over points of |images seeing it|^2 / 2), never O(images^2 * points). Images
// are processed in parallel. `optical_axes_in_world` holds one unit vector per image. Output sorted
// by (image1, image2).
std::vector<PairCandidate> ComputeCandidatePairs(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world, const OverlapOptions& options,
    const std::function<void()>& on_image_done = {});

// For each image i, the sorted images j > i whose camera centre lies within `radius` of i's
// (PCL kd-tree radius search; the distance test is <= radius).
std::vector<std::vector<uint32_t>> NearbyCameras(
    const std::vector<Eigen::Vector3d>& camera_centres_in_world, double radius,
    int num_threads = 0);

// Candidate pairs among nearby cameras only: the kd-tree gives each image its neighbours within
// options.max_camera_distance, and each such pair's shared count comes from probing the other
// image's ids in a bitmap of this image's set. The cost is O(sum over neighbour pairs of |V_j|) and
// the memory that of the sets, the neighbour lists and one bitmap over the point ids per thread, so
// it grows with the camera density within the bound, not with how many images see a point (the
// inverted index's |images seeing a point|^2). The result equals ComputeCandidatePairs' restricted
// to those pairs; which one is faster depends on the bound (docs/benchmarks.md).
std::vector<PairCandidate> ComputeCandidatePairsNearby(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world,
    const std::vector<Eigen::Vector3d>& camera_centres_in_world, const OverlapOptions& options,
    const std::function<void()>& on_image_done = {});

// The same result by sorted-set intersection of every pair (a reference for tests and benchmarks).
std::vector<PairCandidate> ComputeCandidatePairsNaive(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world, const OverlapOptions& options);

}  // namespace xvc
