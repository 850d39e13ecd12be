#include "registration/limb_crossings.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

namespace xcal::registration {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// A frame's count cannot be known better than one pixel (a pixel straddling the edge): the floor
// of the per-frame residual SD, so that a noiseless simulation does not claim zero sigma.
constexpr double kMinCountSd = 1.0;
// Columns of the pointing design whose weighted norm is below this are absent (no crossing
// depends on that parameter at all).
constexpr double kTinyColumnNorm = 1e-300;

}  // namespace

EdgeStep edge_delay_step(const EdgeFrames& frames) {
  EdgeStep s;
  const std::size_t n = frames.n_predicted.size();
  if (frames.n_rate_per_s.size() != n || frames.n_observed.size() != n) {
    s.message = "edge frames: the three series differ in length";
    return s;
  }
  Eigen::Matrix3d N = Eigen::Matrix3d::Zero();
  Eigen::Vector3d g = Eigen::Vector3d::Zero();
  double rate2 = 0.0;
  for (std::size_t f = 0; f < n; ++f) {
    const double r = frames.n_rate_per_s[f], p = frames.n_predicted[f], o = frames.n_observed[f];
    if (!std::isfinite(r) || !std::isfinite(p) || !std::isfinite(o)) continue;
    const Eigen::Vector3d x(1.0, p, -r);
    N += x * x.transpose();
    g += x * o;
    ++s.frames_used;
    if (r != 0.0) {
      ++s.moving_frames;
      rate2 += r * r;
    }
  }
  constexpr int kMinFrames = 4;  // three unknowns and one degree of freedom
  if (s.moving_frames < 2 || s.frames_used < kMinFrames) {
    s.message = fmt::format("{} frames, {} with a moving edge (at least {} and 2 needed)",
                            s.frames_used, s.moving_frames, kMinFrames);
    return s;
  }
  Eigen::FullPivLU<Eigen::Matrix3d> lu(N);
  if (lu.rank() < 3) {
    s.message = "the frames do not tell the edge from the returns' level";
    return s;
  }
  const Eigen::Vector3d b = lu.solve(g);
  const Eigen::Matrix3d cov = lu.inverse();
  s.background = b(0);
  s.gain = b(1);
  if (!(s.gain > 0.0)) {
    s.message =
        fmt::format("returns do not follow the model's pixels on the body (gain {:.3g})", s.gain);
    return s;
  }
  double see = 0.0;
  for (std::size_t f = 0; f < n; ++f) {
    const double r = frames.n_rate_per_s[f], p = frames.n_predicted[f], o = frames.n_observed[f];
    if (!std::isfinite(r) || !std::isfinite(p) || !std::isfinite(o)) continue;
    const double e = o - b(0) - b(1) * p + b(2) * r;
    see += e * e;
  }
  s.rms_residual_px = std::sqrt(see / s.frames_used);
  const double sd = std::max(kMinCountSd, std::sqrt(see / (s.frames_used - 3)));
  s.step_s = b(2) / s.gain;
  const double sigma_fit = sd * std::sqrt(cov(2, 2)) / s.gain;
  const double rms_rate = std::sqrt(rate2 / s.moving_frames);
  const double sigma_quant = 1.0 / (std::sqrt(12.0) * s.gain * rms_rate);
  s.sigma_s = std::hypot(sigma_fit, sigma_quant);
  s.ok = true;
  s.message = "ok";
  return s;
}

std::vector<std::string> LimbPointingOptions::validate() const {
  std::vector<std::string> errors;
  if (!(max_sigma_inflation >= 1.0)) {
    errors.push_back(fmt::format("max_sigma_inflation = {}: must be >= 1", max_sigma_inflation));
  }
  if (!(weak_singular_ratio > 0.0 && weak_singular_ratio < 1.0)) {
    errors.push_back(
        fmt::format("weak_singular_ratio = {}: must be in (0, 1)", weak_singular_ratio));
  }
  return errors;
}

