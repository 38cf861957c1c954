// xvc-crops: crop pairs for every selected pair (CroCo v2 Sec. 3.1, "Crop generation per pair").
#include <spdlog/spdlog.h>

#include "stages/catalogue/json_text.h"
#include "stages/mining/crops_stage.h"

int main(int argc, char** argv) {
  using namespace xvc;
  CLI::App app(
      "Crop generation: a grid of crops in image 1, the matching square in image 2 fitted robustly "
      "to "
      "the correspondences, the most consistent non-overlapping ones kept.",
      "crops");
  CommonStageOptions common;
  CropsStageOptions options;
  AddCommonOptions(&app, &common);
  app.add_option("--source", options.source,
                 "Correspondences: auto (geometry where a mesh exists, else tracks+matching where "
                 "the SfM model has observations, else matching), geometry (mesh depth "
                 "reprojection), tracks (SfM observations), matching (SIFT, verified, densified "
                 "under local checks) or tracks+matching")
      ->capture_default_str();
  app.add_option("--holdout-share", options.holdout_share,
                 "Share of the SfM points held out of the fit to score the crops")
      ->capture_default_str();
  app.add_option("--crop-size-px", options.crop.crop_size_px,
                 "One crop side in image 1, source pixels (0 = the sizes of --crop-shares)");
  app.add_option("--crop-shares", options.crop.crop_shares,
                 "Crop sides as shares of the short side, one grid each (e.g. 0.5,0.35,0.25)")
      ->delimiter(',')
      ->capture_default_str();
  app.add_option(
         "--smallest-crop-px", options.crop.smallest_crop_px,
         "Large photos: further grids below the smallest share, down to this side in source "
         "pixels, where that share's side exceeds it by more than 20 % (0 = shares only)")
      ->capture_default_str();
  app.add_option(
         "--prefer", options.crop.size_preference,
         "Of two overlapping crops equally consistent: smallest-unscaled (the smallest side "
         "of at least --smallest-crop-px, so the most crop pairs per pair; on smaller "
         "images the largest) or larger (fewer, wider crops)")
      ->check(CLI::IsMember({"smallest-unscaled", "larger"}))
      ->capture_default_str();
  app.add_option("--packing", options.crop.packing,
                 "Of two overlapping crops of one consistency band and size: fewest-conflicts "
                 "(the one overlapping the fewest open candidates, so more fit) or consistency "
                 "(the larger inlier share)")
      ->check(CLI::IsMember({"fewest-conflicts", "consistency"}))
      ->capture_default_str();
  app.add_option("--grid-stride-share", options.crop.grid_stride_share,
                 "Grid stride as a share of the crop side");
  app.add_option("--min-support", options.crop.min_support,
                 "Reject a crop with fewer correspondences inside (weighted: see --twin-ratio)");
  app.add_option("--min-inlier-share", options.crop.min_inlier_share,
                 "Reject a crop whose fit explains a smaller share of its correspondences");
  app.add_option("--inlier-threshold-share", options.crop.inlier_threshold_share,
                 "Inlier distance as a share of the crop-2 side");
  app.add_option("--max-scale-change", options.crop.max_scale_change,
                 "Reject a crop whose size changes more than this factor between the images");
  app.add_option("--max-shift-share", options.crop.max_shift_share,
                 "Move a crop 2 that leaves image 2 by at most this share of its side inside");
  app.add_option("--min-pair-correspondences", options.crop.min_pair_correspondences,
                 "Skip a pair with fewer correspondences");
  app.add_option("--min-verified-correspondences", options.crop.min_verified_correspondences,
                 "Skip a pair with fewer verified correspondences (tracks, verified matches)");
  app.add_option("--max-crops-per-pair", options.crop.max_crops_per_pair,
                 "Keep at most this many crops per pair (0 = no limit)");
  app.add_option("--max-second-placement-share", options.crop.max_second_placement_share,
                 "Reject a crop as ambiguous (repeated structure) when the matches its fit leaves "
                 "out place crop 2 elsewhere with this share of its inliers (0 = off)")
      ->capture_default_str();
  app.add_option("--depth-stride-px", options.depth.stride_px,
                 "Geometry: sample every n-th pixel of image 1");
  app.add_option("--depth-tolerance", options.depth.relative_tolerance,
                 "Geometry: relative depth agreement for a visible (not occluded) point");
  app.add_option("--match-ratio", options.matching.ratio, "Matching: Lowe's ratio");
  app.add_option("--match-keypoints-per-cell", options.matching.max_keypoints_per_cell,
                 "Matching: strongest SIFT keypoints kept per grid cell");
  app.add_option("--match-ransac-px", options.matching.ransac_threshold_px,
                 "Matching: fundamental-matrix inlier distance");
  app.add_option("--match-max-side-px", options.matching.max_image_side_px,
                 "Matching: larger images are matched at reduced size");
  app.add_option("--match-affine-tilt", options.matching.affine_max_tilt,
                 "Matching, wide viewpoint changes: also detect SIFT on the image tilted by "
                 "sqrt(2)^k, k = 1..this (1: 5 views, 2: 10, 3: 18; ASIFT), 0 = plain SIFT")
      ->capture_default_str();
  app.add_option(
         "--quasi-dense-stride-px", options.matching.quasi_dense_stride_px,
         "Matching, quasi-dense propagation: image-1 points this far apart (matched pixels) "
         "predicted by their verified neighbours and matched along the epipolar line by "
         "patch correlation (0 = off)")
      ->capture_default_str();
  app.add_option("--quasi-dense-min-zncc", options.matching.quasi_dense_min_zncc,
                 "Matching, quasi-dense propagation: least normalised cross-correlation")
      ->capture_default_str();
  app.add_option("--quasi-dense-min-margin", options.matching.quasi_dense_min_margin,
                 "Matching, quasi-dense propagation: the best correlation beats any other position "
                 "3 px or more away along the line by this much")
      ->capture_default_str();
  app.add_flag("--deep-matching,!--no-deep-matching", options.matching.deep_matching,
               "Matching: add quasi-dense matches in the manner of DeepMatching (hierarchical "
               "correlation of 4x4 patches at a reduced size), kept near their epipolar line");
  app.add_option("--deep-max-side-px", options.matching.deep.max_side_px,
                 "DeepMatching: images matched at most this large (memory grows as its 4th power)")
      ->capture_default_str();
  app.add_option("--deep-min-score", options.matching.deep.min_score,
                 "DeepMatching: drop matches traced from a weaker top-level correlation (0..1)")
      ->capture_default_str();
  app.add_option("--deep-levels", options.matching.deep.levels,
                 "DeepMatching: aggregation levels above the 4x4 patches")
      ->capture_default_str();
  app.add_flag("--deep-align,!--no-deep-align", options.matching.deep_align,
               "DeepMatching: match image 2 also warped into image 1's frame by the similarity "
               "(rotation, scale, shift) of the verified matches and tracks; each image-1 "
               "position keeps its best match");
  app.add_option("--deep-align-min-rotation-deg", options.matching.deep_align_min_rotation_deg,
                 "DeepMatching alignment: only where the similarity turns by at least this much "
                 "(or scales by --deep-align-min-scale-change)")
      ->capture_default_str();
  app.add_option("--deep-align-min-scale-change", options.matching.deep_align_min_scale_change,
                 "DeepMatching alignment: or where it scales by at least this factor either way")
      ->capture_default_str();
  app.add_flag("--deep-model-epipolar,!--no-deep-model-epipolar",
               options.matching.deep_model_epipolar,
               "DeepMatching: with an SfM model, check matches against the epipolar geometry of "
               "its cameras instead of the SIFT matches'");
  app.add_option("--deep-epipolar-share", options.matching.deep_epipolar_share,
                 "DeepMatching: keep matches this close to their epipolar line (share of image "
                 "2's longer side)")
      ->capture_default_str();
  app.add_flag("--densify,!--no-densify", options.matching.densify,
               "Matching: add guided matches predicted by verified neighbours");
  app.add_option("--twin-ratio", options.matching.twin_ratio,
                 "Matching, repeated patterns: a match counts 1 / (1 + twins) in a crop's fit, "
                 "twins being image-2 keypoints away from its own (outside the densification's "
                 "window) with a descriptor closer than its distance / this ratio (0 = off)")
      ->capture_default_str();
  app.add_option("--twin-neighbours", options.matching.twin_neighbours,
                 "Matching, repeated patterns: look for twins among this many nearest descriptors")
      ->capture_default_str();
  app.add_flag("--track-veto,!--no-track-veto", options.track_veto.enabled,
               "Drop a crop whose SfM tracks (those the fit may use) are not seen in image 2, or "
               "seen outside crop 2")
      ->capture_default_str();
  app.add_option("--veto-min-observations", options.track_veto.min_observations,
                 "Track veto: judge a crop with at least this many observations in crop 1")
      ->capture_default_str();
  app.add_option("--veto-min-covisible-share", options.track_veto.min_covisible_share,
                 "Track veto: drop a crop with a smaller share of them observed by image 2")
      ->capture_default_str();
  app.add_option("--veto-min-inside-share", options.track_veto.min_inside_share,
                 "Track veto: drop a crop with a smaller share of those inside crop 2")
      ->capture_default_str();
  app.add_flag("--projected-veto,!--no-projected-veto", options.track_veto.projected,
               "Track veto: also drop a crop whose fit observations' 3D points, projected into "
               "image 2 by the model's poses, fall mostly outside crop 2")
      ->capture_default_str();
  app.add_option("--veto-min-projected-share", options.track_veto.min_projected_inside_share,
                 "Track veto: drop a crop with a smaller share of its fit observations' points "
                 "projecting inside crop 2 (of those in view of image 2)")
      ->capture_default_str();
  app.add_flag("--content-veto,!--no-content-veto", options.content.enabled,
               "Drop a crop that is mostly sky or another featureless region, or whose structure "
               "runs in one direction (matching sources)")
      ->capture_default_str();
  app.add_option("--max-flat-share", options.content.max_flat_share,
                 "Content veto: drop a crop with more of its 8x8 cells flat")
      ->capture_default_str();
  app.add_option("--max-coherence", options.content.max_coherence,
                 "Content veto: drop a crop whose gradients' orientation coherence (structure "
                 "tensor, 0 = every direction, 1 = all parallel: stripes, one edge) exceeds this "
                 "(1 = off)")
      ->capture_default_str();
  app.add_option("--flat-std", options.content.flat_std,
                 "Content veto: a cell is flat under this grey-level standard deviation (0-255, "
                 "crop resized to 128 px)")
      ->capture_default_str();
  app.add_flag("--ground-truth,!--no-ground-truth", options.ground_truth,
               "Record each crop's true share where the scene has a mesh");
  const StageHelp help{
      {"xvc-crops --catalogue out/catalogue.sqlite",
       "xvc-crops --catalogue out/catalogue.sqlite --source matching --max-crops-per-pair 4"},
      true};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(common.log_level);
    for (const std::string& problem : {common.Check(), options.Check()})
      if (!problem.empty()) throw std::invalid_argument(problem);
    SPDLOG_INFO("xvc-crops configuration: {}", JsonText(options.ToJson()));
    const StageSummary summary = RunCrops(options, common);
    SPDLOG_INFO("{}", summary.OneLine("crops"));
    return summary.ExitCode();
  });
}
