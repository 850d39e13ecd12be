// The limb-crossing ground-track background (pipelines/limb_track.hpp): the global hillshade of
// a sphere against its closed form, centred and off-centre.
#include "pipelines/limb_track.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "tests/dtm/test_meshes.hpp"

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr double kCellDeg = 2.0;
// Light from the north-west, 45 deg up (the per-scan hillshade's).
const Eigen::Vector3d kLight = Eigen::Vector3d(-1, 1, std::sqrt(2.0)).normalized();

xcal::dtm::RayScene sphere_scene(double radius_m, const Eigen::Vector3d& centre_A) {
  auto m = xcal::dtm::testing::make_icosphere(6, radius_m);
  for (auto& v : m.vertices_m) v += centre_A;
  std::vector<xcal::dtm::TriangleMesh> meshes;
  meshes.push_back(std::move(m));
  return xcal::dtm::RayScene(std::move(meshes));
}

// The shading (0-255) of a surface whose slopes east and north are ge, gn.
double shade_of(double ge, double gn) {
  return 255.0 * std::max(0.0, Eigen::Vector3d(-ge, -gn, 1.0).normalized().dot(kLight));
}

TEST(GlobalHillshade, CentredSphereIsLevelEverywhere) {
  const auto scene = sphere_scene(250.0, Eigen::Vector3d::Zero());
  const auto img = xcal::pipelines::global_hillshade(scene, kCellDeg);
  ASSERT_EQ(img.width, 180);
  ASSERT_EQ(img.height, 90);
  const double level = shade_of(0.0, 0.0);    // 180.3
  for (int r = 5; r < img.height - 5; ++r) {  // the poles' rows are one-sided
    for (int c = 0; c < img.width; ++c) {
      EXPECT_NEAR(img.at(r, c), level, 4.0) << "row " << r << " col " << c;
    }
  }
}

// A sphere of radius R centred at (d, 0, 0): along the equator r(lon) = d cos(lon) +
// sqrt(R^2 - d^2 sin^2(lon)), so the slope east is r'(lon) / r.
TEST(GlobalHillshade, OffCentreSphereShadesItsFlanksAsItsClosedForm) {
  const double R = 250.0, d = 40.0;
  const auto scene = sphere_scene(R, Eigen::Vector3d(d, 0.0, 0.0));
  const auto img = xcal::pipelines::global_hillshade(scene, kCellDeg);
  const int row = img.height / 2;  // latitude -1 deg: the equator within half a cell
  double max_diff = 0.0;
  for (int c = 0; c < img.width; ++c) {
    const double lon = -kPi + (c + 0.5) * kCellDeg * kDeg;
    const double s = std::sin(lon), q = std::sqrt(R * R - d * d * s * s);
    const double r = d * std::cos(lon) + q;
    const double dr = -d * s - d * d * s * std::cos(lon) / q;
    max_diff = std::max(max_diff, std::abs(img.at(row, c) - shade_of(dr / r, 0.0)));
  }
  EXPECT_LT(max_diff, 4.0);
  // And the flanks differ as they should: at lon +90 deg the surface falls away to the east (it
  // faces east, away from the light in the west: darker), at lon -90 deg it rises to the east.
  EXPECT_GT(img.at(row, img.width / 4), img.at(row, img.width * 3 / 4) + 20);
}

}  // namespace
