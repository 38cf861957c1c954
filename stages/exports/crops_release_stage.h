#pragma once
// naver/croco's crops_release.txt in and out of the catalogue: xvc-export --format croco and
// xvc-import-crops.

#include <string>

#include "stages/catalogue/catalogue.h"

namespace xvc {

// Writes the crops of the selected pairs of `dataset` (all datasets when there is only one) as
// naver/croco's crops_release.txt. Returns the number of crop lines.
int ExportCropsRelease(Catalogue* catalogue, const std::string& dataset, const std::string& path);

struct ImportCropsOptions {
  std::string crops;    // the crops_release.txt
  std::string dataset;  // the dataset name to create (kind crops-release)
  std::string root;     // the dataset root the image paths are relative to
  // A pair belongs to the scene named by the first `scene_depth` folders of its first image's
  // path ("0000/images/x.jpg" -> "0000" at depth 1); 0 puts every pair in one scene "all".
  int scene_depth = 1;
  std::string Check() const;
};
struct ImportSummary {
  int scenes = 0, pairs = 0, crops = 0, images = 0;
  int images_missing = 0;     // not found under the root
  int images_unreadable = 0;  // there, but not a readable PNG or JPEG (named in the log)
  int headers_flipped = 0;    // headers naming a pair in the other order than its first header
};
// One transaction per scene; rerunning replaces the scenes it names.
ImportSummary ImportCropsRelease(Catalogue* catalogue, const ImportCropsOptions& options);

}  // namespace xvc
