// Calibration ICP: the projection's analytic partials at the a-priori parameters,
// points moved by them between exact re-projections (a chord Gauss-Newton), pairs from the voxel
// map along each line of sight, IRLS L1 on the line-of-sight residuals in (bias, dx, dy), sums
// over fixed chunks added in chunk order (thread-count independent).
#include "registration/calibration_icp.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "registration/robust_stats.hpp"

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
/// Rows per chunk of the parallel loops: fixed, so the partial sums (and the rounding of their
/// total) do not depend on the thread count.
constexpr std::size_t kChunk = 4096;
/// 2 phi(0): the Gaussian expectation of the derivative of sign(u) (the L1 sandwich).
constexpr double kTwoPhi0 = 0.79788456080286536;
constexpr double kRadToMdeg = 180.0e3 / 3.14159265358979323846;

template <class Body>
void for_each_chunk(std::size_t n, const Body& body) {
  const std::size_t num_chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, num_chunks, 1),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t c = range.begin(); c != range.end(); ++c) {
          body(c, c * kChunk, std::min(n, (c + 1) * kChunk));
        }
      },
      tbb::simple_partitioner());
}

struct Normal3 {
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  Eigen::Vector3d g = Eigen::Vector3d::Zero();
  Eigen::Matrix3d B = Eigen::Matrix3d::Zero();
  std::size_t count = 0;
};

/// The robust function of a phase: the L1 (IRLS weight 1 / max(|r|, floor)) or Tukey's
/// biweight at c = biweight_k s (w = (1 - u^2)^2, u = r / c, zero beyond c).
struct RobustWeight {
  bool biweight = false;
  double floor_m = 0.02;  ///< L1 weight floor
  double c_m = 0.0;       ///< biweight: the rejection point c

  double weight(double r) const {
    if (!biweight) return 1.0 / std::max(std::abs(r), floor_m);
    const double u = r / c_m;
    const double v = 1.0 - u * u;
    return v > 0.0 ? v * v : 0.0;
  }
  /// psi(r) = w(r) r: the L1's sign(r) (floored), the biweight's r (1 - u^2)^2.
  double psi(double r) const {
    if (!biweight) return r / std::max(std::abs(r), floor_m);
    return weight(r) * r;
  }
  /// d psi / d r; for the L1 the Gaussian expectation 2 phi(0) / s of the derivative of sign(r)
  /// (the usual L1 asymptotics, s the residual scale), for the biweight (1 - u^2)(1 - 5 u^2).
  double psi_prime(double r, double s) const {
    if (!biweight) return kTwoPhi0 / s;
    const double u = r / c_m;
    const double u2 = u * u;
    return u2 < 1.0 ? (1.0 - u2) * (1.0 - 5.0 * u2) : 0.0;
  }
};

lidar::InstrumentGeometry with_parameters(const lidar::InstrumentGeometry& apriori,
                                          const Eigen::Vector3d& theta) {
  lidar::InstrumentGeometry g = apriori;
  g.range_bias_m = theta(0);
  g.boresight_rad = theta.tail<2>();
  return g;
}

// The exact projection of the rows at theta (eqs. 10-11), NaN where a row is not kValid, and,
// unless jacobian is null, each point's d point / d theta (analytic, lidar::project_ranges).
std::vector<Eigen::Vector3d> project(const lidar::World& world,
                                     const lidar::InstrumentGeometry& apriori,
                                     const lidar::ModelOptions& model,
                                     const CalibrationIcpRows& rows, const Eigen::Vector3d& theta,
                                     std::vector<Eigen::Matrix3d>* jacobian = nullptr) {
  const lidar::InstrumentGeometry g = with_parameters(apriori, theta);
  const auto projected =
      jacobian
          ? lidar::project_ranges(world, g, rows.t_tdb_s, rows.los_L, rows.range_m, jacobian, model)
          : lidar::project_ranges(world, g, rows.t_tdb_s, rows.los_L, rows.range_m, model);
  std::vector<Eigen::Vector3d> points(projected.size(), Eigen::Vector3d::Constant(kNaN));
  for (std::size_t i = 0; i < projected.size(); ++i) {
    if (projected[i].status == lidar::ShotStatus::kValid) points[i] = projected[i].point_A;
  }
  return points;
}

}  // namespace

