// Flash range telemetry: the filtered channel and the check against the frames (reading and
// writing the CSV: telemetry_csv.cpp).
#include "lidar/telemetry.hpp"

#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>

#include "lidar/frames.hpp"

namespace xcal::lidar {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

}  // namespace

std::vector<double> filtered_channel(const std::vector<double>& unfiltered, int n) {
  if (n < 1) {
    throw std::invalid_argument("filtered_channel: n = " + std::to_string(n) + ": must be >= 1");
  }
  std::vector<double> out(unfiltered.size(), kNaN);
  const std::size_t window = static_cast<std::size_t>(n);
  for (std::size_t k = 0; k < unfiltered.size(); ++k) {
    // Summed afresh per frame (n is small): no running-sum drift, exact for equal inputs.
    const std::size_t first = k + 1 >= window ? k + 1 - window : 0;
    double sum = 0.0;
    std::size_t used = 0;
    for (std::size_t j = first; j <= k; ++j) {
      if (std::isfinite(unfiltered[j])) {
        sum += unfiltered[j];
        ++used;
      }
    }
    if (used > 0) out[k] = sum / static_cast<double>(used);
  }
  return out;
}

Eigen::Vector3d telemetry_los_L(const FlashFrames& frames, std::size_t frame,
                                const InstrumentConfig& instrument) {
  if (frame >= frames.window_origin_px.size()) {
    throw std::out_of_range("telemetry_los_L: frame " + std::to_string(frame) + " of " +
                            std::to_string(frames.window_origin_px.size()));
  }
  const auto& origin = frames.window_origin_px[frame];
  const double u = static_cast<double>(origin[0]) + 0.5 * (frames.width - 1);
  const double v = static_cast<double>(origin[1]) + 0.5 * (frames.height - 1);
  return flash_los_L(u, v, instrument.principal_point_px.x(), instrument.principal_point_px.y(),
                     instrument.ifov_rad);
}

std::vector<TelemetryRow> telemetry_from_frames(const FlashFrames& frames, double threshold_dn) {
  const std::vector<double> unfiltered = unfiltered_channel(frames, threshold_dn);
  const std::vector<double> filtered = filtered_channel(unfiltered, 10);
  std::vector<TelemetryRow> rows(unfiltered.size());
  for (std::size_t k = 0; k < rows.size(); ++k) {
    rows[k] = {frames.t_emit_tdb_s[k], unfiltered[k], filtered[k]};
  }
  return rows;
}

TelemetryCheck check_telemetry(const FlashFrames& frames, const std::vector<TelemetryRow>& rows,
                               double threshold_dn, double tolerance_m, double epoch_tolerance_s) {
  TelemetryCheck check;
  const std::vector<double> expected = unfiltered_channel(frames, threshold_dn);
  check.compared = std::min(expected.size(), rows.size());
  std::string first_problem;
  for (std::size_t k = 0; k < check.compared; ++k) {
    const TelemetryRow& row = rows[k];
    if (!(std::abs(row.t_emit_tdb_s - frames.t_emit_tdb_s[k]) <= epoch_tolerance_s)) {
      ++check.epoch_mismatches;
      if (first_problem.empty()) {
        char buf[160];
        std::snprintf(buf, sizeof buf, "row %zu: epoch %.17g, frame epoch %.17g", k,
                      row.t_emit_tdb_s, frames.t_emit_tdb_s[k]);
        first_problem = buf;
      }
    }
    const double got = row.range_unfiltered_m;
    const double want = expected[k];
    bool agree = false;
    if (std::isnan(got) || std::isnan(want)) {
      agree = std::isnan(got) && std::isnan(want);
    } else {
      const double diff = std::abs(got - want);
      check.max_abs_diff_m = std::max(check.max_abs_diff_m, diff);
      agree = diff <= tolerance_m;
    }
    if (!agree) {
      ++check.mismatched;
      if (first_problem.empty()) {
        char buf[160];
        std::snprintf(buf, sizeof buf,
                      "row %zu: un-filtered range %.6f m, frames give %.6f m (tolerance %g m)", k,
                      got, want, tolerance_m);
        first_problem = buf;
      }
    }
  }
  if (rows.size() != expected.size() && first_problem.empty()) {
    first_problem = std::to_string(rows.size()) + " telemetry rows for " +
                    std::to_string(expected.size()) + " frames";
  }
  check.ok = first_problem.empty();
  check.message = check.ok ? "ok" : first_problem;
  return check;
}

}  // namespace xcal::lidar
