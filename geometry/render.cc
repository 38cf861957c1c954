#include "geometry/render.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "geometry/error.h"

namespace xvc {

SurfaceShader VertexColorShader(const TriangleMesh& mesh) {
  return [&mesh](uint32_t face_id, float u, float v, const Eigen::Vector3f&) -> Eigen::Vector3f {
    if (mesh.colors.empty()) return Eigen::Vector3f::Constant(0.7f);
    const Eigen::Vector3i& f = mesh.faces[face_id];
    const Eigen::Vector3f c0 = mesh.colors[f[0]].cast<float>(),
                          c1 = mesh.colors[f[1]].cast<float>(),
                          c2 = mesh.colors[f[2]].cast<float>();
    return ((1 - u - v) * c0 + u * c1 + v * c2) / 255.0f;
  };
}

RenderedFrame RenderFrame(const EmbreeScene& scene, const SurfaceShader& shader,
                          const PinholeCamera& camera, const Rigid3d& cam_from_world,
                          const RenderOptions& options) {
  RenderedFrame frame;
  frame.bgr.create(camera.height, camera.width, CV_8UC3);
  frame.depth_m.create(camera.height, camera.width, CV_32F);
  frame.face_id.create(camera.height, camera.width, CV_32S);
  const Eigen::Matrix3f world_from_cam = cam_from_world.RotationMatrix().transpose().cast<float>();
  const Eigen::Vector3f center = CameraCenterInWorld(cam_from_world).cast<float>();
  // Tiles of 4x4 pixels, one Embree packet each.
  const int tiles_x = (camera.width + 3) / 4, tiles_y = (camera.height + 3) / 4;
  const int threads =
      options.num_threads > 0 ? options.num_threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(threads);
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<int>(0, tiles_y), [&](const tbb::blocked_range<int>& rows) {
          alignas(64) RTCRayHit16 packet;
          alignas(64) int valid[16];
          for (int ty = rows.begin(); ty != rows.end(); ++ty) {
            for (int tx = 0; tx < tiles_x; ++tx) {
              for (int k = 0; k < 16; ++k) {
                const int x = tx * 4 + (k % 4), y = ty * 4 + (k / 4);
                valid[k] = (x < camera.width && y < camera.height) ? -1 : 0;
                // Camera-frame direction with z = 1, so the hit distance t is the depth (camera z).
                const Eigen::Vector3f dir_cam((x + 0.5f - camera.cx) / camera.fx,
                                              (y + 0.5f - camera.cy) / camera.fy, 1.0f);
                const Eigen::Vector3f dir_world = world_from_cam * dir_cam;
                packet.ray.org_x[k] = center.x();
                packet.ray.org_y[k] = center.y();
                packet.ray.org_z[k] = center.z();
                packet.ray.dir_x[k] = dir_world.x();
                packet.ray.dir_y[k] = dir_world.y();
                packet.ray.dir_z[k] = dir_world.z();
                packet.ray.tnear[k] = 0.0f;
                packet.ray.tfar[k] = std::numeric_limits<float>::infinity();
                packet.ray.time[k] = 0.0f;
                packet.ray.mask[k] = 0xFFFFFFFFu;
                packet.ray.id[k] = k;
                packet.ray.flags[k] = 0;
                packet.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
                packet.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
              }
              scene.Intersect16(valid, &packet);
              for (int k = 0; k < 16; ++k) {
                const int x = tx * 4 + (k % 4), y = ty * 4 + (k / 4);
                if (!valid[k]) continue;
                cv::Vec3b& pixel = frame.bgr.at<cv::Vec3b>(y, x);
                if (packet.hit.geomID[k] == RTC_INVALID_GEOMETRY_ID) {
                  pixel = cv::Vec3b(0, 0, 0);
                  frame.depth_m.at<float>(y, x) = 0.0f;
                  frame.face_id.at<int32_t>(y, x) = -1;
                  continue;
                }
                const float t = packet.ray.tfar[k];
                const Eigen::Vector3f dir(packet.ray.dir_x[k], packet.ray.dir_y[k],
                                          packet.ray.dir_z[k]);
                const Eigen::Vector3f point = center + t * dir;
                Eigen::Vector3f normal(packet.hit.Ng_x[k], packet.hit.Ng_y[k], packet.hit.Ng_z[k]);
                normal.normalize();
                if (normal.dot(dir) > 0) normal = -normal;
                const Eigen::Vector3f to_light = (options.light_in_world - point).normalized();
                const float lambert = std::max(0.0f, normal.dot(to_light));
                const Eigen::Vector3f albedo =
                    shader(packet.hit.primID[k], packet.hit.u[k], packet.hit.v[k], point);
                const Eigen::Vector3f rgb =
                    albedo * (options.ambient + (1.0f - options.ambient) * lambert);
                auto to_byte = [](float c) {
                  return static_cast<uint8_t>(std::clamp(c * 255.0f + 0.5f, 0.0f, 255.0f));
                };
                pixel = cv::Vec3b(to_byte(rgb.z()), to_byte(rgb.y()), to_byte(rgb.x()));
                frame.depth_m.at<float>(y, x) = t;
                frame.face_id.at<int32_t>(y, x) = static_cast<int32_t>(packet.hit.primID[k]);
              }
            }
          }
        });
  });
  ThrowIfEmbreeError("RenderFrame");
  return frame;
}

