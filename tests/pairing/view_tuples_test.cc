// N-view tuples on a hand-built covisibility graph whose greedy answer is known.
#include "pairing/view_tuples.h"

#include <gtest/gtest.h>

#include <stdexcept>

namespace xvc {
namespace {

// Images 0-3 form a clique (IoU 0.5); 4 overlaps 0, 1 and 2 but not 3; 5 overlaps 0 and 1 with a
// high score but IoU 0.05, below the tuple bound; 6 overlaps nothing.
std::vector<CovisibilityEdge> Graph() {
  return {{0, 1, 0.5, 0.45}, {0, 2, 0.5, 0.30}, {1, 2, 0.5, 0.30}, {0, 3, 0.5, 0.25},
          {1, 3, 0.5, 0.25}, {2, 3, 0.5, 0.28}, {0, 4, 0.4, 0.40}, {1, 4, 0.3, 0.35},
          {2, 4, 0.2, 0.20}, {0, 5, 0.05, 0.9}, {1, 5, 0.05, 0.9}};
}

TEST(ViewTuples, GreedyGrowthTakesTheBestSmallestScoreAndKeepsACliqueAboveTheBound) {
  ViewTupleOptions options;
  options.views = 4;
  options.min_iou = 0.1;
  const std::vector<ViewTuple> tuples =
      GrowViewTuples(7, Graph(), {{0, 1}, {1, 0}, {2, 3}, {0, 5}, {0, 6}}, options);
  ASSERT_EQ(tuples.size(), 2u);
  // From (0, 1): 4 (smallest score 0.35) before 2 (0.30), then only 2 overlaps 4; 3 does not.
  EXPECT_EQ(tuples[0].images, (std::vector<int32_t>{0, 1, 4, 2}));
  EXPECT_DOUBLE_EQ(tuples[0].min_score, 0.20);
  EXPECT_DOUBLE_EQ(tuples[0].min_iou, 0.2);
  // (1, 0) grows the same set again: left out. (2, 3) can only take 0 and 1 (4 misses 3).
  EXPECT_EQ(tuples[1].images, (std::vector<int32_t>{2, 3, 0, 1}));
  EXPECT_DOUBLE_EQ(tuples[1].min_score, 0.25);
  // (0, 5) is below the IoU bound and (0, 6) is no edge: no tuples.

  options.views = 5;  // no clique of five above the bound
  EXPECT_TRUE(GrowViewTuples(7, Graph(), {{0, 1}, {2, 3}}, options).empty());
  options.views = 3;
  options.min_iou = 0.0;  // now 5 counts, and its score 0.9 wins from (0, 1)
  const std::vector<ViewTuple> loose = GrowViewTuples(7, Graph(), {{0, 1}}, options);
  ASSERT_EQ(loose.size(), 1u);
  EXPECT_EQ(loose[0].images, (std::vector<int32_t>{0, 1, 5}));
  EXPECT_DOUBLE_EQ(loose[0].min_iou, 0.05);
}

TEST(ViewTuples, BadOptionsAndEdgesAreRefused) {
  ViewTupleOptions options;
  options.views = 1;
  EXPECT_NE(options.Check().find("views must be >= 2"), std::string::npos);
  EXPECT_THROW(GrowViewTuples(7, Graph(), {{0, 1}}, options), std::invalid_argument);
  options.views = 3;
  options.min_iou = 1.5;
  EXPECT_NE(options.Check().find("min_iou"), std::string::npos);
  options.min_iou = 0.1;
  EXPECT_THROW(GrowViewTuples(3, {{0, 7, 0.5, 0.5}}, {{0, 7}}, options), std::invalid_argument);
}

}  // namespace
}  // namespace xvc
