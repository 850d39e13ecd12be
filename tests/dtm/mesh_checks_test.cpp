// check_mesh and weld_vertices against closed forms (cube, icosphere) and the real shape models.
#include "dtm/mesh_checks.hpp"

#include <gtest/gtest.h>

#include <cctype>
#include <cmath>
#include <string>

#include "dtm/mesh_io.hpp"
#include "tests/dtm/test_meshes.hpp"

namespace xcal::dtm {
namespace {

constexpr double kExact = 1e-12;  // relative, sums of a few exact products

TEST(CheckMesh, CubeIsClosedOutwardWithExactVolumeAndArea) {
  const MeshReport r = check_mesh(testing::make_cube(1.5));
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.outward);
  EXPECT_EQ(r.boundary_edges, 0u);
  EXPECT_EQ(r.non_manifold_edges, 0u);
  EXPECT_EQ(r.misoriented_edges, 0u);
  EXPECT_NEAR(r.volume_m3, 27.0, 27.0 * kExact);
  EXPECT_NEAR(r.area_m2, 54.0, 54.0 * kExact);
}

TEST(CheckMesh, IcosphereVolumeBelowSphereAndConverging) {
  // Inscribed polyhedron: volume below 4/3 pi r^3, relative deficit falling ~4x per level.
  const double r = 100.0, sphere = 4.0 / 3.0 * M_PI * r * r * r;
  const MeshReport r2 = check_mesh(testing::make_icosphere(2, r));
  const MeshReport r4 = check_mesh(testing::make_icosphere(4, r));
  EXPECT_TRUE(r4.closed && r4.outward) << r4.message;
  const double d2 = 1.0 - r2.volume_m3 / sphere, d4 = 1.0 - r4.volume_m3 / sphere;
  EXPECT_GT(d4, 0.0);
  EXPECT_NEAR(d2 / d4, 16.0, 1.0);
  EXPECT_LT(d4, 2.5e-3);  // 5120 facets
}

TEST(CheckMesh, FlippedCubeHasNegativeVolumeAndIsNotOutward) {
  TriangleMesh cube = testing::make_cube(1.0);
  for (auto& f : cube.facets) std::swap(f[1], f[2]);
  const MeshReport r = check_mesh(cube);
  EXPECT_TRUE(r.closed);
  EXPECT_FALSE(r.outward);
  EXPECT_NEAR(r.volume_m3, -8.0, 8.0 * kExact);
}

TEST(CheckMesh, OneFlippedFacetGivesThreeMisorientedEdges) {
  TriangleMesh cube = testing::make_cube(1.0);
  std::swap(cube.facets[3][1], cube.facets[3][2]);
  const MeshReport r = check_mesh(cube);
  EXPECT_EQ(r.misoriented_edges, 3u);
  EXPECT_FALSE(r.outward);
}

TEST(CheckMesh, MissingFacetGivesBoundaryAndExtraFacetNonManifold) {
  TriangleMesh open = testing::make_cube(1.0);
  open.facets.pop_back();
  const MeshReport r = check_mesh(open);
  EXPECT_EQ(r.boundary_edges, 3u);
  EXPECT_FALSE(r.closed);
  TriangleMesh fin = testing::make_cube(1.0);
  fin.vertices_m.emplace_back(0.0, 0.0, 5.0);
  fin.facets.push_back({0, 1, 8});  // third facet on edge 0-1
  const MeshReport f = check_mesh(fin);
  EXPECT_EQ(f.non_manifold_edges, 1u);
  EXPECT_FALSE(f.closed);
}

TEST(WeldVertices, FacetSoupCubeWeldsToEightVerticesAndCloses) {
  const TriangleMesh cube = testing::make_cube(1.0);
  TriangleMesh soup;
  for (const auto& f : cube.facets) {
    std::array<std::uint32_t, 3> g;
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d v = cube.vertices_m[f[k]];
      // x in {0, 1}, the zero written as -0 every other time: -0 and +0 must weld.
      v.x() = v.x() > 0 ? 1.0 : (soup.vertices_m.size() % 2 ? -0.0 : 0.0);
      g[k] = static_cast<std::uint32_t>(soup.vertices_m.size());
      soup.vertices_m.push_back(v);
    }
    soup.facets.push_back(g);
  }
  EXPECT_EQ(check_mesh(soup).boundary_edges, 36u);
  const std::size_t removed = weld_vertices(&soup);
  EXPECT_EQ(removed, 36u - 8u);
  EXPECT_EQ(soup.num_vertices(), 8u);
  EXPECT_EQ(soup.welded_vertices, 28u);
  const MeshReport r = check_mesh(soup);
  EXPECT_TRUE(r.closed) << r.message;
  EXPECT_TRUE(r.outward) << r.message;
  EXPECT_NEAR(r.volume_m3, 4.0, 4.0 * kExact);  // 1 x 2 x 2
}

TEST(WeldVertices, FacetCollapsedByWeldingIsDroppedAndCounted) {
  TriangleMesh m;
  m.vertices_m = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 0, 0}};
  m.facets = {{0, 1, 2}, {0, 1, 3}};
  EXPECT_EQ(weld_vertices(&m), 1u);
  EXPECT_EQ(m.num_facets(), 1u);
  EXPECT_EQ(m.dropped_facets, 1u);
  EXPECT_EQ(check_mesh(m).dropped_facets, 1u);
}

struct RealModel {
  const char* file;
  double volume_km3;
  double volume_tol_km3;  // half a unit of the README's last digit
  std::size_t welded;
};

class RealModels : public ::testing::TestWithParam<RealModel> {};

TEST_P(RealModels, LoadWeldedClosedOutwardWithReadmeVolume) {
  const RealModel& p = GetParam();
  const std::string path = testing::shared_data(p.file);
  if (!testing::file_exists(path)) GTEST_SKIP() << "shared shape model absent: " << path;
  const TriangleMesh mesh = read_mesh(path, 1000.0);
  const MeshReport r = check_mesh(mesh);
  EXPECT_TRUE(r.closed) << r.message;
  EXPECT_TRUE(r.outward) << r.message;
  EXPECT_EQ(r.dropped_facets, 0u);
  if (p.welded != static_cast<std::size_t>(-1)) {
    EXPECT_EQ(r.welded_vertices, p.welded);
  }
  if (p.volume_km3 > 0.0) {
    EXPECT_NEAR(r.volume_m3 * 1e-9, p.volume_km3, p.volume_tol_km3);
  }
  std::printf("  %s: %s, volume %.6f km^3, area %.6f km^2\n", p.file, r.message.c_str(),
              r.volume_m3 * 1e-9, r.area_m2 * 1e-6);
}

INSTANTIATE_TEST_SUITE_P(SharedData, RealModels,
                         ::testing::Values(RealModel{testing::kBennuOla, 0.06084, 0.000005, 388},
                                           RealModel{testing::kBennuSpc, 0.061652, 0.0000005,
                                                     static_cast<std::size_t>(-1)},
                                           RealModel{testing::kApophis, 0.0, 0.0,
                                                     static_cast<std::size_t>(-1)}),
                         // The file's stem, so that ctest names the model, not its bytes.
                         [](const ::testing::TestParamInfo<RealModel>& info) {
                           std::string name = info.param.file;
                           const auto slash = name.find_last_of('/');
                           if (slash != std::string::npos) name = name.substr(slash + 1);
                           name = name.substr(0, name.find('.'));
                           for (char& c : name)
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           return name;
                         });

}  // namespace
}  // namespace xcal::dtm
