#include "registration/trajectory_correction.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"

namespace xcal::registration {

using lidar::ShotStatus;

std::vector<std::string> TrajectoryFitOptions::validate() const {
  std::vector<std::string> e;
  if (max_gauss_newton_steps < 1)
    e.push_back(fmt::format("max_gauss_newton_steps = {}: must be >= 1", max_gauss_newton_steps));
  if (!(step_tolerance_m > 0.0))
    e.push_back(fmt::format("step_tolerance_m = {}: must be > 0", step_tolerance_m));
  if (!(residual_gate_m > 0.0))
    e.push_back(fmt::format("residual_gate_m = {}: must be > 0", residual_gate_m));
  if (!(min_abs_cos_incidence > 0.0 && min_abs_cos_incidence < 1.0))
    e.push_back(
        fmt::format("min_abs_cos_incidence = {}: must be in (0, 1)", min_abs_cos_incidence));
  if (rows_per_block < 1) e.push_back("rows_per_block = 0: must be >= 1");
  for (auto& m : jackknife_options.validate()) e.push_back("jackknife_options." + m);
  return e;
}

namespace {

TrajectoryCorrection line_of(const TrajectoryAnchor& a, double t) {
  return {a.c0_m + a.c1_m_s * (t - a.t_mid_s), a.c1_m_s};
}


}  // namespace

namespace {

// c(t) = a0 c0_a + a1 c1_a + b0 c0_b + b1 c1_b and c_dot(t) likewise with the d* weights: the
// anchor's own line before the first or after the last anchor (b absent), between two anchors
// the cubic Hermite basis on s in [0, 1] (d/dt = d/ds / h).
struct HermiteTerms {
  const TrajectoryAnchor* a = nullptr;
  const TrajectoryAnchor* b = nullptr;
  double a0 = 0, a1 = 0, b0 = 0, b1 = 0;
  double da0 = 0, da1 = 0, db0 = 0, db1 = 0;
};

HermiteTerms hermite_terms(const std::vector<TrajectoryAnchor>& anchors, double t) {
  HermiteTerms w;
  if (anchors.empty()) return w;
  if (t <= anchors.front().t_mid_s || anchors.size() == 1 || t >= anchors.back().t_mid_s) {
    w.a = t <= anchors.front().t_mid_s ? &anchors.front() : &anchors.back();
    w.a0 = 1.0;
    w.a1 = t - w.a->t_mid_s;
    w.da1 = 1.0;
    return w;
  }
  std::size_t k = 0;
  while (k + 1 < anchors.size() && anchors[k + 1].t_mid_s < t) ++k;
  w.a = &anchors[k];
  w.b = &anchors[k + 1];
  const double h = w.b->t_mid_s - w.a->t_mid_s;
  const double s = (t - w.a->t_mid_s) / h;
  w.a0 = 2 * s * s * s - 3 * s * s + 1;
  w.a1 = (s * s * s - 2 * s * s + s) * h;
  w.b0 = -2 * s * s * s + 3 * s * s;
  w.b1 = (s * s * s - s * s) * h;
  w.da0 = (6 * s * s - 6 * s) / h;
  w.da1 = 3 * s * s - 4 * s + 1;
  w.db0 = (-6 * s * s + 6 * s) / h;
  w.db1 = 3 * s * s - 2 * s;
  return w;
}

}  // namespace

TrajectoryCorrection correction_at(const std::vector<TrajectoryAnchor>& anchors, double t) {
  const HermiteTerms w = hermite_terms(anchors, t);
  TrajectoryCorrection out;
  if (w.a == nullptr) return out;
  if (w.b == nullptr) return line_of(*w.a, t);
  out.c_m = w.a0 * w.a->c0_m + w.a1 * w.a->c1_m_s + w.b0 * w.b->c0_m + w.b1 * w.b->c1_m_s;
  out.c_dot_m_s = w.da0 * w.a->c0_m + w.da1 * w.a->c1_m_s + w.db0 * w.b->c0_m + w.db1 * w.b->c1_m_s;
  return out;
}

lidar::World corrected_world(const lidar::World& world,
                             const std::vector<TrajectoryAnchor>& anchors) {
  if (anchors.empty()) return world;
  lidar::World out = world;
  std::vector<lidar::StateSample> samples = world.spacecraft.ephemeris_body.samples();
  for (auto& s : samples) {
    const TrajectoryCorrection c = correction_at(anchors, s.t_tdb_s);
    s.position_m += c.c_m;
    s.velocity_m_s += c.c_dot_m_s;
  }
  out.spacecraft.ephemeris_body = lidar::EphemerisTable(std::move(samples));
  return out;
}

Bracket bracketing_anchors(const std::vector<TrajectoryAnchor>& anchors, double t_begin_s,
                           double t_end_s) {
  const TrajectoryAnchor* before = nullptr;
  const TrajectoryAnchor* after = nullptr;
  for (const auto& a : anchors) {
    if (a.t_mid_s <= t_begin_s && (!before || a.t_mid_s > before->t_mid_s)) before = &a;
    if (a.t_mid_s >= t_end_s && (!after || a.t_mid_s < after->t_mid_s)) after = &a;
  }
  Bracket b;
  if (before) {
    b.anchors.push_back(*before);
    b.scan_ids += before->scan_id;
  }
  if (after) {
    b.anchors.push_back(*after);
    b.scan_ids += (b.scan_ids.empty() ? "" : ", ") + after->scan_id;
  }
  return b;
}

namespace {

// One linearised step: rows r = -n/(n.u) . (c0 + dt c1) for the shots whose model result is
// valid, whose residual is inside the gate and whose incidence is not grazing; rows in parallel
// (two rotations per shot), then compacted in shot order.
GroupedLsqProblem trajectory_step_problem(const lidar::World& world,
                                          const lidar::InstrumentGeometry& instrument,
                                          const TrajectoryFitShots& shots, double t_mid_s,
                                          double dt_scale_s, const TrajectoryFitOptions& options) {
  const std::size_t n = shots.t_tdb_s.size();
  std::vector<char> keep(n, 0);
  std::vector<Eigen::Vector3d> Jc(n);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, options.rows_per_block),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t k = range.begin(); k != range.end(); ++k) {
                        const lidar::RangeResult& m = shots.model[k];
                        if (m.status != ShotStatus::kValid) continue;
                        const double t = shots.t_tdb_s[k];
                        const Eigen::Vector3d n_N = lidar::R_N_from_A(world, t) * m.normal_A;
                        const Eigen::Vector3d u_N = world.spacecraft.attitude.R_N_from_S(t) *
                                                    instrument.R_S_from_L * shots.los_L[k];
                        const double nu = n_N.dot(u_N);
                        const double res = shots.range_m[k] - m.range_m;
                        if (std::abs(nu) < options.min_abs_cos_incidence ||
                            std::abs(res) > options.residual_gate_m) {
                          continue;
                        }
                        Jc[k] = -n_N / nu;
                        keep[k] = 1;
                      }
                    });
  GroupedLsqProblem lsq;
  lsq.J.resize(static_cast<Eigen::Index>(n), 6);
  lsq.r.resize(static_cast<Eigen::Index>(n));
  lsq.parameter_names = {"c0_x", "c0_y", "c0_z", "c1_x", "c1_y", "c1_z"};
  Eigen::Index row = 0;
  for (std::size_t k = 0; k < n; ++k) {
    if (!keep[k]) continue;
    const double dt = (shots.t_tdb_s[k] - t_mid_s) / dt_scale_s;
    lsq.J.row(row) << Jc[k].transpose(), dt * Jc[k].transpose();
    lsq.r[row] = shots.range_m[k] - shots.model[k].range_m;
    ++row;
  }
  lsq.J.conservativeResize(row, 6);
  lsq.r.conservativeResize(row);
  return lsq;
}

}  // namespace

