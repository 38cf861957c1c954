#pragma once
// N-view tuples grown from a scene's covisibility graph, for the multi-view successors of CroCo
// (CUT3R, MUSt3R, VGGT train on sets of views that all see part of one another).

#include <cstdint>
#include <string>
#include <vector>

namespace xvc {

// One edge of the covisibility graph: a candidate pair of a scene (indices into the caller's
// image list, iou and score as in the catalogue's pairs table).
struct CovisibilityEdge {
  int32_t image1 = 0, image2 = 0;
  double iou = 0;
  double score = 0;
};

struct ViewTupleOptions {
  int views = 4;         // images per tuple, >= 2
  double min_iou = 0.1;  // every two views of a tuple overlap at least this much (IoU)
  std::string Check() const;
};

struct ViewTuple {
  std::vector<int32_t> images;  // `views` image indices, the seed pair first, then in growth order
  double min_score = 0;         // the smallest pair score within the tuple
  double min_iou = 0;           // the smallest pair IoU within the tuple
};

// Grows one tuple from each seed pair (given best first; the selected pairs make diverse seeds):
// starting from the pair, it adds the image whose smallest score to the members is largest
// (ties: larger smallest IoU, then smaller index) among the images with IoU >= min_iou to every
// member, until `views` images. A seed whose clique stops short gives no tuple; a set already
// grown from an earlier seed is not repeated. Edges below min_iou and seeds that are not edges
// (or below min_iou) are ignored. Deterministic.
std::vector<ViewTuple> GrowViewTuples(int num_images, const std::vector<CovisibilityEdge>& edges,
                                      const std::vector<std::pair<int32_t, int32_t>>& seeds,
                                      const ViewTupleOptions& options);

}  // namespace xvc
