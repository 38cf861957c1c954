#pragma once
// xvc-merge: combines catalogues (shards) into one without duplicates.
//
// Datasets are matched by name (the same name with another root or kind is refused), scenes by
// (dataset, scene name), images by (scene, path). A scene present in an input replaces the same
// scene in the target entirely (images, visibility, pairs, crops, written files and the stage_runs
// rows of its unit), except that a failed scene never replaces a good one and a scene whose stage
// runs the target already holds (the same run tokens) is left as it is, so merging the same shard
// twice changes nothing, ids included, and shards never need a shared id space. A scene whose
// target copy completed a stage that the input's did not keeps the target's copy (a shard that only
// ran ingest never wipes merged pairs and crops). Inputs are opened read-only and never written.

#include <string>
#include <vector>

namespace xvc {

struct MergeSummary {
  int inputs = 0, datasets = 0, scenes = 0;
  int64_t images = 0, pairs = 0, crops = 0, stage_runs = 0;
  int scenes_unchanged = 0;                   // the target holds the same runs already
  std::vector<std::string> kept_over_failed;  // units whose failed copy did not replace a good one
  // Units whose target copy completed stages the input's did not (the input's is left out), with
  // those stages named: "ds/scene (the input lacks crops, extract)".
  std::vector<std::string> kept_more_complete;
};

// Merges `inputs` into `target` (created when missing), each input in one transaction.
MergeSummary MergeCatalogues(const std::string& target, const std::vector<std::string>& inputs);

}  // namespace xvc
