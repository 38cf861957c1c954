#pragma once
// xvc-render: procedural rooms rendered with Embree into the ARKitScenes raw layout (datasets.md
// §1), with the mesh PLY, the traj, per-frame .pincam files (some named 1 ms off, as in the real
// data) and uint16 mm depth. This is how xvc tests itself against ground truth, and how synthetic
// pairs are made from meshes.

#include <string>
#include <vector>

#include "geometry/synthetic_room.h"
#include "stages/framework/stage.h"

namespace xvc {

struct RenderStageOptions {
  // "arkitscenes": the ARKitScenes raw layout above. "stereo": rectified pairs (the left camera on
  // the path, the right one baseline_m to its right, same orientation) with exact disparity;
  // "flow": two frames flow_step_s apart on the path with exact optical flow. Both write
  // <root>/<video id>/<pair>/im0.png, im1.png, mask0nocc.png (255 visible in both, 128 occluded,
  // 0 no ground truth) and disp0GT.pfm + calib.txt (stereo, Middlebury's formats) or flow.flo
  // (flow, Sintel's): xvc-evaluate's "rendered" benchmark and xvc-finetune read them.
  std::string layout = "arkitscenes";
  double baseline_m = 0.1;
  double flow_step_s = 0.1;
  std::string root;                 // dataset root to write into (one folder per video id)
  std::vector<std::string> scenes;  // video ids to render, e.g. 42000001
  std::string mesh;   // optional: render this PLY (with vertex colours) instead of a room
  int frames = 120;   // frames per scene (pairs per scene for the stereo and flow layouts)
  double fps = 10.0;  // frame rate (timestamps); the traj is written at 3x this rate
  int width = 640, height = 480;  // vga_wide size
  double focal_share = 0.92;      // fx = fy = focal_share * width (about 57 degrees horizontal FOV)
  bool lowres = true;             // also write lowres_wide (256x192) and lowres_depth
  double cell_m = 0.1;            // room tessellation
  double texture_scale = 1.0;     // procedural texture wavelengths x this (finer below 1)
  // Real photos tiled on the rooms' faces instead of the procedural textures
  // (SyntheticRoomOptions): image files, or folders (their .jpg, .jpeg and .png files, sorted by
  // name).
  std::vector<std::string> photo_textures;
  double photo_panel_m = 0.6;
  int boxes = 6;
  bool dividing_wall = false;
  uint64_t seed = 1;
  bool force = false;  // re-render scenes whose marker says they are complete
  int threads = 0;
  bool progress = true;

  std::string Check() const;
  nlohmann::json ToJson() const;
};

// The image files of --photo-textures, folders expanded; throws DataError naming a missing entry
// or a folder without images.
std::vector<std::string> ExpandPhotoTextures(const std::vector<std::string>& entries);
// The room of one video id (its seed mixes the id and options.seed) and its camera path.
SyntheticRoomOptions RoomOptionsFor(const RenderStageOptions& options, const std::string& video_id);
CameraPathOptions PathOptionsFor(const RenderStageOptions& options, const std::string& video_id);
// The first frame's timestamp of a video id.
double FirstTimestampFor(const std::string& video_id);

StageSummary RunRender(const RenderStageOptions& options);

}  // namespace xvc
