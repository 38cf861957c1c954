#pragma once
// Exports of the mined pairs for the models that came after CroCo: the DUSt3R family's
// precomputed-pair files (ARKitScenes, MegaDepth), and the covisibility graph with N-view tuples
// in one documented .npz (docs/exports.md).

#include <string>
#include <vector>

#include "pairing/view_tuples.h"
#include "stages/catalogue/catalogue.h"

namespace xvc {

// The dataset an export is about: `name`, or the catalogue's only dataset when `name` is empty.
// Throws naming the choices when that is ambiguous or the name is unknown.
DatasetRecord ExportedDataset(Catalogue* catalogue, const std::string& name);

struct ExportSummary {
  int scenes = 0;                    // scenes written
  int images = 0;                    // images listed
  int pairs = 0;                     // pairs written
  int tuples = 0;                    // N-view tuples written (pair graph)
  std::vector<std::string> skipped;  // "<scene>: why" for scenes left out
};

struct Dust3rExportOptions {
  std::string dataset;          // "" = the catalogue's only dataset
  std::string out;              // the folder to write
  bool all_candidates = false;  // every candidate pair, not only the selected ones
  // ARKitScenes: the split folder DUSt3R's preprocessing expects ("Training" or "Test"); "" takes
  // it from the dataset root's last folder (Training; Validation or Test -> Test).
  std::string split;
  std::string Check() const;
};

// DUSt3R's "precomputed pairs", the input of its datasets_preprocess scripts:
//  - arkitscenes: <out>/<split>/scene_list.json (the scenes with pairs) and
//    <out>/<split>/<video>/selected_pairs.npz with `selection` (vga_wide file names), `pairs`
//    (rows of index 1, index 2 into selection, score; float64) and `sky_direction_scene` (UP,
//    DOWN, LEFT or RIGHT, from the mean device up and right vectors as DUSt3R decides it);
//  - megadepth: <out>/megadepth_pairs.npz with `scenes` ("<scene> <sub-model>"), `images` (file
//    names) and `pairs` (records scene_id, im1_id, im2_id, score).
// Other kinds have no DUSt3R loader: the error says to use the pair graph.
ExportSummary ExportDust3rPairs(Catalogue* catalogue, const Dust3rExportOptions& options);

// DUSt3R's sky direction of a video from its cameras (world z up): "UP", "DOWN", "LEFT", "RIGHT".
std::string SkyDirection(const std::vector<Rigid3d>& cam_from_world);

struct PairGraphExportOptions {
  std::string dataset;  // "" = the catalogue's only dataset
  std::string out;      // the .npz to write
  int views = 0;        // N-view tuples of this many images (0: none)
  double tuple_min_iou = 0.1;
  bool tuple_seeds_all = false;  // seed tuples from every candidate pair, not only selected ones
  std::string Check() const;
};

// The covisibility graph of a dataset's scenes (every candidate pair with IoU, angle, score and
// whether it was selected; every image with its pose, intrinsics and size) and, with `views`,
// the N-view tuples grown from it (GrowViewTuples), in one .npz (docs/exports.md).
ExportSummary ExportPairGraph(Catalogue* catalogue, const PairGraphExportOptions& options);

}  // namespace xvc
