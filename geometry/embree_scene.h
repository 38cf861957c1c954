#pragma once
// RAII wrappers over Embree 3: one device for the process (with an error callback that turns Embree
// errors into exceptions at the next check), and a committed, static triangle scene built from a
// TriangleMesh.

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <string>

#include "geometry/mesh.h"

namespace xvc {

// The process-wide Embree device. Its error callback records the last error; ThrowIfEmbreeError()
// raises it.
RTCDevice EmbreeDevice();
void ThrowIfEmbreeError(const char* where);

// Fills lane `lane` of a 16-ray packet with a segment from `origin` along `direction` for t in [0,
// tfar] (the direction need not be unit length).
inline void SetRayLane(RTCRay16* packet, int lane, const Eigen::Vector3f& origin,
                       const Eigen::Vector3f& direction, float tfar) {
  packet->org_x[lane] = origin.x();
  packet->org_y[lane] = origin.y();
  packet->org_z[lane] = origin.z();
  packet->dir_x[lane] = direction.x();
  packet->dir_y[lane] = direction.y();
  packet->dir_z[lane] = direction.z();
  packet->tnear[lane] = 0.0f;
  packet->tfar[lane] = tfar;
  packet->time[lane] = 0.0f;
  packet->mask[lane] = 0xFFFFFFFFu;
  packet->id[lane] = static_cast<unsigned>(lane);
  packet->flags[lane] = 0;
}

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
