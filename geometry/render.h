#pragma once
// Ray-cast rendering with Embree: colour, metric depth (camera z) and the face id per pixel. Used
// to make ARKitScenes-format test scenes with ground truth (xvc-render) and synthetic training
// pairs from meshes.

#include <Eigen/Core>
#include <functional>
#include <opencv2/core.hpp>

#include "geometry/camera.h"
#include "geometry/embree_scene.h"
#include "geometry/mesh.h"
#include "geometry/pose.h"

namespace xvc {

// The albedo (RGB in [0, 1]) of face `face_id` at a world point. Must be thread-safe.
using SurfaceShader = std::function<Eigen::Vector3f(uint32_t face_id, float u, float v,
                                                    const Eigen::Vector3f& point_in_world)>;

// Interpolates the mesh's vertex colours (barycentric u, v as Embree reports them); grey without
// colours.
SurfaceShader VertexColorShader(const TriangleMesh& mesh);

struct RenderOptions {
  Eigen::Vector3f light_in_world = Eigen::Vector3f::Zero();  // point light position, metres
  float ambient = 0.35f;  // share of the albedo lit without the light
  int num_threads = 0;    // 0 = all cores
};

struct RenderedFrame {
  cv::Mat bgr;      // CV_8UC3, OpenCV channel order
  cv::Mat depth_m;  // CV_32F, camera z in metres at the pixel centre; 0 where the ray hits nothing
  cv::Mat face_id;  // CV_32S, the hit face, -1 where nothing
};

RenderedFrame RenderFrame(const EmbreeScene& scene, const SurfaceShader& shader,
                          const PinholeCamera& camera, const Rigid3d& cam_from_world,
                          const RenderOptions& options);

// Ground-truth overlap of two rendered frames: the share of valid pixels of frame 1 whose 3D point
// projects inside frame 2, in front of it, with a depth within `relative_tolerance` of frame 2's
// depth at that pixel (so occluded points do not count). Evaluated on every `stride`-th pixel in
// each direction.
double TrueOverlap(const cv::Mat& depth1_m, const PinholeCamera& camera1,
                   const Rigid3d& cam1_from_world, const cv::Mat& depth2_m,
                   const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
                   double relative_tolerance = 0.02, int stride = 1);

// Exact dense correspondences of a rendered frame 1 in frame 2 (stereo disparity, optical flow):
// for every pixel of frame 1 whose ray hit the scene, its surface point (from depth1_m at the
// pixel centre) projected into camera 2.
struct CorrespondenceField {
  cv::Mat flow;     // CV_32FC2: (u2 - u1, v2 - v1) px; +inf where frame 1's ray hit nothing
  cv::Mat visible;  // CV_8UC1: 1 where the point is in front of camera 2, inside its image and
                    // not hidden from it (an Embree shadow ray from camera 2's centre)
};
CorrespondenceField TrueCorrespondences(const EmbreeScene& scene, const cv::Mat& depth1_m,
                                        const PinholeCamera& camera1,
                                        const Rigid3d& cam1_from_world,
                                        const PinholeCamera& camera2,
                                        const Rigid3d& cam2_from_world);

}  // namespace xvc
