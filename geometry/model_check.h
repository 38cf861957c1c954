#pragma once
// Sanity checks of a reconstructed sparse model, for what its reprojection error cannot show.
//
// COLMAP's incremental mapper occasionally (its RANSAC is seeded per run) starts from an
// ill-conditioned initial pair and grows a model whose 3D points sit within a hair of a camera
// centre: sub-pixel reprojection errors, photos registered, and a scene of no size. Seen on ten
// photos of one landmark: two cameras 1e-3 model units apart with every point 1e-4 in front of
// them, the third camera 10 units away with a focal length of 16 million pixels. Mined as it is,
// such a model yields pairs of no overlap and crops of nothing.

#include "geometry/colmap.h"

namespace xvc {

// The share of the model's 3D points that lie less than `max_depth_share` times the median
// distance between camera centres (over at most 400 images, evenly spaced in id order) in front of
// a camera observing them. Healthy models of real photos: 0 (ten photos of a landmark, four of a
// room); the collapsed model above: 1. NaN with fewer than two images, no points, or every camera
// at one place (a panorama, nothing to compare depths with).
double CollapsedPointShare(const ColmapModel& model, double max_depth_share = 1e-3);

// Above it, a model counts as collapsed.
inline constexpr double kMaxCollapsedPointShare = 0.2;

}  // namespace xvc