const char* calibration_icp_status_name(CalibrationIcpStatus status) {
  switch (status) {
    case CalibrationIcpStatus::kConverged:
      return "converged";
    case CalibrationIcpStatus::kMaxIterations:
      return "max_iterations";
    case CalibrationIcpStatus::kTooFewPoints:
      return "too_few_points";
    case CalibrationIcpStatus::kDegenerate:
      return "degenerate";
  }
  return "unknown";
}

std::vector<std::string> CalibrationIcpOptions::validate() const {
  std::vector<std::string> errors;
  auto positive = [&](const char* name, double value) {
    if (!(value > 0.0) || !std::isfinite(value)) {
      errors.push_back(fmt::format("{} = {}: must be > 0 and finite", name, value));
    }
  };
  positive("weight_floor_m", weight_floor_m);
  positive("max_correspondence_m", max_correspondence_m);
  positive("bias_tol_m", bias_tol_m);
  positive("boresight_tol_rad", boresight_tol_rad);
  positive("step_sigma_fraction", step_sigma_fraction);
  positive("reproject_bias_m", reproject_bias_m);
  if (!(min_cos_incidence > 0.0 && min_cos_incidence < 1.0)) {
    errors.push_back(fmt::format("min_cos_incidence = {}: must be in (0, 1)", min_cos_incidence));
  }
  positive("reproject_rad", reproject_rad);
  if (max_iterations < 1) {
    errors.push_back(fmt::format("max_iterations = {}: must be >= 1", max_iterations));
  }
  positive("biweight_k", biweight_k);
  if (biweight_iterations < 0) {
    errors.push_back(fmt::format("biweight_iterations = {}: must be >= 0", biweight_iterations));
  }
  if (reweighting_passes < 1) {
    errors.push_back(fmt::format("reweighting_passes = {}: must be >= 1", reweighting_passes));
  }
  if (min_correspondences < 3) {
    errors.push_back(
        fmt::format("min_correspondences = {}: must be >= 3 (3 unknowns)", min_correspondences));
  }
  if (!(degenerate_ratio > 0.0 && degenerate_ratio < 1.0)) {
    errors.push_back(fmt::format("degenerate_ratio = {}: must be in (0, 1)", degenerate_ratio));
  }
  return errors;
}