double TrueOverlap(const cv::Mat& depth1_m, const PinholeCamera& camera1,
                   const Rigid3d& cam1_from_world, const cv::Mat& depth2_m,
                   const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
                   double relative_tolerance, int stride) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  int64_t valid = 0, overlapping = 0;
  for (int y = 0; y < depth1_m.rows; y += stride) {
    for (int x = 0; x < depth1_m.cols; x += stride) {
      const float d1 = depth1_m.at<float>(y, x);
      if (!(d1 > 0)) continue;
      ++valid;
      const Eigen::Vector3d p1 = camera1.RayInCam(Eigen::Vector2d(x + 0.5, y + 0.5)) * d1;
      const Eigen::Vector3d p2 = rotation * p1 + cam2_from_cam1.translation;
      const auto pixel = camera2.Project(p2);
      if (!pixel || !camera2.Contains(*pixel)) continue;
      const int u = static_cast<int>(pixel->x()), v = static_cast<int>(pixel->y());
      const float d2 = depth2_m.at<float>(v, u);
      if (d2 > 0 && std::abs(d2 - p2.z()) <= relative_tolerance * p2.z()) ++overlapping;
    }
  }
  return valid > 0 ? static_cast<double>(overlapping) / valid : 0.0;
}

CorrespondenceField TrueCorrespondences(const EmbreeScene& scene, const cv::Mat& depth1_m,
                                        const PinholeCamera& camera1,
                                        const Rigid3d& cam1_from_world,
                                        const PinholeCamera& camera2,
                                        const Rigid3d& cam2_from_world) {
  XVC_CHECK(depth1_m.type() == CV_32FC1, "a float depth map");
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  const Rigid3d world_from_cam1 = cam1_from_world.Inverse();
  const Eigen::Vector3d center2 = CameraCenterInWorld(cam2_from_world);
  CorrespondenceField field;
  field.flow = cv::Mat(depth1_m.size(), CV_32FC2);
  field.visible = cv::Mat::zeros(depth1_m.size(), CV_8UC1);
  const float inf = std::numeric_limits<float>::infinity();
  tbb::parallel_for(tbb::blocked_range<int>(0, depth1_m.rows),
                    [&](const tbb::blocked_range<int>& rows) {
                      for (int y = rows.begin(); y < rows.end(); ++y) {
                        for (int x = 0; x < depth1_m.cols; ++x) {
                          cv::Vec2f& flow = field.flow.at<cv::Vec2f>(y, x);
                          const float d1 = depth1_m.at<float>(y, x);
                          if (!(d1 > 0)) {
                            flow = cv::Vec2f(inf, inf);
                            continue;
                          }
                          const Eigen::Vector2d pixel1(x + 0.5, y + 0.5);
                          const Eigen::Vector3d p1 = camera1.RayInCam(pixel1) * d1;
                          const Eigen::Vector3d p2 = rotation * p1 + cam2_from_cam1.translation;
                          if (!(p2.z() > 1e-6)) {
                            flow = cv::Vec2f(inf, inf);  // behind camera 2: no image position
                            continue;
                          }
                          const Eigen::Vector2d pixel2(camera2.fx * p2.x() / p2.z() + camera2.cx,
                                                       camera2.fy * p2.y() / p2.z() + camera2.cy);
                          flow = cv::Vec2f(static_cast<float>(pixel2.x() - pixel1.x()),
                                           static_cast<float>(pixel2.y() - pixel1.y()));
                          if (!camera2.Contains(pixel2)) continue;
                          // Shadow ray from camera 2 to the point, stopped just short of the
                          // surface.
                          const Eigen::Vector3d point = world_from_cam1 * p1;
                          const Eigen::Vector3d towards = point - center2;
                          const double distance = towards.norm();
                          RTCRay ray;
                          ray.org_x = static_cast<float>(center2.x());
                          ray.org_y = static_cast<float>(center2.y());
                          ray.org_z = static_cast<float>(center2.z());
                          ray.dir_x = static_cast<float>(towards.x() / distance);
                          ray.dir_y = static_cast<float>(towards.y() / distance);
                          ray.dir_z = static_cast<float>(towards.z() / distance);
                          ray.tnear = 0.0f;
                          ray.tfar = static_cast<float>(distance * (1.0 - 1e-3) - 1e-4);
                          ray.time = 0.0f;
                          ray.mask = 0xffffffffu;
                          ray.id = 0;
                          ray.flags = 0;
                          if (!scene.Occluded1(&ray)) field.visible.at<uchar>(y, x) = 1;
                        }
                      }
                    });
  return field;
}

}  // namespace xvc
