#pragma once
// RAII wrappers over Embree 3: one device for the process (with an error callback that turns Embree
// errors into exceptions at the next check), and a committed, static triangle scene built from a
// TriangleMesh.

#include <embree3/rtcore.h>

#include <string>

#include "geometry/mesh.h"

namespace xvc {

// The process-wide Embree device. Its error callback records the last error; ThrowIfEmbreeError()
// raises it.
RTCDevice EmbreeDevice();
void ThrowIfEmbreeError(const char* where);

class EmbreeScene {
 public:
  // Builds a high-quality BVH over the mesh's triangles. The mesh must outlive nothing: vertices
  // are copied.
  explicit EmbreeScene(const TriangleMesh& mesh);
  ~EmbreeScene();
  EmbreeScene(const EmbreeScene&) = delete;
  EmbreeScene& operator=(const EmbreeScene&) = delete;

  RTCScene handle() const { return scene_; }
  size_t num_triangles() const { return num_triangles_; }

  // Closest hits for a packet of 16 rays; `valid[k]` is -1 for active lanes, 0 for inactive ones.
  void Intersect16(const int* valid, RTCRayHit16* rays) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    rtcIntersect16(valid, scene_, &context, rays);
  }
  // Any-hit test for a packet of 16 rays: an occluded lane gets tfar = -inf.
  void Occluded16(const int* valid, RTCRay16* rays) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    rtcOccluded16(valid, scene_, &context, rays);
  }
  // Single-ray any-hit test (reference loops, tests).
  bool Occluded1(RTCRay* ray) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    rtcOccluded1(scene_, &context, ray);
    return ray->tfar < 0;
  }

 private:
  RTCScene scene_ = nullptr;
  size_t num_triangles_ = 0;
};

}  // namespace xvc
