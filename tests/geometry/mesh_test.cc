#include "geometry/mesh.h"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <filesystem>
#include <functional>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

TriangleMesh TwoTriangles() {
  TriangleMesh mesh;
  mesh.vertices_in_world = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0.5f}};
  mesh.colors = {{255, 0, 0}, {0, 255, 0}, {0, 0, 255}, {10, 20, 30}};
  mesh.faces = {{0, 1, 2}, {0, 2, 3}};
  return mesh;
}

// Binary little-endian write then read gives the same vertices, colours and faces.
TEST(Ply, BinaryRoundTrip) {
  test::TempDir dir;
  const TriangleMesh mesh = TwoTriangles();
  WritePly(dir.File("m.ply"), mesh);
  const TriangleMesh read = ReadPly(dir.File("m.ply"));
  ASSERT_EQ(read.NumVertices(), 4u);
  ASSERT_EQ(read.NumFaces(), 2u);
  for (size_t v = 0; v < 4; ++v) {
    EXPECT_EQ(read.vertices_in_world[v], mesh.vertices_in_world[v]);
    EXPECT_EQ(read.colors[v], mesh.colors[v]);
  }
  EXPECT_EQ(read.faces[1], mesh.faces[1]);
}

// ASCII with extra properties, a quad (fanned into two triangles) and an extra element all parse.
TEST(Ply, AsciiWithQuadsAndExtraElements) {
  test::TempDir dir;
  test::WriteText(dir.File("a.ply"),
                  "ply\nformat ascii 1.0\ncomment test\nelement vertex 4\nproperty double "
                  "x\nproperty double y\n"
                  "property double z\nproperty float nx\nproperty uchar red\nproperty uchar "
                  "green\nproperty uchar blue\n"
                  "element face 1\nproperty list uchar int vertex_indices\nelement edge "
                  "1\nproperty int a\nproperty int b\n"
                  "end_header\n0 0 0 1 1 2 3\n1 0 0 1 4 5 6\n1 1 0 1 7 8 9\n0 1 0 1 10 11 12\n4 0 "
                  "1 2 3\n0 1\n");
  const TriangleMesh mesh = ReadPly(dir.File("a.ply"));
  EXPECT_EQ(mesh.NumVertices(), 4u);
  ASSERT_EQ(mesh.NumFaces(), 2u);
  EXPECT_EQ(mesh.faces[1], Eigen::Vector3i(0, 2, 3));
  EXPECT_EQ(mesh.colors[3][2], 12);
}

// Colours out of 0..255 are clamped; float colours in 0..1 are scaled (the fuzzer found the
// unclamped cast).
TEST(Ply, ColoursAreClampedAndScaled) {
  test::TempDir dir;
  test::WriteText(dir.File("c.ply"),
                  "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float "
                  "y\nproperty float z\n"
                  "property int red\nproperty int green\nproperty int blue\nend_header\n0 0 0 256 "
                  "-3 7\n1 0 0 1 2 3\n");
  TriangleMesh mesh = ReadPly(dir.File("c.ply"));
  EXPECT_EQ(mesh.colors[0], (Eigen::Matrix<uint8_t, 3, 1>(255, 0, 7)));
  test::WriteText(dir.File("f.ply"),
                  "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float "
                  "y\nproperty float z\n"
                  "property float red\nproperty float green\nproperty float blue\nend_header\n0 0 "
                  "0 1.0 0.5 nan\n");
  mesh = ReadPly(dir.File("f.ply"));
  EXPECT_EQ(mesh.colors[0], (Eigen::Matrix<uint8_t, 3, 1>(255, 128, 0)));
}

