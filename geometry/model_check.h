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

// The median depth of the model's 3D points (in the first camera of each track) as a share of the
// largest distance between two camera centres (over at most 400 images, as above). A model can
// collapse away from every camera centre too: seen on the same ten photos, four cameras within
// 3e-3 units of each other, a fifth 10 units away, and all 82 points within 1e-4 of the four, at a
// depth of 5e-4: 5e-5 of the camera extent (CollapsedPointShare, against the median spacing 3e-3,
// says 0). Healthy models: 1.7 (the landmark), about 1 for the rings below. NaN as above.
double PointDepthShareOfCameraExtent(const ColmapModel& model);

// Below it, a model counts as collapsed: a scene a thousand times smaller than the distances its
// cameras were taken from.
inline constexpr double kMinPointDepthShareOfCameraExtent = 1e-3;

}  // namespace xvc
