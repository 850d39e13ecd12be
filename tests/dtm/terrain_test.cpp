// Tests of the synthetic terrain: determinism, the Bennu-like figure, closed outward meshes,
// tiles and global mesh sampling one radius function, the DTM error draw and tile fitting.
#include "dtm/terrain.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "dtm/mesh_checks.hpp"

namespace xcal::dtm {
namespace {

constexpr double kPi = 3.14159265358979323846;

Eigen::Vector3d random_dir(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  return Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
}

const Terrain& shared_terrain() {
  static const Terrain terrain{TerrainOptions{}};
  return terrain;
}

TEST(Terrain, IsDeterministicForASeedAndDiffersAcrossSeeds) {
  TerrainOptions options;
  options.seed = 7;
  const Terrain a(options), b(options);
  options.seed = 8;
  const Terrain c(options);
  std::mt19937_64 rng(1);
  int differing = 0;
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d d = random_dir(rng);
    EXPECT_EQ(a.radius_m(d), b.radius_m(d));  // bit-identical
    if (std::abs(a.radius_m(d) - c.radius_m(d)) > 1e-3) ++differing;
  }
  EXPECT_GT(differing, 190);
}

TEST(Terrain, HasMeanRadius245AndATopShapeWithAnEquatorialRidge) {
  const Terrain& t = shared_terrain();
  // Independent random sample (the offset was fitted on a Fibonacci lattice).
  std::mt19937_64 rng(42);
  const int n = 20000;
  double sum = 0.0, equator = 0.0, pole = 0.0;
  int n_eq = 0, n_pole = 0;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d d = random_dir(rng);
    const double r = t.radius_m(d);
    sum += r;
    const double lat_deg = std::asin(d.z()) * 180.0 / kPi;
    if (std::abs(lat_deg) < 3.0) equator += r, ++n_eq;
    if (std::abs(lat_deg) > 75.0) pole += r, ++n_pole;
  }
  constexpr double kMeanTolerance_m = 0.5;  // sampling SD ~0.1 m
  EXPECT_NEAR(sum / n, 245.0, kMeanTolerance_m);
  // Top shape: equator (ridge) well above the poles, Bennu-like 20-35 m difference.
  const double diff = equator / n_eq - pole / n_pole;
  EXPECT_GT(diff, 18.0);
  EXPECT_LT(diff, 40.0);
}

TEST(Terrain, BoulderSizesFollowThePowerLawAndSomeAre3To5MetresTall) {
  const Terrain& t = shared_terrain();
  const TerrainOptions& o = t.options();
  const auto& boulders = t.boulders();
  const double a = o.boulder_size_exponent;
  auto cum = [&](double D) { return std::pow(D, -a) - std::pow(o.boulder_max_diameter_m, -a); };
  const double expected_total = o.boulders_above_1m * cum(o.boulder_min_diameter_m);
  EXPECT_NEAR(static_cast<double>(boulders.size()), expected_total, 1.0);
  int above_2m = 0, tall = 0;
  for (const Boulder& b : boulders) {
    if (2.0 * b.radius_m > 2.0) ++above_2m;
    if (b.height_m >= 3.0 && b.height_m <= 5.0) ++tall;
    EXPECT_GE(2.0 * b.radius_m, o.boulder_min_diameter_m - 1e-12);
    EXPECT_LE(2.0 * b.radius_m, o.boulder_max_diameter_m + 1e-12);
  }
  const double p = cum(2.0) / cum(o.boulder_min_diameter_m);
  const double n = static_cast<double>(boulders.size());
  EXPECT_NEAR(above_2m, n * p, 4.0 * std::sqrt(n * p * (1 - p)));  // binomial, 4 sigma
  EXPECT_GT(tall, 50);
  // A boulder raises the surface by its height at its centre (above base + roughness).
  const Boulder* biggest = &boulders.front();
  for (const Boulder& b : boulders)
    if (b.height_m > biggest->height_m) biggest = &b;
  const double bump = t.radius_m(biggest->dir_A) - t.base_radius_m(biggest->dir_A);
  EXPECT_NEAR(bump, biggest->height_m, 1.0);  // roughness RMS ~0.5 m at 32 m wavelength
}

