// LSK and SCLK type 1 (NAIF "Time" and "SCLK Required Reading"): UTC -> TAI by the table,
// TT = TAI + DELTA_T_A, TDB - TT = K sin(E); SCLK ticks map piecewise linearly to the parallel
// time (TDB or TDT) through the coefficient records.
#include "lidar/spice/time_kernels.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

#include "lidar/errors.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr long long kDay_s = 86400;
constexpr long long kHalfDay_s = 43200;

// The built-in table of lidar/time.cpp, as (year, month, TAI - UTC) from the first of the month.
constexpr int kBuiltin[28][3] = {
    {1972, 1, 10}, {1972, 7, 11}, {1973, 1, 12}, {1974, 1, 13}, {1975, 1, 14}, {1976, 1, 15},
    {1977, 1, 16}, {1978, 1, 17}, {1979, 1, 18}, {1980, 1, 19}, {1981, 7, 20}, {1982, 7, 21},
    {1983, 7, 22}, {1985, 7, 23}, {1988, 1, 24}, {1990, 1, 25}, {1991, 1, 26}, {1992, 7, 27},
    {1993, 7, 28}, {1994, 7, 29}, {1996, 1, 30}, {1997, 7, 31}, {1999, 1, 32}, {2006, 1, 33},
    {2009, 1, 34}, {2012, 7, 35}, {2015, 7, 36}, {2017, 1, 37}};

long long floor_div(long long a, long long b) {
  long long q = a / b;
  if ((a % b != 0) && ((a < 0) != (b < 0))) --q;
  return q;
}

}  // namespace

LeapSeconds::LeapSeconds() {
  for (const auto& e : kBuiltin)
    table_.push_back({days_from_2000(e[0], e[1], 1) * kDay_s - kHalfDay_s, e[2]});
}

LeapSeconds LeapSeconds::from_pool(const KernelPool& pool) {
  LeapSeconds out;
  out.delta_t_a_s_ = pool.numbers("DELTET/DELTA_T_A").front();
  out.k_s_ = pool.numbers("DELTET/K").front();
  out.eb_ = pool.numbers("DELTET/EB").front();
  const std::vector<double>& m = pool.numbers("DELTET/M", 2);
  out.m0_ = m[0];
  out.m1_ = m[1];
  const std::vector<double>& dat = pool.numbers("DELTET/DELTA_AT", 2);
  const PoolVariable* var = pool.find("DELTET/DELTA_AT");
  if (dat.size() % 2 != 0) {
    throw InputError(
        var->file, "line " + std::to_string(var->line) + ", variable DELTET/DELTA_AT",
        "needs (TAI - UTC, @date) pairs, has " + std::to_string(dat.size()) + " values");
  }
  out.table_.clear();
  for (std::size_t i = 0; i < dat.size(); i += 2) {
    const double formal = dat[i + 1];
    if (formal != std::floor(formal) || std::fmod(formal + kHalfDay_s, kDay_s) != 0.0 ||
        (i > 0 && formal <= static_cast<double>(out.table_.back().formal_s))) {
      throw InputError(var->file,
                       "line " + std::to_string(var->line) + ", variable DELTET/DELTA_AT",
                       "entry " + std::to_string(i / 2 + 1) +
                           ": the dates must be increasing midnights (@YYYY-MON-D)");
    }
    out.table_.push_back({static_cast<long long>(formal), static_cast<int>(dat[i])});
  }
  out.source_ = var->file;
  return out;
}

std::string LeapSeconds::lsk_text() const {
  static const char* kMonths[] = {"JAN", "FEB", "MAR", "APR", "MAY", "JUN",
                                  "JUL", "AUG", "SEP", "OCT", "NOV", "DEC"};
  auto num = [](double v) {
    char b[40];
    std::snprintf(b, sizeof b, "%.17g", v);
    return std::string(b);
  };
  std::string t = "KPL/LSK\n\nLeap seconds and the TDB - TT constants (written by xcal).\n\n"
                  "\\begindata\n";
  t += "DELTET/DELTA_T_A = " + num(delta_t_a_s_) + "\nDELTET/K = " + num(k_s_) +
       "\nDELTET/EB = " + num(eb_) + "\nDELTET/M = ( " + num(m0_) + " " + num(m1_) + " )\n";
  t += "DELTET/DELTA_AT = (";
  for (const Entry& e : table_) {
    int y = 0, m = 0, d = 0;
    date_from_days_2000(floor_div(e.formal_s + static_cast<long long>(kHalfDay_s),
                                  static_cast<long long>(kDay_s)),
                        &y, &m, &d);
    t += "\n  " + std::to_string(e.tai_minus_utc_s) + ", @" + std::to_string(y) + "-" +
         kMonths[m - 1] + "-" + std::to_string(d);
  }
  t += " )\n\\begintext\n";
  return t;
}

