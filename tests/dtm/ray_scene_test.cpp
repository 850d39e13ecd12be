// RayScene (Embree + double refinement) against the CGAL double reference on the real Bennu
// model and a rough synthetic tile, rays through vertices and edges of closed meshes, the
// priority rule, intersect_facet, and thread-count independence of intersect_many; every check
// of many rays runs both single rays (intersect) and ray streams (intersect_many).
#include "dtm/ray_scene.hpp"

#include <gtest/gtest.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <cstdlib>
#include <cstring>
#include <random>
#include <utility>
#include <vector>

#include "dtm/cgal_reference.hpp"
#include "dtm/mesh_io.hpp"
#include "tests/dtm/test_meshes.hpp"

namespace xcal::dtm {
namespace {

constexpr double kAgree_m = 1e-6;  // Embree path vs CGAL reference, the contract
constexpr double kExactRel = 1e-12;

struct Comparison {
  std::size_t rays = 0, hits = 0, flag_mismatches = 0, mesh_mismatches = 0;
  double max_diff_m = 0.0;
  // Single rays (intersect) against the same reference, and against the streams.
  std::size_t single_flag_mismatches = 0;
  double single_max_diff_m = 0.0, single_vs_stream_max_diff_m = 0.0;
};

Comparison compare_with_cgal(const std::vector<TriangleMesh>& meshes,
                             const std::vector<Eigen::Vector3d>& origins,
                             const std::vector<Eigen::Vector3d>& dirs) {
  const RayScene scene(meshes);
  const CgalReference ref(meshes);
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  const std::size_t n = origins.size();
  std::vector<lidar::SurfaceHit> ref_hits(n), single_hits(n);
  std::vector<char> ref_flags(n), single_flags(n);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, 1024),
                    [&](const tbb::blocked_range<std::size_t>& r) {
                      for (std::size_t i = r.begin(); i < r.end(); ++i) {
                        ref_flags[i] = ref.intersect(origins[i], dirs[i], &ref_hits[i]);
                        single_flags[i] = scene.intersect(origins[i], dirs[i], &single_hits[i]);
                      }
                    });
  Comparison c;
  c.rays = n;
  for (std::size_t i = 0; i < n; ++i) {
    if (single_flags[i] != ref_flags[i]) {
      ++c.single_flag_mismatches;
    } else if (single_flags[i]) {
      c.single_max_diff_m = std::max(c.single_max_diff_m,
                                     std::abs(single_hits[i].distance_m - ref_hits[i].distance_m));
    }
    if (single_flags[i] && flags[i])
      c.single_vs_stream_max_diff_m = std::max(
          c.single_vs_stream_max_diff_m, std::abs(single_hits[i].distance_m - hits[i].distance_m));
    if (flags[i] != ref_flags[i]) {
      ++c.flag_mismatches;
      continue;
    }
    if (!flags[i]) continue;
    ++c.hits;
    if (hits[i].mesh != ref_hits[i].mesh) ++c.mesh_mismatches;
    c.max_diff_m = std::max(c.max_diff_m, std::abs(hits[i].distance_m - ref_hits[i].distance_m));
  }
  return c;
}

Eigen::Vector3d random_unit(std::mt19937_64& rng) {
  std::normal_distribution<double> g;
  return Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
}

TEST(RayScene, AgreesWithCgalOnTheBennuModelForRandomRays) {
  const std::string path = testing::shared_data(testing::kBennuOla);
  if (!testing::file_exists(path)) GTEST_SKIP() << "shared shape model absent: " << path;
  const TriangleMesh bennu = read_mesh(path, 1000.0);
  std::mt19937_64 rng(20190601);
  std::uniform_real_distribution<double> range(700.0, 1200.0), aim(0.0, 300.0);
  // A million rays, enough to meet the rare edge and vertex cases (~2 s: the CGAL tree,
  // RayScene single rays and streams, two threads).
  const std::size_t n = 1'000'000;
  std::vector<Eigen::Vector3d> origins(n), dirs(n);
  for (std::size_t i = 0; i < n; ++i) {
    origins[i] = range(rng) * random_unit(rng);
    const Eigen::Vector3d target = aim(rng) * random_unit(rng);
    dirs[i] = (target - origins[i]).normalized();
  }
  const Comparison c = compare_with_cgal({bennu}, origins, dirs);
  std::printf("  Bennu: %zu rays, %zu hits, max |Embree - CGAL| = %.3g m\n", c.rays, c.hits,
              c.max_diff_m);
  EXPECT_GT(c.hits, n / 2);
  EXPECT_EQ(c.flag_mismatches, 0u);
  EXPECT_LE(c.max_diff_m, kAgree_m);
  EXPECT_EQ(c.single_flag_mismatches, 0u);
  EXPECT_LE(c.single_max_diff_m, kAgree_m);
  EXPECT_LE(c.single_vs_stream_max_diff_m, 1e-9);
}