TEST(Terrain, GlobalMeshIsClosedOutwardWithVerticesOnTheRadiusFunction) {
  const Terrain& t = shared_terrain();
  const int n = 48;
  const TriangleMesh mesh = make_global_mesh(t, n);
  EXPECT_EQ(mesh.num_vertices(), static_cast<std::size_t>(6 * n * n + 2));
  EXPECT_EQ(mesh.num_facets(), static_cast<std::size_t>(12 * n * n));
  const MeshReport report = check_mesh(mesh);
  EXPECT_TRUE(report.closed) << report.message;
  EXPECT_TRUE(report.outward) << report.message;
  EXPECT_EQ(report.misoriented_edges, 0u);
  // Volume of a sphere of the mean radius within the shape's departure (a few %).
  const double v_sphere = 4.0 / 3.0 * kPi * std::pow(245.0, 3);
  EXPECT_NEAR(report.volume_m3 / v_sphere, 1.0, 0.05);
  constexpr double kOnSurface_m = 1e-9;
  for (const auto& v : mesh.vertices_m) ASSERT_NEAR(v.norm(), t.radius_m(v), kOnSurface_m);
}

TEST(Terrain, TileVerticesLieOnTheSameRadiusFunctionAsTheGlobalMesh) {
  const Terrain& t = shared_terrain();
  TileSpec tile;
  tile.name = "test";
  tile.centre_dir_A = Eigen::Vector3d(1.0, 0.2, 0.1).normalized();
  tile.axis_u_A = tile.centre_dir_A.cross(Eigen::Vector3d::UnitZ()).normalized();
  tile.plane_radius_m = 250.0;
  tile.half_u_m = 6.0;
  tile.half_v_m = 4.0;
  tile.spacing_m = 0.1;
  tile.shift_u_m = 0.03;
  const TriangleMesh mesh = make_tile_mesh(t, tile);
  const MeshReport report = check_mesh(mesh);
  EXPECT_FALSE(report.closed);
  EXPECT_EQ(report.misoriented_edges, 0u);
  EXPECT_EQ(report.non_manifold_edges, 0u);
  constexpr double kOnSurface_m = 1e-9;
  double max_u = 0.0, max_v = 0.0;
  for (const auto& v : mesh.vertices_m) {
    ASSERT_NEAR(v.norm(), t.radius_m(v), kOnSurface_m);
    // Outward facets: every vertex sits above the tile's centre plane side.
    const Eigen::Vector2d xy = tile_coordinates(tile, v);
    max_u = std::max(max_u, std::abs(xy.x()));
    max_v = std::max(max_v, std::abs(xy.y()));
  }
  // The grid covers the requested extents, overshooting by less than one spacing.
  EXPECT_GE(max_u, tile.half_u_m - 1e-9);
  EXPECT_LT(max_u, tile.half_u_m + tile.spacing_m);
  EXPECT_GE(max_v, tile.half_v_m - 1e-9);
  EXPECT_LT(max_v, tile.half_v_m + tile.spacing_m);
  // Facet normals point away from the body centre.
  int inward = 0;
  for (const auto& f : mesh.facets) {
    const Eigen::Vector3d& a = mesh.vertices_m[f[0]];
    const Eigen::Vector3d n = (mesh.vertices_m[f[1]] - a).cross(mesh.vertices_m[f[2]] - a);
    if (n.dot(a) <= 0.0) ++inward;
  }
  // Steep boulder walls may tilt a few facets past vertical, never many.
  EXPECT_LT(inward, static_cast<int>(mesh.num_facets() / 100));
}

TEST(Terrain, RadialNoiseHasTheRequestedSdAndDoesNotDependOnThreads) {
  const Terrain& t = shared_terrain();
  TileSpec tile;
  tile.centre_dir_A = Eigen::Vector3d(0.3, -0.8, 0.5).normalized();
  tile.axis_u_A = tile.centre_dir_A.cross(Eigen::Vector3d::UnitZ()).normalized();
  tile.plane_radius_m = 245.0;
  tile.half_u_m = tile.half_v_m = 10.0;
  tile.spacing_m = 0.2;
  constexpr double kSd_m = 0.0125;
  const TriangleMesh noisy = make_tile_mesh(t, tile, kSd_m, 99);
  TriangleMesh single;
  {
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    single = make_tile_mesh(t, tile, kSd_m, 99);
  }
  ASSERT_EQ(single.vertices_m.size(), noisy.vertices_m.size());
  double sum = 0.0, sum2 = 0.0;
  const double n = static_cast<double>(noisy.vertices_m.size());
  for (std::size_t i = 0; i < noisy.vertices_m.size(); ++i) {
    ASSERT_EQ(single.vertices_m[i], noisy.vertices_m[i]);
    const Eigen::Vector3d& v = noisy.vertices_m[i];
    const double e = v.norm() - t.radius_m(v);
    sum += e;
    sum2 += e * e;
  }
  const double mean = sum / n, sd = std::sqrt(sum2 / n - mean * mean);
  EXPECT_NEAR(mean, 0.0, 4.0 * kSd_m / std::sqrt(n));
  EXPECT_NEAR(sd, kSd_m, 4.0 * kSd_m / std::sqrt(2.0 * n));
}

