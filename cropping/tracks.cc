#include "cropping/tracks.h"

#include <algorithm>
#include <cmath>

namespace xvc {

bool IsHeldOutTrack(int64_t point_id, double holdout_share) {
  if (holdout_share <= 0) return false;
  if (holdout_share >= 1) return true;
  // SplitMix64 finaliser: a fixed, well-mixed hash, so ids in order are not held out in runs.
  uint64_t z = static_cast<uint64_t>(point_id) + 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return static_cast<double>(z >> 11) * 0x1.0p-53 < holdout_share;
}

void NormaliseObservations(std::vector<Observation>* observations) {
  std::stable_sort(
      observations->begin(), observations->end(),
      [](const Observation& a, const Observation& b) { return a.point_id < b.point_id; });
  observations->erase(std::unique(observations->begin(), observations->end(),
                                  [](const Observation& a, const Observation& b) {
                                    return a.point_id == b.point_id;
                                  }),
                      observations->end());
}

SharedTracks ShareTracks(const std::vector<Observation>& image1,
                         const std::vector<Observation>& image2, double holdout_share) {
  SharedTracks result;
  size_t i = 0, j = 0;
  while (i < image1.size() && j < image2.size()) {
    if (image1[i].point_id < image2[j].point_id) {
      ++i;
    } else if (image2[j].point_id < image1[i].point_id) {
      ++j;
    } else {
      const Correspondence c{image1[i].pixel, image2[j].pixel, MatchKind::kTrack};
      (IsHeldOutTrack(image1[i].point_id, holdout_share) ? result.held_out : result.fit)
          .push_back(c);
      ++i;
      ++j;
    }
  }
  return result;
}

CropTrackScore ScoreCropWithTracks(const std::vector<Observation>& evaluation1,
                                   const std::vector<Correspondence>& evaluation_matches,
                                   const CropRect& rect1, const CropRect& rect2) {
  CropTrackScore score;
  for (const Observation& o : evaluation1)
    if (rect1.Contains(o.pixel)) ++score.in_crop1;
  for (const Correspondence& c : evaluation_matches) {
    if (!rect1.Contains(c.pixel1)) continue;
    ++score.covisible;
    if (rect2.Contains(c.pixel2)) ++score.inside_crop2;
  }
  return score;
}

std::string TrackVetoOptions::Check() const {
  if (min_observations < 1 || min_covisible < 1)
    return "track veto: min_observations and min_covisible must be >= 1";
  if (!(min_covisible_share >= 0 && min_covisible_share <= 1) ||
      !(min_inside_share >= 0 && min_inside_share <= 1) ||
      !(min_projected_inside_share >= 0 && min_projected_inside_share <= 1))
    return "track veto: min_covisible_share, min_inside_share and min_projected_inside_share "
           "must be in [0, 1]";
  return "";
}

std::string TrackVeto(const CropTrackScore& fit_score, const TrackVetoOptions& options,
                      const CropTrackScore* projected_fit_score) {
  if (!options.enabled || fit_score.in_crop1 < options.min_observations) return "";
  if (fit_score.covisible < options.min_covisible_share * fit_score.in_crop1)
    return "tracks not seen in image 2";
  if (fit_score.covisible >= options.min_covisible &&
      fit_score.inside_crop2 < options.min_inside_share * fit_score.covisible)
    return "tracks outside crop 2";
  if (options.projected && projected_fit_score &&
      projected_fit_score->covisible >= options.min_covisible &&
      projected_fit_score->inside_crop2 <
          options.min_projected_inside_share * projected_fit_score->covisible)
    return "points project outside crop 2";
  return "";
}

MatchAgreement AgreeWithTracks(const std::vector<Correspondence>& matches,
                               const std::vector<Correspondence>& tracks, double radius1_px,
                               double tolerance2_px) {
  MatchAgreement agreement;
  if (tracks.empty()) return agreement;
  // Tracks bucketed on a grid of radius-sized cells of image 1.
  const double cell = std::max(1.0, radius1_px);
  std::vector<std::pair<int64_t, size_t>> keys(tracks.size());
  auto key = [&](double x, double y) {
    return (static_cast<int64_t>(std::floor(y / cell)) << 32) ^
           static_cast<int64_t>(static_cast<uint32_t>(static_cast<int32_t>(std::floor(x / cell))));
  };
  for (size_t k = 0; k < tracks.size(); ++k)
    keys[k] = {key(tracks[k].pixel1.x(), tracks[k].pixel1.y()), k};
  std::sort(keys.begin(), keys.end());
  for (const Correspondence& m : matches) {
    const Correspondence* nearest = nullptr;
    double best = radius1_px * radius1_px;
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        const int64_t k = key(m.pixel1.x() + dx * cell, m.pixel1.y() + dy * cell);
        auto it = std::lower_bound(keys.begin(), keys.end(), std::make_pair(k, size_t{0}));
        for (; it != keys.end() && it->first == k; ++it) {
          const double d = (tracks[it->second].pixel1 - m.pixel1).cast<double>().squaredNorm();
          if (d <= best) {
            best = d;
            nearest = &tracks[it->second];
          }
        }
      }
    }
    if (!nearest) continue;
    ++agreement.checkable;
    if ((nearest->pixel2 - m.pixel2).cast<double>().norm() <= tolerance2_px) ++agreement.correct;
  }
  return agreement;
}

}  // namespace xvc
