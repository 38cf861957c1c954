#include "geometry/visibility.h"

#include <gtest/gtest.h>

#include <limits>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <set>
#include <tuple>

#include "geometry/error.h"
#include "geometry/render.h"
#include "geometry/synthetic_room.h"
#include "pairing/overlap.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

PinholeCamera SmallCamera() {
  PinholeCamera camera;
  camera.width = 160;
  camera.height = 120;
  camera.fx = camera.fy = 150;
  camera.cx = 80;
  camera.cy = 60;
  return camera;
}

// Photo panels, with ground truth: two coded 256 x 256 "photos" (red = column, green = row, blue =
// which photo) on the room's faces. Within a panel the albedo decodes to the panel's tile: the
// column grows along the quad's first axis and the row falls along its second, at tile side /
// panel side pixels per metre both ways; no two panels show the same tile (the photos hold more
// tiles than the room has panels), and both photos are used. A missing photo is a DataError
// naming it.
TEST(SyntheticRoom, PhotoPanelsShowDistinctTilesOfThePhotos) {
  test::TempDir dir;
  std::vector<std::string> photos;
  for (int id = 0; id < 2; ++id) {
    cv::Mat coded(256, 256, CV_8UC3);
    for (int row = 0; row < 256; ++row)
      for (int col = 0; col < 256; ++col)
        coded.at<cv::Vec3b>(row, col) = cv::Vec3b(static_cast<uchar>(200 * id), row, col);  // BGR
    photos.push_back(dir.File("photo" + std::to_string(id) + ".png"));
    ASSERT_TRUE(cv::imwrite(photos.back(), coded));
  }
  SyntheticRoomOptions options;
  options.photo_textures = photos;
  const float panel_m = 0.7f;
  options.photo_panel_m = panel_m;
  const SyntheticScene scene = MakeSyntheticRoom(options);
  ASSERT_EQ(scene.photos.size(), 2u);
  ASSERT_EQ(scene.face_quad.size(), scene.mesh.faces.size());
  const int panels = static_cast<int>(scene.panel_tiles.size());
  const int side = scene.photo_tile_px;
  EXPECT_GE(2 * (256 / side) * (256 / side), panels) << "enough tiles for every panel";
  EXPECT_LT(2 * (256 / (side + 1)) * (256 / (side + 1)), panels) << "and the largest such tiles";
  EXPECT_EQ(scene.distinct_tiles, panels);
  std::set<std::tuple<int, int, int>> dealt;
  for (const PhotoTile& tile : scene.panel_tiles) dealt.insert({tile.photo, tile.x, tile.y});
  EXPECT_EQ(static_cast<int>(dealt.size()), panels) << "no tile on two panels";

  // The floor (the first quad: origin (0, 0, 0), axes +x and +y), decoded panel by panel.
  const RoomQuad& floor = scene.quads[scene.face_quad[0]];
  ASSERT_TRUE(floor.a_unit.isApprox(Eigen::Vector3f::UnitX()));
  auto decode = [&](float s_m, float t_m) {
    const Eigen::Vector3f albedo =
        scene.Albedo(0, floor.origin + s_m * floor.a_unit + t_m * floor.b_unit) * 255.0f;
    return Eigen::Vector3f(albedo.x(), albedo.y(), albedo.z() > 100 ? 1.0f : 0.0f);
  };
  std::set<int> used;
  const double pixels_per_m = side / panel_m;
  for (int i = 0; i < floor.panels_a - 1; ++i) {
    for (int j = 0; j < floor.panels_b - 1; ++j) {
      SCOPED_TRACE(std::to_string(i) + " " + std::to_string(j));
      const PhotoTile& tile = scene.panel_tiles[floor.first_panel + j * floor.panels_a + i];
      const float s0 = panel_m * i + 0.1f, t0 = panel_m * j + 0.1f, step = 0.4f;
      const Eigen::Vector3f a = decode(s0, t0), b = decode(s0 + step, t0),
                            c = decode(s0, t0 + step);
      EXPECT_EQ(a.z(), tile.photo);
      EXPECT_EQ(b.z(), tile.photo);
      used.insert(static_cast<int>(a.z()));
      // Column tile.x + 0.1 m * density (pixel centres at +0.5), row counted from the tile's top.
      EXPECT_NEAR(a.x(), tile.x + 0.1 * pixels_per_m - 0.5, 1.0);
      EXPECT_NEAR(a.y(), tile.y + (1 - 0.1 / panel_m) * side - 0.5, 1.0);
      EXPECT_NEAR(b.x() - a.x(), step * pixels_per_m, 1.0);
      EXPECT_NEAR(a.y() - c.y(), step * pixels_per_m, 1.0);
      EXPECT_NEAR(b.y(), a.y(), 1.0) << "moving along a keeps the row";
      EXPECT_NEAR(c.x(), a.x(), 1.0) << "moving along b keeps the column";
    }
  }
  EXPECT_EQ(used.size(), 2u);

  options.photo_textures.push_back(dir.File("missing.jpg"));
  try {
    MakeSyntheticRoom(options);
    ADD_FAILURE() << "no error for a missing photo";
  } catch (const DataError& error) {
    EXPECT_NE(std::string(error.what()).find("missing.jpg"), std::string::npos) << error.what();
  }
}

