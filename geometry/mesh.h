#pragma once
// Triangle meshes and their PLY files (ARKitScenes' <video_id>_3dod_mesh.ply, or any coloured PLY
// mesh).

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace xvc {

struct TriangleMesh {
  std::vector<Eigen::Vector3f> vertices_in_world;    // metres
  std::vector<Eigen::Matrix<uint8_t, 3, 1>> colors;  // per vertex RGB; empty when the file has none
  std::vector<Eigen::Vector3i> faces;                // vertex indices, counter-clockwise

  size_t NumVertices() const { return vertices_in_world.size(); }
  size_t NumFaces() const { return faces.size(); }
};

// Reads a PLY mesh: ascii, binary_little_endian or binary_big_endian; a `vertex` element with float
// or double x, y, z and optional uchar red/green/blue; a `face` element with a list property
// `vertex_indices` (or `vertex_index`); polygons are fanned into triangles; other elements and
// properties are skipped. Throws DataError naming the file and the line (header) or byte offset
// (body) of the problem: a missing magic, an unknown format or type, a truncated body, a face index
// out of range, a non-finite vertex.
TriangleMesh ReadPly(const std::string& path);

// Writes binary_little_endian PLY (float xyz, uchar rgb when present, uchar-count int faces),
// atomically (temporary file, then rename).
void WritePly(const std::string& path, const TriangleMesh& mesh);

}  // namespace xvc
