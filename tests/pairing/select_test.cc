#include "pairing/select.h"

#include <gtest/gtest.h>

#include <random>
#include <set>

#include "tests/test_util.h"

namespace xvc {
namespace {

PairCandidate P(uint32_t i, uint32_t j, float iou, float score) { return {i, j, iou, 0.0f, score}; }

// A hand-checked instance: the best pair (0,1) goes first; image 2 has IoU 0.8 with image 1, so it
// is discarded and pair (2,3) cannot be taken although it scores next; (4,5) follows; (3,5) cannot
// (5 is used); (1,2) and (6,7) are not above the threshold.
TEST(GreedySelection, HandCheckedInstance) {
  const std::vector<PairCandidate> pairs = {P(0, 1, 0.5f, 0.9f), P(1, 2, 0.8f, 0.1f),
                                            P(2, 3, 0.4f, 0.8f), P(4, 5, 0.3f, 0.6f),
                                            P(3, 5, 0.3f, 0.5f), P(6, 7, 0.2f, 0.05f)};
  SelectionOptions options;
  options.min_score = 0.1;
  EXPECT_EQ(SelectDiversePairs(8, pairs, options), (std::vector<size_t>{0, 3}));
  options.suppress_iou = 0.9;  // now image 2 survives and (2,3) is taken second
  EXPECT_EQ(SelectDiversePairs(8, pairs, options), (std::vector<size_t>{0, 2, 3}));
}

// The heap with lazy deletion selects exactly what the literal definition (rescan after every pick)
// selects, on random instances with many ties, several thresholds and suppression levels.
TEST(GreedySelection, MatchesBruteForceOnRandomInstances) {
  std::mt19937_64& rng = test::Rng();
  for (int trial = 0; trial < 300; ++trial) {
    const uint32_t num_images = 2 + rng() % 40;
    std::vector<PairCandidate> pairs;
    std::set<std::pair<uint32_t, uint32_t>> used;
    const int num_pairs = static_cast<int>(rng() % 200);
    for (int k = 0; k < num_pairs; ++k) {
      uint32_t i = rng() % num_images, j = rng() % num_images;
      if (i == j) continue;
      if (i > j) std::swap(i, j);
      if (!used.insert({i, j}).second) continue;
      // Scores on a coarse grid make ties common.
      pairs.push_back(P(i, j, static_cast<float>(rng() % 11) / 10.0f,
                        static_cast<float>(rng() % 8) / 8.0f - 0.1f));
    }
    SelectionOptions options;
    options.min_score = (trial % 4) * 0.1;
    options.suppress_iou = 0.5 + (trial % 3) * 0.25;
    const auto fast = SelectDiversePairs(num_images, pairs, options);
    const auto slow = SelectDiversePairsBruteForce(num_images, pairs, options);
    ASSERT_EQ(fast, slow) << "trial " << trial;
    // Invariants: no image in two selected pairs; every selected pair is above the threshold.
    std::set<uint32_t> images;
    for (size_t k : fast) {
      EXPECT_GT(pairs[k].score, options.min_score);
      EXPECT_TRUE(images.insert(pairs[k].image1).second);
      EXPECT_TRUE(images.insert(pairs[k].image2).second);
    }
  }
}

// The ablation's control: as many pairs as asked, each image once, only candidates with a
// non-negative score (gated ones are -1), the same draw for a seed and another for another seed;
// fewer when the candidates run out.
TEST(RandomSelection, DrawsDisjointEligiblePairsDeterministically) {
  std::vector<PairCandidate> pairs;
  for (uint32_t i = 0; i < 30; ++i)
    for (uint32_t j = i + 1; j < 30; ++j)
      pairs.push_back(P(i, j, 0.1f, (i + j) % 7 == 0 ? -1.0f : 0.01f * ((i * j) % 50)));
  const std::vector<size_t> a = SelectRandomPairs(30, pairs, 10, 1);
  ASSERT_EQ(a.size(), 10u);
  std::set<uint32_t> images;
  for (size_t k : a) {
    EXPECT_GE(pairs[k].score, 0);
    EXPECT_TRUE(images.insert(pairs[k].image1).second);
    EXPECT_TRUE(images.insert(pairs[k].image2).second);
  }
  EXPECT_EQ(SelectRandomPairs(30, pairs, 10, 1), a);
  EXPECT_NE(SelectRandomPairs(30, pairs, 10, 2), a);
  // Not the greedy choice: the greedy rule takes the best-scoring pairs first.
  SelectionOptions options;
  options.min_score = 0;
  const std::vector<size_t> greedy = SelectDiversePairs(30, pairs, options);
  ASSERT_GE(greedy.size(), 2u);
  EXPECT_NE(SelectRandomPairs(30, pairs, greedy.size(), 1), greedy);
  // 30 images hold at most 15 disjoint pairs.
  EXPECT_LE(SelectRandomPairs(30, pairs, 100, 3).size(), 15u);
  EXPECT_TRUE(SelectRandomPairs(30, pairs, 0, 3).empty());
}

TEST(GreedySelection, OptionsAreChecked) {
  SelectionOptions options;
  EXPECT_EQ(options.Check(), "");
  options.suppress_iou = 1.5;
  EXPECT_NE(options.Check().find("suppress_iou"), std::string::npos);
}

}  // namespace
}  // namespace xvc
