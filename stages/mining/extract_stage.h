#pragma once
// xvc-extract: the 256x256 JPEGs of the catalogue's crops in naver/croco's layout (listing.txt),
// shared safely by shards and catalogues extracting into one folder, and its consistency check.

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "stages/catalogue/catalogue.h"
#include "stages/framework/stage.h"

namespace xvc {

struct ExtractOptions {
  std::string out;        // the output folder (CroCo's <Name>_crops); listing.txt goes here
  int size = 256;         // output side in pixels
  int jpeg_quality = 95;  // libjpeg quality
  // Decode a JPEG at 1/2, 1/4 or 1/8 size (libjpeg's scaled inverse DCT) when every crop cut from
  // it still shrinks from there (ReducedDecodeScale); false: always at full size.
  bool reduced_decode = true;
  std::string Check() const;
  // The configuration a unit's run records. `out` is written relative to `catalogue_folder` (as
  // the catalogue stores the crops' paths), so that a catalogue moved together with its crops
  // folder finds its units done; absolute when no folder is given (for messages).
  nlohmann::json ToJson(const std::string& catalogue_folder = "") const;
};
StageSummary RunExtract(const ExtractOptions& options, const CommonStageOptions& common);

// Writes this catalogue's part of <out>/listing.txt (its extracted crops under `out`, sorted by
// pair path) to <out>/.xvc-listings/, then listing.txt as the sorted union of every catalogue's
// part whose two files exist, under a file lock: shards and separate catalogues extracting into
// one folder each add their crops. Returns the number of lines of listing.txt.
int WriteListing(Catalogue* catalogue, const std::string& out, const std::string& dataset);

struct ExtractionCheck {
  int crops_extracted = 0;           // crops whose files the catalogue records under `out`
  std::vector<std::string> missing;  // recorded in the catalogue, absent on disk
  // Written by xvc for this catalogue (recorded in written_files) and named by no crop any more.
  std::vector<std::string> orphaned;
  // Neither named by a crop nor recorded as written: never removed, only reported.
  std::vector<std::string> foreign;
  std::vector<std::string> listing_problems;  // listing.txt lines that disagree with the files
  bool ok() const { return missing.empty() && orphaned.empty() && listing_problems.empty(); }
};
// Compares the catalogue with the files under `out`; with `prune`, removes the orphans (and
// nothing else: xvc removes only the files it recorded as written).
ExtractionCheck CheckExtraction(Catalogue* catalogue, const std::string& out, bool prune);

}  // namespace xvc
