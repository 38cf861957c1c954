#pragma once
// SfM tracks as correspondences and as held-out truth for crop pairs.
//
// An SfM model (COLMAP images.txt / images.bin POINTS2D, kapture observations + keypoints) says
// which 2D points of which images observe the same 3D point. Two observations of one 3D point in
// two images are a verified correspondence that no image matcher produced: bundle adjustment
// accepted them with a small reprojection error. They serve two purposes here:
// - as a correspondence source for the crop fit (`kind = kTrack`), and
// - as held-out truth: a deterministic part of the 3D points (chosen by a hash of the point id, so
//   the same points in every pair and on every run) is never given to the fit; the crops are then
//   scored on them (ScoreCropWithTracks).
//
// Pixels follow COLMAP's convention (upper-left corner (0, 0), pixel centres at +0.5).

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "cropping/crops.h"

namespace xvc {

// One 2D observation of a 3D point.
struct Observation {
  Eigen::Vector2f pixel;
  int64_t point_id = 0;
};

// True when the 3D point is held out of the fit: a fixed hash of its id below `holdout_share`.
// The same ids are held out for every pair, every image and every run.
bool IsHeldOutTrack(int64_t point_id, double holdout_share);

// Sorts observations by point id and keeps one observation per point id (the first), as an image
// observes a 3D point at most once in a valid model.
void NormaliseObservations(std::vector<Observation>* observations);

struct SharedTracks {
  std::vector<Correspondence> fit;       // tracks given to the fit (kind kTrack)
  std::vector<Correspondence> held_out;  // tracks kept for scoring (kind kTrack)
  int num_shared() const { return static_cast<int>(fit.size() + held_out.size()); }
};

// The 3D points both images observe, as correspondences, split by IsHeldOutTrack. Both inputs must
// be normalised (sorted by point id, unique).
SharedTracks ShareTracks(const std::vector<Observation>& image1,
                         const std::vector<Observation>& image2, double holdout_share);

// A crop pair scored on SfM observations (the truth the fit did not see):
// - in_crop1: evaluation observations of image 1 inside crop 1;
// - covisible: those whose 3D point image 2 observes too;
// - inside_crop2: those whose image-2 observation lies inside crop 2.
// precision = inside_crop2 / covisible (none when covisible is 0); covisible_share =
// covisible / in_crop1 bounds what any crop 2 can reach on a sparse model.
struct CropTrackScore {
  int in_crop1 = 0, covisible = 0, inside_crop2 = 0;
  std::optional<double> precision() const {
    if (covisible == 0) return std::nullopt;
    return static_cast<double>(inside_crop2) / covisible;
  }
  std::optional<double> covisible_share() const {
    if (in_crop1 == 0) return std::nullopt;
    return static_cast<double>(covisible) / in_crop1;
  }
};

// `evaluation1`: the image-1 observations used for scoring (all of them, or only the held-out
// ones when tracks were a fit source); `evaluation_matches`: those of them image 2 also observes,
// as correspondences.
CropTrackScore ScoreCropWithTracks(const std::vector<Observation>& evaluation1,
                                   const std::vector<Correspondence>& evaluation_matches,
                                   const CropRect& rect1, const CropRect& rect2);

// The SfM model as a veto on a crop (fit on image matches, which repeated domes and windows fool):
// scored on the tracks the fit may use (never the held-out ones, which stay an honest measure),
// a crop is rejected when crop 1 holds at least `min_observations` observations of image 1 and
// - fewer than `min_covisible_share` of them are 3D points image 2 observes at all ("tracks not
//   seen in image 2": crop 2 then shows something else than crop 1, e.g. another dome), or
// - at least `min_covisible` are, and under `min_inside_share` of those lie inside crop 2
//   ("tracks outside crop 2": crop 2 is misplaced).
// A crop with fewer observations is not judged (a sparse model says too little there).
// With `projected` (where the model's 3D points and image 2's pose are known), the same fit
// observations, co-visible or not, are also judged by their points projected into image 2: when
// at least `min_covisible` of them are in view of image 2 and under `min_projected_inside_share`
// of those project inside crop 2, the crop is rejected ("points project outside crop 2"). Many more
// points than the co-visible tracks on large photos, where a crop holds a handful of those.
struct TrackVetoOptions {
  bool enabled = true;
  int min_observations = 10;
  double min_covisible_share = 0.05;
  int min_covisible = 4;
  double min_inside_share = 0.5;
  bool projected = true;
  double min_projected_inside_share = 0.5;
  std::string Check() const;
};

// "" to keep the crop, else the reason. `fit_score`: ScoreCropWithTracks over image 1's fit
// observations and the fit tracks; `projected_fit_score` (may be null): over the same
// observations and their points' projections into image 2.
std::string TrackVeto(const CropTrackScore& fit_score, const TrackVetoOptions& options,
                      const CropTrackScore* projected_fit_score = nullptr);

// How many image-matching correspondences the SfM tracks confirm: a match is checkable when an
// image-1 observation of a 3D point that image 2 also observes lies within `radius1_px` of its
// image-1 end, and correct when its image-2 end lies within `tolerance2_px` of that point's image-2
// observation.
struct MatchAgreement {
  int checkable = 0, correct = 0;
  double share() const { return checkable ? static_cast<double>(correct) / checkable : 0.0; }
};
MatchAgreement AgreeWithTracks(const std::vector<Correspondence>& matches,
                               const std::vector<Correspondence>& tracks, double radius1_px,
                               double tolerance2_px);

}  // namespace xvc
