// The NAIF toolkit's dskx02 ray-plate intercepts (the shared reference.json) checked against a
// plate model, with an exact ray-triangle test written here (Moller-Trumbore), independent of
// the project's ray tracers. Shared by the DSK reader's and writer's tests.
#pragma once

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <limits>

#include "lidar/spice/dsk.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice::testing {

/// Nearest intersection of the ray origin + s dir (s >= 0) with the plates into *point; the
/// plate's 0-based index, -1 when none.
inline int nearest_plate_hit(const DskPlateModel& m, const Eigen::Vector3d& origin,
                             const Eigen::Vector3d& dir, Eigen::Vector3d* point) {
  double best = std::numeric_limits<double>::infinity();
  int hit = -1;
  for (std::size_t p = 0; p < m.plates.size(); ++p) {
    const Eigen::Vector3d& a = m.vertices_m[m.plates[p][0]];
    const Eigen::Vector3d e1 = m.vertices_m[m.plates[p][1]] - a;
    const Eigen::Vector3d e2 = m.vertices_m[m.plates[p][2]] - a;
    const Eigen::Vector3d h = dir.cross(e2);
    const double det = e1.dot(h);
    if (det == 0.0) continue;
    const Eigen::Vector3d s = origin - a;
    const double u = s.dot(h) / det;
    if (u < 0.0 || u > 1.0) continue;
    const Eigen::Vector3d q = s.cross(e1);
    const double v = dir.dot(q) / det;
    if (v < 0.0 || u + v > 1.0) continue;
    const double t = e2.dot(q) / det;
    if (t >= 0.0 && t < best) {
      best = t;
      hit = static_cast<int>(p);
    }
  }
  if (hit >= 0) *point = origin + best * dir;
  return hit;
}

/// Every dskx02 ray of reference.json hits m where the toolkit found it (the same 1-based plate,
/// the point to 1e-6 m), or misses where it missed; at least one ray hits.
inline void expect_toolkit_intercepts(const DskPlateModel& m) {
  constexpr double kPointTolerance_m = 1e-6;
  int n = 0;
  for (const auto& e : reference()["dskx02"]) {
    const Eigen::Vector3d origin(e["vertex_km"][0].get<double>() * 1000.0,
                                 e["vertex_km"][1].get<double>() * 1000.0,
                                 e["vertex_km"][2].get<double>() * 1000.0);
    const Eigen::Vector3d dir(e["direction"][0], e["direction"][1], e["direction"][2]);
    Eigen::Vector3d point;
    const int plate = nearest_plate_hit(m, origin, dir, &point);
    ASSERT_EQ(plate >= 0, e["found"].get<bool>());
    if (plate < 0) continue;
    EXPECT_EQ(plate + 1, e["plate_1based"].get<int>());
    for (int k = 0; k < 3; ++k)
      EXPECT_NEAR(point[k], e["point_km"][k].get<double>() * 1000.0, kPointTolerance_m)
          << "ray " << n;
    ++n;
  }
  EXPECT_GT(n, 0);
}

}  // namespace xcal::lidar::spice::testing
