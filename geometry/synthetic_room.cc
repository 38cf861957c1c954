#include "geometry/synthetic_room.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "geometry/error.h"

namespace xvc {
namespace {

uint32_t Hash3(int32_t x, int32_t y, int32_t z, uint32_t seed) {
  uint32_t h = seed * 0x9E3779B1u;
  h ^= static_cast<uint32_t>(x) * 0x85EBCA77u;
  h = (h << 13) | (h >> 19);
  h ^= static_cast<uint32_t>(y) * 0xC2B2AE3Du;
  h = (h << 11) | (h >> 21);
  h ^= static_cast<uint32_t>(z) * 0x27D4EB2Fu;
  h ^= h >> 15;
  h *= 0x2C1B3C6Du;
  h ^= h >> 12;
  h *= 0x297A2D39u;
  h ^= h >> 15;
  return h;
}

float ValueNoise(const Eigen::Vector3f& p, uint32_t seed) {
  const Eigen::Vector3f f(std::floor(p.x()), std::floor(p.y()), std::floor(p.z()));
  const Eigen::Vector3f t = p - f;
  const Eigen::Vector3f s = t.array() * t.array() * (3.0f - 2.0f * t.array());
  const int x = static_cast<int>(f.x()), y = static_cast<int>(f.y()), z = static_cast<int>(f.z());
  auto corner = [&](int dx, int dy, int dz) {
    return (Hash3(x + dx, y + dy, z + dz, seed) & 0xFFFF) / 65535.0f;
  };
  const float c00 = corner(0, 0, 0) * (1 - s.x()) + corner(1, 0, 0) * s.x();
  const float c10 = corner(0, 1, 0) * (1 - s.x()) + corner(1, 1, 0) * s.x();
  const float c01 = corner(0, 0, 1) * (1 - s.x()) + corner(1, 0, 1) * s.x();
  const float c11 = corner(0, 1, 1) * (1 - s.x()) + corner(1, 1, 1) * s.x();
  const float c0 = c00 * (1 - s.y()) + c10 * s.y();
  const float c1 = c01 * (1 - s.y()) + c11 * s.y();
  return c0 * (1 - s.z()) + c1 * s.z();
}

Eigen::Vector3f MaterialAlbedo(const ProceduralMaterial& m, const Eigen::Vector3f& p) {
  float mix = 0.0f;
  if (m.checker_m > 0) {
    const int parity =
        static_cast<int>(std::floor(p.x() / m.checker_m) + std::floor(p.y() / m.checker_m) +
                         std::floor(p.z() / m.checker_m));
    mix = (parity & 1) ? 1.0f : 0.0f;
  }
  if (m.stripe_m > 0) {
    mix = 0.5f + 0.5f * std::sin(2.0f * static_cast<float>(M_PI) *
                                 (p.x() + 0.7f * p.y() + 0.3f * p.z()) / m.stripe_m);
  }
  float noise = 0.0f, amplitude = 0.5f, total = 0.0f;
  Eigen::Vector3f q = p / m.noise_m;
  for (int octave = 0; octave < 4; ++octave) {
    noise += amplitude * ValueNoise(q, m.seed + octave);
    total += amplitude;
    amplitude *= 0.5f;
    q *= 2.03f;
  }
  noise /= total;
  const Eigen::Vector3f base = (1 - mix) * m.color_a + mix * m.color_b;
  return ((1 - m.noise_amount) * base + m.noise_amount * noise * Eigen::Vector3f::Ones())
      .cwiseMin(1.0f);
}

// Appends one rectangular face split into cells: origin + a*s + b*t for s in [0, |a|], t in [0,
// |b|].
void AddQuad(const Eigen::Vector3d& origin, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
             double cell_m, uint16_t material, SyntheticScene* scene) {
  const int na = std::max(1, static_cast<int>(std::ceil(a.norm() / cell_m - 1e-9)));
  const int nb = std::max(1, static_cast<int>(std::ceil(b.norm() / cell_m - 1e-9)));
  const uint32_t quad = static_cast<uint32_t>(scene->quads.size());
  RoomQuad record;
  record.origin = origin.cast<float>();
  record.a_unit = a.normalized().cast<float>();
  record.b_unit = b.normalized().cast<float>();
  record.a_m = static_cast<float>(a.norm());
  record.b_m = static_cast<float>(b.norm());
  scene->quads.push_back(record);
  TriangleMesh& mesh = scene->mesh;
  const int base = static_cast<int>(mesh.vertices_in_world.size());
  for (int j = 0; j <= nb; ++j) {
    for (int i = 0; i <= na; ++i) {
      mesh.vertices_in_world.push_back(
          (origin + a * (double(i) / na) + b * (double(j) / nb)).cast<float>());
    }
  }
  for (int j = 0; j < nb; ++j) {
    for (int i = 0; i < na; ++i) {
      const int v00 = base + j * (na + 1) + i, v10 = v00 + 1, v01 = v00 + na + 1, v11 = v01 + 1;
      mesh.faces.emplace_back(v00, v10, v11);
      mesh.faces.emplace_back(v00, v11, v01);
      scene->face_material.push_back(material);
      scene->face_material.push_back(material);
      scene->face_quad.push_back(quad);
      scene->face_quad.push_back(quad);
    }
  }
}

void AddBox(const Eigen::AlignedBox3d& box, double cell_m, uint16_t material, bool with_bottom,
            SyntheticScene* scene) {
  const Eigen::Vector3d lo = box.min(), size = box.sizes();
  const Eigen::Vector3d ex(size.x(), 0, 0), ey(0, size.y(), 0), ez(0, 0, size.z());
  AddQuad(lo, ex, ez, cell_m, material, scene);       // y = min
  AddQuad(lo + ey, ex, ez, cell_m, material, scene);  // y = max
  AddQuad(lo, ey, ez, cell_m, material, scene);       // x = min
  AddQuad(lo + ex, ey, ez, cell_m, material, scene);  // x = max
  AddQuad(lo + ez, ex, ey, cell_m, material, scene);  // top
  if (with_bottom) AddQuad(lo, ex, ey, cell_m, material, scene);
}

PhotoTexture ReadPhotoTexture(const std::string& path) {
  std::error_code error;
  if (!std::filesystem::is_regular_file(path, error))
    throw DataError(path, "", "photo texture not found");
  const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  if (bgr.empty()) throw DataError(path, "", "photo texture cannot be read as an image");
  if (bgr.cols < 16 || bgr.rows < 16)
    throw DataError(path, "", "photo texture is smaller than 16 x 16 pixels");
  PhotoTexture photo;
  photo.width = bgr.cols;
  photo.height = bgr.rows;
  photo.rgb.resize(static_cast<size_t>(bgr.cols) * bgr.rows * 3);
  for (int row = 0; row < bgr.rows; ++row) {
    const cv::Vec3b* in = bgr.ptr<cv::Vec3b>(row);
    uint8_t* out = photo.rgb.data() + static_cast<size_t>(row) * bgr.cols * 3;
    for (int col = 0; col < bgr.cols; ++col) {
      out[3 * col] = in[col][2];
      out[3 * col + 1] = in[col][1];
      out[3 * col + 2] = in[col][0];
    }
  }
  return photo;
}

// Bilinear RGB in [0, 1] at pixel position (x, y) (pixel centres at +0.5), clamped to the image.
Eigen::Vector3f SamplePhoto(const PhotoTexture& photo, float x, float y) {
  x = std::clamp(x - 0.5f, 0.0f, static_cast<float>(photo.width - 1));
  y = std::clamp(y - 0.5f, 0.0f, static_cast<float>(photo.height - 1));
  const int x0 = std::min(static_cast<int>(x), photo.width - 2);
  const int y0 = std::min(static_cast<int>(y), photo.height - 2);
  const float fx = x - x0, fy = y - y0;
  auto at = [&](int xx, int yy) {
    const uint8_t* p = photo.rgb.data() + (static_cast<size_t>(yy) * photo.width + xx) * 3;
    return Eigen::Vector3f(p[0], p[1], p[2]);
  };
  const Eigen::Vector3f top = (1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0);
  const Eigen::Vector3f bottom = (1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1);
  return ((1 - fy) * top + fy * bottom) / 255.0f;
}

// Numbers the quads' panels, cuts the photos into the largest square tiles of which there are at
// least as many as panels (no smaller than 16 px), and deals them to the panels in a shuffled
// order; only when the panels outnumber even the 16-px tiles do tiles repeat.
void DealPhotoTiles(SyntheticScene* scene, std::mt19937_64* rng) {
  const float panel_m = scene->photo_panel_m;
  int panels = 0;
  for (RoomQuad& quad : scene->quads) {
    quad.panels_a = std::max(1, static_cast<int>(std::ceil(quad.a_m / panel_m - 1e-4f)));
    quad.panels_b = std::max(1, static_cast<int>(std::ceil(quad.b_m / panel_m - 1e-4f)));
    quad.first_panel = panels;
    panels += quad.panels_a * quad.panels_b;
  }
  auto tiles_of_side = [&](int side) {
    int64_t count = 0;
    for (const PhotoTexture& photo : scene->photos)
      count += static_cast<int64_t>(photo.width / side) * (photo.height / side);
    return count;
  };
  int side = 0;
  for (const PhotoTexture& photo : scene->photos)
    side = std::max(side, std::min(photo.width, photo.height));
  while (side > 16 && tiles_of_side(side) < panels) --side;
  std::vector<PhotoTile> tiles;
  for (int p = 0; p < static_cast<int>(scene->photos.size()); ++p) {
    const PhotoTexture& photo = scene->photos[p];
    // Centred in the photo: the margins left over are split on both sides.
    const int nx = photo.width / side, ny = photo.height / side;
    const int mx = (photo.width - nx * side) / 2, my = (photo.height - ny * side) / 2;
    for (int ty = 0; ty < ny; ++ty)
      for (int tx = 0; tx < nx; ++tx) tiles.push_back({p, mx + tx * side, my + ty * side});
  }
  std::shuffle(tiles.begin(), tiles.end(), *rng);
  scene->photo_tile_px = side;
  scene->panel_tiles.resize(panels);
  for (int k = 0; k < panels; ++k) scene->panel_tiles[k] = tiles[k % tiles.size()];
  scene->distinct_tiles = static_cast<int>(std::min<size_t>(panels, tiles.size()));
}

}  // namespace

std::string SyntheticRoomOptions::Check() const {
  if (!(width_m >= 1 && depth_m >= 1 && height_m >= 1.5))
    return "room must be at least 1 x 1 x 1.5 m, got " + std::to_string(width_m) + " x " +
           std::to_string(depth_m) + " x " + std::to_string(height_m);
  if (!(cell_m >= 0.002 && cell_m <= 1))
    return "cell_m must be in [0.002, 1], got " + std::to_string(cell_m);
  if (num_boxes < 0 || num_boxes > 64)
    return "num_boxes must be in [0, 64], got " + std::to_string(num_boxes);
  if (!(texture_scale >= 0.01 && texture_scale <= 100))
    return "texture_scale must be in [0.01, 100], got " + std::to_string(texture_scale);
  if (!(photo_panel_m >= 0.05 && photo_panel_m <= 10))
    return "photo_panel_m must be in [0.05, 10], got " + std::to_string(photo_panel_m);
  if (!(wall_thickness_m > 0.01))
    return "wall_thickness_m must exceed 0.01, got " + std::to_string(wall_thickness_m);
  return "";
}

Eigen::Vector3f SyntheticScene::Albedo(uint32_t face_id,
                                       const Eigen::Vector3f& point_in_world) const {
  if (photos.empty()) return MaterialAlbedo(materials[face_material[face_id]], point_in_world);
  // The panel of the face's quad holding the point, and the photo tile it shows.
  const RoomQuad& quad = quads[face_quad[face_id]];
  const Eigen::Vector3f offset = point_in_world - quad.origin;
  const float s = offset.dot(quad.a_unit) / photo_panel_m,
              t = offset.dot(quad.b_unit) / photo_panel_m;
  const int i = std::clamp(static_cast<int>(std::floor(s)), 0, quad.panels_a - 1);
  const int j = std::clamp(static_cast<int>(std::floor(t)), 0, quad.panels_b - 1);
  const PhotoTile& tile = panel_tiles[quad.first_panel + j * quad.panels_a + i];
  const float side = static_cast<float>(photo_tile_px);
  // t runs up the panel (walls: b is +z), image rows down.
  return SamplePhoto(photos[tile.photo], tile.x + (s - i) * side, tile.y + (1.0f - (t - j)) * side);
}

SurfaceShader SyntheticScene::Shader() const {
  return [this](uint32_t face_id, float, float, const Eigen::Vector3f& point) {
    return Albedo(face_id, point);
  };
}

SyntheticScene MakeSyntheticRoom(const SyntheticRoomOptions& options) {
  SyntheticScene scene;
  std::mt19937_64 rng(options.seed);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  auto random_color = [&]() {
    return Eigen::Vector3f(0.15 + 0.8 * uniform(rng), 0.15 + 0.8 * uniform(rng),
                           0.15 + 0.8 * uniform(rng));
  };
  for (const std::string& path : options.photo_textures)
    scene.photos.push_back(ReadPhotoTexture(path));
  scene.photo_panel_m = static_cast<float>(options.photo_panel_m);
  auto add_material = [&](float checker, float stripe, float noise_m) {
    ProceduralMaterial m;
    m.color_a = random_color();
    m.color_b = random_color();
    const float scale = static_cast<float>(options.texture_scale);
    m.checker_m = checker * scale;
    m.stripe_m = stripe * scale;
    m.noise_m = noise_m * scale;
    m.noise_amount = 0.35f + 0.3f * uniform(rng);
    m.seed = static_cast<uint32_t>(rng());
    scene.materials.push_back(m);
    return static_cast<uint16_t>(scene.materials.size() - 1);
  };

  const double w = options.width_m, d = options.depth_m, h = options.height_m,
               cell = options.cell_m;
  scene.room = Eigen::AlignedBox3d(Eigen::Vector3d::Zero(), Eigen::Vector3d(w, d, h));
  scene.light_in_world = Eigen::Vector3f(w * 0.45, d * 0.55, h - 0.2);
  // Shell: floor, ceiling and four walls, each with its own material.
  AddQuad({0, 0, 0}, {w, 0, 0}, {0, d, 0}, cell, add_material(0.5f, 0, 0.15f), &scene);
  AddQuad({0, 0, h}, {w, 0, 0}, {0, d, 0}, cell, add_material(0, 0, 0.6f), &scene);
  AddQuad({0, 0, 0}, {w, 0, 0}, {0, 0, h}, cell, add_material(0, 0.35f, 0.25f), &scene);
  AddQuad({0, d, 0}, {w, 0, 0}, {0, 0, h}, cell, add_material(0.4f, 0, 0.3f), &scene);
  AddQuad({0, 0, 0}, {0, d, 0}, {0, 0, h}, cell, add_material(0, 0, 0.12f), &scene);
  AddQuad({w, 0, 0}, {0, d, 0}, {0, 0, h}, cell, add_material(0, 0.5f, 0.2f), &scene);

  if (options.dividing_wall) {
    const double t = options.wall_thickness_m;
    Eigen::AlignedBox3d wall(Eigen::Vector3d(w / 2 - t / 2, 0, 0),
                             Eigen::Vector3d(w / 2 + t / 2, d, h));
    AddBox(wall, cell, add_material(0.25f, 0, 0.18f), /*with_bottom=*/false, &scene);
    scene.boxes.push_back(wall);
  }

  // Furniture along the walls, inside a 1 m band, so that the middle of the room stays free for the
  // camera.
  for (int b = 0; b < options.num_boxes; ++b) {
    for (int attempt = 0; attempt < 50; ++attempt) {
      const double sx = 0.4 + 0.9 * uniform(rng), sy = 0.3 + 0.5 * uniform(rng),
                   sz = 0.4 + 1.4 * uniform(rng);
      const int wall = static_cast<int>(uniform(rng) * 4);
      Eigen::Vector3d lo;
      Eigen::Vector3d size;
      if (wall < 2) {  // along y = 0 or y = d
        size = {sx, sy, sz};
        lo = {0.05 + uniform(rng) * (w - sx - 0.1), wall == 0 ? 0.02 : d - sy - 0.02, 0};
      } else {  // along x = 0 or x = w
        size = {sy, sx, sz};
        lo = {wall == 2 ? 0.02 : w - sy - 0.02, 0.05 + uniform(rng) * (d - sx - 0.1), 0};
      }
      if (size.x() > w - 0.1 || size.y() > d - 0.1) continue;
      const Eigen::AlignedBox3d box(lo, lo + size);
      bool overlaps = false;
      for (const auto& other : scene.boxes) overlaps |= box.intersects(other);
      if (overlaps) continue;
      AddBox(box, cell,
             add_material(uniform(rng) < 0.5 ? 0.1f + 0.2f * uniform(rng) : 0.0f,
                          uniform(rng) < 0.3 ? 0.15f : 0.0f, 0.05f + 0.1f * uniform(rng)),
             /*with_bottom=*/false, &scene);
      scene.boxes.push_back(box);
      break;
    }
  }

  if (!scene.photos.empty()) DealPhotoTiles(&scene, &rng);

  // Vertex colours = albedo at the vertex (the first face using it decides the material).
  TriangleMesh& mesh = scene.mesh;
  std::vector<int> vertex_face(mesh.vertices_in_world.size(), -1);
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k)
      if (vertex_face[mesh.faces[f][k]] < 0) vertex_face[mesh.faces[f][k]] = f;
  }
  mesh.colors.resize(mesh.vertices_in_world.size());
  for (size_t v = 0; v < mesh.vertices_in_world.size(); ++v) {
    const Eigen::Vector3f albedo =
        scene.Albedo(std::max(0, vertex_face[v]), mesh.vertices_in_world[v]);
    mesh.colors[v] = (albedo * 255.0f).cwiseMax(0.0f).cwiseMin(255.0f).cast<uint8_t>();
  }
  return scene;
}

Rigid3d CameraPoseAt(const SyntheticScene& scene, const CameraPathOptions& options, double time_s) {
  const Eigen::Vector3d center = scene.room.center();
  const Eigen::Vector3d half = scene.room.sizes() / 2;
  const double phase = 2 * M_PI * std::fmod(time_s / options.duration_s, 1.0);
  const double jitter = 0.05 * static_cast<double>(options.seed % 7);
  const Eigen::Vector3d position(
      center.x() + options.loop_share * half.x() * std::cos(phase + jitter),
      center.y() + options.loop_share * half.y() * std::sin(phase + jitter),
      options.height_m + options.height_amplitude_m * std::sin(3 * phase));
  const double swing = options.look_swing_deg * M_PI / 180.0 * std::sin(2 * phase + 0.5);
  const double heading = phase + jitter + swing;
  const Eigen::Vector3d direction(std::cos(heading), std::sin(heading),
                                  -0.15 + 0.2 * std::sin(5 * phase));
  return LookAt(position, position + direction, Eigen::Vector3d::UnitZ());
}

}  // namespace xvc
