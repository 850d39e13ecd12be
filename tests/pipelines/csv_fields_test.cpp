// The per-shot tables' number writer (pipelines/csv_fields.hpp): exact strings at the edges, and
// on seeded random values of every magnitude the tables hold the text reads back (strtod) within
// half a unit of the last decimal of the value, as printf's "%.*f" rounds it.
#include "pipelines/csv_fields.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <random>
#include <string>

namespace {

using xcal::pipelines::append_fixed;
using xcal::pipelines::CsvFields;

std::string fixed(double x, int decimals) {
  fmt::memory_buffer b;
  append_fixed(b, x, decimals);
  return fmt::to_string(b);
}

TEST(CsvFields, WritesFixedDecimalsWithoutTrailingZerosAndTheSpecialValuesAsFmt) {
  EXPECT_EQ(fixed(650.25, 9), "650.25");
  EXPECT_EQ(fixed(-0.000123, 9), "-0.000123");
  EXPECT_EQ(fixed(12.0, 9), "12");
  EXPECT_EQ(fixed(0.0, 9), "0");
  EXPECT_EQ(fixed(-1e-12, 9), "0");  // rounds to zero: no "-0"
  EXPECT_EQ(fixed(0.9999999999, 9), "1");
  EXPECT_EQ(fixed(615630000.12345678, 7), "615630000.1234568");
  EXPECT_EQ(fixed(std::numeric_limits<double>::quiet_NaN(), 9), "nan");
  EXPECT_EQ(fixed(std::numeric_limits<double>::infinity(), 9), "inf");
  EXPECT_EQ(fixed(-std::numeric_limits<double>::infinity(), 9), "-inf");
  EXPECT_EQ(fixed(1e300, 9), "1.0000000000000001e+300");  // beyond 64-bit integers: fmt's %.17g
  fmt::memory_buffer b;
  CsvFields(b).fixed(1.5, 6).integer(-3).fixed_or_empty(std::nan(""), 9).text("valid");
  EXPECT_EQ(fmt::to_string(b), "1.5,-3,,valid");
}

TEST(CsvFields, ReadsBackWithinHalfAUnitOfTheLastDecimalLikePrintf) {
  std::mt19937_64 rng(19);
  std::uniform_real_distribution<double> mantissa(-1.0, 1.0);
  std::uniform_int_distribution<int> exponent(-12, 9);
  for (int i = 0; i < 200000; ++i) {
    const double x = mantissa(rng) * std::pow(10.0, exponent(rng));
    for (const int d : {6, 7, 9}) {
      const std::string s = fixed(x, d);
      const double back = std::strtod(s.c_str(), nullptr);
      // Half a unit of the last decimal, plus the rounding of x * 10^d in double.
      const double unit = std::pow(10.0, -d);
      ASSERT_LE(std::abs(back - x), 0.5 * unit + 4e-16 * std::abs(x)) << x << " " << d << " " << s;
      char ref[64];
      std::snprintf(ref, sizeof ref, "%.*f", d, x);
      const double printf_back = std::strtod(ref, nullptr);
      // The same number as printf's, but where x sits on a rounding boundary (then one unit
      // off) or x 10^d is past 2^53 (then the digits past the 16th are the double's rounding).
      ASSERT_LE(std::abs(back - printf_back), 1.01 * unit + 4e-16 * std::abs(x))
          << x << " " << d << " " << s << " " << ref;
    }
  }
}

}  // namespace