TEST(Terrain, FitTileCoversItsPointsAlongTheirPrincipalDirection) {
  const Terrain& t = shared_terrain();
  // A strip of points 60 m long, 4 m wide, tilted in the tangent plane.
  const Eigen::Vector3d c = Eigen::Vector3d(0.2, 0.9, -0.3).normalized();
  const Eigen::Vector3d e1 = c.cross(Eigen::Vector3d::UnitZ()).normalized(), e2 = c.cross(e1);
  const Eigen::Vector3d along = (0.8 * e1 + 0.6 * e2).normalized(), across = c.cross(along);
  std::vector<Eigen::Vector3d> points;
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int i = 0; i < 500; ++i)
    points.push_back(t.surface_point_A(245.0 * c + 30.0 * u(rng) * along + 2.0 * u(rng) * across));
  constexpr double kMargin_m = 1.0;
  const TileSpec tile = fit_tile(points, kMargin_m, 0.2, "strip");
  EXPECT_TRUE(tile.validate().empty());
  for (const auto& p : points) {
    const Eigen::Vector2d xy = tile_coordinates(tile, p);
    EXPECT_LE(std::abs(xy.x()), tile.half_u_m - kMargin_m + 1e-9);
    EXPECT_LE(std::abs(xy.y()), tile.half_v_m - kMargin_m + 1e-9);
  }
  EXPECT_GT(std::abs(tile.axis_u_A.dot(along)), 0.99);
  EXPECT_NEAR(tile.half_u_m, 31.0, 1.0);
  EXPECT_NEAR(tile.half_v_m, 3.0, 0.5);
}

TEST(Terrain, RejectsInvalidOptionsNamingTheRule) {
  TerrainOptions options;
  options.mean_radius_m = -1.0;
  options.roughness_hurst = 3.0;
  const auto problems = options.validate();
  auto names = [&](const std::string& key) {
    for (const auto& p : problems)
      if (p.rfind(key + " = ", 0) == 0) return true;
    return false;
  };
  EXPECT_TRUE(names("mean_radius_m"));
  EXPECT_TRUE(names("roughness_hurst"));
  EXPECT_FALSE(names("c20"));
  EXPECT_THROW(Terrain{options}, std::invalid_argument);
}

// A placed boulder is one more dome: at its centre the surface rises by its height over the
// same terrain without it, near 0.9 R by the dome law H (1 - (s/R)^2)^0.75, and beyond R not at
// all.
TEST(Terrain, PlacedBoulderRaisesTheSurfaceByItsDome) {
  TerrainOptions options;
  options.boulders_above_1m = 0.0;  // no drawn boulders: the dome alone
  const Terrain without(options);
  Boulder b;
  b.dir_A = Eigen::Vector3d(0.9, -0.2, -0.3);  // not unit: normalised by the terrain
  b.radius_m = 3.0;
  b.height_m = 2.5;
  options.placed_boulders = {b};
  const Terrain with(options);
  ASSERT_EQ(with.boulders().size(), 1u);
  const Eigen::Vector3d c = b.dir_A.normalized();
  const Eigen::Vector3d e = c.unitOrthogonal();
  // The mean-radius offset moves by ~H R^2 / (4 r^2) ~ 1e-4 m: compare differences to it.
  const double offset = with.radius_m(-c) - without.radius_m(-c);
  EXPECT_NEAR(with.radius_m(c) - without.radius_m(c) - offset, 2.5, 1e-9);
  const double r_ref = options.mean_radius_m;
  auto at = [&](double s_m) {  // direction whose point on the reference sphere is s_m from c
    return (c * r_ref + e * s_m).normalized();
  };
  const Eigen::Vector3d d09 = at(0.9 * 3.0);
  const double s2 = (d09 * r_ref - c * r_ref).squaredNorm();
  EXPECT_NEAR(with.radius_m(d09) - without.radius_m(d09) - offset,
              2.5 * std::pow(1.0 - s2 / 9.0, 0.75), 1e-9);
  EXPECT_NEAR(with.radius_m(at(3.5)) - without.radius_m(at(3.5)) - offset, 0.0, 1e-12);
  b.radius_m = 0.0;
  options.placed_boulders = {b};
  EXPECT_FALSE(options.validate().empty());
  EXPECT_THROW(Terrain{options}, std::invalid_argument);
}

}  // namespace
}  // namespace xcal::dtm