// A vertex behind an occluding quad is hidden; the same vertex with the occluder gone is visible.
TEST(MeshVisibility, OccluderHidesVertexBehindIt) {
  TriangleMesh mesh;
  // Occluder quad at z = 2 (world = camera frame here), target vertex at z = 4 behind its centre.
  mesh.vertices_in_world = {{-0.6f, -0.6f, 2}, {0.6f, -0.6f, 2}, {0.6f, 0.6f, 2}, {-0.6f, 0.6f, 2},
                            {0, 0, 4},         {3, 0, 4},        {0.6f, -0.3f, 2}};
  mesh.faces = {{0, 1, 2}, {0, 2, 3}};
  const EmbreeScene scene(mesh);
  const FrameView view{SmallCamera(), Rigid3d()};
  const std::vector<uint32_t> visible =
      VisibleVertices(scene, mesh.vertices_in_world, view, MeshVisibilityOptions());
  // The quad's own corners are visible despite their triangles (the tolerance); vertex 4 is hidden;
  // vertex 5 is outside the image (x/z = 0.75 -> u = 192 > 160).
  EXPECT_EQ(visible, (std::vector<uint32_t>{0, 1, 2, 3, 6}));
  TriangleMesh open = mesh;
  open.faces = {{0, 1, 6}};  // only a triangle that does not cover the line of sight to vertex 4
  const EmbreeScene open_scene(open);
  const auto visible_open =
      VisibleVertices(open_scene, open.vertices_in_world, view, MeshVisibilityOptions());
  EXPECT_EQ(visible_open, (std::vector<uint32_t>{0, 1, 2, 3, 4, 6}));
}

// The packet path agrees exactly with a one-ray-at-a-time reference over a whole rendered room.
TEST(MeshVisibility, PacketsMatchSingleRayReference) {
  SyntheticRoomOptions room_options;
  room_options.cell_m = 0.15;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  const EmbreeScene scene(room.mesh);
  const FrameView view{SmallCamera(), CameraPoseAt(room, CameraPathOptions(), 1.0)};
  const MeshVisibilityOptions options;
  const std::vector<uint32_t> visible =
      VisibleVertices(scene, room.mesh.vertices_in_world, view, options);
  std::vector<uint32_t> reference;
  const Eigen::Vector3d center = CameraCenterInWorld(view.cam_from_world);
  for (uint32_t v = 0; v < room.mesh.NumVertices(); ++v) {
    const Eigen::Vector3d p = room.mesh.vertices_in_world[v].cast<double>();
    const Eigen::Vector3d p_cam = view.cam_from_world * p;
    const auto pixel = view.camera.Project(p_cam, options.min_depth_m);
    if (!pixel || !view.camera.Contains(*pixel)) continue;
    const Eigen::Vector3d d = p - center;
    const double tolerance = std::max(options.tolerance_abs_m, options.tolerance_rel * d.norm());
    RTCRay ray{};
    ray.org_x = center.x();
    ray.org_y = center.y();
    ray.org_z = center.z();
    ray.dir_x = d.x();
    ray.dir_y = d.y();
    ray.dir_z = d.z();
    ray.tnear = 0;
    ray.tfar = 1.0 - tolerance / d.norm();
    ray.mask = 0xFFFFFFFFu;
    if (!scene.Occluded1(&ray)) reference.push_back(v);
  }
  ASSERT_GT(reference.size(), 100u);
  // Float projection vs double projection can differ for a vertex exactly on the image border:
  // allow 0.5 %.
  std::vector<uint32_t> difference;
  std::set_symmetric_difference(visible.begin(), visible.end(), reference.begin(), reference.end(),
                                std::back_inserter(difference));
  EXPECT_LE(difference.size(), reference.size() / 200)
      << visible.size() << " vs " << reference.size();
}

