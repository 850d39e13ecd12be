// Time from kernels: the LSK's leap seconds and TDB - TT constants (str2et / et2utc) and SCLK
// type 1 clocks (clock strings <-> encoded ticks <-> ET).
#pragma once

#include <string>
#include <vector>

#include "lidar/spice/pool.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar::spice {

/// Leap seconds and the TDB - TT model of an LSK (DELTET/...). Default-constructed: the values of
/// xcal's built-in table (lidar/time.hpp) and the standard DELTET constants.
class LeapSeconds {
 public:
  LeapSeconds();
  /// From DELTET/DELTA_T_A, K, EB, M and DELTA_AT of the pool. Throws InputError naming the
  /// variable when one is missing or malformed.
  static LeapSeconds from_pool(const KernelPool& pool);

  /// TDB - TT at TT seconds past J2000: K sin(E), E = M + EB sin(M), M = M0 + M1 TT.
  double tdb_minus_tt_s(double tt_s) const;
  double tt_to_tdb_s(double tt_s) const { return tt_s + tdb_minus_tt_s(tt_s); }
  double tdb_to_tt_s(double tdb_s) const;
  /// TAI - UTC in force on the UTC date (the whole day, its leap second included).
  int tai_minus_utc_s(int year, int month, int day) const;
  double utc_to_et(const UtcEpoch& utc) const;
  UtcEpoch et_to_utc(double et) const;
  /// ISO UTC string (lidar::parse_utc's forms) -> ET.
  double str2et(const std::string& utc) const;
  /// ET -> "YYYY-MM-DDThh:mm:ss.ffffff" (SPICE's ISOC with `digits` decimals, rounded).
  std::string et2utc(double et, int digits = 6) const;
  bool from_kernel() const { return !source_.empty(); }
  /// These leap seconds and constants as the text of an LSK (DELTET/...), which from_pool reads
  /// back to the same values.
  std::string lsk_text() const;
  const std::string& source() const { return source_; }

 private:
  struct Entry {
    long long formal_s;  ///< formal UTC seconds past J2000 of the change (a midnight)
    int tai_minus_utc_s;
  };
  double delta_t_a_s_ = 32.184;
  double k_s_ = 1.657e-3;
  double eb_ = 1.671e-2;
  double m0_ = 6.239996;
  double m1_ = 1.99096871e-7;
  std::vector<Entry> table_;
  std::string source_;
};

/// A type 1 spacecraft clock (SCLK01_*_nn, SCLK_PARTITION_*_nn). Ticks are SPICE's "encoded
/// SCLK": continuous ticks since the start of the first partition.
class Sclk {
 public:
  /// Reads clock `sclk_id` (negative, e.g. -64 reads the *_64 variables). Throws InputError
  /// naming the missing or malformed variable; a data type other than 1 is refused by name.
  static Sclk from_pool(const KernelPool& pool, int sclk_id);

  int id() const { return id_; }
  double ticks_to_et(double ticks, const LeapSeconds& lsk) const;
  double et_to_ticks(double et, const LeapSeconds& lsk) const;
  /// "p/ffff:ffff" -> ticks (a missing partition means partition 1). Throws
  /// std::invalid_argument naming the string.
  double string_to_ticks(const std::string& text) const;
  /// Ticks (rounded to a whole tick) -> "p/ffff:ffff" with the kernel's delimiter.
  std::string ticks_to_string(double ticks) const;

 private:
  int id_ = 0;
  int time_system_ = 1;  // 1 TDB, 2 TDT
  std::vector<double> moduli_;
  std::vector<double> offsets_;
  char delimiter_ = ':';
  std::vector<double> partition_start_;
  std::vector<double> partition_end_;
  std::vector<double> coef_ticks_;
  std::vector<double> coef_parallel_s_;
  std::vector<double> coef_rate_;  // parallel seconds per count of the most significant field
  double ticks_per_count_ = 1.0;
  std::string source_;
};

}  // namespace xcal::lidar::spice
