// DSK type 2 reading (lidar/spice/dsk.hpp) against the NAIF toolkit's dskx02 ray-plate
// intercepts in the shared reference.json, intersecting the rays with the plates read here by an
// exact ray-triangle test (Moller-Trumbore), and against the same plates written as an OBJ.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <fstream>
#include <limits>
#include <sstream>

#include "lidar/errors.hpp"
#include "lidar/spice/dsk.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::kernel;
using testing::reference;

// Nearest intersection of the ray origin + s dir (s >= 0) with the plates; -1 when none.
int intersect(const DskPlateModel& m, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
              Eigen::Vector3d* point) {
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

TEST(SpiceDsk, Dskx02InterceptsMatchToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const std::vector<DskPlateModel> models = read_dsk(kernel("xcal_test.bds"));
  ASSERT_EQ(models.size(), 1u);
  const DskPlateModel& m = models.front();
  EXPECT_EQ(m.plates.size(), 20480u);
  EXPECT_EQ(m.center_id, 2101955);
  EXPECT_EQ(m.surface_id, 101);
  EXPECT_EQ(m.frame_id, 1502101);
  int n = 0;
  for (const auto& e : reference()["dskx02"]) {
    const Eigen::Vector3d origin(e["vertex_km"][0].get<double>() * 1000.0,
                                 e["vertex_km"][1].get<double>() * 1000.0,
                                 e["vertex_km"][2].get<double>() * 1000.0);
    const Eigen::Vector3d dir(e["direction"][0], e["direction"][1], e["direction"][2]);
    Eigen::Vector3d point;
    const int plate = intersect(m, origin, dir, &point);
    ASSERT_EQ(plate >= 0, e["found"].get<bool>());
    if (plate < 0) continue;
    EXPECT_EQ(plate + 1, e["plate_1based"].get<int>());
    for (int k = 0; k < 3; ++k)
      EXPECT_NEAR(point[k], e["point_km"][k].get<double>() * 1000.0, 1e-6) << "ray " << n;
    ++n;
  }
  EXPECT_GT(n, 0);
}

TEST(SpiceDsk, PlatesEqualTheObjCopy) {
  XCAL_REQUIRE_SPICE_DATA();
  const DskPlateModel m = read_dsk(kernel("xcal_test.bds")).front();
  std::ifstream obj(kernel("xcal_test_dsk_plates.obj"));
  std::string line;
  std::size_t v = 0, f = 0;
  while (std::getline(obj, line)) {
    std::istringstream in(line);
    std::string tag;
    in >> tag;
    if (tag == "v") {
      double x, y, z;
      in >> x >> y >> z;
      ASSERT_LT(v, m.vertices_m.size());
      EXPECT_EQ(m.vertices_m[v], Eigen::Vector3d(x, y, z) * 1000.0);
      ++v;
    } else if (tag == "f") {
      std::uint32_t a, b, c;
      in >> a >> b >> c;
      ASSERT_LT(f, m.plates.size());
      EXPECT_EQ(m.plates[f], (std::array<std::uint32_t, 3>{a - 1, b - 1, c - 1}));
      ++f;
    }
  }
  EXPECT_EQ(v, m.vertices_m.size());
  EXPECT_EQ(f, m.plates.size());
}

}  // namespace
}  // namespace xcal::lidar::spice
