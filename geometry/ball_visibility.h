#pragma once
// Ball-occlusion visibility of 3D points (CroCo v2 Sec. 3.1, MegaDepth): every point carries a ball
// of one fixed radius; a point is visible in an image when it projects inside it (with the camera's
// distortion), lies in front of the camera, and no ball is hit by the ray from the camera centre
// before the point's own ball is reached (the segment stops at distance - radius). Embree's
// point-sphere geometry holds the balls.
//
// The radius is absolute (`radius_m`) or a multiple of the median nearest-neighbour distance of the
// points
// (`radius_nn`, found with PCL's kd-tree), and the occlusion segment stops `margin_radii` radii
// before the point's own ball. Defaults 2 x median NN and 2 radii: on 30,000 points sampled on a
// rendered room, seen by 24 views, they agree with exact mesh-ray visibility of the same points
// on 93.9 % of (point, view) pairs inside the images; without the margin the best radius reaches 78
// % (neighbours on the same surface hide the point in oblique views), and smaller balls let rays
// through the gaps between points. The curve is printed by tests/geometry/ball_visibility_test.cc
// and recorded in docs/benchmarks.md. Visibility is geometric, for all points of the model, not
// only the points an image observed in SfM.

#include <embree3/rtcore.h>

#include <functional>
#include <string>
#include <vector>

#include "geometry/camera_models.h"
#include "geometry/pose.h"

namespace xvc {

struct BallVisibilityOptions {
  double radius_m = 0.0;   // absolute ball radius in model units; 0 = use radius_nn
  double radius_nn = 2.0;  // ball radius as a multiple of the median nearest-neighbour distance
  // The occlusion segment stops this many radii before the point's own ball, so that the balls of
  // its neighbours on the same surface (within a few radii) do not hide it in oblique views.
  double margin_radii = 2.0;
  double min_depth = 1e-3;  // points closer than this (camera z, model units) are ignored
  double border_px = 0.0;   // pixels kept free at each image edge
  // Only points within this distance of the camera (model units) are considered, found with a
  // kd-tree instead of a scan of every point; 0 = all points (3D Street View bounds it so that a
  // large map costs per image only what lies around it).
  double max_distance = 0.0;
  int num_threads = 0;  // 0 = all cores

  std::string Check() const;
};

struct CameraView {
  CameraIntrinsics camera;
  Rigid3d cam_from_world;
};

// Median distance from each point to its nearest other point (PCL kd-tree). 0 for fewer than two
// points.
double MedianNearestNeighbourDistance(const std::vector<Eigen::Vector3f>& points);

// The radius the options give for these points.
double BallRadius(const std::vector<Eigen::Vector3f>& points, const BallVisibilityOptions& options);

class BallScene {
 public:
  BallScene(const std::vector<Eigen::Vector3f>& points, double radius);
  ~BallScene();
  BallScene(const BallScene&) = delete;
  BallScene& operator=(const BallScene&) = delete;
  RTCScene handle() const { return scene_; }
  double radius() const { return radius_; }

 private:
  RTCScene scene_ = nullptr;
  double radius_;
};

// The sorted indices of the points visible in each view, views in parallel.
std::vector<std::vector<uint32_t>> VisiblePointsPerView(
    const BallScene& balls, const std::vector<Eigen::Vector3f>& points,
    const std::vector<CameraView>& views, const BallVisibilityOptions& options,
    const std::function<void()>& on_view_done = {});

}  // namespace xvc