TrajectoryFitResult fit_trajectory_correction(const lidar::World& world,
                                              const lidar::InstrumentGeometry& instrument,
                                              const lidar::SurfaceIntersector& surface,
                                              const lidar::ModelOptions& model,
                                              TrajectoryFitShots shots, const std::string& scan_id,
                                              const TrajectoryFitOptions& options) {
  lidar::throw_if_invalid("TrajectoryFitOptions", options.validate());
  const std::size_t n = shots.t_tdb_s.size();
  if (shots.los_L.size() != n || shots.range_m.size() != n || shots.model.size() != n) {
    throw std::invalid_argument("fit_trajectory_correction: shot arrays differ in size");
  }
  TrajectoryFitResult out;
  out.anchor.scan_id = scan_id;
  out.anchor.t_begin_s = shots.t_begin_s;
  out.anchor.t_end_s = shots.t_end_s;
  out.anchor.t_mid_s = 0.5 * (shots.t_begin_s + shots.t_end_s);
  out.dt_scale_s = std::max(1.0, 0.5 * (shots.t_end_s - shots.t_begin_s));
  out.anchor.rate_scale_s = out.dt_scale_s;
  int step = 0;
  GroupedLsqProblem lsq;
  for (; step < options.max_gauss_newton_steps; ++step) {
    lsq = trajectory_step_problem(world, instrument, shots, out.anchor.t_mid_s, out.dt_scale_s,
                                  options);
    out.last_step = solve_grouped_lsq(lsq);
    if (!out.ok()) break;
    out.anchor.c0_m += out.last_step.x.head<3>();
    out.anchor.c1_m_s += out.last_step.x.tail<3>() / out.dt_scale_s;
    out.anchor.covariance = out.last_step.covariance;
    if (out.last_step.x.head<3>().norm() < options.step_tolerance_m &&
        out.last_step.x.tail<3>().norm() < options.step_tolerance_m) {
      break;
    }
    const lidar::World world_k = corrected_world(world, {out.anchor});
    shots.model = lidar::compute_ranges(world_k, instrument, surface, shots.t_tdb_s, shots.los_L,
                                        lidar::model_ranges_m(shots.model), model);
  }
  if (options.jackknife && out.ok()) {
    out.jackknife = jackknife_covariance(lsq, GroupedLsqOptions{}, options.jackknife_options);
    if (out.jackknife.ok) {
      Eigen::Matrix<double, 6, 1> scale;
      for (int k = 0; k < 6; ++k) {
        const double formal = out.anchor.covariance(k, k);
        scale[k] =
            formal > 0.0 ? std::sqrt(std::max(1.0, out.jackknife.covariance(k, k) / formal)) : 1.0;
      }
      out.anchor.covariance = scale.asDiagonal() * out.anchor.covariance * scale.asDiagonal();
    }
  }
  out.gauss_newton_steps = std::min(step + 1, options.max_gauss_newton_steps);
  out.message =
      out.last_step.message + fmt::format("; {} Gauss-Newton steps", out.gauss_newton_steps);
  return out;
}

namespace {

// d c(t) / d (c0, c1 rate_scale) of one anchor: [w0 I, w1 / rate_scale I].
void add_anchor(const TrajectoryAnchor& a, double w0, double w1, Eigen::Matrix3d* cov) {
  Eigen::Matrix<double, 3, 6> W;
  W << w0 * Eigen::Matrix3d::Identity(), (w1 / a.rate_scale_s) * Eigen::Matrix3d::Identity();
  *cov += W * a.covariance * W.transpose();
}

}  // namespace

Eigen::Matrix3d correction_covariance(const std::vector<TrajectoryAnchor>& anchors, double t) {
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  const HermiteTerms w = hermite_terms(anchors, t);
  if (w.a != nullptr) add_anchor(*w.a, w.a0, w.a1, &cov);
  if (w.b != nullptr) add_anchor(*w.b, w.b0, w.b1, &cov);
  return cov;
}

}  // namespace xcal::registration