namespace {

void check_inputs(const CalibrationIcpRows& rows, const CalibrationIcpOptions& options) {
  const std::vector<std::string> errors = options.validate();
  if (!errors.empty()) {
    std::string all;
    for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
    throw std::invalid_argument("CalibrationIcpOptions: " + all);
  }
  const std::size_t n = rows.t_tdb_s.size();
  if (rows.los_L.size() != n || rows.range_m.size() != n) {
    throw std::invalid_argument(
        fmt::format("calibration_icp: {} epochs, {} lines of sight and {} ranges (must be equal)",
                    n, rows.los_L.size(), rows.range_m.size()));
  }
  if (!rows.group.empty() && rows.group.size() != n) {
    throw std::invalid_argument(
        fmt::format("calibration_icp: {} rows but {} group ids (must be equal, or none)", n,
                    rows.group.size()));
  }
}

/// The exact projection of the rows at given parameters (eqs. 10-11).
struct Projector {
  const lidar::World& world;
  const lidar::InstrumentGeometry& apriori;
  const lidar::ModelOptions& model;
  const CalibrationIcpRows& rows;
  std::vector<Eigen::Vector3d> operator()(const Eigen::Vector3d& theta) const {
    return project(world, apriori, model, rows, theta);
  }
  /// The same projection with each point's d point / d theta.
  std::vector<Eigen::Vector3d> with_partials(const Eigen::Vector3d& theta,
                                             std::vector<Eigen::Matrix3d>* jacobian) const {
    return project(world, apriori, model, rows, theta, jacobian);
  }
};

/// What the iterations share: the fixed scale and cut, the last exact projection and the
/// partials, the current points and, per pixel, its pair and the pair's linearisation.
struct IcpState {
  std::size_t n = 0;
  /// The parameters' scale for the solve: angles times the mean range are metres at the
  /// surface, so that the 3x3 normal matrix is well conditioned and its eigenvalues compare.
  Eigen::Vector3d scale = Eigen::Vector3d::Ones();
  double cut_m = 0.0;                      ///< point-to-plane cut of the pairs
  std::vector<std::uint32_t> group_index;  ///< dense group per row (empty: no groups)
  std::size_t num_groups = 0;
  Eigen::Vector3d theta = Eigen::Vector3d::Zero();            ///< current (bias, dx, dy)
  Eigen::Vector3d theta_projected = Eigen::Vector3d::Zero();  ///< at the last exact projection
  std::vector<Eigen::Vector3d> projected;                     ///< points at theta_projected
  std::vector<Eigen::Vector3d> points;                        ///< points at theta
  std::vector<Eigen::Matrix3d> jacobian;  ///< d point / d theta (columns bias, dx, dy)
  /// Per row: the unit line of sight backwards (d point / d bias normalised), NaN when the
  /// partials are not finite (the row is never paired).
  std::vector<Eigen::Vector3d> los_A;
  std::vector<std::uint32_t> pair;  ///< plane per row, kNoPlane without
  std::vector<double> r0;           ///< n . (p - c) / |n . u| at the iteration's parameters
  std::vector<double> los_factor;   ///< 1 / |n . u|
  std::vector<Eigen::Vector3d> a;   ///< n^T dp/dtheta / |n . u|, scaled columns
  std::vector<Normal3> partial;     ///< per chunk
  int num_projections = 0;
  RobustWeight weight;  ///< of the current phase
};

/// Dense group indices (in the order of the sorted ids); returns the number of groups.
std::size_t dense_groups(const std::vector<std::uint32_t>& group,
                         std::vector<std::uint32_t>* index) {
  index->assign(group.size(), 0);
  if (group.empty()) return 0;
  std::vector<std::uint32_t> ids = group;
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  for (std::size_t i = 0; i < group.size(); ++i) {
    (*index)[i] = static_cast<std::uint32_t>(std::lower_bound(ids.begin(), ids.end(), group[i]) -
                                             ids.begin());
  }
  return ids.size();
}

/// (1, mean range, mean range): see IcpState::scale.
Eigen::Vector3d solve_scale(const std::vector<double>& range_m) {
  double range_sum = 0.0;
  std::size_t range_n = 0;
  for (double r : range_m) {
    if (std::isfinite(r) && r > 0.0) {
      range_sum += r;
      ++range_n;
    }
  }
  const double range_scale_m = range_n ? range_sum / static_cast<double>(range_n) : 1.0;
  return Eigen::Vector3d(1.0, range_scale_m, range_scale_m);
}

/// The start: the rows projected at the a-priori parameters with their analytic partials there
/// (one exact projection).
IcpState start_state(const Projector& project_at, const CalibrationIcpRows& rows,
                     const VoxelPlaneMap& target, const CalibrationIcpOptions& options) {
  IcpState st;
  st.n = rows.t_tdb_s.size();
  st.num_groups = dense_groups(rows.group, &st.group_index);
  st.scale = solve_scale(rows.range_m);
  // Every sample within one cell along the view direction is in the 27 cells around a point,
  // so with the cut at most that the cut is symmetric above and below the surface (a wider one
  // would reach 2 cells on one side and 1 on the other: a biased median).
  st.cut_m = std::min(options.max_correspondence_m, target.cell_along_m());
  const lidar::InstrumentGeometry& apriori = project_at.apriori;
  st.theta =
      Eigen::Vector3d(apriori.range_bias_m, apriori.boresight_rad.x(), apriori.boresight_rad.y());
  st.projected = project_at.with_partials(st.theta, &st.jacobian);
  st.points = st.projected;
  st.theta_projected = st.theta;
  st.num_projections = 1;
  st.los_A.assign(st.n, Eigen::Vector3d::Constant(kNaN));
  for (std::size_t i = 0; i < st.n; ++i) {
    if (st.jacobian[i].allFinite()) st.los_A[i] = st.jacobian[i].col(0).normalized();
  }
  const std::size_t num_chunks = (st.n + kChunk - 1) / kChunk;
  st.pair.assign(st.n, VoxelPlaneMap::kNoPlane);
  st.r0.assign(st.n, kNaN);
  st.los_factor.assign(st.n, kNaN);
  st.a.resize(st.n);
  st.partial.resize(num_chunks);
  st.weight.floor_m = options.weight_floor_m;
  return st;
}

/// Places every pixel at st->theta: an exact re-projection once the parameters are far from the
/// last one, in between the linearisation, whose neglected term rho |d theta|^2 / 2 is 0.08 mm
/// at 0.5 mrad and 650 m.
void place_points(const Projector& project_at, const CalibrationIcpOptions& options, IcpState* st) {
  const Eigen::Vector3d moved = st->theta - st->theta_projected;
  if (std::abs(moved(0)) > options.reproject_bias_m ||
      moved.tail<2>().cwiseAbs().maxCoeff() > options.reproject_rad) {
    st->projected = project_at(st->theta);
    st->theta_projected = st->theta;
    ++st->num_projections;
  }
  const Eigen::Vector3d offset = st->theta - st->theta_projected;
  for_each_chunk(st->n, [&](std::size_t, std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      st->points[i] = st->projected[i] + st->jacobian[i] * offset;
    }
  });
}