TEST(RayScene, AgreesWithCgalOnARoughTenCentimetreTile) {
  // 400 x 400 cells of 10 cm (40 m), +-1.5 m fractal relief, 300 m from the origin.
  const Eigen::Vector3d offset(180.0, -150.0, 190.0);
  const TriangleMesh tile = testing::make_rough_tile(400, 400, 0.10, 1.5, 7, offset);
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> u(-19.0, 19.0), tilt(-0.6, 0.6);
  const std::size_t n = 1'000'000;
  std::vector<Eigen::Vector3d> origins(n), dirs(n);
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d target = offset + Eigen::Vector3d(u(rng), u(rng), 0.0);
    dirs[i] = Eigen::Vector3d(tilt(rng), tilt(rng), -1.0).normalized();
    origins[i] = target - 700.0 * dirs[i];
  }
  const Comparison c = compare_with_cgal({tile}, origins, dirs);
  std::printf("  tile: %zu rays, %zu hits, max |Embree - CGAL| = %.3g m\n", c.rays, c.hits,
              c.max_diff_m);
  EXPECT_GT(c.hits, n * 9 / 10);
  EXPECT_EQ(c.flag_mismatches, 0u);
  EXPECT_LE(c.max_diff_m, kAgree_m);
  EXPECT_EQ(c.single_flag_mismatches, 0u);
  EXPECT_LE(c.single_max_diff_m, kAgree_m);
  EXPECT_LE(c.single_vs_stream_max_diff_m, 1e-9);
}

/// Rays as a flash LIDAR casts them: frames of side x side pixels of ifov_rad each from one
/// origin, aimed at random points of the body, pixel after pixel along rows.
void flash_frames(int frames, int side, double ifov_rad, std::uint64_t seed,
                  std::vector<Eigen::Vector3d>* origins, std::vector<Eigen::Vector3d>* dirs) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> range(700.0, 1200.0), aim(0.0, 200.0);
  for (int f = 0; f < frames; ++f) {
    const Eigen::Vector3d o = range(rng) * random_unit(rng);
    const Eigen::Vector3d c = (aim(rng) * random_unit(rng) - o).normalized();
    const Eigen::Vector3d e1 = c.unitOrthogonal(), e2 = c.cross(e1);
    for (int row = 0; row < side; ++row)
      for (int col = 0; col < side; ++col) {
        const double x = (col - 0.5 * (side - 1)) * ifov_rad,
                     y = (row - 0.5 * (side - 1)) * ifov_rad;
        origins->push_back(o);
        dirs->push_back((c + x * e1 + y * e2).normalized());
      }
  }
}

TEST(RayScene, StreamsOfFlashFramesAgreeWithSingleRaysAndCgal) {
  // Coherent streams (a 128x128 GNC frame at 0.818 mrad, and 16x16 frames 4 and 16 times as
  // wide, where Embree's coherent mode is and is not chosen) on Bennu v14, else an icosphere.
  const std::string path = testing::shared_data(testing::kBennuOla);
  const TriangleMesh body =
      testing::file_exists(path) ? read_mesh(path, 1000.0) : testing::make_icosphere(5, 245.0);
  std::vector<Eigen::Vector3d> origins, dirs;
  flash_frames(4, 128, 0.818e-3, 5, &origins, &dirs);
  flash_frames(40, 16, 4 * 0.818e-3, 6, &origins, &dirs);
  flash_frames(40, 16, 16 * 0.818e-3, 7, &origins, &dirs);
  const Comparison c = compare_with_cgal({body}, origins, dirs);
  std::printf(
      "  frames: %zu rays, %zu hits, max |stream - CGAL| = %.3g m, |stream - single| = %.3g m\n",
      c.rays, c.hits, c.max_diff_m, c.single_vs_stream_max_diff_m);
  EXPECT_GT(c.hits, c.rays * 3 / 4);
  EXPECT_EQ(c.flag_mismatches, 0u);
  EXPECT_LE(c.max_diff_m, kAgree_m);
  EXPECT_EQ(c.single_flag_mismatches, 0u);
  EXPECT_LE(c.single_vs_stream_max_diff_m, 1e-9);
}

