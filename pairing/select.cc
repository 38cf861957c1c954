#include "pairing/select.h"

#include <algorithm>
#include <numeric>

#include "geometry/error.h"

namespace xvc {
namespace {

// True when pair a ranks before pair b: higher score, then lower (image1, image2).
bool RanksBefore(const PairCandidate& a, const PairCandidate& b) {
  if (a.score != b.score) return a.score > b.score;
  if (a.image1 != b.image1) return a.image1 < b.image1;
  return a.image2 < b.image2;
}

// Marks the picked pair's images and their high-IoU neighbours as discarded.
void Discard(const PairCandidate& picked, const std::vector<std::vector<uint32_t>>& high_iou_neighbours,
             std::vector<char>* discarded) {
  for (uint32_t image : {picked.image1, picked.image2}) {
    (*discarded)[image] = 1;
    for (uint32_t neighbour : high_iou_neighbours[image]) (*discarded)[neighbour] = 1;
  }
}

std::vector<std::vector<uint32_t>> HighIouNeighbours(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                                     double suppress_iou) {
  std::vector<std::vector<uint32_t>> neighbours(num_images);
  for (const PairCandidate& p : pairs) {
    XVC_CHECK(p.image1 < num_images && p.image2 < num_images, "pair image index out of range");
    if (p.iou > suppress_iou) {
      neighbours[p.image1].push_back(p.image2);
      neighbours[p.image2].push_back(p.image1);
    }
  }
  return neighbours;
}

}  // namespace

std::string SelectionOptions::Check() const {
  if (!(suppress_iou >= 0 && suppress_iou <= 1)) return "suppress_iou must be in [0, 1], got " + std::to_string(suppress_iou);
  if (!(min_score >= -1 && min_score <= 1)) return "min_score must be in [-1, 1], got " + std::to_string(min_score);
  return "";
}

std::vector<size_t> SelectDiversePairs(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                       const SelectionOptions& options) {
  const auto neighbours = HighIouNeighbours(num_images, pairs, options.suppress_iou);
  // Only pairs above the threshold can ever be picked: leave the rest out of the heap.
  std::vector<size_t> heap;
  heap.reserve(pairs.size());
  for (size_t k = 0; k < pairs.size(); ++k) if (pairs[k].score > options.min_score) heap.push_back(k);
  auto heap_less = [&pairs](size_t a, size_t b) { return RanksBefore(pairs[b], pairs[a]); };
  std::make_heap(heap.begin(), heap.end(), heap_less);
  std::vector<char> discarded(num_images, 0);
  std::vector<size_t> selected;
  while (!heap.empty()) {
    std::pop_heap(heap.begin(), heap.end(), heap_less);
    const size_t k = heap.back();
    heap.pop_back();
    const PairCandidate& p = pairs[k];
    if (discarded[p.image1] || discarded[p.image2]) continue;  // lazy deletion
    selected.push_back(k);
    Discard(p, neighbours, &discarded);
  }
  return selected;
}

std::vector<size_t> SelectDiversePairsBruteForce(uint32_t num_images, const std::vector<PairCandidate>& pairs,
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

}  // namespace xvc
