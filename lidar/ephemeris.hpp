// Ephemeris (cubic Hermite) and attitude (slerp) tables of docs/formats.md, with the CSV readers
// and writers. Epochs are evaluated as (t_tdb_s, dt_s) pairs so that a light time dt_s is never
// added into an absolute epoch, and displacements are formed from the polynomial itself, never
// as a difference of two absolute (SSB, ~1.5e11 m) positions.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <vector>

namespace xcal::lidar {

struct StateSample {
  double t_tdb_s = 0.0;
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d velocity_m_s = Eigen::Vector3d::Zero();
};

struct State {
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d velocity_m_s = Eigen::Vector3d::Zero();
};

/// An open interval (begin, end) between two consecutive samples of a table that the table's
/// source does not cover (a gap between SPK segments or CK interpolation intervals): an epoch
/// inside it is not covered, and nothing is interpolated across it.
struct CoverageGap {
  double begin_tdb_s = 0.0;
  double end_tdb_s = 0.0;
};

/// Checks gaps against sample epochs: each gap's ends are two consecutive samples' epochs, gaps
/// sorted. Throws std::invalid_argument naming the table and the first bad gap.
void check_gaps(const std::vector<double>& sample_times_s, const std::vector<CoverageGap>& gaps,
                const char* table);

/// Cubic Hermite interpolation of position from the samples' positions and velocities; the
/// velocity is the derivative of that interpolant. Invariant: at least two samples, strictly
/// increasing times (the constructor throws std::invalid_argument otherwise).
class EphemerisTable {
 public:
  EphemerisTable() = default;
  explicit EphemerisTable(std::vector<StateSample> samples, std::vector<CoverageGap> gaps = {});

  const std::vector<StateSample>& samples() const { return samples_; }
  const std::vector<CoverageGap>& gaps() const { return gaps_; }
  double t_begin_s() const;
  double t_end_s() const;
  /// True when t_tdb_s + dt_s lies in [t_begin, t_end] (dt_s kept apart from t_tdb_s) and in
  /// no gap.
  bool covers(double t_tdb_s, double dt_s = 0.0) const;
  /// The interval k (samples k and k + 1) that state(t_tdb_s) evaluates: the last sample at or
  /// before t_tdb_s, at most n - 2. The search starts at `hint` (any value: the answer does not
  /// depend on it), so a time-ordered sequence of calls, each given the previous answer, takes
  /// O(1) per call instead of a binary search.
  std::size_t interval(double t_tdb_s, std::size_t hint = 0) const;

  /// State at t_tdb_s + dt_s. Precondition: covers(t_tdb_s, dt_s).
  State state(double t_tdb_s, double dt_s = 0.0) const;
  /// P(t + dt_b_s) - P(t + dt_a_s), computed from the interpolant's increments (exact to
  /// relative double precision of the displacement, not of the absolute position).
  Eigen::Vector3d displacement(double t_tdb_s, double dt_a_s, double dt_b_s) const;

 private:
  std::vector<StateSample> samples_;
  std::vector<CoverageGap> gaps_;
};

struct AttitudeSample {
  double t_tdb_s = 0.0;
  Eigen::Vector4d q_wxyz = Eigen::Vector4d(1, 0, 0, 0);  ///< q_S_to_N
};

/// The attitude at one epoch with the rate its table interval turns at.
struct AttitudeState {
  Eigen::Matrix3d R_N_from_S = Eigen::Matrix3d::Identity();
  /// Slerp turns at a constant rate between two samples (q(f) = q_k (q_k^-1 q_k+1)^f), so
  /// R_N_from_S(t + dt) = R_N_from_S(t) exp([omega_S_rad_s dt]x) while t + dt stays in the
  /// interval: S axes, rad/s.
  Eigen::Vector3d omega_S_rad_s = Eigen::Vector3d::Zero();
  std::size_t interval = 0;  ///< k: the samples k and k + 1
  double s_s = 0.0;          ///< t - t_k
  double h_s = 0.0;          ///< t_k+1 - t_k
};

/// Spherical linear interpolation of q_S_to_N with sign continuity enforced at construction
/// (each sample's sign flipped, if need be, to the hemisphere of its predecessor).
class AttitudeTable {
 public:
  AttitudeTable() = default;
  explicit AttitudeTable(std::vector<AttitudeSample> samples, std::vector<CoverageGap> gaps = {});

  const std::vector<AttitudeSample>& samples() const { return samples_; }
  const std::vector<CoverageGap>& gaps() const { return gaps_; }
  double t_begin_s() const;
  double t_end_s() const;
  bool covers(double t_tdb_s, double dt_s = 0.0) const;
  /// As EphemerisTable::interval: the interval R_N_from_S(t_tdb_s) uses, searched from `hint`.
  std::size_t interval(double t_tdb_s, std::size_t hint = 0) const;

  /// T_N^S... the rotation S -> N (v_N = R v_S) at t_tdb_s + dt_s.
  Eigen::Matrix3d R_N_from_S(double t_tdb_s, double dt_s = 0.0) const;
  Eigen::Vector4d q_S_to_N(double t_tdb_s, double dt_s = 0.0) const;
  /// R_N_from_S(t_tdb_s) (bitwise) with its interval's rate, the interval searched from `hint`
  /// (see EphemerisTable::interval). Throws std::out_of_range unless covers(t_tdb_s).
  AttitudeState state(double t_tdb_s, std::size_t hint = 0) const;

 private:
  // Per interval, computed at construction: the slerp half-angle theta (q_k . q_k+1 = cos
  // theta) and the rate.
  struct Arc {
    double theta_rad = 0.0;
    Eigen::Vector3d omega_S_rad_s = Eigen::Vector3d::Zero();
  };
  std::vector<AttitudeSample> samples_;
  std::vector<Arc> arcs_;
  std::vector<CoverageGap> gaps_;
};

/// Readers: `t_tdb_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s` and `t_tdb_s,qw,qx,qy,qz`. `#` starts a
/// comment line; the first non-comment line is the header. A field that is not a number, a
/// wrong column count, a time that does not increase, a header that is not the expected one or
/// a quaternion whose norm differs from 1 by more than 1e-6 throws InputError naming the file
/// and the 1-based physical line.
EphemerisTable read_ephemeris_csv(const std::string& path);
AttitudeTable read_attitude_csv(const std::string& path);

/// Writers (17 significant digits, so that a round trip is exact). Written whole: a temporary
/// file, then rename. `comment` lines are written first, each prefixed with "# ".
void write_ephemeris_csv(const std::string& path, const std::vector<StateSample>& samples,
                         const std::vector<std::string>& comment = {});
void write_attitude_csv(const std::string& path, const std::vector<AttitudeSample>& samples,
                        const std::vector<std::string>& comment = {});

}  // namespace xcal::lidar