/// Pairs and linearisation at the current points; returns the number of pairs.
std::size_t find_pairs(const VoxelPlaneMap& target, const CalibrationIcpOptions& options,
                       IcpState* st) {
  std::vector<std::size_t> counts(st->partial.size(), 0);
  for_each_chunk(st->n, [&](std::size_t c, std::size_t begin, std::size_t end) {
    std::size_t count = 0;
    for (std::size_t i = begin; i < end; ++i) {
      st->pair[i] = VoxelPlaneMap::kNoPlane;
      st->r0[i] = kNaN;
      const Eigen::Vector3d& p = st->points[i];
      const Eigen::Matrix3d& J = st->jacobian[i];
      const Eigen::Vector3d& u = st->los_A[i];
      if (!p.allFinite() || !u.allFinite()) continue;
      // The sample nearest the pixel's line of sight through its point (d point / d bias is
      // that line, backwards): the noise moves the point along it, not along the normal.
      const VoxelPlaneMap::Match m = options.use_cell_planes
                                         ? target.cell_plane_under(p, u, st->cut_m)
                                         : target.under(p, u, st->cut_m);
      if (m.plane == VoxelPlaneMap::kNoPlane) continue;
      const VoxelPlane& plane =
          options.use_cell_planes ? target.cell_planes()[m.plane] : target.planes()[m.plane];
      // |n . u|: d point / d bias is the line of sight backwards (unit), so the pixel's noise
      // along the normal is its range noise times this. Dividing by it makes the residual
      // the line-of-sight one, of the same noise for every pixel (the L1 fit and its single
      // scale then weight steep facets, where the boresight shows, as they deserve).
      const double cos_incidence = std::abs(plane.normal_A.dot(J.col(0)));
      if (cos_incidence < options.min_cos_incidence) continue;
      st->pair[i] = m.plane;
      st->los_factor[i] = 1.0 / cos_incidence;
      st->r0[i] = plane.normal_A.dot(p - plane.centroid_A) * st->los_factor[i];
      st->a[i] = (J.transpose() * plane.normal_A).cwiseQuotient(st->scale) * st->los_factor[i];
      ++count;
    }
    counts[c] = count;
  });
  std::size_t total = 0;
  for (std::size_t c : counts) total += c;
  return total;
}

