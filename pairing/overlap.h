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

// The same result by sorted-set intersection of every pair (a reference for tests and benchmarks).
std::vector<PairCandidate> ComputeCandidatePairsNaive(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world, const OverlapOptions& options);

}  // namespace xvc
