// Cubic Hermite ephemerides and slerp attitude tables evaluated at (t, dt) pairs, and their CSV
// readers and writers. Positions are p(s) = p_k + s (c1 + s (c2 + s c3)) in the local coordinate
// s = (t - t_k) + dt of interval k; displacements come from the polynomial increments, so they
// keep the relative precision of the displacement even when p_k is 1.5e11 m.
#include "lidar/ephemeris.hpp"

#include <algorithm>
#include <limits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"

namespace xcal::lidar {
namespace {

void check_times(const std::vector<double>& t, const char* what) {
  if (t.size() < 2) {
    throw std::invalid_argument(std::string(what) + ": needs at least 2 samples, got " +
                                std::to_string(t.size()));
  }
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i])) {
      throw std::invalid_argument(std::string(what) + ": sample " + std::to_string(i) +
                                  " has a non-finite time");
    }
    if (i > 0 && !(t[i] > t[i - 1])) {
      throw std::invalid_argument(std::string(what) + ": times not strictly increasing at sample " +
                                  std::to_string(i));
    }
  }
}

// The interval k (0 <= k <= n - 2) starting at the last sample at or before t (the one
// upper_bound finds; 0 before the first sample), searched from hint: a time-ordered sequence of
// calls given the previous answer steps at most a few samples. The answer does not depend on
// the hint.
template <typename Sample>
std::size_t interval_of(const std::vector<Sample>& samples, double t, std::size_t hint) {
  const std::size_t last = samples.size() - 2;
  std::size_t k = std::min(hint, last);
  if (samples[k].t_tdb_s <= t) {
    for (int step = 0; step < 4 && k < last && samples[k + 1].t_tdb_s <= t; ++step) ++k;
    if (k == last || t < samples[k + 1].t_tdb_s) return k;
  }
  const auto it = std::upper_bound(samples.begin(), samples.end(), t,
                                   [](double value, const Sample& x) { return value < x.t_tdb_s; });
  k = it == samples.begin() ? 0 : static_cast<std::size_t>(it - samples.begin()) - 1;
  return std::min(k, last);
}

