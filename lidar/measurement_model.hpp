// The two measurement models of docs/conventions.md (eqs. 1-11 of the cross-calibration paper): the
// ray-traced surface-intercept model (t_e, u_L, DTM -> computed range) and the point-cloud
// projection model (t_e, u_L, observed range -> surface point), both in TDB with the SSB as
// origin, with light time on both legs and aberration, and no constant-velocity shortcut.
// Precision rules (docs/conventions.md): light times are carried as offsets from t_e (never t_e +
// tau as one double) and all vectors are body-relative (the body's motion over tau comes from
// EphemerisTable::displacement; no two absolute SSB positions are ever subtracted).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "lidar/aberration.hpp"
#include "lidar/shots.hpp"
#include "lidar/surface.hpp"
#include "lidar/world.hpp"

namespace xcal::lidar {

/// Settings of both models.
struct ModelOptions {
  /// Aberration of the outgoing direction; kNone for diagnostics only.
  Aberration aberration = Aberration::kRelativistic;
  /// Both light-time iterations stop when a step changes the light time by less than this
  /// (1e-12 s = 0.3 mm of light travel). Must be > 0 and finite.
  double tolerance_s = 1e-12;
  /// Iterations allowed per leg before the shot is kNotConverged. Must be in [1, 1000].
  int max_iterations = 10;
  /// Whether compute_range(s) fills RangeResult's boresight partials (d_range_d_dx/dy). Off,
  /// they stay NaN and the aberration Jacobian and the perturbation of both legs are skipped;
  /// everything else (range, light times, intercept, casts, iterations) is bitwise the same.
  /// The projection model has no partials and ignores it.
  bool compute_partials = true;
  /// One message per broken rule, e.g. "tolerance_s = -1: must be > 0 and finite".
  std::vector<std::string> validate() const;
};

/// The ray-traced model's answer for one shot. Unless status is kValid the numbers are NaN
/// (point, normal, range, light times, partials) and mesh is -1: never a made-up value.
struct RangeResult {
  ShotStatus status = ShotStatus::kNotConverged;
  double range_m = std::numeric_limits<double>::quiet_NaN();     ///< computed range (eq. 11)
  double tau_down_s = std::numeric_limits<double>::quiet_NaN();  ///< t_i - t_e
  double tau_up_s = std::numeric_limits<double>::quiet_NaN();    ///< t_d - t_i
  Eigen::Vector3d point_A = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d normal_A = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  int mesh = -1;            ///< mesh of the intercept (priority order)
  std::uint32_t facet = 0;  ///< facet of the intercept in that mesh
  int casts = 0;            ///< full ray casts (SurfaceIntersector::intersect)
  int iterations = 0;       ///< down-leg + up-leg fixed-point iterations
  double d_range_d_bias = 1.0;
  /// Partials of range_m with respect to the boresight angles (dx, dy) at the instrument's
  /// current boresight_rad: first-order perturbation of both light-time legs on the plane of
  /// the hit facet (moving with the body), analytic (see docs/models.md). NaN when
  /// ModelOptions::compute_partials is false.
  double d_range_d_dx_m_per_rad = std::numeric_limits<double>::quiet_NaN();
  double d_range_d_dy_m_per_rad = std::numeric_limits<double>::quiet_NaN();
};

/// Ray-traced surface-intercept model for a shot fired at t_emit_tdb_s along los_L (unit, L
/// frame, nominal mounting; the instrument's boresight correction is applied here).
/// Status: kValid; kOutsideEphemeris when an ephemeris or the attitude does not cover t_e..t_d;
/// kOffDtm when the ray misses every mesh; kNotConverged when a leg does not converge within
/// options.max_iterations. Throws std::invalid_argument when options.validate() is not empty.
RangeResult compute_range(const World& world, const InstrumentGeometry& instrument,
                          const SurfaceIntersector& surface, double t_emit_tdb_s,
                          const Eigen::Vector3d& los_L, const ModelOptions& options = {});

/// The projection model's answer for one shot. Unless status is kValid the numbers are NaN.
struct ProjectionResult {
  ShotStatus status = ShotStatus::kNotConverged;
  Eigen::Vector3d point_A = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double tau_down_s = std::numeric_limits<double>::quiet_NaN();  ///< t_i - t_e
  int iterations = 0;  ///< iterations of RTLT = 2 (rho - b_L) / c - delta_clock(RTLT)
};

/// Point-cloud projection model: the surface point (A frame at t_i, metres, unscaled) that
/// explains the observed range_m. Status: kValid; kBadValue when range_m is not finite or
/// range_m - b_L <= 0; kOutsideEphemeris; kNotConverged. No DTM is used.
/// Throws std::invalid_argument when options.validate() is not empty.
ProjectionResult project_range(const World& world, const InstrumentGeometry& instrument,
                               double t_emit_tdb_s, const Eigen::Vector3d& los_L, double range_m,
                               const ModelOptions& options = {});

/// Batches (TBB parallel_for; results by index, independent of the thread count). The vectors
/// must have equal sizes (std::invalid_argument otherwise).
std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface,
                                        const std::vector<double>& t_emit_tdb_s,
                                        const std::vector<Eigen::Vector3d>& los_L,
                                        const ModelOptions& options = {});
/// compute_ranges with a guess of each shot's range (the measured range, or an earlier model
/// range; NaN or <= 0: none). Where every shot of a chunk of 64 consecutive shots has a guess,
/// their first rays are known before any is traced and go to the surface together
/// (SurfaceIntersector::intersect_block: Embree ray streams, coherent for a flash frame's row);
/// elsewhere each shot starts from the previous shot's light time. The results are those of
/// compute_ranges to the iteration tolerance: any guess converges to the same fixed point.
std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface,
                                        const std::vector<double>& t_emit_tdb_s,
                                        const std::vector<Eigen::Vector3d>& los_L,
                                        const std::vector<double>& range_guess_m,
                                        const ModelOptions& options = {});
/// The ranges of earlier results (NaN where a shot was rejected): the range_guess_m of a later
/// compute_ranges over the same shots.
std::vector<double> model_ranges_m(const std::vector<RangeResult>& results);
std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const std::vector<double>& t_emit_tdb_s,
                                             const std::vector<Eigen::Vector3d>& los_L,
                                             const std::vector<double>& range_m,
                                             const ModelOptions& options = {});
/// project_ranges and, per shot, d point_A / d (range_bias_m, boresight dx, dy): the columns in m
/// per m and m per rad, by first-order perturbation of the converged light-time solution (the
/// body's turn and motion over the change of tau_d included; docs/models.md); NaN where a shot
/// is not kValid. std::invalid_argument when d_point_A_d_theta is null.
std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const std::vector<double>& t_emit_tdb_s,
                                             const std::vector<Eigen::Vector3d>& los_L,
                                             const std::vector<double>& range_m,
                                             std::vector<Eigen::Matrix3d>* d_point_A_d_theta,
                                             const ModelOptions& options = {});

/// Batches over a shot table: a shot whose status is not kValid is not modelled and its result
/// carries that status (all numbers NaN). compute_ranges takes the measured ranges as guesses
/// (ray streams, as the overload with range_guess_m).
std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface, const ShotTable& shots,
                                        const ModelOptions& options = {});
std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const ShotTable& shots,
                                             const ModelOptions& options = {});

}  // namespace xcal::lidar
