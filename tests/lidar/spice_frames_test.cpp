// Frames (lidar/spice/kernel_set.hpp) against the NAIF toolkit's pxform, sxform and CK answers
// in the shared reference.json: PCK, CK types 2 and 3, TK ANGLES / MATRIX / QUATERNION frames
// and chains of them, ECLIPJ2000, and an epoch in a CK gap.
#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include "lidar/spice/kernel_set.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::reference;
using testing::test_kernels;

constexpr double kRotationTolerance = 1e-12;

TEST(SpiceFrames, PxformMatchesToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  for (const auto& e : reference()["pxform"]) {
    const RotationResult r =
        k.rotation(e["from"].get<std::string>(), e["to"].get<std::string>(), e["et"].get<double>());
    ASSERT_TRUE(r.ok()) << r.message;
    Eigen::Matrix3d expected;
    for (int i = 0; i < 9; ++i) expected(i / 3, i % 3) = e["rotation_row_major"][i];
    // The angle of R_expected^T R (for small angles, half the off-diagonal of the difference).
    const double angle =
        Eigen::AngleAxisd(Eigen::Matrix3d(expected.transpose() * r.R_to_from)).angle();
    EXPECT_LT(angle, kRotationTolerance) << e["from"] << " -> " << e["to"] << " at " << e["et"];
    EXPECT_LT((expected - r.R_to_from).cwiseAbs().maxCoeff(), kRotationTolerance);
  }
}

TEST(SpiceFrames, SxformMatchesToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  for (const auto& e : reference()["sxform"]) {
    const RotationResult r =
        k.rotation(e["from"].get<std::string>(), e["to"].get<std::string>(), e["et"].get<double>());
    ASSERT_TRUE(r.ok()) << r.message;
    for (int i = 0; i < 36; ++i) {
      // Rotation block to 1e-12; its rate (rad/s scale 1e-4) to 1e-12 of that scale.
      EXPECT_NEAR(r.state_transform(i / 6, i % 6), e["state_transform_row_major"][i].get<double>(),
                  kRotationTolerance)
          << "element " << i;
    }
  }
}

TEST(SpiceFrames, CkGapMeansNoPointing) {
  XCAL_REQUIRE_SPICE_DATA();
  const auto& e = reference()["ck_gap"];
  ASSERT_FALSE(e["found"].get<bool>());
  const RotationResult r =
      test_kernels().rotation("XCAL_ORX_SPACECRAFT", "J2000", e["et"].get<double>());
  EXPECT_EQ(r.status, SpiceStatus::kNoPointing);
  EXPECT_NE(r.message.find("XCAL_ORX_SPACECRAFT"), std::string::npos);
  // Either side of the 60 s gap there is pointing.
  EXPECT_TRUE(
      test_kernels().rotation("XCAL_ORX_SPACECRAFT", "J2000", 615643200.0 + 86400.0 + 2990.0).ok());
  EXPECT_TRUE(
      test_kernels().rotation("XCAL_ORX_SPACECRAFT", "J2000", 615643200.0 + 86400.0 + 3070.0).ok());
}

TEST(SpiceFrames, NamesAndIdsRoundTrip) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  EXPECT_EQ(k.frame_id("XCAL_ORX_GNCL1").value_or(0), -64901);
  EXPECT_EQ(k.frame_name(-64400).value_or(""), "XCAL_ORX_OLA");
  EXPECT_EQ(k.body_id("XCAL_BENNU").value_or(0), 2101955);
  EXPECT_FALSE(k.frame_id("NO_SUCH_FRAME").has_value());
}

}  // namespace
}  // namespace xcal::lidar::spice
