// Visibility stage throughput against a bare Embree loop over the same rays, in the same run.
//
//   build/bench/bench_visibility [--cell-m 0.016] [--frames 500] [--threads 0] [--repeat 1]
//
// The scene: a procedural room tessellated to >= 1M triangles, 500 frames along the camera path at
// 640x480. "stage" = VisibleVerticesPerFrame (projection, culling, packet set-up, rtcOccluded16,
// result lists); "bare" = rtcOccluded16 over precomputed packets of exactly the same rays in the
// same packing order (nothing else), same threads. With --repeat N the two run alternately N times
// in the process and the figures are medians (the ratio is the median of the N per-round ratios),
// which is what makes the ratio readable on a noisy machine.
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>

#include "bench/bench_util.h"
#include "geometry/synthetic_room.h"
#include "geometry/visibility.h"

using namespace xvc;

int main(int argc, char** argv) {
  double cell_m = 0.016;
  int frames = 500, threads = 0, repeat = 1;
  CLI::App app("Visibility benchmark");
  app.add_option("--cell-m", cell_m);
  app.add_option("--frames", frames);
  app.add_option("--threads", threads);
  app.add_option("--repeat", repeat, "alternate stage and bare runs this many times")
      ->check(CLI::PositiveNumber);
  CLI11_PARSE(app, argc, argv);

  SyntheticRoomOptions room_options;
  room_options.cell_m = cell_m;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  const EmbreeScene scene(room.mesh);
  PinholeCamera camera;
  camera.width = 640;
  camera.height = 480;
  camera.fx = camera.fy = 0.92 * 640;
  camera.cx = 320;
  camera.cy = 240;
  CameraPathOptions path;
  path.duration_s = 60;
  std::vector<FrameView> views;
  for (int i = 0; i < frames; ++i)
    views.push_back({camera, CameraPoseAt(room, path, 60.0 * i / frames)});
  MeshVisibilityOptions options;
  options.num_threads = threads;

  // Warm-up, then the stage's function.
  VisibleVerticesPerFrame(scene, room.mesh.vertices_in_world, {views[0]}, options);

  // The per-scene chunk build alone, and the per-frame work alone (chunks prebuilt), to split the
  // stage's cost.
  std::unique_ptr<VertexChunks> chunks;
  const double chunks_s =
      bench::Seconds([&] { chunks = std::make_unique<VertexChunks>(room.mesh.vertices_in_world); });
  double frames_s = 0;
  {
    tbb::task_arena frames_arena(threads > 0 ? threads : tbb::this_task_arena::max_concurrency());
    frames_s = bench::Seconds([&] {
      frames_arena.execute([&] {
        tbb::parallel_for(size_t(0), views.size(),
                          [&](size_t f) { VisibleVertices(scene, *chunks, views[f], options); });
      });
    });
  }

  // The same rays, precomputed as packets per frame (outside the timed region).
  struct alignas(64) Packet {
    RTCRay16 ray;
    int valid[16];
  };
  std::vector<std::vector<Packet>> packets(views.size());
  uint64_t bare_rays = 0;
  for (size_t f = 0; f < views.size(); ++f) {
    const Eigen::Vector3f center = CameraCenterInWorld(views[f].cam_from_world).cast<float>();
    const Eigen::Matrix3f rotation = views[f].cam_from_world.RotationMatrix().cast<float>();
    const Eigen::Vector3f translation = views[f].cam_from_world.translation.cast<float>();
    int lanes = 16;
    // Same packets as the stage forms: vertices in the chunks' (Morton) order.
    for (uint32_t slot = 0; slot < room.mesh.NumVertices(); ++slot) {
      const Eigen::Vector3f p = chunks->Point(slot);
      const Eigen::Vector3f pc = rotation * p + translation;
      if (!(pc.z() > options.min_depth_m)) continue;
      const float u = camera.fx * pc.x() / pc.z() + camera.cx,
                  w = camera.fy * pc.y() / pc.z() + camera.cy;
      if (!(u >= 0 && u < camera.width && w >= 0 && w < camera.height)) continue;
      const Eigen::Vector3f d = p - center;
      const float distance = d.norm();
      const float tolerance =
          std::max<float>(options.tolerance_abs_m, options.tolerance_rel * distance);
      if (distance <= tolerance) continue;
      if (lanes == 16) {
        packets[f].emplace_back();
        for (int k = 0; k < 16; ++k) packets[f].back().valid[k] = 0;
        lanes = 0;
      }
      Packet& packet = packets[f].back();
      SetRayLane(&packet.ray, lanes, center, d, 1.0f - tolerance / distance);
      packet.valid[lanes] = -1;
      ++lanes;
      ++bare_rays;
    }
  }
  const int arena_threads = threads > 0 ? threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(arena_threads);
  std::vector<uint64_t> visible_per_frame(views.size(), 0);
  auto run_bare = [&] {
    arena.execute([&] {
      tbb::parallel_for(size_t(0), views.size(), [&](size_t f) {
        uint64_t count = 0;
        for (Packet& packet : packets[f]) {
          RTCRay16 ray = packet.ray;  // tfar is overwritten by the call
          scene.Occluded16(packet.valid, &ray);
          for (int k = 0; k < 16; ++k) count += packet.valid[k] && ray.tfar[k] >= 0;
        }
        visible_per_frame[f] = count;
      });
    });
  };
  std::vector<std::vector<uint32_t>> sets;
  std::vector<double> stage_runs, bare_runs, ratio_runs;
  uint64_t rays = 0;
  for (int round = 0; round < repeat; ++round) {
    const uint64_t rays_before = VisibilityRaysCast();
    stage_runs.push_back(bench::Seconds([&] {
      sets = VisibleVerticesPerFrame(scene, room.mesh.vertices_in_world, views, options);
    }));
    rays = VisibilityRaysCast() - rays_before;
    bare_runs.push_back(bench::Seconds(run_bare));
    ratio_runs.push_back((rays / stage_runs.back()) / (bare_rays / bare_runs.back()));
    if (repeat > 1)
      std::fprintf(stderr, "round %d: stage %.3f s, bare %.3f s, ratio %.3f\n", round + 1,
                   stage_runs.back(), bare_runs.back(), ratio_runs.back());
  }
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    const size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
  };
  const double stage_s = median(stage_runs), bare_s = median(bare_runs);
  const double ratio = median(ratio_runs);
  uint64_t bare_visible = 0;
  for (uint64_t c : visible_per_frame) bare_visible += c;
  uint64_t stage_visible = 0;
  for (const auto& s : sets) stage_visible += s.size();

  std::printf(
      "{\"bench\": \"visibility\", \"triangles\": %zu, \"vertices\": %zu, \"frames\": %d, "
      "\"threads\": %d, \"rounds\": %d,\n"
      " \"stage_rays\": %llu, \"stage_s\": %.3f, \"stage_mrays_per_s\": %.2f,\n"
      " \"bare_rays\": %llu, \"bare_s\": %.3f, \"bare_mrays_per_s\": %.2f, "
      "\"ratio_stage_over_bare\": %.3f,\n"
      " \"chunk_build_s\": %.3f, \"per_frame_work_s\": %.3f,\n \"visible_stage\": %llu, "
      "\"visible_bare\": %llu, \"peak_rss_mib\": %.0f}\n",
      room.mesh.NumFaces(), room.mesh.NumVertices(), frames, arena_threads, repeat,
      static_cast<unsigned long long>(rays), stage_s, rays / stage_s / 1e6,
      static_cast<unsigned long long>(bare_rays), bare_s, bare_rays / bare_s / 1e6, ratio, chunks_s,
      frames_s, static_cast<unsigned long long>(stage_visible),
      static_cast<unsigned long long>(bare_visible), bench::PeakRssMiB());
  return 0;
}
