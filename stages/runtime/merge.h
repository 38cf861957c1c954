#pragma once
// xvc-merge: combines catalogues (shards) into one without duplicates.
//
// Datasets are matched by name, scenes by (dataset, scene name), images by (scene, path). A scene
// present in an input replaces the same scene in the target entirely (images, visibility, pairs,
// crops and the stage_runs rows of its unit), so merging the same shard twice changes nothing and
// shards never need a shared id space.

#include <string>
#include <vector>

namespace xvc {

struct MergeSummary {
  int inputs = 0, datasets = 0, scenes = 0;
  int64_t images = 0, pairs = 0, crops = 0, stage_runs = 0;
};

// Merges `inputs` into `target` (created when missing), each input in one transaction.
MergeSummary MergeCatalogues(const std::string& target, const std::vector<std::string>& inputs);

}  // namespace xvc
