// The per-shot tables' numbers at integer speed: a double written with a fixed number of
// decimals (rounded to nearest, trailing zeros dropped) through integer arithmetic. fmt's
// "{:.10g}" costs about 0.3 us a value on the project's machine, which capped the CSVs at
// 25-65 MB/s; the integer path writes them at disk speed (docs/performance.md, "xcal run").
#pragma once

#include <fmt/format.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>

namespace xcal::pipelines {

/// Decimals of the tables' columns by unit (docs/formats.md, "Per-scan tables").
constexpr int kEpochDecimals = 7;   ///< t_tdb_s: 0.1 us (16 significant digits at 6e8 s)
constexpr int kMetreDecimals = 9;   ///< ranges, residuals, coordinates: nanometres
constexpr int kDnDecimals = 6;      ///< intensities, DN
constexpr int kDegreeDecimals = 9;  ///< angles, degrees

/// Appends x with `decimals` decimals (0-18), trailing zeros and a bare '.' dropped: 650.25,
/// -0.000123, 12; zero (also a negative value that rounds to zero) is "0"; NaN "nan", infinities
/// "inf" and "-inf" (what fmt writes). A value too large for 64-bit integers at that scale
/// (|x| 10^decimals >= 9e18) is written by fmt with 17 significant digits.
inline void append_fixed(fmt::memory_buffer& b, double x, int decimals) {
  static constexpr std::array<std::uint64_t, 19> kPow10 = {1ull,
                                                           10ull,
                                                           100ull,
                                                           1000ull,
                                                           10000ull,
                                                           100000ull,
                                                           1000000ull,
                                                           10000000ull,
                                                           100000000ull,
                                                           1000000000ull,
                                                           10000000000ull,
                                                           100000000000ull,
                                                           1000000000000ull,
                                                           10000000000000ull,
                                                           100000000000000ull,
                                                           1000000000000000ull,
                                                           10000000000000000ull,
                                                           100000000000000000ull,
                                                           1000000000000000000ull};
  constexpr double kMaxScaled = 9e18;  // below 2^63
  if (std::isnan(x)) {
    b.append(std::string_view("nan"));
    return;
  }
  const std::uint64_t scale = kPow10[static_cast<std::size_t>(decimals)];
  const double scaled = std::abs(x) * static_cast<double>(scale);
  if (!(scaled < kMaxScaled)) {  // also the infinities
    fmt::format_to(std::back_inserter(b), "{:.17g}", x);
    return;
  }
  const auto v = static_cast<std::uint64_t>(std::llround(scaled));
  if (v == 0) {
    b.push_back('0');
    return;
  }
  if (x < 0) b.push_back('-');
  const fmt::format_int whole(v / scale);
  b.append(whole.data(), whole.data() + whole.size());
  std::uint64_t frac = v % scale;
  if (frac == 0) return;
  int digits = decimals;
  while (frac % 10 == 0) {
    frac /= 10;
    --digits;
  }
  char text[20];
  for (int k = digits - 1; k >= 0; --k) {
    text[k] = static_cast<char>('0' + frac % 10);
    frac /= 10;
  }
  b.push_back('.');
  b.append(text, text + digits);
}

/// One CSV row's fields, comma separated, appended to a buffer.
class CsvFields {
 public:
  explicit CsvFields(fmt::memory_buffer& b) : b_(b) {}
  CsvFields& fixed(double x, int decimals) {
    separate();
    append_fixed(b_, x, decimals);
    return *this;
  }
  /// An empty field for a value that does not exist (read as NaN).
  CsvFields& fixed_or_empty(double x, int decimals) {
    separate();
    if (std::isfinite(x)) append_fixed(b_, x, decimals);
    return *this;
  }
  CsvFields& integer(long long v) {
    separate();
    const fmt::format_int i(v);
    b_.append(i.data(), i.data() + i.size());
    return *this;
  }
  CsvFields& text(const char* s) {
    separate();
    b_.append(s, s + std::strlen(s));
    return *this;
  }

 private:
  void separate() {
    if (any_) b_.push_back(',');
    any_ = true;
  }
  fmt::memory_buffer& b_;
  bool any_ = false;
};

}  // namespace xcal::pipelines