double LeapSeconds::tdb_minus_tt_s(double tt_s) const {
  const double m = m0_ + m1_ * tt_s;
  return k_s_ * std::sin(m + eb_ * std::sin(m));
}

double LeapSeconds::tdb_to_tt_s(double tdb_s) const {
  // A fixed point contracting by ~3e-10 per step.
  double d = tdb_minus_tt_s(tdb_s);
  for (int i = 0; i < 3; ++i) d = tdb_minus_tt_s(tdb_s - d);
  return tdb_s - d;
}

int LeapSeconds::tai_minus_utc_s(int year, int month, int day) const {
  const long long formal = days_from_2000(year, month, day) * kDay_s - kHalfDay_s;
  int value = -1;
  for (const Entry& e : table_)
    if (e.formal_s <= formal) value = e.tai_minus_utc_s;
  if (value < 0) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%04d-%02d-%02d", year, month, day);
    throw std::out_of_range(std::string("UTC ") + buf + " is before the first leap-second entry" +
                            (source_.empty() ? "" : " of " + source_));
  }
  return value;
}

double LeapSeconds::utc_to_et(const UtcEpoch& utc) const {
  const int dat = tai_minus_utc_s(utc.year, utc.month, utc.day);
  // Whole seconds apart from the small rest, so that the only rounding is the final one.
  const long long whole = days_from_2000(utc.year, utc.month, utc.day) * kDay_s - kHalfDay_s +
                          utc.hour * 3600LL + utc.minute * 60LL + dat;
  const double small = utc.second + delta_t_a_s_;
  const double tt = static_cast<double>(whole) + small;
  return static_cast<double>(whole) + (small + tdb_minus_tt_s(tt));
}

UtcEpoch LeapSeconds::et_to_utc(double et) const {
  if (!std::isfinite(et) || std::abs(et) > 1e15) {
    throw std::invalid_argument("et2utc: ET " + std::to_string(et) + " is not finite or too far");
  }
  const double tdb_tt = et - tdb_to_tt_s(et);
  const double int_part = std::floor(et);
  double frac = (et - int_part) - tdb_tt - delta_t_a_s_;
  long long tai = static_cast<long long>(int_part);
  const double ff = std::floor(frac);
  tai += static_cast<long long>(ff);
  frac -= ff;
  if (frac >= 1.0) {
    frac -= 1.0;
    ++tai;
  }
  int index = -1;
  for (int i = 0; i < static_cast<int>(table_.size()); ++i)
    if (table_[i].formal_s + table_[i].tai_minus_utc_s <= tai) index = i;
  if (index < 0) throw std::out_of_range("et2utc: ET before the first leap-second entry");
  UtcEpoch out;
  const int dat = table_[index].tai_minus_utc_s;
  if (index + 1 < static_cast<int>(table_.size())) {
    const long long next = table_[index + 1].formal_s;
    if (tai >= next + dat) {  // inside an inserted second: 23:59:60 of the day before
      date_from_days_2000(floor_div(next + kHalfDay_s, kDay_s) - 1, &out.year, &out.month,
                          &out.day);
      out.hour = 23;
      out.minute = 59;
      out.second = 60.0 + static_cast<double>(tai - next - dat) + frac;
      return out;
    }
  }
  const long long formal = tai - dat + kHalfDay_s;  // seconds from 2000-01-01T00:00
  const long long days = floor_div(formal, kDay_s);
  const long long sod = formal - days * kDay_s;
  date_from_days_2000(days, &out.year, &out.month, &out.day);
  out.hour = static_cast<int>(sod / 3600);
  out.minute = static_cast<int>((sod % 3600) / 60);
  out.second = static_cast<double>(sod % 60) + frac;
  return out;
}

