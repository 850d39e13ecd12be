// Flash range telemetry CSV: reading and writing (apart from telemetry.cpp, which needs the
// frames' code, so that the isolated decoder links neither TBB nor OpenCV: flash_frames_io.cpp).
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"
#include "lidar/telemetry.hpp"

namespace xcal::lidar {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string trim(const std::string& s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return "";
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

std::vector<std::string> split_commas(const std::string& line) {
  std::vector<std::string> fields;
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = line.find(',', start);
    fields.push_back(trim(line.substr(start, comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return fields;
}

bool is_nan_word(const std::string& s) {
  if (s.size() != 3) return false;
  return (s[0] == 'n' || s[0] == 'N') && (s[1] == 'a' || s[1] == 'A') &&
         (s[2] == 'n' || s[2] == 'N');
}

/// A whole field as a finite double; false when it is not one (strtod alone would accept
/// "1.5abc", "inf" or hexadecimal).
bool parse_finite(const std::string& s, double& value) {
  if (s.empty()) return false;
  for (char ch : s) {
    const bool ok =
        (ch >= '0' && ch <= '9') || ch == '+' || ch == '-' || ch == '.' || ch == 'e' || ch == 'E';
    if (!ok) return false;
  }
  errno = 0;
  char* end = nullptr;
  value = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size() && errno != ERANGE && std::isfinite(value);
}

}  // namespace

std::vector<TelemetryRow> read_telemetry_csv(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError(path, "", "cannot open for reading");
  std::vector<TelemetryRow> rows;
  std::string line;
  std::size_t line_no = 0;
  bool have_header = false;
  static const char* kColumns[3] = {"t_emit_tdb_s", "range_unfiltered_m", "range_filtered_m"};
  while (std::getline(in, line)) {
    ++line_no;
    // A UTF-8 byte-order mark (spreadsheet exports) is not part of the header.
    if (line_no == 1 && line.rfind("\xEF\xBB\xBF", 0) == 0) line.erase(0, 3);
    const std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    const std::string where = "line " + std::to_string(line_no);
    const std::vector<std::string> fields = split_commas(t);
    if (!have_header) {
      if (fields.size() != 3 || fields[0] != kColumns[0] || fields[1] != kColumns[1] ||
          fields[2] != kColumns[2]) {
        throw InputError(path, where,
                         "header is \"" + t + "\", expected \"" + kTelemetryHeader + "\"");
      }
      have_header = true;
      continue;
    }
    if (fields.size() != 3) {
      throw InputError(
          path, where,
          std::to_string(fields.size()) + " columns, expected 3 (" + kTelemetryHeader + ")");
    }
    TelemetryRow row;
    if (!parse_finite(fields[0], row.t_emit_tdb_s)) {
      throw InputError(path, where,
                       "column t_emit_tdb_s: \"" + fields[0] + "\" is not a finite number");
    }
    double* targets[2] = {&row.range_unfiltered_m, &row.range_filtered_m};
    for (int c = 0; c < 2; ++c) {
      const std::string& f = fields[c + 1];
      if (f.empty() || is_nan_word(f)) {
        *targets[c] = kNaN;  // a frame without a valid return
      } else if (!parse_finite(f, *targets[c])) {
        throw InputError(path, where,
                         std::string("column ") + kColumns[c + 1] + ": \"" + f +
                             "\" is not a number (empty or nan mean no return)");
      }
    }
    if (!rows.empty() && !(row.t_emit_tdb_s > rows.back().t_emit_tdb_s)) {
      char buf[128];
      std::snprintf(buf, sizeof buf, "t_emit_tdb_s %.17g does not increase (previous %.17g)",
                    row.t_emit_tdb_s, rows.back().t_emit_tdb_s);
      throw InputError(path, where, buf);
    }
    rows.push_back(row);
  }
  if (in.bad()) throw InputError(path, "line " + std::to_string(line_no + 1), "read error");
  if (!have_header) throw InputError(path, "line " + std::to_string(line_no), "no header line");
  return rows;
}

void write_telemetry_csv(const std::string& path, const std::vector<TelemetryRow>& rows) {
  write_file_atomically(path, [&](std::ostream& out) {
    out << "# xcal flash telemetry: epoch (TDB s past J2000), un-filtered and filtered range "
           "channels (m); nan = no valid return\n"
        << kTelemetryHeader << '\n';
    char buf[128];
    const auto field = [&](double v, char* dst, std::size_t size) {
      if (std::isnan(v)) {
        std::snprintf(dst, size, "nan");
      } else {
        std::snprintf(dst, size, "%.17g", v);
      }
    };
    for (const TelemetryRow& r : rows) {
      char a[40], b[40], c[40];
      field(r.t_emit_tdb_s, a, sizeof a);
      field(r.range_unfiltered_m, b, sizeof b);
      field(r.range_filtered_m, c, sizeof c);
      std::snprintf(buf, sizeof buf, "%s,%s,%s\n", a, b, c);
      out << buf;
    }
  });
}

}  // namespace xcal::lidar
