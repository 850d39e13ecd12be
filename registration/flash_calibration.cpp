#include "registration/flash_calibration.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"
#include "lidar/time.hpp"

namespace xcal::registration {

using lidar::ShotStatus;

namespace {
constexpr double kRadToMdeg = 180.0e3 / lidar::kPi;
}  // namespace

const char* clock_terms_name(ClockTerms terms) {
  switch (terms) {
    case ClockTerms::kNone:
      return "none";
    case ClockTerms::kLinear:
      return "linear";
    case ClockTerms::kQuadratic:
      return "quadratic";
  }
  return "none";
}

FlashParameterLayout FlashParameterLayout::make(bool with_jump, ClockTerms clock) {
  FlashParameterLayout l;
  Eigen::Index next = 3;
  if (with_jump) l.jump = next++;
  if (clock != ClockTerms::kNone) l.clock_b = next++;
  if (clock == ClockTerms::kQuadratic) l.clock_a = next++;
  l.size = next;
  return l;
}

std::vector<std::string> FlashParameterLayout::names() const {
  std::vector<std::string> n = {"range_bias", "boresight_dx", "boresight_dy"};
  if (jump >= 0) n.push_back("range_jump");
  if (clock_b >= 0) n.push_back("clock_b");
  if (clock_a >= 0) n.push_back("clock_a");
  return n;
}

std::vector<std::string> FlashCalibrationOptions::validate() const {
  std::vector<std::string> e;
  if (max_passes < 1) e.push_back(fmt::format("max_passes = {}: must be >= 1", max_passes));
  if (!(boresight_step_tolerance_mdeg > 0.0)) {
    e.push_back(fmt::format("boresight_step_tolerance_mdeg = {}: must be > 0",
                            boresight_step_tolerance_mdeg));
  }
  if (!std::is_sorted(intensity_class_edges_dn.begin(), intensity_class_edges_dn.end()))
    e.push_back("intensity_class_edges_dn: must be increasing");
  for (auto& m : lsq.validate()) e.push_back("lsq." + m);
  for (auto& m : jackknife_options.validate()) e.push_back("jackknife_options." + m);
  return e;
}

int intensity_class(double intensity_dn, const std::vector<double>& edges_dn) {
  int c = 0;
  for (double e : edges_dn) {
    if (intensity_dn >= e) ++c;
  }
  return c;
}

namespace {

// Column scales that make the clock columns O(1) like the bias column: a range of ~700 m and u
// of hundreds of seconds would otherwise look degenerate to the solver's eigenvalue test.
struct ClockScales {
  double b = 1.0, a = 1.0;
};

ClockScales clock_scales(const FlashFitRows& rows, double t_ref_s) {
  double sum = 0.0, umax = 0.0;
  std::size_t n = 0;
  for (std::size_t k = 0; k < rows.model.size(); ++k) {
    if (rows.model[k].status != ShotStatus::kValid) continue;
    sum += rows.model[k].range_m;
    umax = std::max(umax, std::abs(2.0 * (rows.t_tdb_s[k] - t_ref_s)));
    ++n;
  }
  ClockScales s;
  s.b = n > 0 && sum > 0.0 ? sum / n : 1.0;
  s.a = s.b * std::max(1.0, umax);
  return s;
}

// The linearised problem about the current model results: one row per pixel with a valid model
// result and finite partials (their indices in *fitted). d rho / d b = c/2 RTLT and
// d rho / d a = c/2 RTLT (2u + RTLT) (eqs. 8-9).
GroupedLsqProblem design(const FlashFitRows& rows, const std::vector<lidar::RangeResult>& model,
                         const FlashParameterLayout& layout, const ClockScales& scales,
                         double t_ref_s, const FlashCalibrationOptions& options,
                         std::vector<std::size_t>* fitted) {
  GroupedLsqProblem prob;
  const auto n = static_cast<Eigen::Index>(rows.t_tdb_s.size());
  prob.J.setZero(n, layout.size);
  prob.r.resize(n);
  prob.group.resize(rows.t_tdb_s.size());
  prob.noise_class.resize(rows.t_tdb_s.size());
  prob.parameter_names = layout.names();
  fitted->clear();
  Eigen::Index row = 0;
  for (std::size_t k = 0; k < rows.t_tdb_s.size(); ++k) {
    const lidar::RangeResult& m = model[k];
    if (m.status != ShotStatus::kValid || !std::isfinite(m.d_range_d_dx_m_per_rad) ||
        !std::isfinite(m.d_range_d_dy_m_per_rad)) {
      continue;
    }
    prob.J(row, FlashParameterLayout::kBias) = 1.0;
    prob.J(row, FlashParameterLayout::kDx) = m.d_range_d_dx_m_per_rad;
    prob.J(row, FlashParameterLayout::kDy) = m.d_range_d_dy_m_per_rad;
    if (layout.jump >= 0) prob.J(row, layout.jump) = rows.on_jump_frame[k] ? 1.0 : 0.0;
    const double rtlt = m.tau_down_s + m.tau_up_s;
    if (layout.clock_b >= 0)
      prob.J(row, layout.clock_b) = 0.5 * lidar::kSpeedOfLight_m_s * rtlt / scales.b;
    if (layout.clock_a >= 0) {
      const double u = rows.t_tdb_s[k] - t_ref_s;
      prob.J(row, layout.clock_a) =
          0.5 * lidar::kSpeedOfLight_m_s * rtlt * (2.0 * u + rtlt) / scales.a;
    }
    prob.r[row] = rows.range_m[k] - m.range_m;
    prob.group[static_cast<std::size_t>(row)] = static_cast<int>(rows.frame[k]);
    prob.noise_class[static_cast<std::size_t>(row)] =
        intensity_class(rows.intensity_dn[k], options.intensity_class_edges_dn);
    fitted->push_back(k);
    ++row;
  }
  prob.J.conservativeResize(row, layout.size);
  prob.r.conservativeResize(row);
  prob.group.resize(static_cast<std::size_t>(row));
  prob.noise_class.resize(static_cast<std::size_t>(row));
  return prob;
}

bool solved(const GroupedLsqResult& fit) {
  return fit.status == LsqStatus::kConverged || fit.status == LsqStatus::kMaxIterations;
}

// The statistical variance of parameter i: the formal one, or the jackknife's when larger.
double variance(const FlashCalibrationResult& out, Eigen::Index i) {
  const double formal = out.fit.covariance(i, i);
  if (!out.jackknife.ok || out.jackknife.covariance.rows() <= i) return formal;
  return std::max(formal, out.jackknife.covariance(i, i));
}

// The totals and sigmas of the result from its last solve (NaN when it failed).
void fill_estimates(const lidar::InstrumentGeometry& apriori, const ClockScales& scales,
                    FlashCalibrationResult* out) {
  if (!out->ok() || out->fit.x.size() != out->layout.size) return;
  const GroupedLsqResult& f = out->fit;
  out->range_bias_m = out->geometry.range_bias_m;
  out->boresight_rad = out->geometry.boresight_rad;
  SigmaBudget& b = out->sigma_budget;
  b.formal = {std::sqrt(f.covariance(0, 0)), std::sqrt(f.covariance(1, 1)),
              std::sqrt(f.covariance(2, 2))};
  if (out->jackknife.ok) {
    const Eigen::MatrixXd& c = out->jackknife.covariance;
    b.jackknife = {std::sqrt(c(0, 0)), std::sqrt(c(1, 1)), std::sqrt(c(2, 2))};
  }
  b.total = {std::sqrt(variance(*out, 0)), std::sqrt(variance(*out, 1)),
             std::sqrt(variance(*out, 2))};
  out->range_bias_sigma_m = b.total.bias_m;
  out->boresight_sigma_rad = {b.total.dx_rad, b.total.dy_rad};
  const FlashParameterLayout& l = out->layout;
  if (l.jump >= 0 && std::isfinite(f.covariance(l.jump, l.jump))) {
    out->jump_increment_m = f.x[l.jump];
    out->jump_increment_sigma_m = std::sqrt(variance(*out, l.jump));
  }
  if (l.clock_b >= 0) {
    out->clock_b = apriori.clock.b + f.x[l.clock_b] / scales.b;
    out->clock_b_sigma = std::sqrt(variance(*out, l.clock_b)) / scales.b;
  }
  if (l.clock_a >= 0) {
    out->clock_a = apriori.clock.a + f.x[l.clock_a] / scales.a;
    out->clock_a_sigma = std::sqrt(variance(*out, l.clock_a)) / scales.a;
  }
}

}  // namespace

FlashCalibrationResult fit_flash_calibration(const lidar::World& world,
                                             const lidar::InstrumentGeometry& apriori,
                                             const lidar::SurfaceIntersector& surface,
                                             const lidar::ModelOptions& model,
                                             const FlashFitRows& rows,
                                             const FlashCalibrationOptions& options) {
  lidar::throw_if_invalid("FlashCalibrationOptions", options.validate());
  const std::size_t n = rows.t_tdb_s.size();
  if (rows.los_L.size() != n || rows.range_m.size() != n || rows.frame.size() != n ||
      rows.intensity_dn.size() != n || rows.on_jump_frame.size() != n || rows.model.size() != n) {
    throw std::invalid_argument("fit_flash_calibration: row arrays differ in size");
  }
  const bool with_jump =
      std::any_of(rows.on_jump_frame.begin(), rows.on_jump_frame.end(), [](char j) { return j; });
  FlashCalibrationResult out;
  out.clock_estimated = options.clock;
  out.layout = FlashParameterLayout::make(with_jump, options.clock);
  out.geometry = apriori;
  out.model = rows.model;
  out.postfit_m.assign(n, std::numeric_limits<double>::quiet_NaN());
  const ClockScales scales = options.clock != ClockTerms::kNone
                                 ? clock_scales(rows, apriori.clock.t_ref_s)
                                 : ClockScales{};
  // The linearisation point: the a-priori bias throughout (it enters linearly), the boresight of
  // the previous pass.
  lidar::InstrumentGeometry point = apriori;
  std::vector<std::size_t> fitted;
  GroupedLsqProblem prob;
  for (int pass = 0; pass < options.max_passes; ++pass) {
    prob = design(rows, out.model, out.layout, scales, apriori.clock.t_ref_s, options, &fitted);
    out.fit = solve_grouped_lsq(prob, options.lsq);
    out.passes = pass + 1;
    if (out.fit.status == LsqStatus::kDegenerate && out.clock_estimated != ClockTerms::kNone) {
      // Explicit retry without the clock columns, from the current linearisation point and with
      // a fresh pass budget: the drift is usually inseparable from the bias over one scan.
      out.clock_message = "not estimable from this scan: " + out.fit.message;
      out.clock_estimated = ClockTerms::kNone;
      out.layout = FlashParameterLayout::make(with_jump, ClockTerms::kNone);
      pass = -1;
      continue;
    }
    if (!solved(out.fit)) break;
    out.geometry.range_bias_m = point.range_bias_m + out.fit.x[0];
    out.geometry.boresight_rad = point.boresight_rad + out.fit.x.segment<2>(1);
    for (std::size_t r = 0; r < fitted.size(); ++r) {
      out.postfit_m[fitted[r]] = out.fit.postfit_m[static_cast<Eigen::Index>(r)];
    }
    if (out.fit.x.segment<2>(1).norm() * kRadToMdeg < options.boresight_step_tolerance_mdeg) break;
    if (pass + 1 < options.max_passes) {
      point.boresight_rad = out.geometry.boresight_rad;
      out.model = lidar::compute_ranges(world, point, surface, rows.t_tdb_s, rows.los_L,
                                        lidar::model_ranges_m(out.model), model);
    }
  }
  if (options.jackknife && out.ok()) {
    out.jackknife = jackknife_covariance(prob, options.lsq, options.jackknife_options);
  }
  fill_estimates(apriori, scales, &out);
  return out;
}

void add_shared_errors(const Eigen::Matrix3d& trajectory_cov_L_m2, double mean_range_m,
                       double attitude_sigma_rad, FlashCalibrationResult* result) {
  SigmaBudget& b = result->sigma_budget;
  if (std::isfinite(mean_range_m) && mean_range_m > 0.0) {
    b.trajectory = {std::sqrt(std::max(0.0, trajectory_cov_L_m2(2, 2))),
                    std::sqrt(std::max(0.0, trajectory_cov_L_m2(1, 1))) / mean_range_m,
                    std::sqrt(std::max(0.0, trajectory_cov_L_m2(0, 0))) / mean_range_m};
  }
  b.attitude = {0.0, attitude_sigma_rad, attitude_sigma_rad};
  if (!result->ok() || !std::isfinite(result->range_bias_sigma_m)) return;
  auto total = [](double stat, double traj, double att) {
    return std::sqrt(stat * stat + traj * traj + att * att);
  };
  const double stat_b = std::sqrt(variance(*result, 0));
  const double stat_x = std::sqrt(variance(*result, 1));
  const double stat_y = std::sqrt(variance(*result, 2));
  b.total = {total(stat_b, b.trajectory.bias_m, b.attitude.bias_m),
             total(stat_x, b.trajectory.dx_rad, b.attitude.dx_rad),
             total(stat_y, b.trajectory.dy_rad, b.attitude.dy_rad)};
  result->range_bias_sigma_m = b.total.bias_m;
  result->boresight_sigma_rad = {b.total.dx_rad, b.total.dy_rad};
}

}  // namespace xcal::registration