/// Sums the chunks' parts in chunk order (thread-count independent).
Normal3 sum_partials(const std::vector<Normal3>& partial) {
  Normal3 total;
  for (const Normal3& part : partial) {
    total.H += part.H;
    total.g += part.g;
    total.B += part.B;
    total.count += part.count;
  }
  return total;
}

/// The IRLS normal equations of the residuals r0 + a . x (x the scaled step) with the phase's
/// weights w(r): H = sum w a a^T, g = sum w r a and, when with_B (the first pass's formal
/// sigma), B = sum a a^T. The symmetric matrices' upper triangles are summed in scalars (the
/// passes are most of the fit's time once the pairs are cell-plane lookups).
Normal3 irls_normal_equations(const Eigen::Vector3d& x, bool with_B, IcpState* st) {
  const RobustWeight& f = st->weight;
  for_each_chunk(st->n, [&](std::size_t c, std::size_t begin, std::size_t end) {
    double h00 = 0, h01 = 0, h02 = 0, h11 = 0, h12 = 0, h22 = 0, g0 = 0, g1 = 0, g2 = 0;
    double b00 = 0, b01 = 0, b02 = 0, b11 = 0, b12 = 0, b22 = 0;
    std::size_t count = 0;
    for (std::size_t i = begin; i < end; ++i) {
      if (st->pair[i] == VoxelPlaneMap::kNoPlane) continue;
      const Eigen::Vector3d& a = st->a[i];
      const double r = st->r0[i] + a.dot(x);
      const double w = f.weight(r);
      const double wa0 = w * a(0), wa1 = w * a(1), wa2 = w * a(2);
      h00 += wa0 * a(0);
      h01 += wa0 * a(1);
      h02 += wa0 * a(2);
      h11 += wa1 * a(1);
      h12 += wa1 * a(2);
      h22 += wa2 * a(2);
      g0 += wa0 * r;
      g1 += wa1 * r;
      g2 += wa2 * r;
      if (with_B) {
        b00 += a(0) * a(0);
        b01 += a(0) * a(1);
        b02 += a(0) * a(2);
        b11 += a(1) * a(1);
        b12 += a(1) * a(2);
        b22 += a(2) * a(2);
      }
      ++count;
    }
    Normal3& part = st->partial[c];
    part.H << h00, h01, h02, h01, h11, h12, h02, h12, h22;
    part.g << g0, g1, g2;
    part.B << b00, b01, b02, b01, b11, b12, b02, b12, b22;
    part.count = count;
  });
  return sum_partials(st->partial);
}

/// The M-estimator sandwich's sums at the pairs' residuals r0 (s the L1's residual scale):
/// A = sum psi'(r) a a^T (in H), B = sum psi(r)^2 a a^T.
Normal3 sandwich_sums(double s, IcpState* st) {
  const RobustWeight& f = st->weight;
  for_each_chunk(st->n, [&](std::size_t c, std::size_t begin, std::size_t end) {
    Normal3 part;
    for (std::size_t i = begin; i < end; ++i) {
      if (st->pair[i] == VoxelPlaneMap::kNoPlane) continue;
      const Eigen::Vector3d& a = st->a[i];
      const double r = st->r0[i];
      const double psi = f.psi(r);
      part.H += f.psi_prime(r, s) * a * a.transpose();
      part.B += psi * psi * a * a.transpose();
      ++part.count;
    }
    st->partial[c] = part;
  });
  return sum_partials(st->partial);
}

/// Smallest over largest eigenvalue of the (symmetrised) normal matrix.
double relative_information(const Eigen::Matrix3d& H) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(0.5 * (H + H.transpose()));
  const double max_ev = eig.eigenvalues().maxCoeff();
  return max_ev > 0.0 ? eig.eigenvalues().minCoeff() / max_ev : 0.0;
}

