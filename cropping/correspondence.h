#pragma once
// Where the correspondences for crop generation come from:
// - geometry (ARKitScenes, rendered scenes): depth maps ray-cast from the scene mesh with Embree;
//   a pixel of image 1 back-projected with its depth, moved into camera 2 and kept when its depth
//   agrees with image 2's depth there (so occluded points are dropped);
// - image matching (any dataset, no geometry needed): SIFT keypoints spread over a grid of cells,
//   ratio-tested mutual nearest neighbours, verified by a RANSAC fundamental matrix, then
//   densified: each remaining keypoint of image 1 is predicted in image 2 by a similarity fitted to
//   its nearest verified neighbours (verified matches and, when given, SfM tracks) and matched
//   only among keypoints near that prediction and near its epipolar line. (Epipolar guidance alone
//   let repeated structure through: against SfM tracks about half of such matches were wrong.)
//   A densified match whose keypoint has near twins elsewhere in image 2 (a repeated window or
//   dome) counts less in the crop fit: weight 1 / (1 + twins).

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "cropping/crops.h"
#include "cropping/deep_matching.h"
#include "geometry/camera.h"
#include "geometry/embree_scene.h"
#include "geometry/pose.h"

namespace xvc {

// Camera z (metres) at each pixel centre ray-cast from the mesh, CV_32F, 0 where nothing is hit.
cv::Mat RenderDepthMap(const EmbreeScene& scene, const PinholeCamera& camera,
                       const Rigid3d& cam_from_world);

struct DepthCorrespondenceOptions {
  int stride_px = 4;                 // sample every stride-th pixel of image 1 in each direction
  double relative_tolerance = 0.02;  // depth agreement in image 2, share of the depth
  std::string Check() const;
};

// Correspondences from two depth maps and the poses (true matches, occlusion-aware).
std::vector<Correspondence> DepthCorrespondences(
    const cv::Mat& depth1_m, const PinholeCamera& camera1, const Rigid3d& cam1_from_world,
    const cv::Mat& depth2_m, const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
    const DepthCorrespondenceOptions& options);

// Where the true match of image-1 pixel (x, y) (integer pixel, centre at +0.5) falls in image 2,
// or false when it has no depth, leaves image 2 or is occluded there.
bool TrueMatch(const cv::Mat& depth1_m, const PinholeCamera& camera1,
               const Eigen::Matrix3d& rotation21, const Eigen::Vector3d& translation21,
               const cv::Mat& depth2_m, const PinholeCamera& camera2, int x, int y,
               double relative_tolerance, Eigen::Vector2f* pixel2);

struct ImageMatchingOptions {
  int grid_cols = 8, grid_rows = 6;  // keypoint spreading cells over image 1 and image 2
  int max_keypoints_per_cell = 150;  // strongest SIFT responses kept per cell
  double ratio = 0.8;                // Lowe's ratio test
  double ransac_threshold_px = 2.0;  // fundamental-matrix inlier distance
  bool densify = true;               // add guided matches (kind kDensified) to the verified ones
  double guided_ratio = 0.9;         // densification: relaxed ratio among the candidates
  double guided_epipolar_px = 2.0;   // densification: distance to the epipolar line
  // Densification: the prediction comes from this many nearest verified neighbours, all within
  // local_radius_share of image 2's longer side; candidates lie within guided_radius_share of it
  // from the prediction; the best descriptor (OpenCV SIFT, L2, norm about 512) must be closer than
  // guided_max_descriptor_distance.
  int local_neighbours = 8;
  double local_radius_share = 0.15;
  double guided_radius_share = 0.02;
  double guided_max_descriptor_distance = 250;
  // Repeated patterns: a match's twins are the image-2 keypoints among the `twin_neighbours`
  // nearest descriptors of its image-1 keypoint that lie outside the densification's search window
  // around its image-2 keypoint and whose descriptor distance is below the match's / twin_ratio;
  // the match's weight is 1 / (1 + twins). Lowe's ratio test leaves verified matches none (with
  // twin_ratio >= ratio), so this concerns densified ones, matched among local candidates only.
  // 0 = every weight 1.
  double twin_ratio = 0.8;
  int twin_neighbours = 4;
  int max_image_side_px = 1600;  // larger images are matched at reduced size
  // Affine simulations (ASIFT, Morel and Yu 2009): keypoints also detected on the image tilted by
  // sqrt(2)^k for k = 1..affine_max_tilt (k = 1: 5 views, 2: 10, 3: 18, the original included),
  // for wide viewpoint changes; the cost grows with the views. 0 = plain SIFT.
  int affine_max_tilt = 0;
  // Quasi-dense propagation: image-1 points every `quasi_dense_stride_px` (matched pixels; 0 = off)
  // with a grey-level standard deviation of at least quasi_dense_min_std in their patch, predicted
  // by the local affine map of their nearest verified neighbours (as the densification's, which
  // must agree), matched along the epipolar line within guided_radius_share of the prediction by
  // normalised cross-correlation of a (2 half + 1)^2 patch warped by that map: kept at a
  // correlation of at least quasi_dense_min_zncc that beats every position 3 px or more away by
  // quasi_dense_min_margin. Kind kDensified.
  int quasi_dense_stride_px = 0;
  int quasi_dense_half_window_px = 5;
  double quasi_dense_min_std = 4;
  double quasi_dense_min_zncc = 0.9;
  double quasi_dense_min_margin = 0.2;
  // Quasi-dense matching in the manner of DeepMatching (cropping/deep_matching.h): its matches
  // within deep_epipolar_share of image 2's longer side from their epipolar line (of the verified
  // SIFT matches' fundamental matrix) join as kind kDensified. Off by default.
  bool deep_matching = false;
  DeepMatchingOptions deep;
  double deep_epipolar_share = 0.01;
  // DeepMatching follows neither an in-plane rotation nor a scale change of the whole view. With
  // deep_align, the similarity the verified matches and anchors fit (RANSAC, inliers within 3 % of
  // image 2's longer side, at least 8 of them) is measured; where it turns by at least
  // deep_align_min_rotation_deg or scales by at least deep_align_min_scale_change either way,
  // DeepMatching also runs on image 2 warped into image 1's frame by it, and each image-1 position
  // keeps its best-scoring match of the two runs (DeepMatchWarped). 0 and 1 = always.
  bool deep_align = false;
  double deep_align_min_rotation_deg = 20;
  double deep_align_min_scale_change = 1.5;
  // DeepMatching's epipolar check uses the fundamental matrix the caller passes (MatchImages'
  // model_fundamental: the crop stage gives the SfM model's cameras' where tracks are used)
  // instead of the verified SIFT matches'.
  bool deep_model_epipolar = false;
  std::string Check() const;
};

struct ImageMatchingStats {
  int keypoints1 = 0, keypoints2 = 0, ratio_matches = 0, verified = 0, densified = 0;
  int with_twins = 0;  // matches weighted down for twins (ImageMatchingOptions::twin_ratio)
  int propagated = 0;  // matches added by quasi-dense propagation
  int deep = 0;        // matches added by DeepMatching (within the epipolar tolerance)
};

// Correspondences between two images (8-bit, grey or BGR) by image matching; `anchors` (original
// pixels, e.g. SfM tracks) join the verified matches as neighbours for the densification (and the
// DeepMatching alignment) and are not returned. `model_fundamental` (original pixels, x2^T F x1 =
// 0, e.g. FundamentalFromPoses of an SfM model's cameras) replaces the verified SIFT matches'
// fundamental matrix in DeepMatching's epipolar check with options.deep_model_epipolar: on wide
// baselines a dozen SIFT inliers leave that matrix loose.
std::vector<Correspondence> MatchImages(const cv::Mat& image1, const cv::Mat& image2,
                                        const ImageMatchingOptions& options,
                                        ImageMatchingStats* stats = nullptr,
                                        const std::vector<Correspondence>* anchors = nullptr,
                                        const Eigen::Matrix3d* model_fundamental = nullptr);

// Ground truth for a crop pair (rendered scenes, ARKitScenes with a mesh): the share of crop-1
// pixels whose true match lies inside crop 2 and is not occluded, over every `stride`-th pixel.
double TrueCropShare(const cv::Mat& depth1_m, const PinholeCamera& camera1,
                     const Rigid3d& cam1_from_world, const cv::Mat& depth2_m,
                     const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
                     const CropRect& rect1, const CropRect& rect2, int stride = 2,
                     double relative_tolerance = 0.02);

}  // namespace xvc