TEST(RayScene, StreamsKeepThePriorityOrderAndTheirLengthIsFree) {
  // Two meshes: rays that hit the first, the second only, or neither, mixed in one stream of
  // 1000 (not a multiple of the 256-ray block), each result equal to the single ray's.
  const RayScene scene({testing::make_cube(1.0), testing::make_icosphere(2, 10.0)});
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> u(-12.0, 12.0);
  std::vector<Eigen::Vector3d> origins, dirs;
  for (int i = 0; i < 1000; ++i) {
    origins.emplace_back(u(rng), u(rng), 50.0);
    dirs.emplace_back(Eigen::Vector3d(0.01 * u(rng), 0.01 * u(rng), -1.0).normalized());
  }
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  std::size_t first = 0, second = 0, none = 0;
  for (std::size_t i = 0; i < origins.size(); ++i) {
    lidar::SurfaceHit single;
    const bool hit = scene.intersect(origins[i], dirs[i], &single);
    ASSERT_EQ(static_cast<bool>(flags[i]), hit) << "ray " << i;
    if (!hit) {
      ++none;
      continue;
    }
    EXPECT_EQ(hits[i].mesh, single.mesh) << "ray " << i;
    EXPECT_EQ(hits[i].distance_m, single.distance_m) << "ray " << i;
    (single.mesh == 0 ? first : second) += 1;
  }
  EXPECT_GT(first, 0u);
  EXPECT_GT(second, 100u);
  EXPECT_GT(none, 100u);
}

/// The scene options the never-miss tests run under: the default (Embree's fast BVH8 kernels)
/// and the compact BVH4 layout that meshes above compact_above_facets get (a 40M-facet global
/// model); neither sets RTC_SCENE_FLAG_ROBUST, so these rays are the recovery's to find.
std::vector<std::pair<const char*, RaySceneOptions>> never_miss_variants() {
  RaySceneOptions compact;
  compact.compact_above_facets = 0;
  return {{"default", RaySceneOptions{}}, {"compact", compact}};
}

void rays_through_icosphere_vertices_and_edges_never_miss(const RaySceneOptions& options) {
  const double r = 250.0;
  const TriangleMesh ico = testing::make_icosphere(3, r);
  const RayScene scene({ico}, options);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> lambda(0.0, 1.0), dist(10.0, 1000.0);
  std::size_t misses = 0, rays = 0;
  double worst = 0.0;
  std::vector<Eigen::Vector3d> origins, dirs, targets;
  auto shoot = [&](const Eigen::Vector3d& p, const Eigen::Vector3d& support_normal) {
    // Origins on the outer side of the supporting plane at p, so p is the first hit.
    Eigen::Vector3d w;
    do w = random_unit(rng);
    while (w.dot(support_normal) < 0.3);
    const Eigen::Vector3d o = p + dist(rng) * w;
    const Eigen::Vector3d d = (p - o).normalized();
    lidar::SurfaceHit hit;
    ++rays;
    origins.push_back(o);
    dirs.push_back(d);
    targets.push_back(p);
    if (!scene.intersect(o, d, &hit)) {
      ++misses;
      return;
    }
    worst = std::max(worst, std::abs(hit.distance_m - (p - o).norm()) / (p - o).norm());
  };
  for (const auto& v : ico.vertices_m)
    for (int k = 0; k < 4; ++k) shoot(v, v.normalized());
  for (const auto& f : ico.facets) {
    for (int e = 0; e < 3; ++e) {
      const Eigen::Vector3d& a = ico.vertices_m[f[e]];
      const Eigen::Vector3d& b = ico.vertices_m[f[(e + 1) % 3]];
      shoot(a + lambda(rng) * (b - a), (a + b).normalized());
      shoot(0.5 * (a + b), (a + b).normalized());
    }
  }
  EXPECT_EQ(misses, 0u) << "of " << rays;
  EXPECT_LE(worst, 1e-9);
  // The same rays as ray streams (neighbouring vertices' rays in one block).
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  std::size_t stream_misses = 0;
  double stream_worst = 0.0;
  for (std::size_t i = 0; i < origins.size(); ++i) {
    if (!flags[i]) {
      ++stream_misses;
      continue;
    }
    const double dist = (targets[i] - origins[i]).norm();
    stream_worst = std::max(stream_worst, std::abs(hits[i].distance_m - dist) / dist);
  }
  EXPECT_EQ(stream_misses, 0u) << "of " << rays;
  EXPECT_LE(stream_worst, 1e-9);
}

