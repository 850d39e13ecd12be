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
#include "tests/lidar/dsk_intercepts.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::expect_toolkit_intercepts;
using testing::kernel;

TEST(SpiceDsk, Dskx02InterceptsMatchToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const std::vector<DskPlateModel> models = read_dsk(kernel("xcal_test.bds"));
  ASSERT_EQ(models.size(), 1u);
  const DskPlateModel& m = models.front();
  EXPECT_EQ(m.plates.size(), 20480u);
  EXPECT_EQ(m.center_id, 2101955);
  EXPECT_EQ(m.surface_id, 101);
  EXPECT_EQ(m.frame_id, 1502101);
  expect_toolkit_intercepts(m);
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
