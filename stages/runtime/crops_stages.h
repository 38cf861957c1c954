#pragma once
// The crop stages: xvc-crops (crop generation per selected pair), xvc-extract (256x256 JPEGs in
// naver/croco's layout, plus a consistency check), xvc-export and xvc-import-crops (naver/croco's
// crops_release.txt).

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cropping/correspondence.h"
#include "cropping/crops.h"
#include "stages/runtime/stage.h"

namespace xvc {

// ---- xvc-crops ----
struct CropsStageOptions {
  // Where correspondences come from. auto: geometry for datasets with a mesh (arkitscenes, so also
  // rendered scenes), matching for the others.
  std::string source = "auto";  // auto | geometry | matching
  CropOptions crop;
  DepthCorrespondenceOptions depth;
  ImageMatchingOptions matching;
  // Compute each crop's ground-truth share (crops.true_share) where the scene has a mesh and
  // pinhole cameras, on every `ground_truth_stride`-th pixel.
  bool ground_truth = true;
  int ground_truth_stride = 2;

  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunCrops(const CropsStageOptions& options, const CommonStageOptions& common);

// ---- xvc-extract ----
struct ExtractOptions {
  std::string out;        // the output folder (CroCo's <Name>_crops); listing.txt goes here
  int size = 256;         // output side in pixels
  int jpeg_quality = 95;  // libjpeg quality
  std::string Check() const;
  nlohmann::json ToJson() const;
};
StageSummary RunExtract(const ExtractOptions& options, const CommonStageOptions& common);

// Writes <out>/listing.txt from the catalogue: every extracted crop under `out`, by crop id.
// Returns the number of lines.
int WriteListing(Catalogue* catalogue, const std::string& out, const std::string& dataset);

struct ExtractionCheck {
  int crops_extracted = 0;                    // crops whose files the catalogue records under `out`
  std::vector<std::string> missing;           // recorded in the catalogue, absent on disk
  std::vector<std::string> orphaned;          // on disk under `out`, unknown to the catalogue
  std::vector<std::string> listing_problems;  // listing.txt lines that disagree with the catalogue
  bool ok() const { return missing.empty() && orphaned.empty() && listing_problems.empty(); }
};
// Compares the catalogue with the files under `out`; with `prune`, removes the orphans.
ExtractionCheck CheckExtraction(Catalogue* catalogue, const std::string& out, bool prune);

// ---- xvc-export / xvc-import-crops ----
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
  int scenes = 0, pairs = 0, crops = 0, images = 0, images_missing = 0;
};
// One transaction per scene; rerunning replaces the scenes it names.
ImportSummary ImportCropsRelease(Catalogue* catalogue, const ImportCropsOptions& options);

}  // namespace xvc