double LeapSeconds::str2et(const std::string& utc) const { return utc_to_et(parse_utc(utc)); }

std::string LeapSeconds::et2utc(double et, int digits) const {
  return format_utc(et_to_utc(et), digits);
}

Sclk Sclk::from_pool(const KernelPool& pool, int sclk_id) {
  Sclk out;
  out.id_ = sclk_id;
  const std::string n = std::to_string(sclk_id < 0 ? -sclk_id : sclk_id);
  const std::string type_name = "SCLK_DATA_TYPE_" + n;
  const double type = pool.numbers(type_name).front();
  const PoolVariable* tv = pool.find(type_name);
  out.source_ = tv->file;
  if (type != 1.0) {
    throw InputError(tv->file, "line " + std::to_string(tv->line) + ", variable " + type_name,
                     "SCLK data type " + std::to_string(static_cast<int>(type)) +
                         " is not supported (only type 1)");
  }
  const std::string ts = "SCLK01_TIME_SYSTEM_" + n;
  out.time_system_ = pool.has(ts) ? static_cast<int>(pool.numbers(ts).front()) : 1;
  if (out.time_system_ != 1 && out.time_system_ != 2) {
    throw InputError(out.source_, "variable " + ts,
                     "parallel time system " + std::to_string(out.time_system_) +
                         " is not supported (1 TDB, 2 TDT)");
  }
  const int n_fields = static_cast<int>(pool.numbers("SCLK01_N_FIELDS_" + n).front());
  out.moduli_ = pool.numbers("SCLK01_MODULI_" + n, n_fields);
  out.offsets_ = pool.numbers("SCLK01_OFFSETS_" + n, n_fields);
  if (n_fields < 1 || out.moduli_.size() != static_cast<std::size_t>(n_fields) ||
      out.offsets_.size() != static_cast<std::size_t>(n_fields)) {
    throw InputError(out.source_, "variable SCLK01_MODULI_" + n,
                     "needs SCLK01_N_FIELDS_" + n + " moduli and offsets");
  }
  for (double m : out.moduli_)
    if (!(m >= 1.0)) throw InputError(out.source_, "variable SCLK01_MODULI_" + n, "modulus < 1");
  out.ticks_per_count_ = 1.0;
  for (int i = 1; i < n_fields; ++i) out.ticks_per_count_ *= out.moduli_[i];
  const std::string dl = "SCLK01_OUTPUT_DELIM_" + n;
  const int delim = pool.has(dl) ? static_cast<int>(pool.numbers(dl).front()) : 2;
  static const char kDelims[6] = {':', '.', ':', '-', ',', ' '};
  out.delimiter_ = delim >= 1 && delim <= 5 ? kDelims[delim] : ':';
  out.partition_start_ = pool.numbers("SCLK_PARTITION_START_" + n);
  out.partition_end_ = pool.numbers("SCLK_PARTITION_END_" + n);
  if (out.partition_start_.size() != out.partition_end_.size()) {
    throw InputError(out.source_, "variable SCLK_PARTITION_END_" + n,
                     "partition start and end counts differ");
  }
  const std::vector<double>& c = pool.numbers("SCLK01_COEFFICIENTS_" + n, 3);
  if (c.size() % 3 != 0) {
    throw InputError(out.source_, "variable SCLK01_COEFFICIENTS_" + n,
                     "needs (ticks, parallel time, rate) triplets");
  }
  for (std::size_t i = 0; i < c.size(); i += 3) {
    if (i > 0 && !(c[i] > out.coef_ticks_.back())) {
      throw InputError(out.source_, "variable SCLK01_COEFFICIENTS_" + n,
                       "record " + std::to_string(i / 3 + 1) + ": ticks not increasing");
    }
    out.coef_ticks_.push_back(c[i]);
    out.coef_parallel_s_.push_back(c[i + 1]);
    out.coef_rate_.push_back(c[i + 2]);
  }
  return out;
}

