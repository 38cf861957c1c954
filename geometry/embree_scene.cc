#include "geometry/embree_scene.h"

#include <atomic>
#include <cstring>
#include <mutex>
#include <stdexcept>

namespace xvc {
namespace {

std::mutex g_error_mutex;
std::string g_last_error;  // guarded by g_error_mutex

void ErrorCallback(void* /*user*/, RTCError code, const char* message) {
  std::lock_guard<std::mutex> lock(g_error_mutex);
  g_last_error =
      "Embree error " + std::to_string(static_cast<int>(code)) + ": " + (message ? message : "");
}

}  // namespace

RTCDevice EmbreeDevice() {
  static RTCDevice device = [] {
    RTCDevice d = rtcNewDevice(nullptr);
    if (d == nullptr) throw std::runtime_error("Embree: rtcNewDevice failed (unsupported CPU?)");
    rtcSetDeviceErrorFunction(d, ErrorCallback, nullptr);
    return d;
  }();
  return device;
}

void ThrowIfEmbreeError(const char* where) {
  std::lock_guard<std::mutex> lock(g_error_mutex);
  if (!g_last_error.empty()) {
    const std::string message = std::string(where) + ": " + g_last_error;
    g_last_error.clear();
    throw std::runtime_error(message);
  }
}

EmbreeScene::EmbreeScene(const TriangleMesh& mesh) : num_triangles_(mesh.faces.size()) {
  RTCDevice device = EmbreeDevice();
  scene_ = rtcNewScene(device);
  rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_HIGH);
  // Watertight triangle tests: without this flag a ray that runs exactly through a shared edge
  // (common with gridded meshes and cameras at grid heights) can miss both triangles and see
  // through a wall.
  rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_ROBUST);
  RTCGeometry geometry = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vertices = static_cast<float*>(rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0,
                                                               RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                               mesh.vertices_in_world.size()));
  auto* indices = static_cast<unsigned*>(
      rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                              3 * sizeof(unsigned), mesh.faces.size()));
  ThrowIfEmbreeError("EmbreeScene buffers");
  for (size_t v = 0; v < mesh.vertices_in_world.size(); ++v) {
    std::memcpy(vertices + 3 * v, mesh.vertices_in_world[v].data(), 3 * sizeof(float));
  }
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) indices[3 * f + k] = static_cast<unsigned>(mesh.faces[f][k]);
  }
  rtcCommitGeometry(geometry);
  rtcAttachGeometry(scene_, geometry);
  rtcReleaseGeometry(geometry);
  rtcCommitScene(scene_);
  ThrowIfEmbreeError("EmbreeScene commit");
}

EmbreeScene::~EmbreeScene() {
  if (scene_ != nullptr) rtcReleaseScene(scene_);
}

}  // namespace xvc