/// Absolute residuals |r0| of the paired rows, in row order.
std::vector<double> abs_residuals(const IcpState& st) {
  std::vector<double> abs_r;
  abs_r.reserve(st.n);
  for (std::size_t i = 0; i < st.n; ++i) {
    if (st.pair[i] != VoxelPlaneMap::kNoPlane) abs_r.push_back(std::abs(st.r0[i]));
  }
  return abs_r;
}

struct IrlsStep {
  Eigen::Vector3d x = Eigen::Vector3d::Zero();      ///< scaled step
  Eigen::Vector3d sigma = Eigen::Vector3d::Zero();  ///< formal, (pi/2) s^2 (J^T J)^-1, unscaled
  bool degenerate = false;
  double relative_information = 1.0;  ///< of the last pass's H
};

/// reweighting_passes IRLS solves with the pairs and Jacobian fixed; the formal sigma from the
/// first pass (the iteration's robust scale).
IrlsStep irls_step(const CalibrationIcpOptions& options, IcpState* st) {
  IrlsStep out;
  for (int pass = 0; pass < options.reweighting_passes; ++pass) {
    const Normal3 ne = irls_normal_equations(out.x, pass == 0, st);
    if (pass == 0) {
      std::vector<double> abs_r = abs_residuals(*st);
      const double s = kMadToSd * median_in_place(abs_r);
      const Eigen::Matrix3d cov = (0.5 * lidar::kPi * s * s) * ne.B.inverse();
      out.sigma = cov.diagonal().cwiseMax(0.0).cwiseSqrt().cwiseQuotient(st->scale);
    }
    out.relative_information = relative_information(ne.H);
    if (out.relative_information < options.degenerate_ratio) {
      out.degenerate = true;
      return out;
    }
    out.x -= ne.H.ldlt().solve(ne.g);
  }
  return out;
}

/// Every parameter's step below the larger of its tolerance and step_sigma_fraction of its
/// formal sigma.
bool step_converged(const Eigen::Vector3d& step, const Eigen::Vector3d& sigma,
                    const CalibrationIcpOptions& options) {
  const Eigen::Vector3d tol =
      Eigen::Vector3d(options.bias_tol_m, options.boresight_tol_rad, options.boresight_tol_rad)
          .cwiseMax(options.step_sigma_fraction * sigma);
  return (step.cwiseAbs().array() < tol.array()).all();
}

/// The final points (exact), their point-to-plane distances and the counts into `result`;
/// returns the paired rows' absolute line-of-sight residuals.
std::vector<double> record_final_pairs(const IcpState& st, CalibrationIcpResult* result) {
  std::vector<double> abs_r;
  for (std::size_t i = 0; i < st.n; ++i) {
    result->points_A[i] = st.points[i];
    if (st.points[i].allFinite()) ++result->num_projected;
    if (st.pair[i] == VoxelPlaneMap::kNoPlane) continue;
    result->point_to_plane_m[i] = st.r0[i] / st.los_factor[i];
    abs_r.push_back(std::abs(st.r0[i]));
  }
  return abs_r;
}

/// The covariances at the final pairs and scale s: the L1 sandwich (covariance_formal) and,
/// with groups, the cluster-robust one (covariance); the sigmas.
void record_covariance(double s, IcpState* st, CalibrationIcpResult* result) {
  const Normal3 sums = sandwich_sums(s, st);
  const Eigen::Matrix3d A_inv = sums.H.inverse();
  const Eigen::Matrix3d unscale = st->scale.cwiseInverse().asDiagonal();
  result->covariance_formal = unscale * (A_inv * sums.B * A_inv) * unscale;
  result->covariance = result->covariance_formal;
  if (st->num_groups > 0) {
    // Cluster-robust sandwich: B over the groups' summed scores, so that an error shared by a
    // group's rows (a frame's range jitter) counts once per group, not once per row.
    std::vector<Eigen::Vector3d> score(st->num_groups, Eigen::Vector3d::Zero());
    for (std::size_t i = 0; i < st->n; ++i) {
      if (st->pair[i] == VoxelPlaneMap::kNoPlane) continue;
      score[st->group_index[i]] += st->weight.psi(st->r0[i]) * st->a[i];
    }
    Eigen::Matrix3d B = Eigen::Matrix3d::Zero();
    for (const Eigen::Vector3d& g : score) B += g * g.transpose();
    result->covariance = unscale * (A_inv * B * A_inv) * unscale;
  }
  result->range_bias_sigma_m = std::sqrt(result->covariance(0, 0));
  result->boresight_sigma_rad = {std::sqrt(result->covariance(1, 1)),
                                 std::sqrt(result->covariance(2, 2))};
}

