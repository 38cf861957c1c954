#pragma once
// A procedural room with ground truth: a box-shaped room (world Z up, metres, floor at z = 0) with
// furniture-like boxes along the walls, optionally split in two by a full wall, every face
// tessellated into square cells of `cell_m` and given a procedural solid texture (checkers, stripes
// and multi-octave value noise with per-material colours) or real photographs as panels, plus a
// smooth camera path through it.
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
  // Real photographs instead of the procedural textures: every face is tiled with square panels of
  // photo_panel_m, each showing its own square tile of these images. The photos are cut into the
  // largest tiles of which there are as many as panels, and the tiles are dealt to the panels in an
  // order drawn from the room's seed, so no content appears twice in a room (a repeat would be a
  // true duplicate, not a wrong match) unless the panels outnumber the photos' 16-px tiles. Frames
  // get real photos' texture statistics with an exact mesh; the texel density is
  // `photo_tile_px / photo_panel_m` per metre (SyntheticScene), set by the photos' total area.
  std::vector<std::string> photo_textures;
  double photo_panel_m = 0.6;
  uint64_t seed = 1;

  std::string Check() const;
};

// An 8-bit RGB image held for texturing.
struct PhotoTexture {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // row-major, 3 bytes per pixel
};

// One planar rectangle of the room (origin + s a + t b, s in [0, a_m], t in [0, b_m]), the frame
// its photo panels are laid out in: panels_a x panels_b panels, numbered from first_panel.
struct RoomQuad {
  Eigen::Vector3f origin, a_unit, b_unit;
  float a_m = 0, b_m = 0;
  int panels_a = 0, panels_b = 0;
  int first_panel = 0;
};

// A square tile of a photo: its upper-left corner in the photo's pixels.
struct PhotoTile {
  int photo = 0;
  int x = 0, y = 0;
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
  // Photo panels (photos empty: procedural materials): the quad of each face, the photos, the
  // tile of each panel (panel k shows panel_tiles[k]), the tile side and the panel side.
  std::vector<uint32_t> face_quad;
  std::vector<RoomQuad> quads;
  std::vector<PhotoTexture> photos;
  std::vector<PhotoTile> panel_tiles;
  int photo_tile_px = 0;
  int distinct_tiles = 0;  // tiles in use: the panel count unless tiles repeat
  float photo_panel_m = 0.6f;

  Eigen::Vector3f Albedo(uint32_t face_id, const Eigen::Vector3f& point_in_world) const;
  // A shader over this scene's procedural materials (the scene must outlive it).
  SurfaceShader Shader() const;
};

// Throws DataError naming the file when a photo texture cannot be read.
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
