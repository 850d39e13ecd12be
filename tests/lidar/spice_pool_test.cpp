// Tests of the text-kernel pool, the LSK and SCLK type 1 (lidar/spice/pool.hpp,
// time_kernels.hpp): syntax cases against their written meaning, and str2et / et2utc / SCLK
// against the NAIF toolkit's answers in the shared reference.json.
#include <gtest/gtest.h>

#include <cmath>

#include "lidar/errors.hpp"
#include "lidar/spice/pool.hpp"
#include "lidar/spice/time_kernels.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::kernel;
using testing::reference;

TEST(SpicePool, ReadsNumbersStringsDatesAndAppends) {
  KernelPool pool;
  pool.load_text(
      "KPL/FK\nA = 1 is text here, never data\n\\begindata\n"
      "A = ( 1, 2.5D3 -3d-2\n  4E1 )\nNAME = 'it''s'\nNAME += ( 'b//' \n 'c' )\n"
      "T = @2000-JAN-1/12:00  U = @2000-01-02\n\\begintext\nB = 7\n",
      "mem.tk");
  EXPECT_EQ(pool.numbers("A"), (std::vector<double>{1.0, 2500.0, -0.03, 40.0}));
  EXPECT_EQ(pool.strings("NAME"), (std::vector<std::string>{"it's", "b//", "c"}));
  EXPECT_EQ(pool.joined_strings("NAME"), (std::vector<std::string>{"it's", "bc"}));
  EXPECT_EQ(pool.numbers("T").front(), 0.0);  // J2000 itself
  EXPECT_EQ(pool.numbers("U").front(), 43200.0);
  EXPECT_FALSE(pool.has("B"));
  pool.load_text("\\begindata\nA = 9\n", "second.tk");  // '=' replaces
  EXPECT_EQ(pool.numbers("A"), (std::vector<double>{9.0}));
}

TEST(SpicePool, BadSyntaxNamesFileAndLine) {
  KernelPool pool;
  auto message = [&](const std::string& text) {
    try {
      pool.load_text(text, "bad.tk");
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message("\\begindata\nX = ( 1 2\n").find("bad.tk:line 2"), std::string::npos);
  EXPECT_NE(message("\\begindata\n\nX = 'open\n").find("bad.tk:line 3"), std::string::npos);
  EXPECT_NE(message("\\begindata\nX = ( 1 'a' )\n").find("mixes"), std::string::npos);
  EXPECT_NE(message("\\begindata\nX 1\n").find("not followed by '='"), std::string::npos);
  EXPECT_NE(message("\\begindata\nX = 1.2.3\n").find("not a number"), std::string::npos);
}

TEST(SpiceLsk, Str2etMatchesToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  KernelPool pool;
  pool.load_file(kernel("xcal_test.tls"));
  const LeapSeconds lsk = LeapSeconds::from_pool(pool);
  ASSERT_TRUE(lsk.from_kernel());
  for (const auto& e : reference()["str2et"]) {
    EXPECT_NEAR(lsk.str2et(e["utc"]), e["et"].get<double>(), 1e-6) << e["utc"];
  }
}

TEST(SpiceLsk, Et2utcMatchesToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  KernelPool pool;
  pool.load_file(kernel("xcal_test.tls"));
  const LeapSeconds lsk = LeapSeconds::from_pool(pool);
  for (const auto& e : reference()["et2utc"]) {
    EXPECT_EQ(lsk.et2utc(e["et"].get<double>(), 6), e["utc"].get<std::string>()) << e["et"];
  }
}

TEST(SpiceLsk, KernelTableReplacesBuiltin) {
  // An LSK without the 2017 leap second: 2019 UTC epochs are one second earlier in ET.
  KernelPool pool;
  pool.load_text(
      "\\begindata\nDELTET/DELTA_T_A = 32.184\nDELTET/K = 1.657D-3\nDELTET/EB = 1.671D-2\n"
      "DELTET/M = ( 6.239996D0 1.99096871D-7 )\n"
      "DELTET/DELTA_AT = ( 10, @1972-JAN-1 36, @2015-JUL-1 )\n",
      "short.tls");
  const LeapSeconds short_table = LeapSeconds::from_pool(pool);
  const LeapSeconds builtin;
  EXPECT_NEAR(builtin.str2et("2019-07-06T12:00:00") - short_table.str2et("2019-07-06T12:00:00"),
              1.0, 1e-9);
}

TEST(SpiceSclk, ConversionsMatchToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  KernelPool pool;
  pool.load_file(kernel("xcal_test.tls"));
  pool.load_file(kernel("orx_test.tsc"));
  const LeapSeconds lsk = LeapSeconds::from_pool(pool);
  const Sclk sclk = Sclk::from_pool(pool, -64);
  for (const auto& e : reference()["sclk"]) {
    const double et = e["et"];
    const double ticks = sclk.et_to_ticks(et, lsk);
    EXPECT_NEAR(ticks, e["ticks_continuous"].get<double>(), 1.0) << et;
    EXPECT_EQ(sclk.ticks_to_string(ticks), e["sclk_string"].get<std::string>());
    const double back = sclk.ticks_to_et(sclk.string_to_ticks(e["sclk_string"]), lsk);
    EXPECT_NEAR(back, e["et_of_string"].get<double>(), 1e-6);
    EXPECT_NEAR(sclk.ticks_to_et(ticks, lsk), et, 1e-6);
  }
}

}  // namespace
}  // namespace xcal::lidar::spice
