// Calibration ICP: the projection's partials by finite differences at the a-priori parameters,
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

lidar::InstrumentGeometry with_parameters(const lidar::InstrumentGeometry& apriori,
                                          const Eigen::Vector3d& theta) {
  lidar::InstrumentGeometry g = apriori;
  g.range_bias_m = theta(0);
  g.boresight_rad = theta.tail<2>();
  return g;
}

std::vector<Eigen::Vector3d> project(const lidar::World& world,
                                     const lidar::InstrumentGeometry& apriori,
                                     const lidar::ModelOptions& model,
                                     const CalibrationIcpRows& rows, const Eigen::Vector3d& theta) {
  const auto projected = lidar::project_ranges(world, with_parameters(apriori, theta), rows.t_tdb_s,
                                               rows.los_L, rows.range_m, model);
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
  positive("bias_step_m", bias_step_m);
  positive("reproject_bias_m", reproject_bias_m);
  if (!(min_cos_incidence > 0.0 && min_cos_incidence < 1.0)) {
    errors.push_back(fmt::format("min_cos_incidence = {}: must be in (0, 1)", min_cos_incidence));
  }
  positive("reproject_rad", reproject_rad);
  positive("boresight_step_rad", boresight_step_rad);
  if (max_iterations < 1) {
    errors.push_back(fmt::format("max_iterations = {}: must be >= 1", max_iterations));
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

CalibrationIcpResult calibration_icp(const lidar::World& world,
                                     const lidar::InstrumentGeometry& apriori,
                                     const lidar::ModelOptions& model,
                                     const CalibrationIcpRows& rows, const VoxelPlaneMap& target,
                                     const CalibrationIcpOptions& options) {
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
  // Dense group indices (in the order of the sorted ids).
  std::vector<std::uint32_t> group_index(rows.group.size());
  std::size_t num_groups = 0;
  if (!rows.group.empty()) {
    std::vector<std::uint32_t> ids = rows.group;
    std::sort(ids.begin(), ids.end());
    ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
    num_groups = ids.size();
    for (std::size_t i = 0; i < n; ++i) {
      group_index[i] = static_cast<std::uint32_t>(
          std::lower_bound(ids.begin(), ids.end(), rows.group[i]) - ids.begin());
    }
  }
  CalibrationIcpResult result;
  result.points_A.assign(n, Eigen::Vector3d::Constant(kNaN));
  result.point_to_plane_m.assign(n, kNaN);

  // The parameters' scale for the solve: angles times the mean range are metres at the surface,
  // so that the 3x3 normal matrix is well conditioned and its eigenvalues compare.
  double range_sum = 0.0;
  std::size_t range_n = 0;
  for (double r : rows.range_m) {
    if (std::isfinite(r) && r > 0.0) {
      range_sum += r;
      ++range_n;
    }
  }
  const double range_scale_m = range_n ? range_sum / static_cast<double>(range_n) : 1.0;
  const Eigen::Vector3d scale(1.0, range_scale_m, range_scale_m);

  Eigen::Vector3d theta(apriori.range_bias_m, apriori.boresight_rad.x(), apriori.boresight_rad.y());
  std::vector<Eigen::Vector3d> projected = project(world, apriori, model, rows, theta);
  std::vector<Eigen::Vector3d> points = projected;
  Eigen::Vector3d theta_projected = theta;
  result.num_projections = 4;  // the start and the three partials
  // d point / d theta per row (columns bias, dx, dy), by forward differences at the start.
  std::vector<Eigen::Matrix3d> jacobian(n, Eigen::Matrix3d::Constant(kNaN));
  {
    const Eigen::Vector3d steps(options.bias_step_m, options.boresight_step_rad,
                                options.boresight_step_rad);
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d theta_k = theta;
      theta_k(k) += steps(k);
      const std::vector<Eigen::Vector3d> moved = project(world, apriori, model, rows, theta_k);
      for (std::size_t i = 0; i < n; ++i) {
        jacobian[i].col(k) = (moved[i] - projected[i]) / steps(k);
      }
    }
  }

  // Every sample within one cell along the view direction is in the 27 cells around a point,
  // so with the cut at most that the cut is symmetric above and below the surface (a wider one
  // would reach 2 cells on one side and 1 on the other: a biased median).
  const double cut_m = std::min(options.max_correspondence_m, target.cell_along_m());
  const std::size_t num_chunks = (n + kChunk - 1) / kChunk;
  std::vector<std::uint32_t> pair(n, VoxelPlaneMap::kNoPlane);
  std::vector<double> r0(n, kNaN);          // n . (p - c) / |n . u| at the iteration's parameters
  std::vector<double> los_factor(n, kNaN);  // 1 / |n . u|
  std::vector<Eigen::Vector3d> a(n);        // n^T dp/dtheta, scaled columns
  std::vector<Normal3> partial(num_chunks);
  std::vector<double> abs_r;
  abs_r.reserve(n);

  // Pairs and linearisation at the current points; returns the number of pairs.
  auto search = [&]() {
    std::vector<std::size_t> counts(num_chunks, 0);
    for_each_chunk(n, [&](std::size_t c, std::size_t begin, std::size_t end) {
      std::size_t count = 0;
      for (std::size_t i = begin; i < end; ++i) {
        pair[i] = VoxelPlaneMap::kNoPlane;
        r0[i] = kNaN;
        if (!points[i].allFinite() || !jacobian[i].allFinite()) continue;
        // The sample nearest the pixel's line of sight through its point (d point / d bias is
        // that line, backwards): the noise moves the point along it, not along the normal.
        const VoxelPlaneMap::Match m =
            target.under(points[i], jacobian[i].col(0).normalized(), cut_m);
        if (m.plane == VoxelPlaneMap::kNoPlane) continue;
        const VoxelPlane& plane = target.planes()[m.plane];
        // |n . u|: d point / d bias is the line of sight backwards (unit), so the pixel's noise
        // along the normal is its range noise times this. Dividing by it makes the residual
        // the line-of-sight one, of the same noise for every pixel (the L1 fit and its single
        // scale then weight steep facets, where the boresight shows, as they deserve).
        const double cos_incidence = std::abs(plane.normal_A.dot(jacobian[i].col(0)));
        if (cos_incidence < options.min_cos_incidence) continue;
        pair[i] = m.plane;
        los_factor[i] = 1.0 / cos_incidence;
        r0[i] = plane.normal_A.dot(points[i] - plane.centroid_A) * los_factor[i];
        a[i] = (jacobian[i].transpose() * plane.normal_A).cwiseQuotient(scale) * los_factor[i];
        ++count;
      }
      counts[c] = count;
    });
    std::size_t total = 0;
    for (std::size_t c : counts) total += c;
    return total;
  };
  // Normal equations of the residuals r0 + a . x (x the scaled step) with the L1 weights, or
  // (sandwich) A = sum psi' a a^T and B = sum psi^2 a a^T at scale s.
  auto accumulate = [&](const Eigen::Vector3d& x, bool sandwich, double s) {
    for_each_chunk(n, [&](std::size_t c, std::size_t begin, std::size_t end) {
      Normal3 part;
      for (std::size_t i = begin; i < end; ++i) {
        if (pair[i] == VoxelPlaneMap::kNoPlane) continue;
        const double r = r0[i] + a[i].dot(x);
        const double floor_r = std::max(std::abs(r), options.weight_floor_m);
        if (sandwich) {
          const double psi = r / floor_r;
          part.H += (kTwoPhi0 / s) * a[i] * a[i].transpose();
          part.B += psi * psi * a[i] * a[i].transpose();
        } else {
          const double w = 1.0 / floor_r;
          part.H += w * a[i] * a[i].transpose();
          part.g += w * r * a[i];
          part.B += a[i] * a[i].transpose();
        }
        ++part.count;
      }
      partial[c] = part;
    });
    Normal3 total;
    for (const Normal3& part : partial) {  // chunk order: thread-count independent
      total.H += part.H;
      total.g += part.g;
      total.B += part.B;
      total.count += part.count;
    }
    return total;
  };
  auto relative_information = [](const Eigen::Matrix3d& H) {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(0.5 * (H + H.transpose()));
    const double max_ev = eig.eigenvalues().maxCoeff();
    return max_ev > 0.0 ? eig.eigenvalues().minCoeff() / max_ev : 0.0;
  };

  bool converged = false;
  bool degenerate = false;
  double min_relative_information = 1.0;
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    // Exact re-projection once the parameters are far from the last one; in between the
    // linearisation, whose neglected term rho |d theta|^2 / 2 is 0.08 mm at 0.5 mrad and 650 m.
    const Eigen::Vector3d moved = theta - theta_projected;
    if (std::abs(moved(0)) > options.reproject_bias_m ||
        moved.tail<2>().cwiseAbs().maxCoeff() > options.reproject_rad) {
      projected = project(world, apriori, model, rows, theta);
      theta_projected = theta;
      ++result.num_projections;
    }
    const Eigen::Vector3d offset = theta - theta_projected;
    for_each_chunk(n, [&](std::size_t, std::size_t begin, std::size_t end) {
      for (std::size_t i = begin; i < end; ++i) points[i] = projected[i] + jacobian[i] * offset;
    });
    result.iterations = iteration + 1;
    result.num_correspondences = search();
    if (result.num_correspondences < options.min_correspondences) break;
    Eigen::Vector3d x = Eigen::Vector3d::Zero();
    Eigen::Vector3d sigma = Eigen::Vector3d::Zero();  // formal, (pi/2) s^2 (J^T J)^-1, unscaled
    for (int pass = 0; pass < options.reweighting_passes; ++pass) {
      const Normal3 ne = accumulate(x, false, 1.0);
      if (pass == 0) {
        abs_r.clear();
        for (std::size_t i = 0; i < n; ++i) {
          if (pair[i] != VoxelPlaneMap::kNoPlane) abs_r.push_back(std::abs(r0[i]));
        }
        const double s = kMadToSd * median_in_place(abs_r);
        const Eigen::Matrix3d cov = (0.5 * lidar::kPi * s * s) * ne.B.inverse();
        sigma = cov.diagonal().cwiseMax(0.0).cwiseSqrt().cwiseQuotient(scale);
      }
      min_relative_information = relative_information(ne.H);
      if (min_relative_information < options.degenerate_ratio) {
        degenerate = true;
        break;
      }
      x -= ne.H.ldlt().solve(ne.g);
    }
    if (degenerate) break;
    const Eigen::Vector3d step = x.cwiseQuotient(scale);
    theta += step;
    const Eigen::Vector3d tol =
        Eigen::Vector3d(options.bias_tol_m, options.boresight_tol_rad, options.boresight_tol_rad)
            .cwiseMax(options.step_sigma_fraction * sigma);
    if ((step.cwiseAbs().array() < tol.array()).all()) {
      converged = true;
      break;
    }
  }

  // The final state: points, pairs, residuals and the covariance at the final parameters,
  // exactly re-projected.
  points = project(world, apriori, model, rows, theta);
  ++result.num_projections;
  result.num_correspondences = search();
  result.range_bias_m = theta(0);
  result.boresight_rad = theta.tail<2>();
  abs_r.clear();
  for (std::size_t i = 0; i < n; ++i) {
    result.points_A[i] = points[i];
    if (points[i].allFinite()) ++result.num_projected;
    if (pair[i] == VoxelPlaneMap::kNoPlane) continue;
    result.point_to_plane_m[i] = r0[i] / los_factor[i];
    abs_r.push_back(std::abs(r0[i]));
  }
  if (result.num_correspondences < options.min_correspondences) {
    result.status = CalibrationIcpStatus::kTooFewPoints;
    result.message = fmt::format(
        "too few points: {} of {} pixels paired with a plane within {} m after {} iterations "
        "(need {}); check the target's extent and the a-priori geometry",
        result.num_correspondences, n, cut_m, result.iterations, options.min_correspondences);
    return result;
  }
  const double mad = median_in_place(abs_r);  // line-of-sight residuals
  {
    std::vector<double> abs_p2p;
    for (std::size_t i = 0; i < n; ++i) {
      if (pair[i] != VoxelPlaneMap::kNoPlane)
        abs_p2p.push_back(std::abs(result.point_to_plane_m[i]));
    }
    result.median_abs_point_to_plane_m = median_in_place(abs_p2p);
  }
  // A perfect fit (s = 0) would make psi' infinite: keep s above a small fraction of the floor.
  const double s = std::max(kMadToSd * mad, 1e-6 * options.weight_floor_m);
  result.residual_scale_m = s;
  const Normal3 sums = accumulate(Eigen::Vector3d::Zero(), true, s);
  const Eigen::Matrix3d A_inv = sums.H.inverse();
  const Eigen::Matrix3d unscale = scale.cwiseInverse().asDiagonal();
  result.covariance_formal = unscale * (A_inv * sums.B * A_inv) * unscale;
  result.covariance = result.covariance_formal;
  if (!rows.group.empty()) {
    // Cluster-robust sandwich: B over the groups' summed scores, so that an error shared by a
    // group's rows (a frame's range jitter) counts once per group, not once per row.
    std::vector<Eigen::Vector3d> score(num_groups, Eigen::Vector3d::Zero());
    for (std::size_t i = 0; i < n; ++i) {
      if (pair[i] == VoxelPlaneMap::kNoPlane) continue;
      const double psi = r0[i] / std::max(std::abs(r0[i]), options.weight_floor_m);
      score[group_index[i]] += psi * a[i];
    }
    Eigen::Matrix3d B = Eigen::Matrix3d::Zero();
    for (const Eigen::Vector3d& g : score) B += g * g.transpose();
    result.covariance = unscale * (A_inv * B * A_inv) * unscale;
  }
  result.range_bias_sigma_m = std::sqrt(result.covariance(0, 0));
  result.boresight_sigma_rad = {std::sqrt(result.covariance(1, 1)),
                                std::sqrt(result.covariance(2, 2))};

  const std::string summary = fmt::format(
      "{} of {} pixels paired, median |point-to-plane| {:.3f} m, line-of-sight scale {:.3f} m; "
      "bias {:+.4f} +- "
      "{:.4f} m, boresight [{:+.3f} +- {:.3f}, {:+.3f} +- {:.3f}] mdeg",
      result.num_correspondences, n, result.median_abs_point_to_plane_m, s, result.range_bias_m,
      result.range_bias_sigma_m, result.boresight_rad.x() * kRadToMdeg,
      result.boresight_sigma_rad.x() * kRadToMdeg, result.boresight_rad.y() * kRadToMdeg,
      result.boresight_sigma_rad.y() * kRadToMdeg);
  if (degenerate) {
    result.status = CalibrationIcpStatus::kDegenerate;
    result.message = fmt::format(
        "degenerate after {} iterations: the terrain and the viewing geometry do not separate "
        "bias and boresight (relative information {:.1e} < {:.1e}); {}",
        result.iterations, min_relative_information, options.degenerate_ratio, summary);
  } else if (converged) {
    result.status = CalibrationIcpStatus::kConverged;
    result.message = fmt::format("converged after {} iterations: {}", result.iterations, summary);
  } else {
    result.status = CalibrationIcpStatus::kMaxIterations;
    result.message = fmt::format(
        "not converged after {} iterations (last step above {} m / {} rad and {} of a sigma): {}",
        result.iterations, options.bias_tol_m, options.boresight_tol_rad,
        options.step_sigma_fraction, summary);
  }
  return result;
}

}  // namespace xcal::registration