// Interval k (0 <= k <= n - 2) holding t + dt and its local coordinate s = (t - t_k) + dt, found
// without forming t + dt: start from t's interval and step while s leaves [0, h_k].
template <typename Sample>
std::size_t locate(const std::vector<Sample>& samples, double t, double dt, double* s_out,
                   std::size_t hint = 0) {
  const std::size_t n = samples.size();
  std::size_t k = interval_of(samples, t, hint);
  double s = (t - samples[k].t_tdb_s) + dt;
  while (s < 0.0 && k > 0) {
    --k;
    s = (t - samples[k].t_tdb_s) + dt;
  }
  while (k < n - 2 && s > samples[k + 1].t_tdb_s - samples[k].t_tdb_s) {
    ++k;
    s = (t - samples[k].t_tdb_s) + dt;
  }
  *s_out = s;
  return k;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// EphemerisTable

namespace {
// Cubic coefficients of interval k: p(s) = p0 + c1 s + c2 s^2 + c3 s^3 (Hermite basis expanded).
struct Cubic {
  Eigen::Vector3d c1, c2, c3;
};

Cubic cubic_of(const StateSample& a, const StateSample& b) {
  const double h = b.t_tdb_s - a.t_tdb_s;
  const Eigen::Vector3d dp = b.position_m - a.position_m;  // Sterbenz: exact for close samples
  Cubic c;
  c.c1 = a.velocity_m_s;
  c.c2 = (3.0 * dp / h - 2.0 * a.velocity_m_s - b.velocity_m_s) / h;
  c.c3 = (-2.0 * dp / h + a.velocity_m_s + b.velocity_m_s) / (h * h);
  return c;
}

// p(s + d) - p(s) = d (c1 + c2 (2s + d) + c3 (3s^2 + 3sd + d^2)).
Eigen::Vector3d increment(const Cubic& c, double s, double d) {
  return d * (c.c1 + c.c2 * (2.0 * s + d) + c.c3 * (3.0 * s * s + 3.0 * s * d + d * d));
}
}  // namespace

void check_gaps(const std::vector<double>& t, const std::vector<CoverageGap>& gaps,
                const char* table) {
  double previous_end = -std::numeric_limits<double>::infinity();
  for (std::size_t g = 0; g < gaps.size(); ++g) {
    const CoverageGap& gap = gaps[g];
    const auto it = std::lower_bound(t.begin(), t.end(), gap.begin_tdb_s);
    const bool consecutive = it != t.end() && *it == gap.begin_tdb_s && it + 1 != t.end() &&
                             *(it + 1) == gap.end_tdb_s;
    if (!consecutive || gap.begin_tdb_s < previous_end) {
      throw std::invalid_argument(std::string(table) + ": gap " + std::to_string(g) +
                                  " is not between two consecutive samples (in order)");
    }
    previous_end = gap.end_tdb_s;
  }
}

namespace {
// True when t + dt lies strictly inside one of the sorted gaps.
bool in_gap(const std::vector<CoverageGap>& gaps, double t_tdb_s, double dt_s) {
  if (gaps.empty()) return false;
  const double t = t_tdb_s + dt_s;  // a gap is seconds long: the sum's rounding cannot matter
  const auto it = std::upper_bound(gaps.begin(), gaps.end(), t, [](double x, const CoverageGap& g) {
    return x < g.end_tdb_s;
  });
  return it != gaps.end() && t > it->begin_tdb_s && t < it->end_tdb_s;
}
}  // namespace

EphemerisTable::EphemerisTable(std::vector<StateSample> samples, std::vector<CoverageGap> gaps)
    : samples_(std::move(samples)), gaps_(std::move(gaps)) {
  std::vector<double> t;
  t.reserve(samples_.size());
  for (const StateSample& s : samples_) t.push_back(s.t_tdb_s);
  check_times(t, "EphemerisTable");
  check_gaps(t, gaps_, "EphemerisTable");
}

double EphemerisTable::t_begin_s() const {
  if (samples_.empty()) throw std::logic_error("EphemerisTable: empty table");
  return samples_.front().t_tdb_s;
}

double EphemerisTable::t_end_s() const {
  if (samples_.empty()) throw std::logic_error("EphemerisTable: empty table");
  return samples_.back().t_tdb_s;
}

bool EphemerisTable::covers(double t_tdb_s, double dt_s) const {
  if (samples_.size() < 2) return false;
  return (t_tdb_s - samples_.front().t_tdb_s) + dt_s >= 0.0 &&
         (t_tdb_s - samples_.back().t_tdb_s) + dt_s <= 0.0 && !in_gap(gaps_, t_tdb_s, dt_s);
}

std::size_t EphemerisTable::interval(double t_tdb_s, std::size_t hint) const {
  if (samples_.size() < 2) throw std::logic_error("EphemerisTable: empty table");
  return interval_of(samples_, t_tdb_s, hint);
}

State EphemerisTable::state(double t_tdb_s, double dt_s) const {
  if (!covers(t_tdb_s, dt_s)) {
    throw std::out_of_range("EphemerisTable::state: epoch outside the table's span");
  }
  double s = 0.0;
  const std::size_t k = locate(samples_, t_tdb_s, dt_s, &s);
  const Cubic c = cubic_of(samples_[k], samples_[k + 1]);
  State out;
  out.position_m = samples_[k].position_m + s * (c.c1 + s * (c.c2 + s * c.c3));
  out.velocity_m_s = c.c1 + s * (2.0 * c.c2 + s * 3.0 * c.c3);
  return out;
}

Eigen::Vector3d EphemerisTable::displacement(double t_tdb_s, double dt_a_s, double dt_b_s) const {
  if (!covers(t_tdb_s, dt_a_s) || !covers(t_tdb_s, dt_b_s)) {
    throw std::out_of_range("EphemerisTable::displacement: epoch outside the table's span");
  }
  if (dt_b_s < dt_a_s) return -displacement(t_tdb_s, dt_b_s, dt_a_s);
  double s_a = 0.0, s_b = 0.0;
  const std::size_t k_a = locate(samples_, t_tdb_s, dt_a_s, &s_a);
  std::size_t k_b = locate(samples_, t_tdb_s, dt_b_s, &s_b);
  if (k_b < k_a) k_b = k_a;  // both on a shared knot: stay in one interval
  if (k_a == k_b) {
    // Same polynomial: the step is dt_b - dt_a itself, not s_b - s_a.
    return increment(cubic_of(samples_[k_a], samples_[k_a + 1]), s_a, dt_b_s - dt_a_s);
  }
  // From s_a to the end of k_a, whole intervals between (exact sample differences), then from
  // the start of k_b to s_b.
  const double h_a = samples_[k_a + 1].t_tdb_s - samples_[k_a].t_tdb_s;
  Eigen::Vector3d sum = increment(cubic_of(samples_[k_a], samples_[k_a + 1]), s_a, h_a - s_a);
  for (std::size_t k = k_a + 1; k < k_b; ++k) {
    sum += samples_[k + 1].position_m - samples_[k].position_m;
  }
  sum += increment(cubic_of(samples_[k_b], samples_[k_b + 1]), 0.0, s_b);
  return sum;
}

// ---------------------------------------------------------------------------------------------
// AttitudeTable

namespace {
// Slerp from q0 to q1 (same hemisphere, q0 . q1 = cos theta) at fraction f; near-parallel
// quaternions fall back to the normalised linear blend, which is slerp to O(angle^3).
Eigen::Vector4d slerp(const Eigen::Vector4d& q0, const Eigen::Vector4d& q1, double theta,
                      double f) {
  if (theta < 1e-8) return ((1.0 - f) * q0 + f * q1).normalized();
  const double sin_theta = std::sin(theta);
  return ((std::sin((1.0 - f) * theta) / sin_theta) * q0 + (std::sin(f * theta) / sin_theta) * q1)
      .normalized();
}

// The constant S-frame rate of slerp from q0 to q1 over h seconds: q0^-1 q1 = (cos theta,
// sin theta a) turns by 2 theta about a. The half-angle is taken by atan2 of the sine and cosine
// parts, which is accurate at every angle (acos loses digits near 0, where the rate matters).
Eigen::Vector3d slerp_rate_S(const Eigen::Vector4d& q0, const Eigen::Vector4d& q1, double h) {
  const Eigen::Vector3d v0 = q0.tail<3>(), v1 = q1.tail<3>();
  const Eigen::Vector3d sin_axis = q0[0] * v1 - q1[0] * v0 - v0.cross(v1);
  const double sin_half = sin_axis.norm();
  if (!(sin_half > 0.0)) return Eigen::Vector3d::Zero();
  const double half = std::atan2(sin_half, q0.dot(q1));
  return (2.0 * half / (h * sin_half)) * sin_axis;
}
}  // namespace

AttitudeTable::AttitudeTable(std::vector<AttitudeSample> samples, std::vector<CoverageGap> gaps)
    : samples_(std::move(samples)), gaps_(std::move(gaps)) {
  std::vector<double> t;
  t.reserve(samples_.size());
  for (const AttitudeSample& s : samples_) t.push_back(s.t_tdb_s);
  check_times(t, "AttitudeTable");
  check_gaps(t, gaps_, "AttitudeTable");
  for (std::size_t i = 0; i < samples_.size(); ++i) {
    const double norm = samples_[i].q_wxyz.norm();
    if (!(norm > 0.0) || !std::isfinite(norm)) {
      throw std::invalid_argument("AttitudeTable: sample " + std::to_string(i) +
                                  " has a zero or non-finite quaternion");
    }
    samples_[i].q_wxyz /= norm;
    if (i > 0 && samples_[i].q_wxyz.dot(samples_[i - 1].q_wxyz) < 0.0) {
      samples_[i].q_wxyz = -samples_[i].q_wxyz;
    }
  }
  arcs_.resize(samples_.size() - 1);
  for (std::size_t k = 0; k + 1 < samples_.size(); ++k) {
    const Eigen::Vector4d& q0 = samples_[k].q_wxyz;
    const Eigen::Vector4d& q1 = samples_[k + 1].q_wxyz;
    arcs_[k].theta_rad = std::acos(std::clamp(q0.dot(q1), -1.0, 1.0));
    arcs_[k].omega_S_rad_s = slerp_rate_S(q0, q1, samples_[k + 1].t_tdb_s - samples_[k].t_tdb_s);
  }
}

double AttitudeTable::t_begin_s() const {
  if (samples_.empty()) throw std::logic_error("AttitudeTable: empty table");
  return samples_.front().t_tdb_s;
}

double AttitudeTable::t_end_s() const {
  if (samples_.empty()) throw std::logic_error("AttitudeTable: empty table");
  return samples_.back().t_tdb_s;
}

bool AttitudeTable::covers(double t_tdb_s, double dt_s) const {
  if (samples_.size() < 2) return false;
  return (t_tdb_s - samples_.front().t_tdb_s) + dt_s >= 0.0 &&
         (t_tdb_s - samples_.back().t_tdb_s) + dt_s <= 0.0 && !in_gap(gaps_, t_tdb_s, dt_s);
}

std::size_t AttitudeTable::interval(double t_tdb_s, std::size_t hint) const {
  if (samples_.size() < 2) throw std::logic_error("AttitudeTable: empty table");
  return interval_of(samples_, t_tdb_s, hint);
}

Eigen::Vector4d AttitudeTable::q_S_to_N(double t_tdb_s, double dt_s) const {
  if (!covers(t_tdb_s, dt_s)) {
    throw std::out_of_range("AttitudeTable: epoch outside the table's span");
  }
  double s = 0.0;
  const std::size_t k = locate(samples_, t_tdb_s, dt_s, &s);
  const double h = samples_[k + 1].t_tdb_s - samples_[k].t_tdb_s;
  const double f = std::clamp(s / h, 0.0, 1.0);
  return slerp(samples_[k].q_wxyz, samples_[k + 1].q_wxyz, arcs_[k].theta_rad, f);
}

Eigen::Matrix3d AttitudeTable::R_N_from_S(double t_tdb_s, double dt_s) const {
  return rotation_from_wxyz(q_S_to_N(t_tdb_s, dt_s));
}

AttitudeState AttitudeTable::state(double t_tdb_s, std::size_t hint) const {
  if (!covers(t_tdb_s)) throw std::out_of_range("AttitudeTable: epoch outside the table's span");
  // The same interval, s and f as q_S_to_N(t_tdb_s, 0), so the rotation is bitwise the same.
  double s = 0.0;
  const std::size_t k = locate(samples_, t_tdb_s, 0.0, &s, hint);
  const double h = samples_[k + 1].t_tdb_s - samples_[k].t_tdb_s;
  const double f = std::clamp(s / h, 0.0, 1.0);
  AttitudeState out;
  out.R_N_from_S =
      rotation_from_wxyz(slerp(samples_[k].q_wxyz, samples_[k + 1].q_wxyz, arcs_[k].theta_rad, f));
  out.omega_S_rad_s = arcs_[k].omega_S_rad_s;
  out.interval = k;
  out.s_s = s;
  out.h_s = h;
  return out;
}

// ---------------------------------------------------------------------------------------------
// CSV

namespace {

std::string trim(const std::string& s) {
  std::size_t b = 0, e = s.size();
  while (b < e && (s[b] == ' ' || s[b] == '\t' || s[b] == '\r')) ++b;
  while (e > b && (s[e - 1] == ' ' || s[e - 1] == '\t' || s[e - 1] == '\r')) --e;
  return s.substr(b, e - b);
}

std::vector<std::string> split_commas(const std::string& line) {
  std::vector<std::string> out;
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = line.find(',', start);
    out.push_back(
        trim(line.substr(start, comma == std::string::npos ? std::string::npos : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

std::string where_line(std::size_t line) { return "line " + std::to_string(line); }

// Numeric rows of a table: (physical line, values). Checks the header, the column count, the
// numbers and the strictly increasing first column.
std::vector<std::pair<std::size_t, std::vector<double>>> read_table(
    const std::string& path, const std::vector<std::string>& columns) {
  std::ifstream in(path);
  if (!in) throw InputError(path, "", "cannot open the file");
  std::vector<std::pair<std::size_t, std::vector<double>>> rows;
  std::string raw;
  std::size_t line_no = 0;
  bool have_header = false;
  std::string expected_header;
  for (std::size_t i = 0; i < columns.size(); ++i) expected_header += (i ? "," : "") + columns[i];
  double previous_t = 0.0;
  std::size_t previous_line = 0;
  while (std::getline(in, raw)) {
    ++line_no;
    const std::string line = trim(raw);
    if (line.empty() || line[0] == '#') continue;
    const std::vector<std::string> fields = split_commas(line);
    if (!have_header) {
      if (fields != columns) {
        throw InputError(path, where_line(line_no),
                         "header is \"" + line + "\", expected \"" + expected_header + "\"");
      }
      have_header = true;
      continue;
    }
    if (fields.size() != columns.size()) {
      throw InputError(path, where_line(line_no),
                       std::to_string(fields.size()) + " columns, expected " +
                           std::to_string(columns.size()) + " (" + expected_header + ")");
    }
    std::vector<double> values(fields.size());
    for (std::size_t i = 0; i < fields.size(); ++i) {
      const char* begin = fields[i].c_str();
      char* end = nullptr;
      const double v = std::strtod(begin, &end);
      if (fields[i].empty() || end != begin + fields[i].size() || !std::isfinite(v)) {
        throw InputError(path, where_line(line_no),
                         "column " + std::to_string(i + 1) + " (" + columns[i] +
                             ") is not a finite number: \"" + fields[i] + "\"");
      }
      values[i] = v;
    }
    if (!rows.empty() && !(values[0] > previous_t)) {
      throw InputError(path, where_line(line_no),
                       columns[0] + " = " + fields[0] + " does not increase (line " +
                           std::to_string(previous_line) + " has " + std::to_string(previous_t) +
                           ")");
    }
    previous_t = values[0];
    previous_line = line_no;
    rows.emplace_back(line_no, std::move(values));
  }
  if (in.bad()) throw InputError(path, where_line(line_no + 1), "read error");
  if (!have_header) throw InputError(path, "", "no header line (" + expected_header + ")");
  if (rows.size() < 2) {
    throw InputError(path, where_line(line_no),
                     "needs at least 2 samples, got " + std::to_string(rows.size()));
  }
  return rows;
}

std::string fmt17(double v) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.17g", v);
  return buffer;
}

void write_comment(std::ostream& out, const std::vector<std::string>& comment) {
  for (const std::string& c : comment) out << "# " << c << '\n';
}

const std::vector<std::string> kEphemerisColumns = {"t_tdb_s", "x_m",    "y_m",   "z_m",
                                                    "vx_m_s",  "vy_m_s", "vz_m_s"};
const std::vector<std::string> kAttitudeColumns = {"t_tdb_s", "qw", "qx", "qy", "qz"};

constexpr double kQuaternionNormTolerance = 1e-6;

}  // namespace

EphemerisTable read_ephemeris_csv(const std::string& path) {
  const auto rows = read_table(path, kEphemerisColumns);
  std::vector<StateSample> samples;
  samples.reserve(rows.size());
  for (const auto& [line, v] : rows) {
    StateSample s;
    s.t_tdb_s = v[0];
    s.position_m = Eigen::Vector3d(v[1], v[2], v[3]);
    s.velocity_m_s = Eigen::Vector3d(v[4], v[5], v[6]);
    samples.push_back(s);
  }
  return EphemerisTable(std::move(samples));
}

AttitudeTable read_attitude_csv(const std::string& path) {
  const auto rows = read_table(path, kAttitudeColumns);
  std::vector<AttitudeSample> samples;
  samples.reserve(rows.size());
  for (const auto& [line, v] : rows) {
    AttitudeSample s;
    s.t_tdb_s = v[0];
    s.q_wxyz = Eigen::Vector4d(v[1], v[2], v[3], v[4]);
    const double norm = s.q_wxyz.norm();
    if (std::abs(norm - 1.0) > kQuaternionNormTolerance) {
      throw InputError(path, where_line(line),
                       "quaternion norm " + fmt17(norm) + " differs from 1 by more than 1e-6");
    }
    samples.push_back(s);
  }
  return AttitudeTable(std::move(samples));
}

void write_ephemeris_csv(const std::string& path, const std::vector<StateSample>& samples,
                         const std::vector<std::string>& comment) {
  write_file_atomically(path, [&](std::ostream& out) {
    write_comment(out, comment);
    out << "t_tdb_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s\n";
    for (const StateSample& s : samples) {
      out << fmt17(s.t_tdb_s) << ',' << fmt17(s.position_m.x()) << ',' << fmt17(s.position_m.y())
          << ',' << fmt17(s.position_m.z()) << ',' << fmt17(s.velocity_m_s.x()) << ','
          << fmt17(s.velocity_m_s.y()) << ',' << fmt17(s.velocity_m_s.z()) << '\n';
    }
  });
}

void write_attitude_csv(const std::string& path, const std::vector<AttitudeSample>& samples,
                        const std::vector<std::string>& comment) {
  write_file_atomically(path, [&](std::ostream& out) {
    write_comment(out, comment);
    out << "t_tdb_s,qw,qx,qy,qz\n";
    for (const AttitudeSample& s : samples) {
      out << fmt17(s.t_tdb_s) << ',' << fmt17(s.q_wxyz[0]) << ',' << fmt17(s.q_wxyz[1]) << ','
          << fmt17(s.q_wxyz[2]) << ',' << fmt17(s.q_wxyz[3]) << '\n';
    }
  });
}

}  // namespace xcal::lidar
