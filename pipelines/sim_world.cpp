// Presets, schedule, orbits, attitude and the OD error of the simulated world (docs/simulate.md).
#include "pipelines/sim_world.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "pipelines/sim_limb.hpp"

namespace xcal::pipelines {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kAu_m = 1.495978707e11;
constexpr double kGmSun_m3_s2 = 1.32712440018e20;
constexpr double kObliquityJ2000_rad = 23.4392911 * kPi / 180.0;

// Illustrative osculating elements of Bennu (ecliptic J2000) at kElementsEpoch (mid-2019 ET):
// a, e, i, node and perihelion argument from JPL's SBDB; the mean anomaly puts the body near
// r = a, where it moves at ~28 km/s.
constexpr double kA_m = 1.126391 * kAu_m;
constexpr double kE = 0.203745;
constexpr double kI_rad = 6.0349 * kPi / 180.0;
constexpr double kNode_rad = 2.0609 * kPi / 180.0;
constexpr double kPeri_rad = 66.2231 * kPi / 180.0;
constexpr double kM0_rad = 78.0 * kPi / 180.0;
constexpr double kElementsEpoch_tdb_s = 6.15e8;

}  // namespace

SimPreset sim_preset(const std::string& name) {
  SimPreset p;
  p.name = name;
  if (name == "orbital-b") return p;  // the defaults are the paper's campaign
  if (is_limb_preset(name)) return limb_preset(name);
  if (name == "quick" || name == "hard") {
    p.days = 1;  // GNC-1 then GNC-2 in one short cycle: OLA, GNC-1, OLA, GNC-2, OLA
    p.gnc_periods_per_day = 2;
    p.ola_period_s = 225.0;
    p.ola_duration_s = 45.0;
    p.ola_rate_hz = 1000.0;
    p.ola_line_s = 0.5;
    p.gnc_gap_s = 15.0;
    // 150 s (1500 frames) gives GNC-2 some 50 jump frames: the jump size then has a formal
    // sigma near 0.06 m (frame jitter 0.45 m / sqrt(frames)), well inside the 0.15 m.
    p.gnc_duration_s = 150.0;
    p.ola_records_per_file = 1e9;
    p.truth_global_cells = 160;
    p.campaign_global_cells = 80;
    p.truth_gnc_spacing_m = 0.05;
    p.truth_ola_spacing_m = 0.2;
    p.campaign_tile_spacing_m = 0.25;
    p.max_tile_half_m = 110.0;
    if (name == "hard") {
      // quick's schedule and sampling with the hard conditions (docs/simulate.md).
      p.hard.enabled = true;
      p.flash_frames.beam_subrays_per_axis = 3;
      p.flash_noise.outlier_shape = FlashNoiseModel::OutlierShape::kGamma;
      p.flash_noise.outlier_gamma_shape = 2;
    }
    return p;
  }
  throw std::invalid_argument(
      "simulate: unknown preset '" + name +
      "': must be one of quick, orbital-b, hard, limb-quick, limb-crossing");
}

std::vector<ScanPlan> make_schedule(const SimPreset& preset, double t0_tdb_s) {
  if (preset.limb.enabled) return make_limb_schedule(preset, t0_tdb_s);
  std::vector<ScanPlan> scans;
  int ola_count = 0, index = 0;
  int gnc_count[2] = {0, 0};
  char buf[32];
  auto add_ola = [&](double t) {
    ScanPlan s;
    ++ola_count;
    std::snprintf(buf, sizeof buf, "OLA-%02d", ola_count);
    s.id = buf;
    std::snprintf(buf, sizeof buf, "ola_%02d", ola_count);
    s.stem = buf;
    s.instrument = "OLA";
    s.flash = false;
    s.t_begin_tdb_s = t;
    s.duration_s = preset.ola_duration_s;
    s.rate_hz = preset.ola_rate_hz;
    s.index = index++;
    scans.push_back(s);
  };
  auto add_gnc = [&](int unit, double t) {
    ScanPlan s;
    const int n = ++gnc_count[unit - 1];
    s.id = "GNC-" + std::to_string(unit) + "-" + std::to_string(n);
    s.stem = "gnc" + std::to_string(unit) + "_" + std::to_string(n);
    s.instrument = "GNC-" + std::to_string(unit);
    s.flash = true;
    s.t_begin_tdb_s = t;
    s.duration_s = preset.gnc_duration_s;
    s.rate_hz = preset.flash_frames.frame_rate_hz;
    s.index = index++;
    scans.push_back(s);
  };
  for (int day = 0; day < preset.days; ++day) {
    const double t_day = t0_tdb_s + day * preset.day_offset_s;
    for (int k = 0; k < preset.gnc_periods_per_day; ++k) {
      const double t_ola = t_day + k * preset.ola_period_s;
      add_ola(t_ola);
      // quick: both units on one day (first period GNC-1, second GNC-2).
      const int unit = preset.days == 1 ? 1 + (k % 2) : 1 + (day % 2);
      add_gnc(unit, t_ola + preset.ola_duration_s + preset.gnc_gap_s);
    }
    add_ola(t_day + preset.gnc_periods_per_day * preset.ola_period_s);
  }
  return scans;
}

Eigen::Vector3d OdErrorModel::error_m(double t) const {
  Eigen::Vector3d e = Eigen::Vector3d::Zero();
  for (const Term& term : terms) {
    const double w = 2.0 * kPi / term.period_s;
    for (int a = 0; a < 3; ++a)
      e[a] += term.amplitude_m[a] * std::sin(w * (t - t_ref_tdb_s) + term.phase_rad[a]);
  }
  for (const Step& step : steps)
    if (t > step.t_tdb_s) e += step.dv_m_s * (t - step.t_tdb_s);
  return e;
}

