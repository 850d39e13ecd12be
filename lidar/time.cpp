// UTC <-> TDB (SPICE "ET") with a built-in leap-second table and SPICE's TDB-TT formula. Whole
// seconds are carried as 64-bit integers and fractions as small doubles, so that the only
// rounding of an ET is the final one into a double near 6e8 s.
#include "lidar/time.hpp"

#include <array>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

namespace xcal::lidar {
namespace {

struct LeapEntry {
  int year, month, day;  // UTC date from whose midnight TAI - UTC = value
  int tai_minus_utc_s;
};

// IERS Bulletin C: every change since 1972-01-01 (none announced after 2017-01-01).
constexpr std::array<LeapEntry, 28> kLeapTable = {{
    {1972, 1, 1, 10}, {1972, 7, 1, 11}, {1973, 1, 1, 12}, {1974, 1, 1, 13}, {1975, 1, 1, 14},
    {1976, 1, 1, 15}, {1977, 1, 1, 16}, {1978, 1, 1, 17}, {1979, 1, 1, 18}, {1980, 1, 1, 19},
    {1981, 7, 1, 20}, {1982, 7, 1, 21}, {1983, 7, 1, 22}, {1985, 7, 1, 23}, {1988, 1, 1, 24},
    {1990, 1, 1, 25}, {1991, 1, 1, 26}, {1992, 7, 1, 27}, {1993, 7, 1, 28}, {1994, 7, 1, 29},
    {1996, 1, 1, 30}, {1997, 7, 1, 31}, {1999, 1, 1, 32}, {2006, 1, 1, 33}, {2009, 1, 1, 34},
    {2012, 7, 1, 35}, {2015, 7, 1, 36}, {2017, 1, 1, 37},
}};

// SPICE's TDB - TT constants (docs/conventions.md; the values of the standard leap-second kernel).
constexpr double kTdbK_s = 1.657e-3;
constexpr double kTdbEb = 1.671e-2;
constexpr double kTdbM0 = 6.239996;
constexpr double kTdbM1 = 1.99096871e-7;

constexpr std::int64_t kDay_s = 86400;
// Seconds from 2000-01-01T00:00:00 to J2000 (2000-01-01T12:00:00).
constexpr std::int64_t kHalfDay_s = 43200;
// 2000-01-01 counted in days from 1970-01-01.
constexpr std::int64_t kDays1970To2000 = 10957;

bool is_leap_year(int y) { return (y % 4 == 0 && y % 100 != 0) || y % 400 == 0; }

int days_in_month(int y, int m) {
  static constexpr int kDays[12] = {31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
  return m == 2 && is_leap_year(y) ? 29 : kDays[m - 1];
}

// Days from 2000-01-01 of a proleptic Gregorian date (H. Hinnant, "chrono-compatible low-level
// date algorithms", days_from_civil, shifted from the 1970 to the 2000 epoch).
std::int64_t days_from_civil(std::int64_t y, int m, int d) {
  y -= m <= 2;
  const std::int64_t era = (y >= 0 ? y : y - 399) / 400;
  const std::int64_t yoe = y - era * 400;
  const std::int64_t doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const std::int64_t doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + doe - 719468 - kDays1970To2000;
}

// Inverse of days_from_civil (Hinnant's civil_from_days).
void civil_from_days(std::int64_t days_2000, int* year, int* month, int* day) {
  const std::int64_t z = days_2000 + kDays1970To2000 + 719468;
  const std::int64_t era = (z >= 0 ? z : z - 146096) / 146097;
  const std::int64_t doe = z - era * 146097;
  const std::int64_t yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
  const std::int64_t doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
  const std::int64_t mp = (5 * doy + 2) / 153;
  *day = static_cast<int>(doy - (153 * mp + 2) / 5 + 1);
  *month = static_cast<int>(mp < 10 ? mp + 3 : mp - 9);
  *year = static_cast<int>(yoe + era * 400 + (*month <= 2));
}

std::int64_t floor_div(std::int64_t a, std::int64_t b) {
  std::int64_t q = a / b;
  if ((a % b != 0) && ((a < 0) != (b < 0))) --q;
  return q;
}

// The table's instants as (seconds of "naive" UTC from 2000-01-01T00:00, which counts every day
// as 86400 s) at each change.
std::int64_t naive_s_of_entry(const LeapEntry& e) {
  return days_from_civil(e.year, e.month, e.day) * kDay_s;
}

// Index of the table entry in force on the UTC date (y, m, d); -1 before 1972.
int leap_index_for_date(int y, int m, int d) {
  const std::int64_t days = days_from_civil(y, m, d);
  int index = -1;
  for (int i = 0; i < static_cast<int>(kLeapTable.size()); ++i) {
    const LeapEntry& e = kLeapTable[i];
    if (days_from_civil(e.year, e.month, e.day) <= days) index = i;
  }
  return index;
}

// True when the last minute of the UTC date (y, m, d) has 61 seconds.
bool has_leap_second_at_end(int y, int m, int d) {
  const std::int64_t next_day = days_from_civil(y, m, d) + 1;
  for (std::size_t i = 1; i < kLeapTable.size(); ++i) {
    const LeapEntry& e = kLeapTable[i];
    if (days_from_civil(e.year, e.month, e.day) == next_day) {
      return e.tai_minus_utc_s > kLeapTable[i - 1].tai_minus_utc_s;
    }
  }
  return false;
}

[[noreturn]] void bad_utc(const std::string& text, const std::string& why) {
  throw std::invalid_argument("bad UTC string \"" + text + "\": " + why +
                              " (expected YYYY-MM-DDThh:mm:ss[.fff] or YYYY-DDDThh:mm:ss[.fff], "
                              "optional trailing Z)");
}

// Reads exactly n digits at text[*pos] as an integer.
bool read_digits(const std::string& text, std::size_t* pos, int n, int* value) {
  if (*pos + n > text.size()) return false;
  int v = 0;
  for (int i = 0; i < n; ++i) {
    const char ch = text[*pos + i];
    if (!std::isdigit(static_cast<unsigned char>(ch))) return false;
    v = v * 10 + (ch - '0');
  }
  *pos += n;
  *value = v;
  return true;
}

bool expect_char(const std::string& text, std::size_t* pos, char ch) {
  if (*pos >= text.size() || text[*pos] != ch) return false;
  ++*pos;
  return true;
}

}  // namespace

double tai_minus_utc_s(const UtcEpoch& utc) {
  const int index = leap_index_for_date(utc.year, utc.month, utc.day);
  if (index < 0) {
    throw std::out_of_range("UTC " + format_utc(utc, 3) +
                            " is before 1972-01-01, where the leap-second table starts");
  }
  return kLeapTable[index].tai_minus_utc_s;
}

double tdb_minus_tt_s(double tt_s) {
  const double m = kTdbM0 + kTdbM1 * tt_s;
  const double e = m + kTdbEb * std::sin(m);
  return kTdbK_s * std::sin(e);
}

double utc_to_tdb_s(const UtcEpoch& utc) {
  // Fields out of range would silently shift the epoch (month 13 is not next January here).
  if (utc.month < 1 || utc.month > 12 || utc.day < 1 ||
      utc.day > days_in_month(utc.year, utc.month) || utc.hour < 0 || utc.hour > 23 ||
      utc.minute < 0 || utc.minute > 59 || !(utc.second >= 0.0) || !(utc.second < 61.0)) {
    throw std::invalid_argument("utc_to_tdb_s: not a valid UTC epoch: " + std::to_string(utc.year) +
                                "-" + std::to_string(utc.month) + "-" + std::to_string(utc.day) +
                                " " + std::to_string(utc.hour) + ":" + std::to_string(utc.minute) +
                                ":" + std::to_string(utc.second));
  }
  const int dat = static_cast<int>(tai_minus_utc_s(utc));
  // Integer seconds of TAI past J2000 and the fraction apart; a leap second (second = 60) is
  // counted from its own day, where TAI - UTC still has the old value.
  const std::int64_t whole = days_from_civil(utc.year, utc.month, utc.day) * kDay_s - kHalfDay_s +
                             std::int64_t{utc.hour} * 3600 + std::int64_t{utc.minute} * 60 + dat;
  const double small = utc.second + kTtMinusTai_s;  // TT - (whole) in seconds, < 100
  // TDB - TT varies by 3e-10 s per second: evaluating it at a TT rounded to a double is exact.
  const double tt_s = static_cast<double>(whole) + small;
  return static_cast<double>(whole) + (small + tdb_minus_tt_s(tt_s));
}

UtcEpoch tdb_s_to_utc(double t_tdb_s) {
  // Beyond +-1e15 s (3e7 years) whole seconds no longer fit the integer arithmetic below.
  if (!std::isfinite(t_tdb_s) || std::abs(t_tdb_s) > 1e15) {
    throw std::invalid_argument("tdb_s_to_utc: epoch " + std::to_string(t_tdb_s) +
                                " is not finite or beyond 1e15 s");
  }
  // TT = TDB - (TDB - TT)(TT): a fixed point, contracting by 3e-10 per step.
  double tdb_tt = tdb_minus_tt_s(t_tdb_s);
  for (int i = 0; i < 3; ++i) tdb_tt = tdb_minus_tt_s(t_tdb_s - tdb_tt);
  // TAI from 2000-01-01T00:00 (naive), split into integer seconds and a fraction in [0, 1).
  const double int_part = std::floor(t_tdb_s);
  double frac = (t_tdb_s - int_part) - tdb_tt - kTtMinusTai_s;  // exact split, then small sums
  std::int64_t tai_int = static_cast<std::int64_t>(int_part) + kHalfDay_s;
  const double frac_floor = std::floor(frac);
  tai_int += static_cast<std::int64_t>(frac_floor);
  frac -= frac_floor;
  if (frac >= 1.0) {  // rounding of frac - floor(frac) may give exactly 1
    frac -= 1.0;
    ++tai_int;
  }
  // The entry in force: the last whose change instant (in TAI) is not after tai_int.
  int index = -1;
  for (int i = 0; i < static_cast<int>(kLeapTable.size()); ++i) {
    if (naive_s_of_entry(kLeapTable[i]) + kLeapTable[i].tai_minus_utc_s <= tai_int) index = i;
  }
  if (index < 0) {
    throw std::out_of_range("ET " + std::to_string(t_tdb_s) +
                            " is before 1972-01-01 UTC, where the leap-second table starts");
  }
  UtcEpoch out;
  const int dat = kLeapTable[index].tai_minus_utc_s;
  if (index + 1 < static_cast<int>(kLeapTable.size())) {
    const LeapEntry& next = kLeapTable[index + 1];
    const std::int64_t next_naive = naive_s_of_entry(next);
    if (tai_int >= next_naive + dat) {
      // Inside the inserted second before `next` takes effect: 23:59:60 of the day before.
      civil_from_days(next_naive / kDay_s - 1, &out.year, &out.month, &out.day);
      out.hour = 23;
      out.minute = 59;
      out.second = 60.0 + static_cast<double>(tai_int - next_naive - dat) + frac;
      return out;
    }
  }
  const std::int64_t naive = tai_int - dat;
  const std::int64_t days = floor_div(naive, kDay_s);
  const std::int64_t sod = naive - days * kDay_s;
  civil_from_days(days, &out.year, &out.month, &out.day);
  out.hour = static_cast<int>(sod / 3600);
  out.minute = static_cast<int>((sod % 3600) / 60);
  out.second = static_cast<double>(sod % 60) + frac;
  return out;
}

UtcEpoch parse_utc(const std::string& text) {
  std::size_t pos = 0;
  UtcEpoch out;
  if (!read_digits(text, &pos, 4, &out.year)) bad_utc(text, "the year is not 4 digits");
  if (!expect_char(text, &pos, '-')) bad_utc(text, "no '-' after the year");
  // Day of year (3 digits then 'T') or month-day.
  const bool day_of_year = pos + 3 < text.size() && text[pos + 3] == 'T';
  if (day_of_year) {
    int doy = 0;
    if (!read_digits(text, &pos, 3, &doy)) bad_utc(text, "the day of year is not 3 digits");
    const int days_in_year = is_leap_year(out.year) ? 366 : 365;
    if (doy < 1 || doy > days_in_year) {
      bad_utc(text, "day of year " + std::to_string(doy) + " is outside 1.." +
                        std::to_string(days_in_year));
    }
    out.month = 1;
    while (doy > days_in_month(out.year, out.month)) doy -= days_in_month(out.year, out.month++);
    out.day = doy;
  } else {
    if (!read_digits(text, &pos, 2, &out.month)) bad_utc(text, "the month is not 2 digits");
    if (out.month < 1 || out.month > 12) {
      bad_utc(text, "month " + std::to_string(out.month) + " is outside 1..12");
    }
    if (!expect_char(text, &pos, '-')) bad_utc(text, "no '-' after the month");
    if (!read_digits(text, &pos, 2, &out.day)) bad_utc(text, "the day is not 2 digits");
    if (out.day < 1 || out.day > days_in_month(out.year, out.month)) {
      bad_utc(text, "day " + std::to_string(out.day) + " does not exist in that month");
    }
  }
  if (!expect_char(text, &pos, 'T')) bad_utc(text, "no 'T' between date and time");
  if (!read_digits(text, &pos, 2, &out.hour)) bad_utc(text, "the hour is not 2 digits");
  if (!expect_char(text, &pos, ':')) bad_utc(text, "no ':' after the hour");
  if (!read_digits(text, &pos, 2, &out.minute)) bad_utc(text, "the minute is not 2 digits");
  if (!expect_char(text, &pos, ':')) bad_utc(text, "no ':' after the minute");
  const std::size_t second_begin = pos;
  int whole_second = 0;
  if (!read_digits(text, &pos, 2, &whole_second)) bad_utc(text, "the second is not 2 digits");
  if (pos < text.size() && text[pos] == '.') {
    ++pos;
    const std::size_t frac_begin = pos;
    while (pos < text.size() && std::isdigit(static_cast<unsigned char>(text[pos]))) ++pos;
    if (pos == frac_begin) bad_utc(text, "no digits after the decimal point");
  }
  out.second = std::strtod(text.substr(second_begin, pos - second_begin).c_str(), nullptr);
  if (pos < text.size() && text[pos] == 'Z') ++pos;
  if (pos != text.size()) bad_utc(text, "unexpected \"" + text.substr(pos) + "\" at the end");
  if (out.hour > 23) bad_utc(text, "hour " + std::to_string(out.hour) + " is outside 0..23");
  if (out.minute > 59) {
    bad_utc(text, "minute " + std::to_string(out.minute) + " is outside 0..59");
  }
  if (whole_second == 60) {
    if (out.hour != 23 || out.minute != 59 ||
        !has_leap_second_at_end(out.year, out.month, out.day)) {
      bad_utc(text, "second 60 is not a leap second of the table");
    }
  } else if (whole_second > 60) {
    bad_utc(text, "second " + std::to_string(whole_second) + " is outside 0..60");
  }
  return out;
}

std::string format_utc(const UtcEpoch& utc, int decimals) {
  if (decimals < 0) decimals = 0;
  if (decimals > 12) decimals = 12;
  std::int64_t scale = 1;
  for (int i = 0; i < decimals; ++i) scale *= 10;
  // Round in integer units of 10^-decimals s and carry into the minute, hour and day, so that
  // 59.9999999 never prints as "60.000000" (except inside a real leap second).
  std::int64_t units = std::llround(utc.second * static_cast<double>(scale));
  const std::int64_t minute_units = (utc.second >= 60.0 ? 61 : 60) * scale;
  int year = utc.year, month = utc.month, day = utc.day, hour = utc.hour, minute = utc.minute;
  if (units >= minute_units) {
    units -= minute_units;
    if (++minute == 60) {
      minute = 0;
      if (++hour == 24) {
        hour = 0;
        civil_from_days(days_from_civil(year, month, day) + 1, &year, &month, &day);
      }
    }
  }
  const std::int64_t whole = units / scale;
  const std::int64_t frac = units % scale;
  char buffer[64];
  if (decimals == 0) {
    std::snprintf(buffer, sizeof buffer, "%04d-%02d-%02dT%02d:%02d:%02lld", year, month, day, hour,
                  minute, static_cast<long long>(whole));
  } else {
    std::snprintf(buffer, sizeof buffer, "%04d-%02d-%02dT%02d:%02d:%02lld.%0*lld", year, month, day,
                  hour, minute, static_cast<long long>(whole), decimals,
                  static_cast<long long>(frac));
  }
  return buffer;
}

}  // namespace xcal::lidar
