#pragma once
// CroCo v2's greedy diverse pair selection (Sec. 3.1): repeatedly take the highest-scoring
// remaining pair, keep it, then discard both of its images and every image whose IoU with either of
// them exceeds a threshold (0.75 in the paper), until no remaining pair scores above the minimum
// score.
//
// Ties are broken by the lower (image1, image2), so the result is deterministic.

#include <cstdint>
#include <string>
#include <vector>

#include "pairing/overlap.h"

namespace xvc {

struct SelectionOptions {
  double min_score = 0.1;      // stop when the best remaining pair's score is not above this
  double suppress_iou = 0.75;  // images with IoU above this to a selected image are discarded

  std::string Check() const;
};

// Indices into `pairs` of the selected pairs, in selection order. `num_images` bounds the image
// indices. Equivalent to a max-heap with lazy deletion, done as one parallel sort of compact
// (score, ids) keys and a single sweep: O(P log P), pairs whose image was discarded are skipped
// when reached, never rescanned. The suppression uses per-image neighbour lists (the IoU >
// suppress_iou rows, CSR).
std::vector<size_t> SelectDiversePairs(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                       const SelectionOptions& options);

// The control for the paper's claim that the selection matters (its pre-training ablation):
// `count` pairs drawn uniformly at random among the candidates whose score is not negative (any
// overlap: no score threshold, no suppression), each image in at most one drawn pair as in the
// greedy selection, so both see about as many distinct images. Deterministic for a seed (a
// Fisher-Yates shuffle with std::mt19937_64, which the standard fixes); fewer than `count` when
// the candidates run out. Indices into `pairs`, in draw order.
std::vector<size_t> SelectRandomPairs(uint32_t num_images, const std::vector<PairCandidate>& pairs,
                                      size_t count, uint64_t seed);

// The definition, executed literally: rescans all pairs after every pick. O(P * picks); for tests.
std::vector<size_t> SelectDiversePairsBruteForce(uint32_t num_images,
                                                 const std::vector<PairCandidate>& pairs,
                                                 const SelectionOptions& options);

}  // namespace xvc
