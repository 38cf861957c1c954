#include "pairing/select.h"

#include <tbb/parallel_sort.h>

#include <algorithm>
#include <numeric>
#include <random>

#include "geometry/error.h"

namespace xvc {
namespace {

// True when pair a ranks before pair b: higher score, then lower (image1, image2).
bool RanksBefore(const PairCandidate& a, const PairCandidate& b) {
  if (a.score != b.score) return a.score > b.score;
  if (a.image1 != b.image1) return a.image1 < b.image1;
  return a.image2 < b.image2;
}

// Per-image lists of the images with IoU above the suppression threshold, in CSR form (offsets +
// ids).
struct NeighbourLists {
  std::vector<uint32_t> offsets, ids;
};

NeighbourLists HighIouNeighbours(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                 double suppress_iou) {
  NeighbourLists lists;
  lists.offsets.assign(static_cast<size_t>(num_images) + 1, 0);
  for (const PairCandidate& p : pairs) {
    XVC_CHECK(p.image1 < num_images && p.image2 < num_images, "pair image index out of range");
    if (p.iou > suppress_iou) {
      ++lists.offsets[p.image1 + 1];
      ++lists.offsets[p.image2 + 1];
    }
  }
  for (size_t i = 1; i < lists.offsets.size(); ++i) lists.offsets[i] += lists.offsets[i - 1];
  lists.ids.resize(lists.offsets.back());
  std::vector<uint32_t> cursor(lists.offsets.begin(), lists.offsets.end() - 1);
  for (const PairCandidate& p : pairs) {
    if (p.iou > suppress_iou) {
      lists.ids[cursor[p.image1]++] = p.image2;
      lists.ids[cursor[p.image2]++] = p.image1;
    }
  }
  return lists;
}

// A compact copy of what ranking needs, so the sort touches 16 contiguous bytes per pair.
struct RankKey {
  float score;
  uint32_t image1, image2, index;
};

}  // namespace

std::string SelectionOptions::Check() const {
  if (!(suppress_iou >= 0 && suppress_iou <= 1))
    return "suppress_iou must be in [0, 1], got " + std::to_string(suppress_iou);
  if (!(min_score >= -1 && min_score <= 1))
    return "min_score must be in [-1, 1], got " + std::to_string(min_score);
  return "";
}

std::vector<size_t> SelectDiversePairs(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                       const SelectionOptions& options) {
  const NeighbourLists neighbours = HighIouNeighbours(num_images, pairs, options.suppress_iou);
  // Scores never change while selecting, so the order in which a max-heap would pop the pairs is
  // their sorted order: one (parallel) sort of compact keys, then a single sweep that skips pairs
  // whose image is already discarded (lazy deletion). Only pairs above the threshold can ever be
  // picked.
  std::vector<RankKey> keys;
  keys.reserve(pairs.size());
  for (size_t k = 0; k < pairs.size(); ++k) {
    if (pairs[k].score > options.min_score)
      keys.push_back({pairs[k].score, pairs[k].image1, pairs[k].image2, static_cast<uint32_t>(k)});
  }
  XVC_CHECK(pairs.size() < (size_t(1) << 32), "at most 2^32 candidate pairs per scene");
  tbb::parallel_sort(keys.begin(), keys.end(), [](const RankKey& a, const RankKey& b) {
    if (a.score != b.score) return a.score > b.score;
    if (a.image1 != b.image1) return a.image1 < b.image1;
    return a.image2 < b.image2;
  });
  std::vector<char> discarded(num_images, 0);
  uint32_t num_discarded = 0;
  auto discard = [&](uint32_t image) {
    num_discarded += !discarded[image];
    discarded[image] = 1;
  };
  std::vector<size_t> selected;
  for (const RankKey& key : keys) {
    if (discarded[key.image1] || discarded[key.image2]) continue;  // lazy deletion
    selected.push_back(key.index);
    for (uint32_t image : {key.image1, key.image2}) {
      discard(image);
      for (uint32_t n = neighbours.offsets[image]; n < neighbours.offsets[image + 1]; ++n)
        discard(neighbours.ids[n]);
    }
    if (num_discarded + 1 >= num_images) break;  // no two images left
  }
  return selected;
}

std::vector<size_t> SelectDiversePairsBruteForce(uint32_t num_images,
                                                 const std::vector<PairCandidate>& pairs,
                                                 const SelectionOptions& options) {
  std::vector<char> discarded(num_images, 0);
  std::vector<size_t> selected;
  while (true) {
    size_t best = pairs.size();
    for (size_t k = 0; k < pairs.size(); ++k) {
      const PairCandidate& p = pairs[k];
      if (discarded[p.image1] || discarded[p.image2]) continue;
      if (best == pairs.size() || RanksBefore(p, pairs[best])) best = k;
    }
    if (best == pairs.size() || !(pairs[best].score > options.min_score)) break;
    selected.push_back(best);
    const PairCandidate& picked = pairs[best];
    for (uint32_t image : {picked.image1, picked.image2}) discarded[image] = 1;
    for (const PairCandidate& p : pairs) {
      if (p.iou <= options.suppress_iou) continue;
      for (uint32_t image : {picked.image1, picked.image2}) {
        if (p.image1 == image) discarded[p.image2] = 1;
        if (p.image2 == image) discarded[p.image1] = 1;
      }
    }
  }
  return selected;
}

std::vector<size_t> SelectRandomPairs(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                      size_t count, uint64_t seed) {
  std::vector<size_t> order;
  for (size_t k = 0; k < pairs.size(); ++k)
    if (pairs[k].score >= 0 && pairs[k].image1 < num_images && pairs[k].image2 < num_images)
      order.push_back(k);
  std::mt19937_64 random(seed);
  for (size_t k = order.size(); k > 1; --k) std::swap(order[k - 1], order[random() % k]);
  std::vector<char> used(num_images, 0);
  std::vector<size_t> drawn;
  for (size_t k : order) {
    if (drawn.size() >= count) break;
    const PairCandidate& p = pairs[k];
    if (used[p.image1] || used[p.image2]) continue;
    used[p.image1] = used[p.image2] = 1;
    drawn.push_back(k);
  }
  return drawn;
}

}  // namespace xvc