Eigen::Vector3d OdErrorModel::rate_m_s(double t) const {
  Eigen::Vector3d e = Eigen::Vector3d::Zero();
  for (const Term& term : terms) {
    const double w = 2.0 * kPi / term.period_s;
    for (int a = 0; a < 3; ++a)
      e[a] += term.amplitude_m[a] * w * std::cos(w * (t - t_ref_tdb_s) + term.phase_rad[a]);
  }
  for (const Step& step : steps)
    if (t > step.t_tdb_s) e += step.dv_m_s;
  return e;
}

Eigen::Vector3d AttitudeErrorModel::error_urad(double t) const {
  for (std::size_t k = 0; k < segments.size(); ++k) {
    const Segment& seg = segments[k];
    if (k + 1 < segments.size() && t >= seg.t_to_tdb_s) continue;
    return seg.offset_urad + seg.drift_urad * ((t - seg.t_mid_tdb_s) / seg.half_duration_s);
  }
  return Eigen::Vector3d::Zero();
}

double FlashNoiseModel::pixel_sd_m(double intensity_dn) const {
  // Nearly linear fall above the knee (shot noise of bright returns), exponential rise below it
  // (the detector's range estimate degrades fast as the return sinks into the noise floor).
  if (intensity_dn >= sd_knee_dn) {
    const double slope = (sd_at_1300_dn_m - sd_at_400_dn_m) / (sd_linear_end_dn - sd_knee_dn);
    return pixel_sd_scale *
           std::max(sd_floor_m, sd_at_400_dn_m + slope * (intensity_dn - sd_knee_dn));
  }
  return pixel_sd_scale * sd_at_400_dn_m * std::exp((sd_knee_dn - intensity_dn) / sd_efold_dn);
}

lidar::StateSample bennu_heliocentric_state(double t_tdb_s) {
  const double n = std::sqrt(kGmSun_m3_s2 / (kA_m * kA_m * kA_m));
  const double M = kM0_rad + n * (t_tdb_s - kElementsEpoch_tdb_s);
  double E = M;
  for (int i = 0; i < 50; ++i) {  // Newton on Kepler's equation E - e sin E = M
    const double dE = (E - kE * std::sin(E) - M) / (1.0 - kE * std::cos(E));
    E -= dE;
    if (std::abs(dE) < 1e-15) break;
  }
  const double ce = std::cos(E), se = std::sin(E), b = std::sqrt(1.0 - kE * kE);
  const double denom = 1.0 - kE * ce;
  const Eigen::Vector3d r_pf(kA_m * (ce - kE), kA_m * b * se, 0.0);
  const Eigen::Vector3d v_pf(-kA_m * n * se / denom, kA_m * n * b * ce / denom, 0.0);
  // Perifocal -> ecliptic (active rotations by the perihelion argument, inclination, node),
  // then ecliptic -> J2000 equator about +X by the obliquity. lidar::R3(a) is the frame
  // rotation, so the active one is R3(-a).
  const Eigen::Matrix3d R = lidar::R1(-kObliquityJ2000_rad) * lidar::R3(-kNode_rad) *
                            lidar::R1(-kI_rad) * lidar::R3(-kPeri_rad);
  lidar::StateSample s;
  s.t_tdb_s = t_tdb_s;
  s.position_m = R * r_pf;
  s.velocity_m_s = R * v_pf;
  return s;
}

lidar::StateSample TerminatorOrbit::state(double t_tdb_s) const {
  const double n = std::sqrt(gm_m3_s2 / (radius_m * radius_m * radius_m));
  const double th = theta0_rad + n * (t_tdb_s - t_ref_tdb_s);
  lidar::StateSample s;
  s.t_tdb_s = t_tdb_s;
  s.position_m = radius_m * (std::cos(th) * p_N + std::sin(th) * q_N);
  s.velocity_m_s = radius_m * n * (-std::sin(th) * p_N + std::cos(th) * q_N);
  return s;
}

Eigen::Vector4d nadir_attitude_q(const Eigen::Vector3d& r_sc_body_N,
                                 const Eigen::Vector3d& sun_dir_N) {
  const Eigen::Vector3d z = -r_sc_body_N.normalized();
  const Eigen::Vector3d x = (sun_dir_N - sun_dir_N.dot(z) * z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R_N_from_S;
  R_N_from_S.col(0) = x;
  R_N_from_S.col(1) = y;
  R_N_from_S.col(2) = z;
  return lidar::wxyz_from_rotation(R_N_from_S);
}

const lidar::InstrumentGeometry& truth_geometry(const SimulationTruth& t, const std::string& n) {
  if (n == "OLA") return t.instruments.ola_truth;
  if (n == "GNC-1") return t.instruments.gnc1_truth;
  return t.instruments.gnc2_truth;
}

const lidar::InstrumentConfig& config_of(const SimulationTruth& t, const std::string& n) {
  if (n == "OLA") return t.instruments.ola;
  if (n == "GNC-1") return t.instruments.gnc1;
  return t.instruments.gnc2;
}

const FlashNoiseModel& noise_of(const SimulationTruth& t, const std::string& n) {
  return n == "GNC-1" ? t.instruments.gnc1_noise : t.instruments.gnc2_noise;
}

double sd_ddof0(const std::vector<double>& v) {
  double sum = 0.0, n = 0.0;
  for (double x : v)
    if (std::isfinite(x)) sum += x, n += 1.0;
  if (n == 0.0) return std::numeric_limits<double>::quiet_NaN();
  const double mean = sum / n;
  double ss = 0.0;
  for (double x : v)
    if (std::isfinite(x)) ss += (x - mean) * (x - mean);
  return std::sqrt(ss / n);
}

}  // namespace xcal::pipelines
