// Errors of the project: bad input names the file and the line, record, byte or dataset.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

namespace xcal::lidar {

/// Bad input (a file, a key, a record). what() reads "PATH:WHERE: MESSAGE" (WHERE is e.g.
/// "line 12", "record 7", "byte 1302", "dataset /range_m", "key body.pole_ra_deg (line 9)").
/// The CLI prints what() on one line and exits with status 2.
class InputError : public std::runtime_error {
 public:
  InputError(std::string path, std::string where, const std::string& message)
      : std::runtime_error(path + (where.empty() ? "" : ":" + where) + ": " + message),
        path_(std::move(path)),
        where_(std::move(where)) {}
  const std::string& path() const { return path_; }
  const std::string& where() const { return where_; }

 private:
  std::string path_;
  std::string where_;
};

/// Input the format allows but this version of xcal cannot process (a limb-crossing scan, flash
/// frames files of different window sizes in one scan): the scan it belongs to is reported as
/// not analysed, with this reason, and the run goes on; unlike InputError it does not make the
/// run's exit status 2.
class UnsupportedInput : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Throws std::invalid_argument("WHAT: rule 1; rule 2") when `errors` (one message per broken
/// rule, as Options::validate() returns them) is not empty: invalid options are a programming
/// error of the caller, not bad input.
inline void throw_if_invalid(const std::string& what, const std::vector<std::string>& errors) {
  if (errors.empty()) return;
  std::string all;
  for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
  throw std::invalid_argument(what + ": " + all);
}

}  // namespace xcal::lidar