/// How the iterations ended.
struct Ending {
  bool converged = false;
  bool degenerate = false;
  bool too_few = false;
  double min_relative_information = 1.0;
};

/// One phase's iterations (at most max_iterations searches, counted in result->iterations):
/// place the points, pair them, IRLS in the pairs, until the step is small. The biweight phase
/// fixes its rejection point at its first search: biweight_k times the robust scale of the
/// line-of-sight residuals there (at the L1 answer), so that its objective does not move.
Ending iterate(const Projector& project_at, const VoxelPlaneMap& target,
               const CalibrationIcpOptions& options, int max_iterations, IcpState* st,
               CalibrationIcpResult* result) {
  Ending ending;
  // The biweight phase's relaxation: halved at every step that reverses the previous one.
  double relaxation = 1.0;
  Eigen::Vector3d previous_x = Eigen::Vector3d::Zero();
  for (int iteration = 0; iteration < max_iterations; ++iteration) {
    place_points(project_at, options, st);
    ++result->iterations;
    result->num_correspondences = find_pairs(target, options, st);
    if (result->num_correspondences < options.min_correspondences) {
      ending.too_few = true;
      break;
    }
    if (st->weight.biweight && !(st->weight.c_m > 0.0)) {
      std::vector<double> abs_r = abs_residuals(*st);
      const double s = std::max(kMadToSd * median_in_place(abs_r), 1e-6 * options.weight_floor_m);
      st->weight.c_m = options.biweight_k * s;
    }
    const IrlsStep step = irls_step(options, st);
    ending.min_relative_information = step.relative_information;
    if (step.degenerate) {
      ending.degenerate = true;
      break;
    }
    // A redescending function's solve can overshoot into a 2-cycle with the re-pairing (on the
    // quick preset's GNC-2 strip dx swung by +-1 mdeg, half a sigma, every search): a step
    // against the previous one (scaled, i.e. metres at the surface) halves the relaxation,
    // which ends such a cycle at its midpoint. The L1 phase keeps full steps.
    if (st->weight.biweight && previous_x.dot(step.x) < 0.0) relaxation *= 0.5;
    const Eigen::Vector3d x = relaxation * step.x;
    previous_x = x;
    const Eigen::Vector3d dtheta = x.cwiseQuotient(st->scale);
    st->theta += dtheta;
    if (step_converged(dtheta, step.sigma, options)) {
      ending.converged = true;
      break;
    }
  }
  return ending;
}

