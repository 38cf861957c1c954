#pragma once
// Quasi-dense matching in the manner of DeepMatching (Revaud, Weinzaepfel, Harchaoui and Schmid,
// "DeepMatching: hierarchical deformable dense matching", IJCV 2016), the matcher CroCo v2 cuts
// its MegaDepth crops with; reimplemented here from the paper's description:
// - every pixel gets a histogram of its gradient orientations (8 bins and a constant ninth for flat
//   areas), smoothed; an atomic patch of 4x4 pixels is described by its 16 histograms;
// - level 0: the correlation of each atomic patch of image 1 (every 4 px) with the 4x4 patches of
//   image 2 (every 2 px);
// - level k: a patch of side 4 * 2^k is the four quadrant patches of the level below; its map is
//   the mean of theirs, each max-pooled over 3x3 cells (so each quadrant may move a little on its
//   own: the deformation) and shifted by the quadrant's offset, then raised to a power (the
//   rectification); from level 2 on the maps are subsampled by 2;
// - matches: each top-level patch's best position is traced back down through the pooling argmax
//   to the level-1 patches (side 8); each level-1 patch of image 1 keeps its best-scoring match.
//   Max pooling makes plateaus of equal maxima where the quadrants agree exactly (a view warped
//   onto the other), so ties go to the centre, and each match is finally moved, within 3x3 cells,
//   to where its four atomic patches' unpooled correlations add up the most (not in the paper:
//   without it, a view matched with itself came out one cell, 2 px, off at most positions).
// - a reverse pass (image 2 to image 1) keeps the matches both directions agree on.
// What is not from the paper: the maps are computed on images reduced to a longer side of
// `max_side_px` (memory grows as the fourth power of the side); instead of the paper's search over
// scales and rotations, DeepMatchWarped also matches image 2 aligned to image 1 by a given
// similarity (the caller verifies the matches with the pair's epipolar geometry and its crop fit).

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace xvc {

struct DeepMatchingOptions {
  int max_side_px = 256;  // images are matched at most this large (longer side, pixels; <= 384)
  int levels = 5;         // aggregation levels above the atomic patches (top side 4 * 2^k)
  double rectification = 1.4;  // power applied to every aggregated map
  double flat_share = 0.3;     // the ninth histogram bin, as a share of the mean gradient
  // The reverse pass (image 2 to image 1): a match is kept when the reverse match of the image-2
  // patch nearest its end comes back within this many 4-px cells (matching size) of its start;
  // 0 = no reverse pass (half the time).
  double reciprocal_cells = 1.5;
  // Matches traced from a top-level correlation under this are dropped (0..1; 0 = keep all).
  double min_score = 0;
  std::string Check() const;
};

struct DenseMatch {
  Eigen::Vector2f pixel1, pixel2;  // input-image pixels (OpenCV convention: centres at integers)
  float score = 0;                 // the top-level correlation it was traced from (0..1)
};

// Matches between two 8-bit grey images; one per level-1 patch (8x8 at the matching size, every 4
// px) of image 1 at most. Memory: about 12 bytes per pair of cells, (pixels of image 1 / 16) *
// (pixels of image 2 / 4) at the matching size (~0.45 GB for two 256x192 images, measured).
std::vector<DenseMatch> DeepMatch(const cv::Mat& grey1, const cv::Mat& grey2,
                                  const DeepMatchingOptions& options);

// DeepMatching follows small deformations only (its pooling), not an in-plane rotation or a scale
// change of the whole view (the paper searches over rotations and scales of image 2). Here each
// of `image2_from_image1` (2x3 affine maps of input pixels, e.g. identity and the similarity the
// pair's verified matches fit) gives one DeepMatch: image 2 warped into image 1's frame (image 1's
// size; the identity is no warp at all) so that the warped image's pixel x samples image 2 at
// A x. Matches are mapped back to image 2's pixels, those landing outside it dropped, and each
// image-1 position keeps its best-scoring match over the warps.
std::vector<DenseMatch> DeepMatchWarped(
    const cv::Mat& grey1, const cv::Mat& grey2,
    const std::vector<Eigen::Matrix<double, 2, 3>>& image2_from_image1,
    const DeepMatchingOptions& options);

}  // namespace xvc
