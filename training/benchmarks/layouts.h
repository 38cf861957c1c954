#pragma once
// The benchmarks' on-disk layouts: which files make a pair, where its ground truth and its
// non-occlusion mask are. Each lister walks a benchmark folder as its download unpacks it and
// returns the pairs sorted by name; loading a pair's ground truth goes through formats.h.
//
//   middlebury   MiddEval3 (<root>/training{Q,H,F}/<scene>/im0.png im1.png disp0GT.pfm
//                mask0nocc.png calib.txt) and the 2014 layout (<scene>-perfect/im0.png im1.png
//                disp0.pfm calib.txt); the root may be any folder above the scenes.
//   eth3d        <root>/two_view_training/<scene>/im0.png im1.png and
//                <root>/two_view_training_gt/<scene>/disp0GT.pfm mask0nocc.png.
//                Middlebury and ETH3D also serve the flow task: im0 -> im1 with u = -disparity,
//                v = 0 (ground-truth format "pfm_disparity_as_flow").
//   kitti2012    <root>/training/colored_0/<id>_10.png colored_1/ disp_occ/ disp_noc/ (stereo);
//                colored_0/<id>_10.png, <id>_11.png, flow_occ/, flow_noc/ (flow).
//   kitti2015    <root>/training/image_2/<id>_10.png image_3/ disp_occ_0/ disp_noc_0/ (stereo);
//                image_2/<id>_10.png, <id>_11.png, flow_occ/, flow_noc/ (flow).
//   sceneflow    <root>/frames_{finalpass,cleanpass}/<split>/.../left/<n>.png with right/ and
//                <root>/disparity/<split>/.../left/<n>.pfm (FlyingThings3D, Driving, Monkaa).
//   sintel       <root>/training/{clean,final}/<scene>/frame_<n>.png, consecutive frames, with
//                training/flow/<scene>/frame_<n>.flo and training/occlusions/<scene>/frame_<n>.png.
//   flyingchairs <root>[/data]/<n>_img1.ppm <n>_img2.ppm <n>_flow.flo.
//   rendered     xvc-render's synthetic ground truth: <root>/<pair>/im0.png im1.png and
//                disp0GT.pfm (stereo) or flow.flo (flow), mask0nocc.png (255 = visible in both).

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace xvc::benchmarks {

enum class Task { kStereo, kFlow };
std::string TaskName(Task task);  // "stereo", "flow"

struct BenchmarkPair {
  std::string name;    // unique within the benchmark, usable as a file stem ("trainingQ/ArtL")
  std::string image1;  // left / first frame
  std::string image2;  // right / second frame
  std::string ground_truth;         // empty when the benchmark has none for this pair (test splits)
  std::string ground_truth_format;  // "pfm", "pfm_disparity_as_flow", "flo", "kitti_disparity",
                                    // "kitti_flow"
  // Non-occluded pixels: a mask file (nonoccluded_value marks them), or for KITTI the
  // ground truth of the non-occluded pixels (nonoccluded_format then says its format). Empty
  // when the benchmark gives none (SceneFlow, FlyingChairs).
  std::string nonoccluded;
  std::string nonoccluded_format;  // "mask" (value == nonoccluded_value), "occlusion" (value 0),
                                   // or a ground-truth format (finite = non-occluded)
  int nonoccluded_value = 255;
};

// The benchmark names xvc-evaluate takes, and each one's task(s).
std::vector<std::string> BenchmarkNames();
// Throws std::invalid_argument for an unknown name or a task the benchmark has no ground truth
// for; DataError when `root` is missing or holds no pair of the layout (naming what it looked
// for). `pass` selects SceneFlow's and Sintel's rendering pass ("final" or "clean").
std::vector<BenchmarkPair> ListBenchmark(const std::string& benchmark, Task task,
                                         const std::string& root,
                                         const std::string& pass = "final");

struct GroundTruth {
  cv::Mat values;       // CV_32FC1 disparity or CV_32FC2 flow; +inf = unknown
  cv::Mat nonoccluded;  // CV_8UC1, 1 = non-occluded; empty when the benchmark has no mask
};
// Reads the pair's ground truth (and mask), checked against the first image's size.
GroundTruth LoadGroundTruth(const BenchmarkPair& pair, cv::Size image_size);

}  // namespace xvc::benchmarks
