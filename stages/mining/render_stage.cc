#include "stages/mining/render_stage.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "geometry/arkitscenes.h"
#include "geometry/embree_scene.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/render.h"
#include "stages/catalogue/json_text.h"
#include "training/benchmarks/formats.h"

namespace xvc {
namespace fs = std::filesystem;
namespace {

void WriteImage(const fs::path& path, const cv::Mat& image) {
  std::vector<uchar> bytes;
  if (!cv::imencode(".png", image, bytes))
    throw std::runtime_error(path.string() + ": PNG encoding failed");
  WriteFileAtomically(path.string(), std::string(bytes.begin(), bytes.end()));
}

cv::Mat DepthToMillimetres(const cv::Mat& depth_m) {
  cv::Mat mm(depth_m.size(), CV_16U);
  for (int y = 0; y < depth_m.rows; ++y)
    for (int x = 0; x < depth_m.cols; ++x)
      mm.at<uint16_t>(y, x) = static_cast<uint16_t>(
          std::clamp(std::lround(depth_m.at<float>(y, x) * 1000.0f), 0L, 65535L));
  return mm;
}

// Middlebury's calib.txt for a rendered rectified pair (baseline in mm, as Middlebury's).
std::string StereoCalibText(const PinholeCamera& camera, double baseline_m, int ndisp) {
  char text[512];
  std::snprintf(text, sizeof(text),
                "cam0=[%.6f 0 %.6f; 0 %.6f %.6f; 0 0 1]\ncam1=[%.6f 0 %.6f; 0 %.6f %.6f; 0 0 1]\n"
                "doffs=0\nbaseline=%.6f\nwidth=%d\nheight=%d\nndisp=%d\n",
                camera.fx, camera.cx, camera.fy, camera.cy, camera.fx, camera.cx, camera.fy,
                camera.cy, baseline_m * 1000.0, camera.width, camera.height, ndisp);
  return text;
}

// One stereo or flow pair: both frames, the ground truth from frame 1's depth, the mask.
void RenderPair(const EmbreeScene& scene, const SurfaceShader& shader, const PinholeCamera& camera,
                const Rigid3d& pose1, const Rigid3d& pose2, const RenderOptions& render_options,
                const RenderStageOptions& options, const fs::path& dir) {
  const RenderedFrame first = RenderFrame(scene, shader, camera, pose1, render_options);
  const RenderedFrame second = RenderFrame(scene, shader, camera, pose2, render_options);
  const CorrespondenceField field =
      TrueCorrespondences(scene, first.depth_m, camera, pose1, camera, pose2);
  cv::Mat mask(first.depth_m.size(), CV_8UC1);
  for (int y = 0; y < mask.rows; ++y)
    for (int x = 0; x < mask.cols; ++x)
      mask.at<uchar>(y, x) = !std::isfinite(field.flow.at<cv::Vec2f>(y, x)[0]) ? 0
                             : field.visible.at<uchar>(y, x)                   ? 255
                                                                               : 128;
  fs::create_directories(dir);
  if (options.layout == "stereo") {
    cv::Mat disparity(mask.size(), CV_32FC1);
    float largest = 0;
    for (int y = 0; y < mask.rows; ++y) {
      for (int x = 0; x < mask.cols; ++x) {
        const float u = field.flow.at<cv::Vec2f>(y, x)[0];
        disparity.at<float>(y, x) = std::isfinite(u) ? -u : std::numeric_limits<float>::infinity();
        if (std::isfinite(u)) largest = std::max(largest, -u);
      }
    }
    benchmarks::WritePfm((dir / "disp0GT.pfm").string(), disparity);
    WriteFileAtomically((dir / "calib.txt").string(),
                        StereoCalibText(camera, options.baseline_m,
                                        static_cast<int>(std::ceil(largest / 16.0)) * 16 + 16));
  } else {
    benchmarks::WriteFlo((dir / "flow.flo").string(), field.flow);
  }
  WriteImage(dir / "mask0nocc.png", mask);
  WriteImage(dir / "im1.png", second.bgr);
  WriteImage(dir / "im0.png", first.bgr);  // last: a pair with im0.png is complete
}

}  // namespace

std::vector<std::string> ExpandPhotoTextures(const std::vector<std::string>& entries) {
  std::vector<std::string> files;
  for (const std::string& entry : entries) {
    std::error_code error;
    if (fs::is_directory(entry, error)) {
      std::vector<std::string> found;
      for (const auto& item : fs::directory_iterator(entry, error)) {
        std::string extension = item.path().extension().string();
        std::transform(extension.begin(), extension.end(), extension.begin(),
                       [](unsigned char c) { return std::tolower(c); });
        if (item.is_regular_file(error) &&
            (extension == ".jpg" || extension == ".jpeg" || extension == ".png"))
          found.push_back(item.path().string());
      }
      if (found.empty()) throw DataError(entry, "", "folder holds no .jpg, .jpeg or .png image");
      std::sort(found.begin(), found.end());
      files.insert(files.end(), found.begin(), found.end());
    } else if (fs::is_regular_file(entry, error)) {
      files.push_back(entry);
    } else {
      throw DataError(entry, "", "no such file or folder");
    }
  }
  return files;
}

std::string RenderStageOptions::Check() const {
  if (layout != "arkitscenes" && layout != "stereo" && layout != "flow")
    return "--layout must be arkitscenes, stereo or flow, not '" + layout + "'";
  if (!(baseline_m > 0 && baseline_m < 10)) return "--baseline-m must be in (0, 10) metres";
  if (!(flow_step_s > 0 && flow_step_s < 10)) return "--flow-step-s must be in (0, 10) seconds";
  if (root.empty()) return "--root is required";
  if (scenes.empty()) return "--scenes needs at least one video id";
  for (const auto& s : scenes)
    if (s.empty() || s.find('/') != std::string::npos || s.find('_') != std::string::npos)
      return "--scenes: video id '" + s + "' must be non-empty without '/' or '_'";
  if (frames < 2) return "--frames must be >= 2, got " + std::to_string(frames);
  if (!(fps > 0 && fps <= 120)) return "--fps must be in (0, 120], got " + std::to_string(fps);
  if (width < 16 || height < 16) return "--width and --height must be >= 16";
  if (!(focal_share > 0.1 && focal_share < 10)) return "--focal-share must be in (0.1, 10)";
  if (threads < 0) return "--threads must be >= 0";
  if (!photo_textures.empty() && !mesh.empty())
    return "--photo-textures texture the procedural rooms; a --mesh brings its own colours";
  try {
    ExpandPhotoTextures(photo_textures);
  } catch (const DataError& error) {
    return std::string("--photo-textures: ") + error.what();
  }
  return RoomOptionsFor(*this, scenes.front()).Check();
}

nlohmann::json RenderStageOptions::ToJson() const {
  nlohmann::json json = {{"root", root},
                         {"scenes", scenes},
                         {"mesh", mesh},
                         {"frames", frames},
                         {"fps", fps},
                         {"width", width},
                         {"height", height},
                         {"focal_share", focal_share},
                         {"lowres", lowres},
                         {"cell_m", cell_m},
                         {"texture_scale", texture_scale},
                         {"boxes", boxes},
                         {"dividing_wall", dividing_wall},
                         {"seed", seed}};
  // Added only off the default, so that the markers of earlier ARKitScenes renders stay valid.
  if (!photo_textures.empty()) {
    json["photo_textures"] = photo_textures;
    json["photo_panel_m"] = photo_panel_m;
  }
  if (layout != "arkitscenes") {
    json["layout"] = layout;
    json[layout == "stereo" ? "baseline_m" : "flow_step_s"] =
        layout == "stereo" ? baseline_m : flow_step_s;
  }
  return json;
}

SyntheticRoomOptions RoomOptionsFor(const RenderStageOptions& options,
                                    const std::string& video_id) {
  const uint64_t h = Fnv1a64(video_id + "#" + std::to_string(options.seed));
  SyntheticRoomOptions room;
  room.width_m = 5.0 + 2.0 * ((h & 0xFF) / 255.0);
  room.depth_m = 4.0 + 2.0 * (((h >> 8) & 0xFF) / 255.0);
  room.height_m = 2.6 + 0.4 * (((h >> 16) & 0xFF) / 255.0);
  room.num_boxes = options.boxes;
  room.cell_m = options.cell_m;
  room.texture_scale = options.texture_scale;
  room.photo_textures = ExpandPhotoTextures(options.photo_textures);
  room.photo_panel_m = options.photo_panel_m;
  room.dividing_wall = options.dividing_wall;
  room.seed = h;
  return room;
}

CameraPathOptions PathOptionsFor(const RenderStageOptions& options, const std::string& video_id) {
  CameraPathOptions path;
  path.duration_s = options.frames / options.fps;
  path.seed = Fnv1a64(video_id + "#path#" + std::to_string(options.seed));
  return path;
}

double FirstTimestampFor(const std::string& video_id) {
  return 1000.0 + static_cast<double>(Fnv1a64(video_id) % 1000) + 0.137;
}

StageSummary RunRender(const RenderStageOptions& options) {
  StageSummary summary;
  summary.units = static_cast<int>(options.scenes.size());
  const auto start = std::chrono::steady_clock::now();
  // A scene's render depends on its own id and the options, not on which other scenes the
  // command lists: adding scenes to a list keeps the ones already rendered.
  nlohmann::json per_scene = options.ToJson();
  per_scene.erase("scenes");
  const std::string config_hash = HashHex(JsonText(per_scene));
  for (const std::string& video_id : options.scenes) {
    const fs::path dir = fs::path(options.root) / video_id;
    const fs::path marker = dir / ".xvc-render.json";
    if (!options.force && fs::exists(marker)) {
      try {
        if (nlohmann::json::parse(ReadFileToString(marker.string())).value("config_hash", "") ==
            config_hash) {
          ++summary.skipped;
          continue;
        }
      } catch (const std::exception&) {
        // A corrupt marker: render again.
      }
    }
    try {
      SyntheticScene room;
      std::unique_ptr<TriangleMesh> loaded;
      if (options.mesh.empty()) {
        room = MakeSyntheticRoom(RoomOptionsFor(options, video_id));
        if (!room.photos.empty()) {
          SPDLOG_INFO(
              "{}: {} photo panels of {} m from {} photos, tiles of {} px ({:.0f} texels per "
              "metre), {} distinct{}",
              video_id, room.panel_tiles.size(), room.photo_panel_m, room.photos.size(),
              room.photo_tile_px, room.photo_tile_px / room.photo_panel_m, room.distinct_tiles,
              room.distinct_tiles < static_cast<int>(room.panel_tiles.size())
                  ? " (tiles repeat: more photos would avoid it)"
                  : "");
        }
      } else {
        room.mesh = ReadPly(options.mesh);
        Eigen::AlignedBox3d box;
        for (const auto& v : room.mesh.vertices_in_world) box.extend(v.cast<double>());
        room.room = box;
        room.light_in_world =
            box.center().cast<float>() + Eigen::Vector3f(0, 0, 0.4f * box.sizes().z());
      }
      const SurfaceShader shader =
          options.mesh.empty() ? room.Shader() : VertexColorShader(room.mesh);
      const EmbreeScene scene(room.mesh);
      const CameraPathOptions path = PathOptionsFor(options, video_id);
      const double t0 = FirstTimestampFor(video_id);
      RenderOptions render_options;
      render_options.light_in_world = room.light_in_world;
      render_options.num_threads = options.threads;

      fs::create_directories(dir);
      if (options.layout != "arkitscenes") {
        PinholeCamera camera;
        camera.width = options.width;
        camera.height = options.height;
        camera.fx = camera.fy = options.focal_share * options.width;
        camera.cx = options.width / 2.0;
        camera.cy = options.height / 2.0;
        Progress progress("render " + video_id + " " + options.layout + " pairs", options.frames,
                          options.progress);
        // A killed render resumes at the pair it stopped at: the pairs of a run with this
        // configuration that have their im0.png (written last) are kept.
        const fs::path partial = dir / ".xvc-render-partial.json";
        bool resume = false;
        try {
          resume =
              fs::exists(partial) &&
              nlohmann::json::parse(ReadFileToString(partial.string())).value("config_hash", "") ==
                  config_hash;
        } catch (const std::exception&) {
        }
        WriteFileAtomically(partial.string(), JsonText({{"config_hash", config_hash}}, 2));
        // The pairs spread over one loop of the default camera path (12 s), whatever their number:
        // flow_step_s then means the same motion for any --frames.
        CameraPathOptions loop = path;
        loop.duration_s = CameraPathOptions().duration_s;
        for (int i = 0; i < options.frames; ++i) {
          const double t = i * loop.duration_s / options.frames;
          const Rigid3d pose1 = CameraPoseAt(room, loop, t);
          // The right camera: baseline_m along the left camera's x axis (p_right = p_left - b e_x).
          const Rigid3d pose2 = options.layout == "stereo"
                                    ? Rigid3d(Eigen::Quaterniond::Identity(),
                                              Eigen::Vector3d(-options.baseline_m, 0, 0)) *
                                          pose1
                                    : CameraPoseAt(room, loop, t + options.flow_step_s);
          char name[16];
          std::snprintf(name, sizeof(name), "%03d", i);
          if (!(resume && fs::exists(dir / name / "im0.png")))
            RenderPair(scene, shader, camera, pose1, pose2, render_options, options, dir / name);
          progress.Tick();
        }
        progress.Finish();
        nlohmann::json done = options.ToJson();
        done["config_hash"] = config_hash;
        WriteFileAtomically(marker.string(), JsonText(done, 2));
        fs::remove(partial);
        SPDLOG_INFO("{}: {} {} pairs", video_id, options.frames, options.layout);
        ++summary.done;
        continue;
      }
      WritePly((dir / (video_id + "_3dod_mesh.ply")).string(), room.mesh);
      // The traj at 3x the frame rate, from before the first to after the last frame: the reader
      // interpolates.
      std::string traj;
      // Rows are offset from the frames by 12.3 ms and run one step past both ends.
      const double traj_step = 1.0 / (3.0 * options.fps);
      const int traj_rows = 3 * (options.frames - 1) + 3;
      for (int k = -1; k <= traj_rows; ++k) {
        const double t = t0 + 0.0123 + k * traj_step;
        traj += FormatTrajRow({t, CameraPoseAt(room, path, t - t0)}) + "\n";
      }
      WriteFileAtomically((dir / "lowres_wide.traj").string(), traj);

      PinholeCamera vga;
      vga.width = options.width;
      vga.height = options.height;
      vga.fx = vga.fy = options.focal_share * options.width;
      vga.cx = options.width / 2.0;
      vga.cy = options.height / 2.0;
      PinholeCamera lowres = vga;
      const double scale = 256.0 / options.width;
      lowres.width = 256;
      lowres.height = static_cast<int>(std::lround(options.height * scale));
      lowres.fx *= scale;
      lowres.fy *= scale;
      lowres.cx *= scale;
      lowres.cy *= scale;

      Progress progress("render " + video_id + " frames", options.frames, options.progress);
      for (int i = 0; i < options.frames; ++i) {
        const double t = std::round((t0 + i / options.fps) * 1000.0) / 1000.0;
        const Rigid3d pose = CameraPoseAt(room, path, t - t0);
        const std::string stem = ArkitFrameStem(video_id, t);
        // Every fifth .pincam is named one millisecond late, as happens in the real data.
        const std::string pincam_stem = ArkitFrameStem(video_id, i % 5 == 3 ? t + 0.001 : t);
        const RenderedFrame frame = RenderFrame(scene, shader, vga, pose, render_options);
        WriteImage(dir / "vga_wide" / (stem + ".png"), frame.bgr);
        WriteFileAtomically((dir / "vga_wide_intrinsics" / (pincam_stem + ".pincam")).string(),
                            FormatPincam(vga));
        if (options.lowres) {
          const RenderedFrame small = RenderFrame(scene, shader, lowres, pose, render_options);
          WriteImage(dir / "lowres_wide" / (stem + ".png"), small.bgr);
          WriteImage(dir / "lowres_depth" / (stem + ".png"), DepthToMillimetres(small.depth_m));
          WriteFileAtomically((dir / "lowres_wide_intrinsics" / (pincam_stem + ".pincam")).string(),
                              FormatPincam(lowres));
        }
        progress.Tick();
      }
      progress.Finish();
      nlohmann::json done = options.ToJson();
      done["config_hash"] = config_hash;
      done["vertices"] = room.mesh.NumVertices();
      done["faces"] = room.mesh.NumFaces();
      WriteFileAtomically(marker.string(), JsonText(done, 2));
      SPDLOG_INFO("{}: {} frames, mesh of {} vertices / {} faces", video_id, options.frames,
                  room.mesh.NumVertices(), room.mesh.NumFaces());
      ++summary.done;
    } catch (const std::exception& error) {
      SPDLOG_ERROR("{}: failed: {}", video_id, error.what());
      ++summary.failed;
      ++summary.failure_reasons[error.what()];
    }
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace xvc