TEST(RayScene, RaysThroughIcosphereVerticesAndEdgesNeverMiss) {
  for (const auto& [name, options] : never_miss_variants()) {
    SCOPED_TRACE(name);
    rays_through_icosphere_vertices_and_edges_never_miss(options);
  }
}

void rays_at_cube_corners_along_and_across_edges_never_miss(const RaySceneOptions& options) {
  const TriangleMesh cube = testing::make_cube(1.0);
  const RayScene scene({cube}, options);
  lidar::SurfaceHit hit;
  std::size_t misses = 0;
  double worst = 0.0;
  for (const auto& c : cube.vertices_m) {
    // Straight at a corner from its octant, and grazing along each of its three edges.
    for (const Eigen::Vector3d& w :
         {Eigen::Vector3d(c.x() * 2, c.y() * 3, c.z() * 5), Eigen::Vector3d(c.x(), c.y(), c.z()),
          Eigen::Vector3d(c.x() * 4, 0, 0), Eigen::Vector3d(0, c.y() * 4, 0),
          Eigen::Vector3d(0, 0, c.z() * 4)}) {
      const Eigen::Vector3d o = c + w;
      if (!scene.intersect(o, -w.normalized(), &hit)) {
        ++misses;
        continue;
      }
      worst = std::max(worst, std::abs(hit.distance_m - w.norm()));
    }
  }
  // Across the middle of each edge, from the quadrant outside both faces.
  for (int axis = 0; axis < 3; ++axis) {
    for (int s1 : {-1, 1}) {
      for (int s2 : {-1, 1}) {
        Eigen::Vector3d p = Eigen::Vector3d::Zero(), w = Eigen::Vector3d::Zero();
        p[(axis + 1) % 3] = s1;
        p[(axis + 2) % 3] = s2;
        p[axis] = 0.25;
        w[(axis + 1) % 3] = s1 * 3.0;
        w[(axis + 2) % 3] = s2 * 7.0;
        w[axis] = 0.5;
        if (!scene.intersect(p + w, -w.normalized(), &hit)) {
          ++misses;
          continue;
        }
        worst = std::max(worst, std::abs(hit.distance_m - w.norm()));
      }
    }
  }
  EXPECT_EQ(misses, 0u);
  EXPECT_LE(worst, 1e-12);
  // Through the centre of the top face along its diagonal edge between the two triangles.
  ASSERT_TRUE(scene.intersect({0.0, 0.0, 3.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_NEAR(hit.distance_m, 2.0, 1e-15);
}

TEST(RayScene, RaysAtCubeCornersAlongAndAcrossEdgesNeverMiss) {
  for (const auto& [name, options] : never_miss_variants()) {
    SCOPED_TRACE(name);
    rays_at_cube_corners_along_and_across_edges_never_miss(options);
  }
}

TEST(RayScene, FirstListedMeshWinsEvenWhenTheSecondIsNearer) {
  const RayScene scene({testing::make_cube(1.0), testing::make_icosphere(2, 10.0)});
  ASSERT_EQ(scene.num_meshes(), 2u);
  lidar::SurfaceHit hit;
  ASSERT_TRUE(scene.intersect({0.0, 0.3, 50.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_EQ(hit.mesh, 0);
  EXPECT_NEAR(hit.distance_m, 49.0, 49.0 * kExactRel);
  ASSERT_TRUE(scene.intersect({5.0, 0.0, 50.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_EQ(hit.mesh, 1);
  EXPECT_LT(hit.distance_m, 45.0);
  const RayScene swapped({testing::make_icosphere(2, 10.0), testing::make_cube(1.0)});
  ASSERT_TRUE(swapped.intersect({0.0, 0.3, 50.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_EQ(hit.mesh, 0);
  EXPECT_LT(hit.distance_m, 41.0);
  EXPECT_FALSE(swapped.intersect({20.0, 0.0, 50.0}, {0.0, 0.0, -1.0}, &hit));
}

TEST(RayScene, IntersectFacetAgreesWithIntersectAndRejectsOtherFacets) {
  const TriangleMesh ico = testing::make_icosphere(4, 245.0);
  const RayScene scene({ico});
  std::mt19937_64 rng(11);
  std::size_t checked = 0;
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d o = 900.0 * random_unit(rng);
    const Eigen::Vector3d d = (100.0 * random_unit(rng) - o).normalized();
    lidar::SurfaceHit hit, on, other;
    if (!scene.intersect(o, d, &hit)) continue;
    ASSERT_TRUE(scene.intersect_facet(o, d, hit.mesh, hit.facet, &on));
    EXPECT_NEAR(on.distance_m, hit.distance_m, hit.distance_m * kExactRel);
    EXPECT_EQ(on.facet, hit.facet);
    EXPECT_NEAR((on.normal_A - hit.normal_A).norm(), 0.0, kExactRel);
    // The antipodal side's facets are hit by the plane far outside them.
    const std::uint32_t far = (hit.facet + static_cast<std::uint32_t>(ico.num_facets()) / 2) %
                              static_cast<std::uint32_t>(ico.num_facets());
    const Eigen::Vector3d fc = ico.vertices_m[ico.facets[far][0]];
    if ((fc - hit.point_A).norm() > 50.0) {
      EXPECT_FALSE(scene.intersect_facet(o, d, 0, far, &other));
    }
    ++checked;
  }
  EXPECT_GT(checked, 1000u);
  lidar::SurfaceHit h;
  EXPECT_FALSE(scene.intersect_facet({0, 0, 900}, {0, 0, -1}, 1, 0, &h));  // no such mesh
}

TEST(RayScene, IntersectManyIsBitwiseIndependentOfThreadCount) {
  const TriangleMesh tile = testing::make_rough_tile(128, 128, 0.10, 0.5, 5);
  const RayScene scene({tile});
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> u(-6.0, 6.0);
  std::vector<Eigen::Vector3d> origins, dirs;
  for (int i = 0; i < 20000; ++i) {
    dirs.push_back(Eigen::Vector3d(u(rng) * 0.05, u(rng) * 0.05, -1.0).normalized());
    origins.push_back(Eigen::Vector3d(u(rng), u(rng), 0.0) - 500.0 * dirs.back());
  }
  std::vector<lidar::SurfaceHit> h1, h2;
  std::vector<char> f1, f2;
  {
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    scene.intersect_many(origins, dirs, &h1, &f1);
  }
  {
    tbb::global_control two(tbb::global_control::max_allowed_parallelism, 2);
    scene.intersect_many(origins, dirs, &h2, &f2);
  }
  ASSERT_EQ(f1, f2);
  for (std::size_t i = 0; i < h1.size(); ++i) {
    ASSERT_EQ(std::memcmp(&h1[i].distance_m, &h2[i].distance_m, sizeof(double)), 0);
    ASSERT_EQ(h1[i].facet, h2[i].facet);
    lidar::SurfaceHit single;
    if (i % 97 == 0 && f1[i]) {
      ASSERT_TRUE(scene.intersect(origins[i], dirs[i], &single));
      ASSERT_EQ(single.distance_m, h1[i].distance_m);
    }
  }
}

bool same_bits(const lidar::SurfaceHit& a, const lidar::SurfaceHit& b) {
  return std::memcmp(&a.distance_m, &b.distance_m, sizeof(double)) == 0 &&
         std::memcmp(a.point_A.data(), b.point_A.data(), 3 * sizeof(double)) == 0 &&
         std::memcmp(a.normal_A.data(), b.normal_A.data(), 3 * sizeof(double)) == 0 &&
         a.mesh == b.mesh && a.facet == b.facet;
}

TEST(RayScene, FacetCopiesGiveBitwiseTheSameHitsAsTheIndexedMesh) {
  // A rough tile 300 m out (grazing, edge and miss rays) before an icosphere (rays at its
  // vertices exercise the neighbour search and the slip-through recovery), with and without
  // the facet copies.
  const Eigen::Vector3d offset(180.0, -150.0, 190.0);
  const std::vector<TriangleMesh> meshes = {
      testing::make_rough_tile(128, 128, 0.10, 1.5, 13, offset), testing::make_icosphere(3, 50.0)};
  RaySceneOptions indexed;
  indexed.facet_copy_max_facets = 0;
  const RayScene copied_scene(meshes), indexed_scene(meshes, indexed);
  std::mt19937_64 rng(17);
  std::uniform_real_distribution<double> u(-7.0, 7.0), tilt(-1.5, 1.5);
  std::vector<Eigen::Vector3d> origins, dirs;
  for (int i = 0; i < 20000; ++i) {
    const Eigen::Vector3d target = offset + Eigen::Vector3d(u(rng), u(rng), 0.0);
    dirs.push_back(Eigen::Vector3d(tilt(rng), tilt(rng), -1.0).normalized());
    origins.push_back(target - 400.0 * dirs.back());
  }
  for (const auto& v : meshes[1].vertices_m) {
    const Eigen::Vector3d o = 3.0 * v + 20.0 * random_unit(rng);
    origins.push_back(o);
    dirs.push_back((v - o).normalized());
  }
  std::size_t hits = 0, on_facet = 0;
  for (std::size_t i = 0; i < origins.size(); ++i) {
    lidar::SurfaceHit a, b;
    const bool hit_a = copied_scene.intersect(origins[i], dirs[i], &a);
    const bool hit_b = indexed_scene.intersect(origins[i], dirs[i], &b);
    ASSERT_EQ(hit_a, hit_b) << "ray " << i;
    if (!hit_a) continue;
    ++hits;
    ASSERT_TRUE(same_bits(a, b)) << "ray " << i;
    // intersect_facet on the hit facet and on the next one (usually a neighbour, often missed).
    for (std::uint32_t f : {a.facet, a.facet + 1}) {
      lidar::SurfaceHit fa, fb;
      const bool on_a = copied_scene.intersect_facet(origins[i], dirs[i], a.mesh, f, &fa);
      const bool on_b = indexed_scene.intersect_facet(origins[i], dirs[i], a.mesh, f, &fb);
      ASSERT_EQ(on_a, on_b) << "ray " << i << " facet " << f;
      if (on_a) {
        ++on_facet;
        ASSERT_TRUE(same_bits(fa, fb)) << "ray " << i << " facet " << f;
      }
    }
  }
  EXPECT_GT(hits, origins.size() / 2);
  EXPECT_GT(on_facet, hits);
}

TEST(RayScene, RejectsEmptyAndBrokenMeshes) {
  EXPECT_THROW(RayScene(std::vector<TriangleMesh>{}), std::invalid_argument);
  TriangleMesh broken = testing::make_cube(1.0);
  broken.facets[0][1] = 100;
  EXPECT_THROW(RayScene({broken}), std::invalid_argument);
  RaySceneOptions bad;
  bad.facet_tolerance = -1.0;
  EXPECT_FALSE(bad.validate().empty());
  RaySceneOptions huge_copy;
  huge_copy.facet_copy_max_facets = kMaxFacetCopyFacets + 1;
  EXPECT_FALSE(huge_copy.validate().empty());
  EXPECT_THROW(RayScene({testing::make_cube(1.0)}, huge_copy), std::invalid_argument);
  EXPECT_TRUE(RaySceneOptions{}.validate().empty());
}

TEST(IntersectTrianglePlane, GivesTheClosedFormDistanceAndBarycentrics) {
  double t = 0.0;
  Eigen::Vector2d uv;
  ASSERT_TRUE(intersect_triangle_plane({0.25, 0.5, 2.0}, {0, 0, -1}, {0, 0, 0}, {1, 0, 0},
                                       {0, 1, 0}, &t, &uv));
  EXPECT_EQ(t, 2.0);
  EXPECT_EQ(uv, Eigen::Vector2d(0.25, 0.5));
  EXPECT_FALSE(
      intersect_triangle_plane({0, 0, 1}, {1, 0, 0}, {0, 0, 0}, {1, 0, 0}, {0, 1, 0}, &t, &uv));
}

}  // namespace
}  // namespace xcal::dtm