// A binary PLY cut short names the byte offset; an out-of-range face index and a missing magic are
// errors too.
TEST(Ply, CorruptFilesAreDataErrors) {
  test::TempDir dir;
  WritePly(dir.File("m.ply"), TwoTriangles());
  const std::string bytes = ReadFileToString(dir.File("m.ply"));
  test::WriteText(dir.File("cut.ply"), bytes.substr(0, bytes.size() - 7));
  try {
    ReadPly(dir.File("cut.ply"));
    FAIL() << "expected a DataError";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("cut.ply:byte "), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
  }
  TriangleMesh bad = TwoTriangles();
  bad.faces[1] = {0, 2, 9};
  WritePly(dir.File("bad.ply"), bad);
  try {
    ReadPly(dir.File("bad.ply"));
    FAIL() << "expected a DataError";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("references vertex 9"), std::string::npos) << e.what();
  }
  test::WriteText(dir.File("not.ply"), "solid stl\n");
  EXPECT_THROW(ReadPly(dir.File("not.ply")), DataError);
  test::WriteText(dir.File("hdr.ply"),
                  "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n");
  EXPECT_THROW(ReadPly(dir.File("hdr.ply")), DataError);
  EXPECT_THROW(ReadPly(dir.File("missing.ply")), DataError);
}

// Inputs that are not regular files hung a reader (a FIFO, /dev/urandom) or filled memory
// (/dev/zero: 32 s and 2.1 GB): every reader now names them at once.
TEST(Ply, NonRegularFilesAreNamedAtOnce) {
  test::TempDir dir;
  std::filesystem::create_symlink("/dev/zero", dir.File("zero.ply"));
  std::filesystem::create_symlink("/dev/urandom", dir.File("random.pincam"));
  ASSERT_EQ(::mkfifo(dir.File("frame.png").c_str(), 0644), 0);
  auto error_of = [](const std::function<void()>& read) {
    try {
      read();
    } catch (const DataError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(error_of([&] { ReadPly(dir.File("zero.ply")); }),
            dir.File("zero.ply") + ": is a character device, not a regular file");
  EXPECT_EQ(error_of([&] { ReadLines(dir.File("random.pincam")); }),
            dir.File("random.pincam") + ": is a character device, not a regular file");
  EXPECT_EQ(error_of([&] { CheckImage(dir.File("frame.png")); }),
            dir.File("frame.png") + ": is a FIFO (named pipe), not a regular file");
  EXPECT_EQ(error_of([&] { ReadFileToString(dir.path().string()); }),
            dir.path().string() + ": is a folder, not a regular file");
}

// Found by the fuzzer: list counts and indices typed float (or out of range) must be rejected, not
// cast.
TEST(Ply, NonIntegerListCountsAndIndicesAreDataErrors) {
  test::TempDir dir;
  const std::string header =
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float "
      "z\n";
  const std::string vertices = "0 0 0\n1 0 0\n0 1 0\n";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"element extra 1\nproperty list float float values\nend_header\n" + vertices + "4e28 1\n",
       "a list count is 4e+28"},
      {"element face 1\nproperty list float int vertex_indices\nend_header\n" + vertices +
           "2.5 0 1 2\n",
       "a face vertex count is 2.5"},
      {"element face 1\nproperty list uchar float vertex_indices\nend_header\n" + vertices +
           "3 0 nan 2\n",
       "a face vertex index is nan"},
      {"element face 1\nproperty list uchar int vertex_indices\nend_header\n" + vertices +
           "3 0 -1 2\n",
       "a face vertex index is -1"},
  };
  // A count far beyond the body (found by the fuzzer: it allocated 5 GB before failing).
  test::WriteText(dir.File("count.ply"),
                  "ply\nformat ascii 1.0\nelement face 444444441\nproperty list uchar int "
                  "vertex_indices\nend_header\n3 0 1 2\n");
  try {
    ReadPly(dir.File("count.ply"));
    ADD_FAILURE() << "expected a DataError";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("corrupt count"), std::string::npos) << e.what();
  }
  for (const auto& [body, expected] : cases) {
    test::WriteText(dir.File("m.ply"), header + body);
    try {
      ReadPly(dir.File("m.ply"));
      ADD_FAILURE() << "expected a DataError for " << body;
    } catch (const DataError& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("m.ply:byte "), std::string::npos) << e.what();
    }
  }
}

}  // namespace
}  // namespace xvc
