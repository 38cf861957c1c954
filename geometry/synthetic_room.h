#pragma once
// A procedural room with ground truth: a box-shaped room (world Z up, metres, floor at z = 0) with
// furniture-like boxes along the walls, optionally split in two by a full wall, every face
// tessellated into square cells of `cell_m` and given a procedural solid texture (checkers, stripes
// and multi-octave value noise with per-material colours), plus a smooth camera path through it.
// This is the test backbone: render it, and the true overlap of any two frames is known.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <vector>

#include "geometry/mesh.h"
#include "geometry/pose.h"
#include "geometry/render.h"

namespace xvc {

struct SyntheticRoomOptions {
  double width_m = 6.0;   // room extent along world x
  double depth_m = 5.0;   // room extent along world y
  double height_m = 2.8;  // floor to ceiling
  int num_boxes = 6;      // furniture-like boxes along the walls
  double cell_m = 0.1;    // tessellation cell size: sets the vertex density (1 / cell_m^2 per m^2)
  bool dividing_wall = false;  // a full-height wall at x = width/2, without any door
  double wall_thickness_m = 0.1;
  // Scales the procedural textures' checker, stripe and noise wavelengths: below 1 gives finer
  // detail (more keypoints for image matching and SfM), at the cost of aliasing at low resolution.
  double texture_scale = 1.0;
  uint64_t seed = 1;

  std::string Check() const;
};

struct ProceduralMaterial {
  Eigen::Vector3f color_a, color_b;  // RGB in [0, 1]
  float checker_m = 0.3f;            // checker cell size in metres; 0 = none
  float stripe_m = 0.0f;             // stripe period in metres; 0 = none
  float noise_m = 0.2f;              // base wavelength of the value noise
  float noise_amount = 0.4f;         // share of the albedo from the noise
  uint32_t seed = 0;
};

struct SyntheticScene {
  TriangleMesh mesh;                    // with vertex colours = albedo at the vertex
  std::vector<uint16_t> face_material;  // per face
  std::vector<ProceduralMaterial> materials;
  Eigen::AlignedBox3d room;                // interior of the room
  std::vector<Eigen::AlignedBox3d> boxes;  // furniture and the dividing wall
  Eigen::Vector3f light_in_world;

  Eigen::Vector3f Albedo(uint32_t face_id, const Eigen::Vector3f& point_in_world) const;
  // A shader over this scene's procedural materials (the scene must outlive it).
  SurfaceShader Shader() const;
};

SyntheticScene MakeSyntheticRoom(const SyntheticRoomOptions& options);

struct CameraPathOptions {
  double duration_s = 12.0;  // one loop around the room takes this long
  double loop_share =
      0.3;                // the camera loop's radii as a share of the room's half extents... scaled
  double height_m = 1.4;  // mean camera height
  double height_amplitude_m = 0.2;
  double look_swing_deg =
      50.0;  // the view direction swings this much around "outward" during the loop
  uint64_t seed = 1;
};

// The camera pose at `time_s` (wraps after duration_s): a loop around the room centre, looking
// outwards at the walls and furniture with a slow sideways and vertical swing, image up close to
// world +z.
Rigid3d CameraPoseAt(const SyntheticScene& scene, const CameraPathOptions& options, double time_s);

}  // namespace xvc
