#pragma once
// Crop generation per pair (CroCo v2, Sec. 3.1): grids of square crops in image 1 at several sizes;
// for each, a robust similarity fit (centre, scale and a free in-plane rotation, with Ceres) of the
// correspondences falling in the crop; crop 2 is the axis-aligned square in image 2 centred on the
// image of crop 1's centre with the fitted side, and its rotation is the quarter turn nearest to
// the fitted angle (the release format stores quarter turns only; the residual rotation, at most 45
// degrees, stays in the pixels). The kept crops are the most consistent ones that do not overlap in
// image 1.
//
// Frames and units: pixel positions follow COLMAP's convention (the upper-left image corner is
// (0, 0), pixel centres at +0.5); crop rectangles are integer pixel bounds [left, right) x
// [top, bottom), as PIL's Image.crop and naver/croco's crops_release.txt use them.

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

namespace xvc {

// Where a correspondence comes from. Verified evidence (everything but kDensified) gates a pair.
enum class MatchKind : uint8_t {
  kVerified,   // image matching, geometrically verified (fundamental-matrix RANSAC inlier)
  kDensified,  // image matching, added by guided densification (locally checked, not verified)
  kTrack,      // two observations of one SfM 3D point
  kDepth,      // reprojected through depth from a mesh (occlusion-checked)
};

// A correspondence between two images, pixel positions in each. `weight` (0, 1] is how much it
// counts in a crop's fit, its inlier share, support and second placement: 1 but for image matches
// from a repeated pattern (see ImageMatchingOptions::twin_ratio).
struct Correspondence {
  Eigen::Vector2f pixel1, pixel2;
  MatchKind kind = MatchKind::kVerified;
  float weight = 1.0f;
};

struct CropRect {
  int left = 0, top = 0, right = 0, bottom = 0;  // pixels, right and bottom exclusive

  int width() const { return right - left; }
  int height() const { return bottom - top; }
  bool Contains(const Eigen::Vector2f& pixel) const {
    return pixel.x() >= left && pixel.x() < right && pixel.y() >= top && pixel.y() < bottom;
  }
  bool Overlaps(const CropRect& other) const {
    return left < other.right && other.left < right && top < other.bottom && other.top < bottom;
  }
  bool InsideImage(int image_width, int image_height) const {
    return left >= 0 && top >= 0 && right <= image_width && bottom <= image_height && width() > 0 &&
           height() > 0;
  }
  bool operator==(const CropRect&) const = default;
};

struct CropOptions {
  // Side of the crops in image 1, in source pixels: one size. 0 = the sizes in `crop_shares`.
  int crop_size_px = 0;
  // Crop sides in image 1 as shares of the shorter image side; every size gets its own grid. One
  // size wins ties in consistency (`size_preference`), the others fill what is left, so a pair
  // yields more crops than one size's non-overlapping ceiling (4 on 4:3 images at 0.5).
  std::vector<double> crop_shares = {0.5, 0.35, 0.25};
  // Large photos: below the smallest share's side, further grids down to this side in source
  // pixels (sides evenly spaced in log, each at least 0.7 of the one before), where the smallest
  // share's side exceeds it by more than 20 % (0 = the shares only). 256 = the extracted size, so
  // such a crop 1 is cut at the photo's own resolution, not upsampled (crop 2 follows the fit).
  int smallest_crop_px = 256;
  // Which of two overlapping crops of one consistency band wins. "smallest-unscaled": the
  // smallest side of at least smallest_crop_px (cut at the photo's resolution, the most crop pairs
  // per image pair), then larger ones, then the sides under smallest_crop_px, largest first (so
  // on images too small for it, the largest crops win, as with "larger"). "larger": the larger.
  std::string size_preference = "smallest-unscaled";
  // Which of two overlapping crops of one band and side wins. "fewest-conflicts": the one
  // overlapping the fewest candidates still open (crops at the edges of the overlap first, so more
  // fit: a greedy maximum independent set). "consistency": the larger inlier share.
  std::string packing = "consistency";
  // Grid stride as a share of the crop side: 0.25 tries 4 positions per crop width.
  double grid_stride_share = 0.25;
  // Robust fit: Cauchy loss scale and inlier threshold, as shares of the crop-2 side.
  double loss_scale_share = 0.05;
  double inlier_threshold_share = 0.1;
  // Rejections: too few correspondences in crop 1, too small an inlier share, a size change between
  // the two crops beyond this factor either way.
  int min_support = 12;
  double min_inlier_share = 0.6;
  double max_scale_change = 3.0;
  // A crop 2 that leaves image 2 by at most this share of its side is moved inside.
  double max_shift_share = 0.1;
  // The pair is skipped below this many correspondences in all, or below this many verified ones
  // (tracks, verified matches, depth; densified matches do not count: on a pair with a wrong
  // fundamental matrix they are many and wrong).
  int min_pair_correspondences = 30;
  int min_verified_correspondences = 30;
  int max_crops_per_pair = 0;  // 0 = as many as fit without overlap
  // The robust fit uses at most this many of a crop's correspondences (evenly spread).
  int max_fit_correspondences = 400;
  // Repeated structure: a crop is rejected as ambiguous when the correspondences its fit leaves
  // out place crop 2 elsewhere (at least half a side away) with at least this share of the fit's
  // inliers (0 = no such test).
  double max_second_placement_share = 0.5;

