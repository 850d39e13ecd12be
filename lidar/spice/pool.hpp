// The SPICE text-kernel pool: variables read from `\begindata` blocks of text kernels (LSK, PCK,
// FK, IK, SCLK, meta-kernels), numbers or strings, with `=` and `+=`.
#pragma once

#include <map>
#include <string>
#include <vector>

namespace xcal::lidar::spice {

/// One pool variable: numbers or strings (never both), and where it was last assigned.
struct PoolVariable {
  bool is_string = false;
  std::vector<double> numbers;       ///< `@` dates as formal UTC seconds past J2000 (86400 s days)
  std::vector<std::string> strings;  ///< with '' already turned into '
  std::string file;
  int line = 0;
};

class KernelPool {
 public:
  /// Reads a text kernel. Throws lidar::InputError naming the file and line for bad syntax, a
  /// string/number mix in one variable, or an unreadable file.
  void load_file(const std::string& path);
  /// Parses kernel text as if it came from `source` (a file name used in messages).
  void load_text(const std::string& text, const std::string& source);

  const PoolVariable* find(const std::string& name) const;
  bool has(const std::string& name) const { return find(name) != nullptr; }
  /// Numbers of a numeric variable. Throws InputError naming the variable (and the file that set
  /// it) when it is absent, a string, or has fewer than `min_count` values.
  const std::vector<double>& numbers(const std::string& name, std::size_t min_count = 1) const;
  /// Strings of a string variable (same errors as numbers()).
  const std::vector<std::string>& strings(const std::string& name, std::size_t min_count = 1) const;
  /// The string values with continued elements joined: an element ending in `marker` (SPICE's
  /// `//` for long strings, `+` in meta-kernels) is continued by the next element.
  std::vector<std::string> joined_strings(const std::string& name,
                                          const std::string& marker = "//") const;
  /// Names of every variable beginning with `prefix`, sorted.
  std::vector<std::string> names_with_prefix(const std::string& prefix) const;
  std::size_t size() const { return variables_.size(); }

 private:
  std::map<std::string, PoolVariable> variables_;
};

/// Formal UTC seconds past J2000 (2000-01-01T12:00:00, every day 86400 s) of a pool `@` date
/// such as `1972-JAN-1`, `2019-07-01/00:00`, `2019-07-01T12:00:30.5`. Returns false when the
/// text is not such a date.
bool parse_pool_date(const std::string& text, double* formal_s);

/// Days from 2000-01-01 of a proleptic Gregorian date.
long long days_from_2000(long long year, int month, int day);
/// Inverse of days_from_2000.
void date_from_days_2000(long long days, int* year, int* month, int* day);

}  // namespace xcal::lidar::spice
