// Shape-model readers and writers: OBJ/PLY/ICQ fixtures written by the test with known content,
// round trips, and bad files that must name the file and the line or byte.
#include "dtm/mesh_io.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>

#include "dtm/mesh_checks.hpp"
#include "lidar/errors.hpp"
#include "tests/dtm/test_meshes.hpp"

namespace xcal::dtm {
namespace {

namespace fs = std::filesystem;

class MeshIo : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("xcal_dtm_mesh_io_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string write(const std::string& name, const std::string& content) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path, std::ios::binary) << content;
    return path;
  }
  fs::path dir_;
};

/// Runs f, expects an InputError for `path` whose location starts with `where_prefix`.
void expect_input_error(const std::function<void()>& f, const std::string& path,
                        const std::string& where_prefix, const std::string& message_part) {
  try {
    f();
    ADD_FAILURE() << "no InputError for " << path;
  } catch (const lidar::InputError& e) {
    EXPECT_EQ(e.path(), path);
    EXPECT_EQ(e.where().rfind(where_prefix, 0), 0u) << e.what();
    EXPECT_NE(std::string(e.what()).find(message_part), std::string::npos) << e.what();
  }
}

template <typename T>
void put_be(std::string& s, T v) {
  unsigned char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  std::reverse(b, b + sizeof(T));  // the test host is little endian (x86-64)
  s.append(reinterpret_cast<const char*>(b), sizeof(T));
}

TEST_F(MeshIo, ObjWithHeaderSlashesNegativeIndicesAndPolygonsReadsInKilometres) {
  const std::string path = write("a.obj",
                                 "# SBMT header\r\n# another\r\n"
                                 "v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\n"
                                 "vn 0 0 1\nvt 0 0\n"
                                 "f 1/1/1 2/1/1 3/1/1\n"
                                 "f -4//1 -2//1 -1//1\n"
                                 "f 1 2 3 4\n"
                                 "v 0 0 1.5e0\n"
                                 "f 1 5 2\n");
  const TriangleMesh m = read_obj(path, 1000.0);
  ASSERT_EQ(m.num_vertices(), 5u);
  EXPECT_EQ(m.vertices_m[2], Eigen::Vector3d(1000.0, 1000.0, 0.0));
  EXPECT_EQ(m.vertices_m[4], Eigen::Vector3d(0.0, 0.0, 1500.0));
  const std::vector<std::array<std::uint32_t, 3>> want = {
      {0, 1, 2}, {0, 2, 3}, {0, 1, 2}, {0, 2, 3}, {0, 4, 1}};
  EXPECT_EQ(m.facets, want);
  EXPECT_EQ(m.source, path);
  EXPECT_EQ(read_mesh(path, 1.0).num_facets(), 5u);  // dispatch on the extension
}

TEST_F(MeshIo, AsciiPlySkipsOtherElementsAndProperties) {
  const std::string path = write("a.ply",
                                 "ply\nformat ascii 1.0\ncomment by hand\n"
                                 "element vertex 4\nproperty float x\nproperty uchar red\n"
                                 "property double y\nproperty float z\nproperty float nx\n"
                                 "element edge 1\nproperty int vertex1\nproperty int vertex2\n"
                                 "element face 2\nproperty list uchar int vertex_indices\n"
                                 "property int flags\nend_header\n"
                                 "0 255 0 0 0.5\n2 0 0 0 0.5\n2 0 2 0.25 0.5\n0 0 2 -1e-1 0.5\n"
                                 "0 1\n"
                                 "4 0 1 2 3 7\n3 1 2 3 9\n");
  const TriangleMesh m = read_ply(path, 1.0);
  ASSERT_EQ(m.num_vertices(), 4u);
  EXPECT_EQ(m.vertices_m[2], Eigen::Vector3d(2.0, 2.0, 0.25));
  EXPECT_EQ(m.vertices_m[3], Eigen::Vector3d(0.0, 2.0, -0.1));
  const std::vector<std::array<std::uint32_t, 3>> want = {{0, 1, 2}, {0, 2, 3}, {1, 2, 3}};
  EXPECT_EQ(m.facets, want);
}

TEST_F(MeshIo, BigEndianPlyWithMixedWidthsAndTrailingListElement) {
  std::string s =
      "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty double z\nproperty short label\nelement face 1\n"
      "property list int ushort vertex_indices\nelement material 2\n"
      "property list uchar float weights\nend_header\n";
  const float xy[3][2] = {{0.5f, -1.0f}, {3.0f, 0.0f}, {0.0f, 4.0f}};
  for (int i = 0; i < 3; ++i) {
    put_be(s, xy[i][0]);
    put_be(s, xy[i][1]);
    put_be(s, 0.125 * i);
    put_be(s, static_cast<std::int16_t>(-i));
  }
  put_be(s, std::int32_t{3});
  for (std::uint16_t k : {2, 1, 0}) put_be(s, k);
  s.push_back(2);
  put_be(s, 1.0f);
  put_be(s, 2.0f);
  s.push_back(0);
  const std::string path = write("be.ply", s);
  const TriangleMesh m = read_ply(path, 1.0);
  ASSERT_EQ(m.num_vertices(), 3u);
  EXPECT_EQ(m.vertices_m[0], Eigen::Vector3d(0.5, -1.0, 0.0));
  EXPECT_EQ(m.vertices_m[2], Eigen::Vector3d(0.0, 4.0, 0.25));
  ASSERT_EQ(m.num_facets(), 1u);
  EXPECT_EQ(m.facets[0], (std::array<std::uint32_t, 3>{2, 1, 0}));
}

TEST_F(MeshIo, WritePlyThenReadPlyIsBitwiseEqual) {
  TriangleMesh mesh = testing::make_icosphere(3, 245.123456789);
  for (auto& v : mesh.vertices_m) v += Eigen::Vector3d(1e-7, -3.3, 1.0 / 3.0);
  const std::string path = (dir_ / "round.ply").string();
  write_ply(path, mesh);
  const TriangleMesh back = read_ply(path, 1.0);
  EXPECT_EQ(back.vertices_m, mesh.vertices_m);
  EXPECT_EQ(back.facets, mesh.facets);
  EXPECT_EQ(back.welded_vertices, 0u);
  EXPECT_FALSE(fs::exists(path + ".tmp-" + std::to_string(::getpid())));
}

TEST_F(MeshIo, PointCloudPlyCarriesScalarAndColourAndReadsBack) {
  std::vector<Eigen::Vector3d> points = {{1.5, 2.5, -3.25}, {1e3, -1e-3, 0.1}};
  std::vector<float> range = {701.5f, 699.25f};
  std::vector<std::array<std::uint8_t, 3>> rgb = {{{255, 0, 1}}, {{2, 3, 4}}};
  const std::string path = (dir_ / "cloud.ply").string();
  write_point_cloud_ply(path, points, &range, "range_m", &rgb);
  std::ifstream in(path, std::ios::binary);
  std::string all((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(all.find("property double x\n"), std::string::npos);
  EXPECT_NE(all.find("property float range_m\n"), std::string::npos);
  EXPECT_NE(all.find("property uchar red\n"), std::string::npos);
  const std::size_t header = all.find("end_header\n") + 11;
  EXPECT_EQ(all.size() - header, points.size() * (24 + 4 + 3));
  const TriangleMesh back = read_ply(path, 1.0, /*weld=*/false);
  EXPECT_EQ(back.vertices_m, points);
  EXPECT_EQ(back.num_facets(), 0u);
  std::vector<float> short_scalar = {1.0f};
  EXPECT_THROW(write_point_cloud_ply(path, points, &short_scalar), std::invalid_argument);
  EXPECT_THROW(write_point_cloud_ply(path, points, &range, "bad name"), std::invalid_argument);
}

/// A q x q cube-sphere in ICQ layout (face-major, j rows, i fastest), Fortran D exponents and
/// an albedo column on odd lines; faces 1, 3, 5 have a left-handed (i, j) so that both
/// windings must be handled.
std::string make_icq(int q, double radius) {
  const Eigen::Vector3d n[6] = {{0, 0, 1},  {1, 0, 0},  {0, 1, 0},
                                {-1, 0, 0}, {0, -1, 0}, {0, 0, -1}};
  const Eigen::Vector3d u[6] = {{1, 0, 0}, {0, 1, 0}, {1, 0, 0}, {0, 1, 0}, {1, 0, 0}, {1, 0, 0}};
  std::string s = "         " + std::to_string(q) + "\n";
  int line = 0;
  for (int f = 0; f < 6; ++f) {
    const Eigen::Vector3d v = n[f].cross(u[f]) * (f % 2 ? -1.0 : 1.0);
    for (int j = 0; j <= q; ++j) {
      for (int i = 0; i <= q; ++i) {
        const Eigen::Vector3d p =
            radius * (n[f] + (2.0 * i / q - 1.0) * u[f] + (2.0 * j / q - 1.0) * v).normalized();
        char buf[128];
        std::snprintf(buf, sizeof buf, "%18.10E%18.10E%18.10E", p.x(), p.y(), p.z());
        std::string text = buf;
        std::replace(text.begin(), text.end(), 'E', 'D');
        s += text + (line++ % 2 ? "  0.1234\n" : "\n");
      }
    }
  }
  return s;
}

TEST_F(MeshIo, IcqCubeSphereWeldsSeamsAndFacesOutward) {
  const int q = 3;
  const std::string path = write("shape.icq", make_icq(q, 0.25));
  const TriangleMesh m = read_mesh(path, 1000.0);
  const std::size_t unique = 6 * q * q + 2;
  EXPECT_EQ(m.num_vertices(), unique);
  EXPECT_EQ(m.welded_vertices, 6u * (q + 1) * (q + 1) - unique);
  EXPECT_EQ(m.num_facets(), 12u * q * q);
  const MeshReport r = check_mesh(m);
  EXPECT_TRUE(r.closed) << r.message;
  EXPECT_TRUE(r.outward) << r.message;
  // Inscribed in the 250 m sphere, containing the inscribed cube.
  const double R = 250.0;
  EXPECT_LT(r.volume_m3, 4.0 / 3.0 * M_PI * R * R * R);
  EXPECT_GT(r.volume_m3, 8.0 * R * R * R / (3.0 * std::sqrt(3.0)));
  // Unwelded: the grid as written, 6 (q+1)^2 vertices, open along the seams.
  const TriangleMesh raw = read_icq(path, 1000.0, /*weld=*/false);
  EXPECT_EQ(raw.num_vertices(), 6u * (q + 1) * (q + 1));
  EXPECT_FALSE(check_mesh(raw).closed);
}

TEST_F(MeshIo, ObjErrorsNameFileAndLine) {
  const std::string head = "# h\nv 0 0 0\nv 1 0 0\nv 0 1 0\n";
  std::string p = write("bad1.obj", head + "v 1 x 0\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 5", "non-numeric");
  p = write("bad2.obj", head + "f 1 2 9\nf 1 2 3\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 5", "out of range");
  p = write("bad3.obj", head + "f 1 2\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 5", "2 vertices");
  p = write("bad4.obj", head + "f -1 -2 -7\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 5", "out of range");
  p = write("bad5.obj", head + "v 1 2\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 5", "fewer than 3");
  p = write("bad6.obj", head + "f 1 2 3/x\nf 1 a 3\n");
  expect_input_error([&] { read_obj(p, 1.0); }, p, "line 6", "non-numeric");
  p = write("bad.stl", "solid x\n");
  expect_input_error([&] { read_mesh(p, 1.0); }, p, "", "extension");
}

TEST_F(MeshIo, PlyErrorsNameFileAndLineOrByte) {
  const std::string head =
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
      "property double z\n";
  const std::string verts = "0 0 0\n1 0 0\n0 1 0\n";
  std::string p = write("c1.ply", head +
                                      "element face 2\nproperty list uchar int vertex_indices\n"
                                      "end_header\n" +
                                      verts + "3 0 1 2\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 14", "truncated");
  p = write("c2.ply", head +
                          "element face 1\nproperty list uchar int vertex_indices\n"
                          "end_header\n" +
                          verts + "3 0 1 2\n3 0 2 1\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 14", "more records");
  p = write("c3.ply", head +
                          "element face 1\nproperty list uchar int vertex_indices\n"
                          "end_header\n" +
                          verts + "3 0 1 3\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 13", "out of range");
  p = write("c4.ply", head +
                          "element face 1\nproperty list uchar int vertex_indices\n"
                          "end_header\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 11", "non-numeric");
  p = write("c5.ply", head +
                          "element face 1\nproperty list uchar int vertex_indices\n"
                          "end_header\n" +
                          verts + "2 0 1\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 13", "2 vertices");
  p = write("c6.ply", "ply\nformat ascii 2.0\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 2", "bad header");
  p = write("c7.ply", "PLY\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 1", "bad header");
  p = write("c8.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty double x\nend_header\n");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "line 3", "lacks x, y or z");

  // Binary: truncated, trailing bytes, index out of range at the face's byte offset.
  TriangleMesh cube = testing::make_cube(1.0);
  const std::string good = (dir_ / "good.ply").string();
  write_ply(good, cube);
  std::ifstream in(good, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::size_t header = bytes.find("end_header\n") + 11;
  p = write("t1.ply", bytes.substr(0, bytes.size() - 5));
  expect_input_error([&] { read_ply(p, 1.0); }, p, "byte ", "truncated");
  p = write("t2.ply", bytes + "xx");
  expect_input_error([&] { read_ply(p, 1.0); }, p, "byte " + std::to_string(bytes.size()),
                     "more data");
  std::string corrupt = bytes;
  const std::size_t face5 = header + 8 * 24 + 5 * 13;
  const std::uint32_t big = 99;
  std::memcpy(&corrupt[face5 + 1 + 4], &big, 4);
  p = write("t3.ply", corrupt);
  expect_input_error([&] { read_ply(p, 1.0); }, p, "byte " + std::to_string(face5), "out of range");
}

TEST_F(MeshIo, IcqErrorsNameFileAndLine) {
  const std::string good = make_icq(2, 0.25);
  std::string p = write("t.icq", good.substr(0, good.size() / 2));
  expect_input_error([&] { read_icq(p, 1.0); }, p, "line ", "truncated");
  std::string bad = good;
  bad.replace(bad.find('D'), 1, "Q");
  p = write("n.icq", bad);
  expect_input_error([&] { read_icq(p, 1.0); }, p, "line 2", "non-numeric");
  p = write("q.icq", "abc\n");
  expect_input_error([&] { read_icq(p, 1.0); }, p, "line 1", "grid size");
}

}  // namespace
}  // namespace xcal::dtm