  std::string Check() const;
};

struct CropPair {
  CropRect rect1, rect2;
  int rotation_deg = 0;    // multiple of 90, crop 2 is turned by it (counter-clockwise) to match
  double angle_deg = 0;    // the fitted in-plane rotation (pixel2 ~ s R(angle) pixel1 + t, y down)
  double quality = 0;      // inlier share of the fit
  int support = 0;         // correspondences inside crop 1
  double scale = 1;        // side 2 / side 1 as fitted (before rounding)
  double true_share = -1;  // ground truth (see ground_truth.h), < 0 when unknown
  // The sum of the weights of the correspondences inside crop 1 (what min_support applies to).
  double weighted_support = 0;
};

struct PairCrops {
  std::vector<CropPair> crops;
  int rotation_deg = 0;              // the most common quarter turn among the crops
  double rotation_estimate_deg = 0;  // the pair's in-plane rotation (similarity RANSAC)
  int num_correspondences = 0;
  int num_verified = 0;  // correspondences that are verified evidence (not densified)
  std::string
      skip_reason;  // "" when the pair yielded crops; else why not (a short, countable text)
  // Candidate rejections by reason, over the grids of every size (for the statistics); the
  // accepted candidates that overlap a better one are `overlapping`.
  int candidates = 0, rejected_support = 0, rejected_inliers = 0, rejected_ambiguous = 0,
      rejected_scale = 0, rejected_outside = 0, overlapping = 0;
  // Crops that fit and would have been kept but failed a CropVeto, by its reason; the next-best
  // candidates take their place.
  std::map<std::string, int> vetoed;
  // "N candidates: a short of support, b inconsistent, ..." (adds up to `candidates`).
  std::string CandidateCounts() const;
};

// naver/croco's rule: an angle within [-60, 60] degrees is no rotation; any other is rounded to the
// nearest multiple of 90 (result in {0, 90, 180, 270}).
int SnapRotationDeg(double angle_deg);

// The rotation of crop 1 relative to crop 2 when crop 2 is SnapRotationDeg(rotation_deg) relative
// to crop 1: what a crop pair's rotation becomes when its two images swap places.
int InverseQuarterTurn(int rotation_deg);

// The quarter turn (0, 90, 180, 270) nearest to an angle; the residual is at most 45 degrees.
int NearestQuarterTurnDeg(double angle_deg);

// The in-plane rotation phi of image 2 relative to image 1 (pixel2 ~ s R(phi) pixel1 + t, y down),
// by a RANSAC similarity fit; 0 with fewer than 3 correspondences.
double EstimateInPlaneRotationDeg(const std::vector<Correspondence>& correspondences);

// The crop sides in image 1 for an image of this size, largest first, distinct.
std::vector<int> CropSidesPx(const CropOptions& options, int width1, int height1);

// Fits the square in image 2 that matches `rect1` given the correspondences inside it, starting
// from the in-plane rotation `rotation_prior_deg` (the pair's estimate); returns false with
// `reason` set when rejected ("support", "inliers", "ambiguous", "scale", "outside").
bool FitMatchingCrop(const std::vector<Correspondence>& inside, const CropRect& rect1,
                     double rotation_prior_deg, int width2, int height2, const CropOptions& options,
                     CropPair* crop, std::string* reason);

// A check a fitted crop must pass besides its fit (the SfM model's tracks, the crop's content; see
// tracks.h and content.h): "" keeps it, anything else is the reason it is dropped (short and
// countable, e.g. "featureless").
using CropVeto = std::function<std::string(const CropPair&)>;

// The whole per-pair procedure. `veto` (may be empty) is asked about each crop in the order of
// preference, before it is kept; a vetoed crop frees its place for the next candidate. A pair
// whose every crop is vetoed is skipped with the most frequent veto reason.
PairCrops GenerateCrops(const std::vector<Correspondence>& correspondences, int width1, int height1,
                        int width2, int height2, const CropOptions& options,
                        const CropVeto& veto = nullptr);

}  // namespace xvc