LimbPointingFit fit_limb_pointing(const std::vector<CrossingDelay>& crossings,
                                  const LimbPointingOptions& options) {
  LimbPointingFit fit;
  static const char* kNames[] = {"timing_offset", "boresight_dx", "boresight_dy", "size_offset"};
  const int np = options.fit_apparent_size ? 4 : 3;
  std::vector<const CrossingDelay*> rows;
  for (const auto& c : crossings) {
    if (std::isfinite(c.delay_s) && c.sigma_s > 0.0 && std::isfinite(c.sigma_s) &&
        c.dt_d_param.allFinite()) {
      rows.push_back(&c);
    }
  }
  fit.crossings = static_cast<int>(rows.size());
  if (rows.size() < 2) {
    fit.message = fmt::format("{} crossings with a fitted edge (at least 2 needed)", rows.size());
    return fit;
  }
  const Eigen::Index n = static_cast<Eigen::Index>(rows.size());
  Eigen::MatrixXd A_raw(n, np), C = Eigen::MatrixXd::Zero(n, n);
  Eigen::VectorXd d_raw(n);
  for (Eigen::Index k = 0; k < n; ++k) {
    const CrossingDelay& c = *rows[static_cast<std::size_t>(k)];
    A_raw(k, 0) = 1.0;
    for (int j = 1; j < np; ++j) A_raw(k, j) = c.dt_d_param(j - 1);
    d_raw(k) = c.delay_s;
    C(k, k) = c.sigma_s * c.sigma_s;
    for (Eigen::Index l = 0; l < n; ++l) {
      const CrossingDelay& o = *rows[static_cast<std::size_t>(l)];
      if (c.group >= 0 && o.group == c.group) C(k, l) += c.shared_s * o.shared_s;
    }
  }
  // Whitened by the Cholesky factor of the delays' covariance (diagonal without groups).
  const Eigen::LLT<Eigen::MatrixXd> llt(C);
  Eigen::MatrixXd A = llt.matrixL().solve(A_raw);
  const Eigen::VectorXd b = llt.matrixL().solve(d_raw);
  // Column equilibration: the parameters have different units (s, rad, unit scale), so the
  // singular values are compared on columns of unit norm.
  Eigen::VectorXd scale(np);
  for (int j = 0; j < np; ++j) {
    const double norm = A.col(j).norm();
    scale(j) = norm > kTinyColumnNorm ? 1.0 / norm : 0.0;
    A.col(j) *= scale(j);
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd sv = svd.singularValues();
  const double smax = sv.size() ? sv(0) : 0.0;
  Eigen::VectorXd inv = Eigen::VectorXd::Zero(sv.size());
  int rank = 0;
  for (Eigen::Index i = 0; i < sv.size(); ++i) {
    if (sv(i) > options.weak_singular_ratio * smax) {
      inv(i) = 1.0 / sv(i);
      ++rank;
    }
  }
  const Eigen::MatrixXd V = svd.matrixV();
  const Eigen::VectorXd theta_scaled = V * inv.asDiagonal() * svd.matrixU().transpose() * b;
  Eigen::MatrixXd cov_scaled = V * inv.array().square().matrix().asDiagonal() * V.transpose();
  // A parameter is weak when an unobserved direction (a dropped singular vector) has a share of
  // it: its value is then not determined by the crossings.
  std::vector<bool> weak(np, false);
  for (Eigen::Index i = 0; i < sv.size(); ++i) {
    if (inv(i) != 0.0) continue;
    for (int j = 0; j < np; ++j) {
      if (std::abs(V(j, i)) > std::sqrt(options.weak_singular_ratio)) weak[j] = true;
    }
  }
  const Eigen::MatrixXd info = A.transpose() * A;  // equilibrated: the diagonal is 1 or 0
  for (int j = 0; j < np; ++j) {
    if (scale(j) == 0.0) weak[j] = true;
    // sigma_j / sigma_j(others known) = sqrt(cov_jj info_jj).
    if (std::sqrt(cov_scaled(j, j) * info(j, j)) > options.max_sigma_inflation) weak[j] = true;
  }
  const Eigen::VectorXd resid = b - A * theta_scaled;
  const int dof = static_cast<int>(n) - rank;
  fit.reduced_chi2 = dof > 0 ? resid.squaredNorm() / dof : kNaN;
  if (dof > 0 && fit.reduced_chi2 > 1.0) cov_scaled *= fit.reduced_chi2;
  const Eigen::VectorXd theta = theta_scaled.cwiseProduct(scale);
  const Eigen::VectorXd resid_raw = d_raw - A_raw * theta;
  fit.residual_s.assign(resid_raw.data(), resid_raw.data() + resid_raw.size());
  auto value = [&](int j) { return weak[j] ? kNaN : theta_scaled(j) * scale(j); };
  auto sigma = [&](int j) { return weak[j] ? kNaN : std::sqrt(cov_scaled(j, j)) * scale(j); };
  fit.timing_offset_s = value(0);
  fit.timing_offset_sigma_s = sigma(0);
  fit.boresight_rad = {value(1), value(2)};
  fit.boresight_sigma_rad = {sigma(1), sigma(2)};
  if (np == 4) {
    fit.size_offset = value(3);
    fit.size_offset_sigma = sigma(3);
  }
  for (int j = 0; j < np; ++j) {
    if (weak[j]) fit.weak.push_back(kNames[j]);
  }
  fit.ok = true;
  fit.message = fit.weak.empty()
                    ? "ok"
                    : fmt::format("not observed by these crossings: {}", fmt::join(fit.weak, ", "));
  return fit;
}

RangeWalkFit fit_range_walk(const std::vector<double>& x_m, const std::vector<double>& median_m,
                            const std::vector<double>& sigma_m) {
  RangeWalkFit fit;
  Eigen::Matrix2d N = Eigen::Matrix2d::Zero();
  Eigen::Vector2d g = Eigen::Vector2d::Zero();
  std::vector<std::size_t> used;
  for (std::size_t k = 0; k < x_m.size() && k < median_m.size() && k < sigma_m.size(); ++k) {
    if (!std::isfinite(x_m[k]) || !std::isfinite(median_m[k]) || !(sigma_m[k] > 0.0) ||
        !std::isfinite(sigma_m[k])) {
      continue;
    }
    const Eigen::Vector2d a(1.0 / sigma_m[k], x_m[k] / sigma_m[k]);
    N += a * a.transpose();
    g += a * (median_m[k] / sigma_m[k]);
    used.push_back(k);
  }
  if (used.size() < 2) {
    fit.message = fmt::format("{} incidence bins with data (at least 2 needed)", used.size());
    return fit;
  }
  Eigen::LDLT<Eigen::Matrix2d> ldlt(N);
  if (ldlt.info() != Eigen::Success || !(std::abs(N.determinant()) > 0.0)) {
    fit.message = "the bins' footprints do not differ: the law is not observed";
    return fit;
  }
  const Eigen::Vector2d p = ldlt.solve(g);
  Eigen::Matrix2d cov = N.inverse();
  double chi2 = 0.0;
  for (std::size_t k : used) {
    const double e = (median_m[k] - p(0) - p(1) * x_m[k]) / sigma_m[k];
    chi2 += e * e;
  }
  const int dof = static_cast<int>(used.size()) - 2;
  fit.reduced_chi2 = dof > 0 ? chi2 / dof : kNaN;
  if (dof > 0 && fit.reduced_chi2 > 1.0) cov *= fit.reduced_chi2;
  fit.offset_m = p(0);
  fit.coefficient = p(1);
  fit.offset_sigma_m = std::sqrt(cov(0, 0));
  fit.coefficient_sigma = std::sqrt(cov(1, 1));
  fit.ok = true;
  fit.message = "ok";
  return fit;
}

}  // namespace xcal::registration