/// The status and the message.
void record_status(const Ending& ending, std::size_t n, const CalibrationIcpOptions& options,
                   CalibrationIcpResult* result) {
  const std::string summary = fmt::format(
      "{} of {} pixels paired, median |point-to-plane| {:.3f} m, line-of-sight scale {:.3f} m; "
      "bias {:+.4f} +- "
      "{:.4f} m, boresight [{:+.3f} +- {:.3f}, {:+.3f} +- {:.3f}] mdeg",
      result->num_correspondences, n, result->median_abs_point_to_plane_m, result->residual_scale_m,
      result->range_bias_m, result->range_bias_sigma_m, result->boresight_rad.x() * kRadToMdeg,
      result->boresight_sigma_rad.x() * kRadToMdeg, result->boresight_rad.y() * kRadToMdeg,
      result->boresight_sigma_rad.y() * kRadToMdeg);
  const std::string phases = result->biweight_iterations > 0
                                 ? fmt::format(" ({} L1, {} biweight at {:.3f} m)",
                                               result->iterations - result->biweight_iterations,
                                               result->biweight_iterations, result->biweight_c_m)
                                 : std::string();
  if (ending.degenerate) {
    result->status = CalibrationIcpStatus::kDegenerate;
    result->message = fmt::format(
        "degenerate after {} iterations{}: the terrain and the viewing geometry do not separate "
        "bias and boresight (relative information {:.1e} < {:.1e}); {}",
        result->iterations, phases, ending.min_relative_information, options.degenerate_ratio,
        summary);
  } else if (ending.converged) {
    result->status = CalibrationIcpStatus::kConverged;
    result->message =
        fmt::format("converged after {} iterations{}: {}", result->iterations, phases, summary);
  } else {
    result->status = CalibrationIcpStatus::kMaxIterations;
    result->message = fmt::format(
        "not converged after {} iterations{} (last step above {} m / {} rad and {} of a sigma): "
        "{}",
        result->iterations, phases, options.bias_tol_m, options.boresight_tol_rad,
        options.step_sigma_fraction, summary);
  }
}

}  // namespace

CalibrationIcpResult calibration_icp(const lidar::World& world,
                                     const lidar::InstrumentGeometry& apriori,
                                     const lidar::ModelOptions& model,
                                     const CalibrationIcpRows& rows, const VoxelPlaneMap& target,
                                     const CalibrationIcpOptions& options) {
  check_inputs(rows, options);
  const Projector project_at{world, apriori, model, rows};
  IcpState st = start_state(project_at, rows, target, options);
  const std::size_t n = st.n;
  CalibrationIcpResult result;
  result.points_A.assign(n, Eigen::Vector3d::Constant(kNaN));
  result.point_to_plane_m.assign(n, kNaN);

  // The L1 iterations, then (from their answer) the biweight's.
  Ending ending = iterate(project_at, target, options, options.max_iterations, &st, &result);
  if (!ending.degenerate && !ending.too_few && options.biweight_iterations > 0) {
    const int l1_iterations = result.iterations;
    st.weight.biweight = true;
    ending = iterate(project_at, target, options, options.biweight_iterations, &st, &result);
    result.biweight_iterations = result.iterations - l1_iterations;
    result.biweight_c_m = st.weight.c_m;
  }

  // The final state: points, pairs, residuals and the covariance at the final parameters,
  // exactly re-projected.
  st.points = project_at(st.theta);
  ++st.num_projections;
  result.num_projections = st.num_projections;
  result.num_correspondences = find_pairs(target, options, &st);
  result.range_bias_m = st.theta(0);
  result.boresight_rad = st.theta.tail<2>();
  std::vector<double> abs_r = record_final_pairs(st, &result);
  if (result.num_correspondences < options.min_correspondences) {
    result.status = CalibrationIcpStatus::kTooFewPoints;
    result.message = fmt::format(
        "too few points: {} of {} pixels paired with a plane within {} m after {} iterations "
        "(need {}); check the target's extent and the a-priori geometry",
        result.num_correspondences, n, st.cut_m, result.iterations, options.min_correspondences);
    return result;
  }
  const double mad = median_in_place(abs_r);  // line-of-sight residuals
  {
    std::vector<double> abs_p2p;
    for (std::size_t i = 0; i < n; ++i) {
      if (st.pair[i] != VoxelPlaneMap::kNoPlane)
        abs_p2p.push_back(std::abs(result.point_to_plane_m[i]));
    }
    result.median_abs_point_to_plane_m = median_in_place(abs_p2p);
  }
  // A perfect fit (s = 0) would make psi' infinite: keep s above a small fraction of the floor.
  result.residual_scale_m = std::max(kMadToSd * mad, 1e-6 * options.weight_floor_m);
  record_covariance(result.residual_scale_m, &st, &result);
  record_status(ending, n, options, &result);
  return result;
}

}  // namespace xcal::registration
