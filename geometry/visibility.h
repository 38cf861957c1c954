#pragma once
// Mesh-vertex visibility per frame (CroCo v2 Sec. 3.1, ARKitScenes): the set of mesh vertices that
// project inside the image, lie within the depth range, and are not occluded by the mesh.
//
// Occlusion is an Embree any-hit ray from the camera centre to the vertex. The segment stops short
// of the vertex by a tolerance, max(tolerance_abs_m, tolerance_rel * distance), so that the
// triangles sharing the vertex (which the ray meets exactly at the vertex) do not hide it, and so
// that the centimetre-level noise of ARKit's depth-fusion meshes does not either. Default 2 cm /
// 0.5 %: a tenth of a typical ARKitScenes mesh edge (~5-10 cm), well below the thickness of any
// wall or furniture part.

#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/embree_scene.h"
#include "geometry/pose.h"

namespace xvc {

struct MeshVisibilityOptions {
  double tolerance_abs_m =
      0.02;  // metres the occlusion segment stops short of the vertex (at least)
  double tolerance_rel =
      0.005;  // ... or this share of the camera-vertex distance, whichever is larger
  double min_depth_m = 0.05;  // vertices closer than this (camera z) are ignored
  double max_depth_m = 0.0;   // vertices farther than this (camera z) are ignored; 0 = no limit
  double border_px = 0.0;     // pixels kept free at each image edge
  int num_threads = 0;        // 0 = all cores

  // Empty when valid, else a message naming the field, its value and the rule.
  std::string Check() const;
};

struct FrameView {
  PinholeCamera camera;
  Rigid3d cam_from_world;
};

// The mesh's vertices reordered along a Morton curve and cut into chunks of kChunkSize with their
// bounding boxes, built once per scene: a frame then skips every chunk whose box lies outside its
// frustum, instead of projecting every vertex (a frame typically sees a few per cent of a scene).
struct VertexChunks {
  static constexpr size_t kChunkSize = 256;
  explicit VertexChunks(const std::vector<Eigen::Vector3f>& vertices_in_world);
  std::vector<uint32_t> order;  // original vertex index of each slot
  std::vector<float> x, y, z;   // vertices in slot order, by coordinate (vectorises)
  size_t size() const { return order.size(); }
  Eigen::Vector3f Point(size_t slot) const { return {x[slot], y[slot], z[slot]}; }
  // Each chunk's bounding box as centre and half extent, by coordinate (one entry per chunk).
  std::vector<float> center_x, center_y, center_z, half_x, half_y, half_z;
  size_t num_chunks() const { return center_x.size(); }
};

// Sets (*keep)[c] to 0 for every chunk c whose bounding box lies wholly outside the frame's view
// volume (image rectangle less the border, min and max depth), 1 otherwise (conservative: a kept
// chunk may still have no vertex inside).
void MarkChunksInFrustum(const VertexChunks& chunks, const FrameView& view,
                         const MeshVisibilityOptions& options, std::vector<uint8_t>* keep);

// The sorted indices of the vertices visible in one frame.
std::vector<uint32_t> VisibleVertices(const EmbreeScene& scene, const VertexChunks& chunks,
                                      const FrameView& view, const MeshVisibilityOptions& options);
// The same, building the chunks for this call only.
std::vector<uint32_t> VisibleVertices(const EmbreeScene& scene,
                                      const std::vector<Eigen::Vector3f>& vertices_in_world,
                                      const FrameView& view, const MeshVisibilityOptions& options);

// VisibleVertices for every frame, frames in parallel (TBB, options.num_threads). `on_frame_done`
// (may be empty) is called once per finished frame from worker threads (for progress display); it
// must be thread-safe.
std::vector<std::vector<uint32_t>> VisibleVerticesPerFrame(
    const EmbreeScene& scene, const std::vector<Eigen::Vector3f>& vertices_in_world,
    const std::vector<FrameView>& views, const MeshVisibilityOptions& options,
    const std::function<void()>& on_frame_done = {});

// Counts of the rays a call cast, for benchmarks.
uint64_t VisibilityRaysCast();

}  // namespace xvc
