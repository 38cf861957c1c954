#include "pairing/view_tuples.h"

#include <algorithm>
#include <set>
#include <sstream>
#include <stdexcept>
#include <unordered_map>

#include "geometry/error.h"

namespace xvc {

std::string ViewTupleOptions::Check() const {
  std::ostringstream problem;
  if (views < 2) problem << "views must be >= 2, got " << views << "; ";
  if (!(min_iou >= 0 && min_iou <= 1)) problem << "min_iou must be in [0, 1], got " << min_iou;
  return JoinedProblems(problem);
}

namespace {
struct Link {
  double iou = 0, score = 0;
};
}  // namespace

std::vector<ViewTuple> GrowViewTuples(int num_images, const std::vector<CovisibilityEdge>& edges,
                                      const std::vector<std::pair<int32_t, int32_t>>& seeds,
                                      const ViewTupleOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument("view tuples: " + problem);
  // Neighbours of each image with IoU >= min_iou.
  std::vector<std::unordered_map<int32_t, Link>> neighbours(static_cast<size_t>(num_images));
  for (const CovisibilityEdge& e : edges) {
    if (e.image1 < 0 || e.image2 < 0 || e.image1 >= num_images || e.image2 >= num_images ||
        e.image1 == e.image2)
      throw std::invalid_argument("view tuples: edge (" + std::to_string(e.image1) + ", " +
                                  std::to_string(e.image2) + ") is not a pair of images 0.." +
                                  std::to_string(num_images - 1));
    if (e.iou < options.min_iou) continue;
    neighbours[e.image1][e.image2] = {e.iou, e.score};
    neighbours[e.image2][e.image1] = {e.iou, e.score};
  }
  std::vector<ViewTuple> tuples;
  std::set<std::vector<int32_t>> grown;
  for (const auto& [a, b] : seeds) {
    if (a < 0 || b < 0 || a >= num_images || b >= num_images) continue;
    const auto seed = neighbours[a].find(b);
    if (seed == neighbours[a].end()) continue;
    ViewTuple tuple;
    tuple.images = {a, b};
    tuple.min_score = seed->second.score;
    tuple.min_iou = seed->second.iou;
    // Candidates: neighbours of every member, with their smallest score and IoU to the members.
    std::unordered_map<int32_t, Link> candidates;
    for (const auto& [c, link] : neighbours[a]) {
      if (c == b) continue;
      const auto to_b = neighbours[b].find(c);
      if (to_b == neighbours[b].end()) continue;
      candidates[c] = {std::min(link.iou, to_b->second.iou),
                       std::min(link.score, to_b->second.score)};
    }
    while (static_cast<int>(tuple.images.size()) < options.views && !candidates.empty()) {
      int32_t best = -1;
      Link best_link;
      for (const auto& [c, link] : candidates) {
        const bool better = best < 0 || link.score > best_link.score ||
                            (link.score == best_link.score &&
                             (link.iou > best_link.iou || (link.iou == best_link.iou && c < best)));
        if (better) {
          best = c;
          best_link = link;
        }
      }
      tuple.images.push_back(best);
      tuple.min_score = std::min(tuple.min_score, best_link.score);
      tuple.min_iou = std::min(tuple.min_iou, best_link.iou);
      candidates.erase(best);
      for (auto it = candidates.begin(); it != candidates.end();) {
        const auto to_best = neighbours[best].find(it->first);
        if (to_best == neighbours[best].end()) {
          it = candidates.erase(it);
        } else {
          it->second.iou = std::min(it->second.iou, to_best->second.iou);
          it->second.score = std::min(it->second.score, to_best->second.score);
          ++it;
        }
      }
    }
    if (static_cast<int>(tuple.images.size()) < options.views) continue;
    std::vector<int32_t> key = tuple.images;
    std::sort(key.begin(), key.end());
    if (!grown.insert(key).second) continue;
    tuples.push_back(std::move(tuple));
  }
  return tuples;
}

}  // namespace xvc