// Chunk culling drops no chunk that holds a vertex inside the view volume, for random poses, image
// borders and depth limits over a whole room; and it does drop most chunks of a narrow view.
TEST(MeshVisibility, ChunkCullingKeepsEveryChunkWithAVertexInside) {
  SyntheticRoomOptions room_options;
  room_options.cell_m = 0.05;
  const SyntheticScene room = MakeSyntheticRoom(room_options);
  const VertexChunks chunks(room.mesh.vertices_in_world);
  ASSERT_GT(chunks.num_chunks(), 100u);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> uniform(0, 1);
  size_t inside_total = 0, dropped_total = 0, chunk_views = 0;
  for (int trial = 0; trial < 60; ++trial) {
    FrameView view{SmallCamera(), CameraPoseAt(room, CameraPathOptions(), 60.0 * uniform(rng))};
    if (trial % 3 == 1) view.camera.fx = view.camera.fy = 600;  // narrow: most chunks outside
    MeshVisibilityOptions options;
    options.border_px = trial % 2 ? 0 : 10;
    options.min_depth_m = trial % 4 == 0 ? 0.5 : 0.05;
    options.max_depth_m = trial % 5 == 0 ? 0 : 1.5 + 3 * uniform(rng);
    std::vector<uint8_t> keep;
    MarkChunksInFrustum(chunks, view, options, &keep);
    ASSERT_EQ(keep.size(), chunks.num_chunks());
    std::vector<uint8_t> has_inside(chunks.num_chunks(), 0);
    for (size_t slot = 0; slot < chunks.size(); ++slot) {
      const Eigen::Vector3d p_cam = view.cam_from_world * chunks.Point(slot).cast<double>();
      const double z = p_cam.z();
      if (!(z > options.min_depth_m) || (options.max_depth_m > 0 && z > options.max_depth_m))
        continue;
      const double u = view.camera.fx * p_cam.x() / z + view.camera.cx;
      const double v = view.camera.fy * p_cam.y() / z + view.camera.cy;
      if (u < options.border_px || u >= view.camera.width - options.border_px ||
          v < options.border_px || v >= view.camera.height - options.border_px)
        continue;
      has_inside[slot / VertexChunks::kChunkSize] = 1;
    }
    for (size_t c = 0; c < chunks.num_chunks(); ++c) {
      inside_total += has_inside[c];
      dropped_total += !keep[c];
      EXPECT_FALSE(has_inside[c] && !keep[c]) << "trial " << trial << " chunk " << c;
    }
    chunk_views += chunks.num_chunks();
  }
  EXPECT_GT(inside_total, 500u);
  // Culling earns its keep: well over half of all (chunk, view) pairs are dropped.
  EXPECT_GT(dropped_total, chunk_views / 2) << dropped_total << " of " << chunk_views;
}

// Two cameras on opposite sides of a full dividing wall, each facing it, share no visible vertex:
// IoU 0. Two cameras on the same side facing the same wall share many.
TEST(MeshVisibility, WallBetweenCamerasGivesZeroIou) {
  SyntheticRoomOptions options;
  options.dividing_wall = true;
  options.num_boxes = 0;
  options.cell_m = 0.1;
  const SyntheticScene room = MakeSyntheticRoom(options);
  const EmbreeScene scene(room.mesh);
  const double w = options.width_m, d = options.depth_m;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d wall_point(w / 2, d / 2, 1.2);
  const FrameView left{SmallCamera(), LookAt({w / 4, d / 2, 1.4}, wall_point, up)};
  const FrameView left2{SmallCamera(), LookAt({w / 4, d / 2 + 0.8, 1.4}, wall_point, up)};
  const FrameView right{SmallCamera(), LookAt({3 * w / 4, d / 2, 1.4}, wall_point, up)};
  const auto sets = VisibleVerticesPerFrame(scene, room.mesh.vertices_in_world,
                                            {left, left2, right}, MeshVisibilityOptions());
  const std::vector<Eigen::Vector3d> axes = {OpticalAxisInWorld(left.cam_from_world),
                                             OpticalAxisInWorld(left2.cam_from_world),
                                             OpticalAxisInWorld(right.cam_from_world)};
  OverlapOptions overlap;
  overlap.min_iou = 0;
  const auto pairs = ComputeCandidatePairsNaive(sets, axes, overlap);
  float iou_same_side = 0;
  for (const auto& p : pairs) {
    if (p.image1 == 0 && p.image2 == 1) iou_same_side = p.iou;
    EXPECT_FALSE(p.image2 == 2) << "cameras across the wall share " << p.iou;
  }
  EXPECT_GT(iou_same_side, 0.3f);
  EXPECT_GT(sets[2].size(), 100u);
}

}  // namespace
}  // namespace xvc