double Sclk::ticks_to_et(double ticks, const LeapSeconds& lsk) const {
  // The last record starting at or before the ticks (the first one before it all).
  std::size_t i =
      std::upper_bound(coef_ticks_.begin(), coef_ticks_.end(), ticks) - coef_ticks_.begin();
  i = i == 0 ? 0 : i - 1;
  const double parallel =
      coef_parallel_s_[i] + (ticks - coef_ticks_[i]) / ticks_per_count_ * coef_rate_[i];
  return time_system_ == 2 ? lsk.tt_to_tdb_s(parallel) : parallel;
}

double Sclk::et_to_ticks(double et, const LeapSeconds& lsk) const {
  const double parallel = time_system_ == 2 ? lsk.tdb_to_tt_s(et) : et;
  std::size_t i = std::upper_bound(coef_parallel_s_.begin(), coef_parallel_s_.end(), parallel) -
                  coef_parallel_s_.begin();
  i = i == 0 ? 0 : i - 1;
  return coef_ticks_[i] + (parallel - coef_parallel_s_[i]) / coef_rate_[i] * ticks_per_count_;
}

double Sclk::string_to_ticks(const std::string& text) const {
  std::string s = text;
  std::size_t partition = 1;
  const std::size_t slash = s.find('/');
  if (slash != std::string::npos) {
    partition = static_cast<std::size_t>(std::atol(s.substr(0, slash).c_str()));
    s = s.substr(slash + 1);
  }
  if (partition < 1 || partition > partition_start_.size()) {
    throw std::invalid_argument("SCLK string \"" + text + "\": partition " +
                                std::to_string(partition) + " does not exist (clock " +
                                std::to_string(id_) + " has " +
                                std::to_string(partition_start_.size()) + ")");
  }
  std::vector<double> fields;
  std::size_t pos = 0;
  while (pos <= s.size()) {
    std::size_t e = pos;
    while (e < s.size() && std::isdigit(static_cast<unsigned char>(s[e]))) ++e;
    if (e == pos) {
      throw std::invalid_argument("SCLK string \"" + text + "\": a field is not a number");
    }
    fields.push_back(std::atof(s.substr(pos, e - pos).c_str()));
    if (e >= s.size()) break;
    pos = e + 1;  // any one delimiter (. : - , or blank)
  }
  if (fields.size() > moduli_.size()) {
    throw std::invalid_argument("SCLK string \"" + text + "\" has more fields than the clock's " +
                                std::to_string(moduli_.size()));
  }
  double in_partition = 0.0;
  double weight = ticks_per_count_;
  for (std::size_t i = 0; i < moduli_.size(); ++i) {
    if (i > 0) weight /= moduli_[i];
    if (i < fields.size()) in_partition += (fields[i] - offsets_[i]) * weight;
  }
  double before = 0.0;
  for (std::size_t p = 0; p + 1 < partition; ++p) before += partition_end_[p] - partition_start_[p];
  return before + in_partition - partition_start_[partition - 1];
}

std::string Sclk::ticks_to_string(double ticks) const {
  const double t = std::round(ticks);
  std::size_t p = 0;
  double before = 0.0;
  while (p + 1 < partition_start_.size() && t >= before + partition_end_[p] - partition_start_[p]) {
    before += partition_end_[p] - partition_start_[p];
    ++p;
  }
  double rest = t - before + partition_start_[p];
  std::string out = std::to_string(p + 1) + "/";
  double weight = ticks_per_count_;
  for (std::size_t i = 0; i < moduli_.size(); ++i) {
    if (i > 0) weight /= moduli_[i];
    const double count = std::floor(rest / weight);
    rest -= count * weight;
    const double field = count + offsets_[i];
    // Width of the largest value of the field (modulus - 1 + offset), zero padded.
    char buf[48];
    std::snprintf(buf, sizeof buf, "%.0f", moduli_[i] - 1.0 + offsets_[i]);
    const int width = static_cast<int>(std::string(buf).size());
    std::snprintf(buf, sizeof buf, "%0*.0f", width, field);
    if (i > 0) out += delimiter_;
    out += buf;
  }
  return out;
}

}  // namespace xcal::lidar::spice
