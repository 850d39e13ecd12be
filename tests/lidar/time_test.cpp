// Tests of the UTC <-> TDB conversion (lidar/time.hpp) against SPICE's value at J2000, epochs
// computed independently with Python's decimal arithmetic, leap seconds and the parser.
#include "lidar/time.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <string>

namespace xcal::lidar {
namespace {

// An ET near 6e8 s is a double with 1.2e-7 s resolution: known answers hold to that.
constexpr double kEtTolerance_s = 2e-7;
constexpr double kRoundTripTolerance_s = 1e-9;

UtcEpoch utc(int y, int mo, int d, int h, int mi, double s) { return {y, mo, d, h, mi, s}; }

TEST(Time, J2000NoonMatchesSpice) {
  // SPICE str2et("2000-01-01T12:00:00") = 64.18392728 s (32 s of leap seconds + 32.184 s + TDB-TT).
  EXPECT_NEAR(utc_to_tdb_s(utc(2000, 1, 1, 12, 0, 0.0)), 64.18392728473, 1e-9);
}

TEST(Time, Epochs2019MatchIndependentComputation) {
  // Expected values from /usr/bin/python3 with decimal.Decimal (40 digits): whole UTC seconds
  // past J2000 from datetime.date differences, + 37 s (TAI-UTC since 2017-01-01) + 32.184 s,
  // + 1.657e-3 sin(E), E = M + 1.671e-2 sin M, M = 6.239996 + 1.99096871e-7 TT.
  EXPECT_NEAR(utc_to_tdb_s(utc(2019, 7, 6, 12, 0, 0.0)), 615686469.183974019, kEtTolerance_s);
  EXPECT_NEAR(utc_to_tdb_s(utc(2019, 1, 1, 0, 0, 0.0)), 599572869.183914746, kEtTolerance_s);
  EXPECT_NEAR(utc_to_tdb_s(utc(2019, 12, 31, 23, 59, 59.5)), 631108868.683907232, kEtTolerance_s);
  EXPECT_NEAR(utc_to_tdb_s(utc(2019, 3, 21, 6, 30, 15.25)), 606421884.435608855, kEtTolerance_s);
}

TEST(Time, TaiMinusUtcFollowsTheTable) {
  EXPECT_EQ(tai_minus_utc_s(utc(1972, 1, 1, 0, 0, 0)), 10.0);
  EXPECT_EQ(tai_minus_utc_s(utc(1999, 12, 31, 0, 0, 0)), 32.0);
  EXPECT_EQ(tai_minus_utc_s(utc(2016, 12, 31, 23, 59, 60.5)), 36.0);
  EXPECT_EQ(tai_minus_utc_s(utc(2017, 1, 1, 0, 0, 0)), 37.0);
  EXPECT_EQ(tai_minus_utc_s(utc(2026, 6, 1, 0, 0, 0)), 37.0);
  EXPECT_THROW(tai_minus_utc_s(utc(1971, 12, 31, 23, 0, 0)), std::out_of_range);
}

TEST(Time, TdbMinusTtIsSpiceFormula) {
  // At TT = 0: M = 6.239996, E = M + 0.01671 sin M -> 1.657e-3 sin E (closed form).
  const double m = 6.239996;
  EXPECT_NEAR(tdb_minus_tt_s(0.0), 1.657e-3 * std::sin(m + 1.671e-2 * std::sin(m)), 1e-18);
  // Bounded by K.
  for (double t = 0; t < 4e7; t += 1e6) EXPECT_LE(std::abs(tdb_minus_tt_s(t)), 1.657e-3);
}

TEST(Time, LeapSecondIsOneSecondLong) {
  // 2016-12-31T23:59:60 lies one second after :59 and one second before 2017-01-01T00:00:00;
  // the Python computation above gives 536500868.183929778 s.
  const double before = utc_to_tdb_s(utc(2016, 12, 31, 23, 59, 59.0));
  const double leap = utc_to_tdb_s(utc(2016, 12, 31, 23, 59, 60.0));
  const double after = utc_to_tdb_s(utc(2017, 1, 1, 0, 0, 0.0));
  EXPECT_NEAR(leap, 536500868.183929778, kEtTolerance_s);
  EXPECT_NEAR(leap - before, 1.0, kEtTolerance_s);
  EXPECT_NEAR(after - leap, 1.0, kEtTolerance_s);
  const UtcEpoch back = tdb_s_to_utc(leap + 0.25);
  EXPECT_EQ(back.year, 2016);
  EXPECT_EQ(back.month, 12);
  EXPECT_EQ(back.day, 31);
  EXPECT_EQ(back.hour, 23);
  EXPECT_EQ(back.minute, 59);
  EXPECT_NEAR(back.second, 60.25, 1e-6);
  EXPECT_EQ(format_utc(parse_utc("2016-12-31T23:59:60.500")), "2016-12-31T23:59:60.500000");
  const UtcEpoch next = tdb_s_to_utc(after + 1e-3);
  EXPECT_EQ(next.year, 2017);
  EXPECT_EQ(next.hour, 0);
  EXPECT_NEAR(next.second, 1e-3, 1e-6);
}

TEST(Time, EtToUtcToEtRoundTripsExactly) {
  std::mt19937_64 rng(20190706);
  std::uniform_real_distribution<double> et(-8.8e8, 9e8);  // 1972 .. 2028
  for (int i = 0; i < 2000; ++i) {
    const double t = et(rng);
    const UtcEpoch u = tdb_s_to_utc(t);
    EXPECT_NEAR(utc_to_tdb_s(u) - t, 0.0, kRoundTripTolerance_s) << format_utc(u, 9);
    EXPECT_GE(u.second, 0.0);
    EXPECT_LT(u.second, 60.0 + 1.0);
  }
}

TEST(Time, UtcToEtToUtcRoundTrips) {
  // Seconds of minute come back to the ET's own resolution (1.2e-7 s near 6e8 s) or better.
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<int> year(1972, 2030), month(1, 12), day(1, 28), hour(0, 23),
      minute(0, 59);
  std::uniform_real_distribution<double> second(0.0, 59.999);
  for (int i = 0; i < 2000; ++i) {
    const UtcEpoch in = utc(year(rng), month(rng), day(rng), hour(rng), minute(rng), second(rng));
    const UtcEpoch out = tdb_s_to_utc(utc_to_tdb_s(in));
    EXPECT_EQ(out.year, in.year);
    EXPECT_EQ(out.month, in.month);
    EXPECT_EQ(out.day, in.day);
    EXPECT_EQ(out.hour, in.hour);
    EXPECT_EQ(out.minute, in.minute);
    EXPECT_NEAR(out.second, in.second, kEtTolerance_s);
  }
  // Near J2000 the ET's resolution is fine: 1e-9 s holds.
  const UtcEpoch near = utc(2000, 1, 1, 11, 59, 0.123456789);
  EXPECT_NEAR(tdb_s_to_utc(utc_to_tdb_s(near)).second, near.second, kRoundTripTolerance_s);
}

TEST(Time, ParseCalendarAndDayOfYearAgree) {
  const UtcEpoch cal = parse_utc("2019-07-06T12:34:56.789");
  const UtcEpoch doy = parse_utc("2019-187T12:34:56.789");
  EXPECT_EQ(cal.month, 7);
  EXPECT_EQ(cal.day, 6);
  EXPECT_EQ(doy.month, 7);
  EXPECT_EQ(doy.day, 6);
  EXPECT_EQ(utc_to_tdb_s(cal), utc_to_tdb_s(doy));
  EXPECT_DOUBLE_EQ(cal.second, 56.789);
  // Leap year day 366, trailing Z, no fraction.
  const UtcEpoch last = parse_utc("2020-366T23:00:00Z");
  EXPECT_EQ(last.month, 12);
  EXPECT_EQ(last.day, 31);
  const UtcEpoch z = parse_utc("2019-07-06T12:00:00Z");
  EXPECT_EQ(utc_to_tdb_s(z), utc_to_tdb_s(utc(2019, 7, 6, 12, 0, 0.0)));
}

TEST(Time, ParseRejectsGarbageWithTheReason) {
  const auto message = [](const std::string& text) {
    try {
      parse_utc(text);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  EXPECT_NE(message("hello").find("\"hello\""), std::string::npos);
  EXPECT_NE(message("2019-13-01T00:00:00").find("month 13"), std::string::npos);
  EXPECT_NE(message("2019-02-29T00:00:00").find("day 29"), std::string::npos);
  EXPECT_NE(message("2019-366T00:00:00").find("day of year 366"), std::string::npos);
  EXPECT_NE(message("2019-07-06 12:00:00").find("'T'"), std::string::npos);
  EXPECT_NE(message("2019-07-06T24:00:00").find("hour 24"), std::string::npos);
  EXPECT_NE(message("2019-07-06T12:60:00").find("minute 60"), std::string::npos);
  EXPECT_NE(message("2019-07-06T12:00:60").find("leap second"), std::string::npos);
  EXPECT_NE(message("2019-07-06T12:00:00.").find("decimal point"), std::string::npos);
  EXPECT_NE(message("2019-07-06T12:00:00.5ZZ").find("\"Z\" at the end"), std::string::npos);
  EXPECT_NE(message("").find("year"), std::string::npos);
}

TEST(Time, FormatRoundsWithCarry) {
  EXPECT_EQ(format_utc(utc(2019, 12, 31, 23, 59, 59.9999999)), "2020-01-01T00:00:00.000000");
  EXPECT_EQ(format_utc(utc(2019, 7, 6, 12, 0, 1.5), 3), "2019-07-06T12:00:01.500");
  EXPECT_EQ(format_utc(utc(2019, 7, 6, 12, 0, 1.5), 0), "2019-07-06T12:00:02");
}

TEST(Time, InvalidEpochFieldsThrow) {
  EXPECT_THROW(utc_to_tdb_s(utc(2019, 13, 1, 0, 0, 0)), std::invalid_argument);
  EXPECT_THROW(utc_to_tdb_s(utc(2019, 2, 29, 0, 0, 0)), std::invalid_argument);
  EXPECT_THROW(utc_to_tdb_s(utc(2019, 7, 6, 24, 0, 0)), std::invalid_argument);
  EXPECT_THROW(utc_to_tdb_s(utc(2019, 7, 6, 12, 0, -0.5)), std::invalid_argument);
  EXPECT_THROW(tdb_s_to_utc(std::nan("")), std::invalid_argument);
  EXPECT_THROW(tdb_s_to_utc(1e300), std::invalid_argument);
}

TEST(Time, BeforeTheTableThrows) {
  EXPECT_THROW(utc_to_tdb_s(utc(1970, 1, 1, 0, 0, 0)), std::out_of_range);
  EXPECT_THROW(tdb_s_to_utc(-1e9), std::out_of_range);
}

}  // namespace
}  // namespace xcal::lidar
