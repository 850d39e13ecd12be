// Time scales (docs/conventions.md): UTC <-> TAI <-> TT <-> TDB, epochs as TDB seconds past J2000
// TDB (SPICE "ET"), with the built-in leap-second table and SPICE's TDB-TT formula.
#pragma once

#include <string>

namespace xcal::lidar {

constexpr double kSpeedOfLight_m_s = 299792458.0;
constexpr double kSecondsPerDay = 86400.0;
constexpr double kDaysPerJulianCentury = 36525.0;
constexpr double kTtMinusTai_s = 32.184;

/// A UTC calendar epoch. second may carry a fraction and may be 60 during a leap second.
struct UtcEpoch {
  int year = 2000;
  int month = 1;
  int day = 1;
  int hour = 0;
  int minute = 0;
  double second = 0.0;
};

/// TAI - UTC in seconds at a UTC epoch (leap-second table, 1972 onward; error before 1972).
double tai_minus_utc_s(const UtcEpoch& utc);

/// TDB - TT in seconds at TT seconds past J2000 (SPICE's formula: K sin(E), E = M + EB sin M).
double tdb_minus_tt_s(double tt_s);

/// UTC -> TDB seconds past J2000 (ET). 2000-01-01T12:00:00 UTC -> 64.183927... s.
double utc_to_tdb_s(const UtcEpoch& utc);

/// TDB seconds past J2000 -> UTC (inverse of utc_to_tdb_s to below 1e-9 s).
UtcEpoch tdb_s_to_utc(double t_tdb_s);

/// Parses ISO 8601 UTC "YYYY-MM-DDThh:mm:ss[.fff]" (also "YYYY-DDDThh:mm:ss[.fff]", day of
/// year, as in OLA Level 2; an optional trailing "Z"). Throws std::invalid_argument naming the
/// string and what is wrong.
UtcEpoch parse_utc(const std::string& text);

/// Formats as "YYYY-MM-DDThh:mm:ss.ffffff" (6 decimals unless told otherwise).
std::string format_utc(const UtcEpoch& utc, int decimals = 6);

}  // namespace xcal::lidar
