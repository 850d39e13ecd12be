// `xcal simulate`: builds the simulated world (sim_world), the truth terrain and the campaign
// DTM (dtm/terrain), simulates every OLA shot and GNC pixel with the project's ray-traced model
// against the truth meshes, adds the documented noise, and writes the campaign and truth.json
// (docs/simulate.md). Random numbers are drawn per shot (counter-based) or per frame
// (std::mt19937_64 seeded by scan and frame), so results do not depend on the thread count.
#include "pipelines/simulate.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <stdexcept>

#include "dtm/mesh_io.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/io_util.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/spice/dsk_writer.hpp"
#include "lidar/telemetry.hpp"
#include "lidar/time.hpp"
#include "pipelines/sim_limb.hpp"
#include "pipelines/sim_random.hpp"
#include "pipelines/sim_spice.hpp"
#include "pipelines/sim_world.hpp"

namespace xcal::pipelines {
namespace {

using sim_random::mix;
using sim_random::normal;
using sim_random::splitmix64;
using sim_random::uniform01;

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
constexpr double kPi = 3.14159265358979323846;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr std::size_t kOlaShotGrain = 2048;  // OLA shots per parallel task
constexpr std::size_t kGncFrameGrain = 8;    // GNC frames per parallel task
constexpr int kMaxGammaShape = 8;            // largest gamma shape of the outlier draws

// ----------------------------------------------------------------------------------------------
// Random numbers (seeds, uniform and normal draws: pipelines/sim_random.hpp).

// A tiny counter-based generator for per-shot draws (one per OLA shot: constructing an
// mt19937_64 per shot would cost more than the shot).
class ShotRng {
 public:
  explicit ShotRng(std::uint64_t seed) : state_(seed) {}
  double uniform() {  // [0, 1)
    state_ += 0x9E3779B97F4A7C15ULL;
    std::uint64_t z = state_;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    z ^= z >> 31;
    return static_cast<double>(z >> 11) * 0x1.0p-53;
  }
  double normal() {  // Box-Muller, one value per call
    const double u1 = uniform() + 0x1.0p-54, u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }

 private:
  std::uint64_t state_;
};

// Portable draws from an mt19937_64 (no library-specific distribution algorithms, so the
// campaign is the same with any standard library).
double uniform(std::mt19937_64& g, double lo, double hi) { return lo + (hi - lo) * uniform01(g); }
double sign(std::mt19937_64& g) { return uniform01(g) < 0.5 ? -1.0 : 1.0; }

// ----------------------------------------------------------------------------------------------
// Progress on stderr, only on a terminal.

class Progress {
 public:
  explicit Progress(bool enabled) : enabled_(enabled && ::isatty(2)) {}
  ~Progress() { finish(); }
  void stage(const std::string& what) {
    if (!enabled_) return;
    std::lock_guard<std::mutex> lock(mutex_);
    what_ = what;
    stage_start_ = Clock::now();
    std::fprintf(stderr, "\r\033[Ksimulate: %s", what_.c_str());
    std::fflush(stderr);
    open_ = true;
  }
  void fraction(double f) {
    if (!enabled_) return;
    const auto now = Clock::now();
    std::lock_guard<std::mutex> lock(mutex_);
    if (now - last_ < std::chrono::milliseconds(200)) return;
    last_ = now;
    // The time left of this stage at its mean rate so far.
    const double elapsed = std::chrono::duration<double>(now - stage_start_).count();
    if (f > 0.0 && f < 1.0) {
      std::fprintf(stderr, "\r\033[Ksimulate: %s %3.0f%%, about %.0f s left", what_.c_str(),
                   100.0 * f, elapsed * (1.0 - f) / f);
    } else {
      std::fprintf(stderr, "\r\033[Ksimulate: %s %3.0f%%", what_.c_str(), 100.0 * f);
    }
    std::fflush(stderr);
  }
  void finish() {
    if (!enabled_ || !open_) return;
    std::fprintf(stderr, "\r\033[K");
    std::fflush(stderr);
    open_ = false;
  }

 private:
  bool enabled_;
  bool open_ = false;
  std::string what_;
  std::mutex mutex_;
  Clock::time_point last_{};
  Clock::time_point stage_start_{};
};

// ----------------------------------------------------------------------------------------------
// Helpers.

double et_of_utc(const std::string& utc) { return lidar::utc_to_tdb_s(lidar::parse_utc(utc)); }

// "yyyy-dddThh:mm:ss.ssssss" (day of year) from the project's calendar formatter.
std::string utc_day_of_year(double t_tdb_s) {
  const std::string iso = lidar::format_utc(lidar::tdb_s_to_utc(t_tdb_s), 6);
  const int year = std::stoi(iso.substr(0, 4)), month = std::stoi(iso.substr(5, 2)),
            day = std::stoi(iso.substr(8, 2));
  static const int kCum[12] = {0, 31, 59, 90, 120, 151, 181, 212, 243, 273, 304, 334};
  const bool leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
  const int doy = kCum[month - 1] + day + (leap && month > 2 ? 1 : 0);
  char buf[40];
  std::snprintf(buf, sizeof buf, "%04d-%03d%s", year, doy, iso.substr(10).c_str());
  return buf;
}

// Spacecraft clock string "1/SSSSSSSSSS.TTTTT" (ticks of 1/65536 s) and its tick count.
void sclk_of(double t_tdb_s, std::string* met, double* ticks) {
  const double s = std::floor(t_tdb_s);
  int frac = static_cast<int>(std::floor((t_tdb_s - s) * 65536.0));
  frac = std::clamp(frac, 0, 65535);
  char buf[40];
  std::snprintf(buf, sizeof buf, "1/%010lld.%05d", static_cast<long long>(s), frac);
  *met = buf;
  *ticks = s * 65536.0 + frac;
}

std::uint64_t file_bytes(const std::string& path) {
  std::error_code ec;
  const auto n = fs::file_size(path, ec);
  return ec ? 0 : static_cast<std::uint64_t>(n);
}

void write_obj_km(const std::string& path, const dtm::TriangleMesh& mesh,
                  const std::vector<std::string>& header) {
  lidar::write_file_atomically(path, [&](std::ostream& out) {
    for (const auto& h : header) out << "# " << h << "\n";
    char buf[96];
    for (const auto& v : mesh.vertices_m) {
      std::snprintf(buf, sizeof buf, "v %.10f %.10f %.10f\n", v.x() / 1000.0, v.y() / 1000.0,
                    v.z() / 1000.0);
      out << buf;
    }
    for (const auto& f : mesh.facets)
      out << "f " << f[0] + 1 << " " << f[1] + 1 << " " << f[2] + 1 << "\n";
  });
}

// ----------------------------------------------------------------------------------------------
// The world: ephemerides, attitude, body, instruments.

// Bennu's IAU rotation (docs/formats.md example).
constexpr double kBennuPoleRaDeg = 86.6388;
constexpr double kBennuPoleDecDeg = -65.1086;
constexpr double kBennuPmW0Deg = 89.6456;
constexpr double kBennuPmRateDegDay = 2010.489449;
constexpr double kMicro = 1e-6;

struct Tables {
  std::vector<lidar::StateSample> body, sc_truth, sc_od;
  std::vector<lidar::AttitudeSample> attitude;          ///< truth
  std::vector<lidar::AttitudeSample> attitude_written;  ///< with the knowledge error (hard)
};

// The tables' time span: the schedule's first and last shot plus a margin, rounded out.
struct TableSpan {
  double t0 = 0.0, t_begin = 0.0, t_end = 0.0;
};

TableSpan plan_schedule(SimulationTruth* truth) {
  const SimPreset& preset = truth->preset;
  const WorldSettings& ws = preset.world;
  TableSpan span;
  span.t0 = et_of_utc(preset.start_utc);
  truth->schedule = make_schedule(preset, span.t0);
  const double t_first = truth->schedule.front().t_begin_tdb_s;
  const double t_last = truth->schedule.back().t_begin_tdb_s + truth->schedule.back().duration_s;
  const double margin = ws.table_margin_s;
  span.t_begin = std::floor((t_first - margin) / ws.table_round_s) * ws.table_round_s;
  span.t_end = std::ceil((t_last + margin) / ws.table_round_s) * ws.table_round_s;
  return span;
}

// Body: Bennu's IAU model, a small shape-frame and cf offset.
void draw_body(lidar::BodyConfig* body, const WorldSettings& ws, std::mt19937_64& g) {
  body->name = "Bennu";
  body->rotation.pole_ra_deg = kBennuPoleRaDeg;
  body->rotation.pole_dec_deg = kBennuPoleDecDeg;
  body->rotation.pm_w0_deg = kBennuPmW0Deg;
  body->rotation.pm_rate_deg_day = kBennuPmRateDegDay;
  const double a = ws.shape_frame_max_mdeg, c = ws.cf_offset_max_m;
  body->shape_frame_ypr_mdeg =
      Eigen::Vector3d(uniform(g, -a, a), uniform(g, -a, a), uniform(g, -a, a));
  body->cf_offset_m = Eigen::Vector3d(uniform(g, -c, c), uniform(g, -c, c), uniform(g, -c, c));
  body->shape_scale = 1.0;
}

// Terminator orbit: normal along the Sun direction at t0 (tilted toward the pole), starting at
// a southern mid-latitude so that the periods see the mid-latitudes and the ridge.
TerminatorOrbit draw_orbit(const lidar::BodyConfig& body, const WorldSettings& ws, double t0,
                           std::mt19937_64& g) {
  const Eigen::Vector3d sun0 = -bennu_heliocentric_state(t0).position_m.normalized();
  const double ra = body.rotation.pole_ra_deg * kPi / 180.0,
               dec = body.rotation.pole_dec_deg * kPi / 180.0;
  const Eigen::Vector3d pole(std::cos(dec) * std::cos(ra), std::cos(dec) * std::sin(ra),
                             std::sin(dec));
  Eigen::Vector3d h = sun0;
  const Eigen::Vector3d tilt_axis = h.cross(pole).normalized();
  h = Eigen::AngleAxisd(ws.orbit_tilt_deg * kPi / 180.0, tilt_axis) * h;
  TerminatorOrbit orbit;
  orbit.radius_m =
      ws.orbit_radius_m + uniform(g, -ws.orbit_radius_spread_m, ws.orbit_radius_spread_m);
  orbit.gm_m3_s2 = ws.orbit_gm_m3_s2;
  orbit.q_N = (pole - pole.dot(h) * h).normalized();
  orbit.p_N = orbit.q_N.cross(h);
  orbit.t_ref_tdb_s = t0;
  const double spread = ws.orbit_start_latitude_spread_deg;
  orbit.theta0_rad = (ws.orbit_start_latitude_deg + uniform(g, -spread, spread)) * kPi / 180.0;
  return orbit;
}

// OD error: sinusoids per axis, periods of hours, amplitudes of centimetres.
void draw_od_error(OdErrorModel* od, const WorldSettings& ws, double t0, std::mt19937_64& g) {
  od->t_ref_tdb_s = t0;
  for (int k = 0; k < ws.od_terms; ++k) {
    OdErrorModel::Term term;
    term.period_s = uniform(g, ws.od_period_min_h, ws.od_period_max_h) * 3600.0;
    for (int a = 0; a < 3; ++a) {
      term.amplitude_m[a] = uniform(g, ws.od_amplitude_min_m, ws.od_amplitude_max_m);
      term.phase_rad[a] = uniform(g, 0.0, 2.0 * kPi);
    }
    od->terms.push_back(term);
  }
}

Eigen::Vector3d random_unit(std::mt19937_64& g) {
  const double x = normal(g), y = normal(g), z = normal(g);
  return Eigen::Vector3d(x, y, z).normalized();
}

// Hard: momentum desaturations, a velocity step of the OD error at a random time within some
// GNC periods (own generator: the other draws stay those of the quick preset).
void draw_desaturations(SimulationTruth* truth) {
  const HardConditions& hc = truth->preset.hard;
  std::mt19937_64 g(mix(truth->seed, 0xDE5A7));
  for (const ScanPlan& scan : truth->schedule) {
    if (!scan.flash || uniform01(g) >= hc.desat_probability) continue;
    OdErrorModel::Step step;
    step.t_tdb_s = scan.t_begin_tdb_s + uniform01(g) * scan.duration_s;
    const double dv = uniform(g, hc.desat_dv_min_m_s, hc.desat_dv_max_m_s);
    step.dv_m_s = dv * random_unit(g);
    truth->od_error.steps.push_back(step);
  }
}

void sample_trajectories(Tables* tables, const TerminatorOrbit& orbit, const OdErrorModel& od,
                         const TableSpan& span, const WorldSettings& ws) {
  for (double t = span.t_begin; t <= span.t_end + 1e-6; t += ws.body_step_s)
    tables->body.push_back(bennu_heliocentric_state(t));
  for (double t = span.t_begin; t <= span.t_end + 1e-6; t += ws.spacecraft_step_s) {
    const lidar::StateSample s = orbit.state(t);
    tables->sc_truth.push_back(s);
    lidar::StateSample od_s = s;
    od_s.position_m += od.error_m(t);
    od_s.velocity_m_s += od.rate_m_s(t);
    tables->sc_od.push_back(od_s);
  }
}

// Sign continuity of written quaternions (the reader enforces it too).
void make_sign_continuous(std::vector<lidar::AttitudeSample>* samples) {
  auto& a = *samples;
  for (std::size_t i = 1; i < a.size(); ++i)
    if (a[i].q_wxyz.dot(a[i - 1].q_wxyz) < 0.0) a[i].q_wxyz = -a[i].q_wxyz;
}

// Attitude from the true position (star trackers do not need the OD); limb presets: nadir
// turned by the slew's rotation (S axes).
void sample_attitude(Tables* tables, const TerminatorOrbit& orbit, const TableSpan& span,
                     const SimulationTruth& truth) {
  const WorldSettings& ws = truth.preset.world;
  const lidar::EphemerisTable body_table(tables->body);
  for (double t = span.t_begin; t <= span.t_end + 1e-6; t += ws.attitude_step_s) {
    const Eigen::Vector3d sun = -body_table.state(t).position_m.normalized();
    Eigen::Vector4d q = nadir_attitude_q(orbit.state(t).position_m, sun);
    const Eigen::Vector3d slew = limb_slew_rotation_S(truth.preset, truth.schedule, t);
    if (slew.norm() > 0.0)
      q = lidar::wxyz_from_rotation(lidar::rotation_from_wxyz(q) *
                                    Eigen::AngleAxisd(slew.norm(), slew.normalized()).matrix());
    tables->attitude.push_back({t, q});
  }
  make_sign_continuous(&tables->attitude);
  tables->attitude_written = tables->attitude;
}

// Hard: attitude knowledge error as the format states it: per campaign a 1-sigma per axis; per
// scan a constant offset, independent between scans, plus a linear drift through it and white
// jitter per sample (AttitudeErrorModel). The written attitude is R_N_from_S_true exp([e]x) (S
// axes).
void draw_attitude_error(SimulationTruth* truth, Tables* tables) {
  const HardConditions& hc = truth->preset.hard;
  std::mt19937_64 g(mix(truth->seed, 0xA771));
  AttitudeErrorModel& m = truth->attitude_error;
  m.sigma_urad = uniform(g, hc.attitude_sigma_min_urad, hc.attitude_sigma_max_urad);
  m.drift_sd_urad = hc.attitude_drift_fraction * m.sigma_urad;
  m.jitter_sd_urad = hc.attitude_jitter_fraction * m.sigma_urad;
  const std::vector<ScanPlan>& plan = truth->schedule;
  for (std::size_t k = 0; k < plan.size(); ++k) {
    AttitudeErrorModel::Segment seg;
    seg.scan_id = plan[k].id;
    const double t_end = plan[k].t_begin_tdb_s + plan[k].duration_s;
    seg.t_mid_tdb_s = 0.5 * (plan[k].t_begin_tdb_s + t_end);
    seg.half_duration_s = std::max(0.5 * plan[k].duration_s, 1e-3);
    seg.t_from_tdb_s = k == 0 ? -std::numeric_limits<double>::infinity()
                              : 0.5 * (m.segments.back().t_to_tdb_s + plan[k].t_begin_tdb_s);
    if (k > 0) m.segments.back().t_to_tdb_s = seg.t_from_tdb_s;
    seg.t_to_tdb_s = t_end;  // moved to half-way to the next scan by the next one
    for (int a = 0; a < 3; ++a) {
      seg.offset_urad[a] = m.sigma_urad * normal(g);
      seg.drift_urad[a] = m.drift_sd_urad * normal(g);
    }
    m.segments.push_back(seg);
  }
  if (!m.segments.empty()) m.segments.back().t_to_tdb_s = std::numeric_limits<double>::infinity();
  Eigen::Vector3d sum_sq = Eigen::Vector3d::Zero();
  for (lidar::AttitudeSample& s : tables->attitude_written) {
    const double jx = normal(g), jy = normal(g), jz = normal(g);
    const Eigen::Vector3d e_urad =
        m.error_urad(s.t_tdb_s) + m.jitter_sd_urad * Eigen::Vector3d(jx, jy, jz);
    sum_sq += e_urad.cwiseAbs2();
    const Eigen::Vector3d e_rad = e_urad * kMicro;
    if (!(e_rad.norm() > 0.0)) continue;
    const Eigen::Matrix3d R =
        lidar::rotation_from_wxyz(s.q_wxyz) *
        Eigen::AngleAxisd(e_rad.norm(), e_rad.normalized()).toRotationMatrix();
    s.q_wxyz = lidar::wxyz_from_rotation(R);
  }
  m.realised_rms_urad = (sum_sq / static_cast<double>(tables->attitude_written.size())).cwiseSqrt();
  make_sign_continuous(&tables->attitude_written);
}

// The truth world measures; the OD world is what the campaign says (OD trajectory, written
// attitude).
void set_worlds(SimulationTruth* truth, const Tables& tables) {
  const lidar::BodyConfig& body = truth->body;
  for (lidar::World* w : {&truth->truth_world, &truth->od_world}) {
    w->body.ephemeris_ssb = lidar::EphemerisTable(tables.body);
    w->body.rotation = body.rotation;
    w->body.T_A_from_B = lidar::T_A_from_B(body.shape_frame_ypr_mdeg);
    w->body.cf_offset_B_m = body.cf_offset_m;
    w->body.shape_scale = body.shape_scale;
  }
  truth->truth_world.spacecraft.attitude = lidar::AttitudeTable(tables.attitude);
  truth->od_world.spacecraft.attitude = lidar::AttitudeTable(tables.attitude_written);
  truth->truth_world.spacecraft.ephemeris_body = lidar::EphemerisTable(tables.sc_truth);
  truth->od_world.spacecraft.ephemeris_body = lidar::EphemerisTable(tables.sc_od);
}

lidar::InstrumentConfig flash_config(const std::string& name, const Eigen::Vector3d& lever,
                                     const InstrumentSettings& is, double t0, std::mt19937_64& g) {
  lidar::InstrumentConfig c;
  c.name = name;
  c.kind = lidar::InstrumentKind::kFlash;
  c.lever_arm_m = lever;
  c.array_width_px = c.array_height_px = is.array_px;
  c.principal_point_px = Eigen::Vector2d(is.principal_point_px, is.principal_point_px);
  c.ifov_rad = is.ifov_rad;
  c.intensity_threshold_dn = is.intensity_threshold_dn;
  c.clock.a = 0.0;
  c.clock.b = sign(g) * uniform(g, is.clock_b_min, is.clock_b_max);
  c.clock.c = uniform(g, -is.clock_c_max_s, is.clock_c_max_s);
  c.clock.t_ref_s = t0;
  return c;
}

// OLA: the reference (a-priori = truth = 0). GNC: bias, boresight, clock drawn.
void draw_instruments(SimInstruments* ins, const InstrumentSettings& is, double t0,
                      std::mt19937_64& g) {
  ins->ola.name = "OLA";
  ins->ola.kind = lidar::InstrumentKind::kScanning;
  ins->ola.lever_arm_m = is.ola_lever_arm_m;
  ins->gnc1 = flash_config("GNC-1", is.gnc1_lever_arm_m, is, t0, g);
  ins->gnc2 = flash_config("GNC-2", is.gnc2_lever_arm_m, is, t0, g);
  ins->gnc1_bias_m = uniform(g, is.gnc1_bias_min_m, is.gnc1_bias_max_m);
  ins->gnc2_bias_m = -uniform(g, is.gnc2_bias_min_m, is.gnc2_bias_max_m);
  const double lo = is.boresight_min_mdeg, hi = is.boresight_max_mdeg;
  auto boresight = [&]() {
    return Eigen::Vector2d(sign(g) * uniform(g, lo, hi), sign(g) * uniform(g, lo, hi));
  };
  ins->gnc1_boresight_mdeg = boresight();
  ins->gnc2_boresight_mdeg = boresight();
  ins->ola_truth = lidar::instrument_geometry(ins->ola);
  ins->gnc1_truth = lidar::instrument_geometry(ins->gnc1);
  ins->gnc1_truth.range_bias_m = ins->gnc1_bias_m;
  ins->gnc1_truth.boresight_rad = ins->gnc1_boresight_mdeg * lidar::kMdegToRad;
  ins->gnc2_truth = lidar::instrument_geometry(ins->gnc2);
  ins->gnc2_truth.range_bias_m = ins->gnc2_bias_m;
  ins->gnc2_truth.boresight_rad = ins->gnc2_boresight_mdeg * lidar::kMdegToRad;
}

double log_uniform(std::mt19937_64& g, double lo, double hi) {
  return std::exp(uniform(g, std::log(lo), std::log(hi)));
}

// Hard: each GNC unit its own noise (one low, one high pixel SD; jitter, outliers per unit).
void draw_flash_noise(SimulationTruth* truth) {
  SimInstruments& ins = truth->instruments;
  ins.gnc1_noise = ins.gnc2_noise = truth->flash_noise;
  if (!truth->preset.hard.enabled) return;
  const HardConditions& hc = truth->preset.hard;
  std::mt19937_64 g(mix(truth->seed, 0x901CE));
  const bool gnc1_low = uniform01(g) < 0.5;
  for (FlashNoiseModel* nm : {&ins.gnc1_noise, &ins.gnc2_noise}) {
    const bool low = (nm == &ins.gnc1_noise) == gnc1_low;
    const double sd_1300 =
        low ? log_uniform(g, hc.pixel_sd_1300_low_min_m, hc.pixel_sd_1300_split_m)
            : log_uniform(g, hc.pixel_sd_1300_split_m, hc.pixel_sd_1300_high_max_m);
    nm->pixel_sd_scale = sd_1300 / nm->sd_at_1300_dn_m;
    nm->jitter_sd_m = uniform(g, hc.jitter_min_m, hc.jitter_max_m);
    nm->outlier_fraction = uniform(g, hc.outlier_fraction_min, hc.outlier_fraction_max);
    nm->outlier_mean_m = uniform(g, hc.outlier_mean_min_m, hc.outlier_mean_max_m);
  }
}

Tables build_world(SimulationTruth* truth) {
  const SimPreset& preset = truth->preset;
  std::mt19937_64 g(mix(truth->seed, 0x3011D));
  const TableSpan span = plan_schedule(truth);
  draw_body(&truth->body, preset.world, g);
  const TerminatorOrbit orbit = draw_orbit(truth->body, preset.world, span.t0, g);
  draw_od_error(&truth->od_error, preset.world, span.t0, g);
  if (preset.hard.enabled) draw_desaturations(truth);
  Tables tables;
  sample_trajectories(&tables, orbit, truth->od_error, span, preset.world);
  sample_attitude(&tables, orbit, span, *truth);
  if (preset.hard.enabled) draw_attitude_error(truth, &tables);
  set_worlds(truth, tables);
  draw_instruments(&truth->instruments, preset.instruments, span.t0, g);
  draw_flash_noise(truth);
  return tables;
}

// ----------------------------------------------------------------------------------------------
// OLA raster: the fast axis sweeps elevation -h..+h and back (one line per ola_line_s), the slow
// axis steps azimuth from -h to +h over the lasing period (h = ola_raster.half_angle_deg).

struct Raster {
  std::size_t shots = 0, per_line = 1, lines = 1;
  double half_rad = 0.0;
  void angles(std::size_t i, double* az, double* el) const {
    const std::size_t line = i / per_line, k = i % per_line;
    const double p = per_line > 1 ? static_cast<double>(k) / (per_line - 1) : 0.5;
    const double sweep = (line % 2 == 0) ? (2.0 * p - 1.0) : (1.0 - 2.0 * p);
    *el = half_rad * sweep;
    *az = half_rad * (2.0 * (line + 0.5) / lines - 1.0);
  }
};

Raster raster_of(const SimPreset& preset, const ScanPlan& scan) {
  Raster r;
  r.half_rad = preset.ola_raster.half_angle_deg * kPi / 180.0;
  r.shots = static_cast<std::size_t>(std::llround(scan.duration_s * scan.rate_hz));
  r.per_line = std::max<std::size_t>(2, std::llround(preset.ola_line_s * scan.rate_hz));
  r.lines = std::max<std::size_t>(1, (r.shots + r.per_line - 1) / r.per_line);
  return r;
}

// ----------------------------------------------------------------------------------------------
// Footprints and tiles.

// Lines of sight sampled for tile planning: GNC the centre and +-offset px around the principal
// point, OLA the raster's corners, edge midpoints and centre.
std::vector<Eigen::Vector3d> footprint_los(const SimulationTruth& truth, const ScanPlan& scan) {
  std::vector<Eigen::Vector3d> los;
  if (scan.flash) {
    const lidar::InstrumentConfig& c = config_of(truth, scan.instrument);
    const FlashFrameSettings& fs = truth.preset.flash_frames;
    const double o = fs.footprint_offset_px, centre = fs.spot_centre_px;
    for (double du : {-o, 0.0, o})
      for (double dv : {-o, 0.0, o})
        los.push_back(lidar::flash_los_L(centre + du, centre + dv, c.principal_point_px.x(),
                                         c.principal_point_px.y(), c.ifov_rad));
  } else {
    const double h = truth.preset.ola_raster.half_angle_deg * kPi / 180.0;
    for (double a : {-h, 0.0, h})
      for (double e : {-h, 0.0, h}) los.push_back(lidar::scanning_los_L(a, e));
  }
  return los;
}

std::vector<Eigen::Vector3d> footprint_points(const SimulationTruth& truth, const ScanPlan& scan,
                                              const lidar::SurfaceIntersector& coarse) {
  const lidar::InstrumentGeometry& geom = truth_geometry(truth, scan.instrument);
  const std::vector<Eigen::Vector3d> pattern = footprint_los(truth, scan);
  std::vector<double> times;
  std::vector<Eigen::Vector3d> los;
  const double step = scan.flash ? truth.preset.flash_frames.footprint_step_s
                                 : truth.preset.ola_raster.footprint_step_s;
  const int n = std::max(2, static_cast<int>(std::ceil(scan.duration_s / step)) + 1);
  for (int k = 0; k < n; ++k) {
    const double t = scan.t_begin_tdb_s + scan.duration_s * k / (n - 1);
    for (const Eigen::Vector3d& u : pattern) {
      times.push_back(t);
      los.push_back(u);
    }
  }
  const auto results = lidar::compute_ranges(truth.truth_world, geom, coarse, times, los);
  std::vector<Eigen::Vector3d> points;
  for (const auto& r : results)
    if (r.status == lidar::ShotStatus::kValid) points.push_back(r.point_A);
  if (points.empty())
    throw std::runtime_error("simulate: scan " + scan.id + " sees no terrain (geometry bug)");
  return points;
}

// Tiles merged into one mesh, earlier tiles first: a later tile's facets whose three corners lie
// inside an earlier tile are dropped (the earlier, finer or equal, tile covers them; slivers of
// overlap remain along the edges, never gaps). One mesh, because a ray tracer returns the
// nearest hit within a mesh but the first *mesh* in priority order: separate tiles spread over
// the body would let a ray that exits through a far-side tile (a back-face hit) win over the
// near-side surface of a later tile.
dtm::TriangleMesh merge_tiles(std::vector<dtm::TriangleMesh> meshes,
                              const std::vector<dtm::TileSpec>& specs, const std::string& name,
                              double inside_min_cos) {
  auto inside = [inside_min_cos](const dtm::TileSpec& t, const Eigen::Vector3d& p) {
    if (p.normalized().dot(t.centre_dir_A) <= inside_min_cos) return false;
    const Eigen::Vector2d xy = dtm::tile_coordinates(t, p);
    return std::abs(xy.x()) <= t.half_u_m && std::abs(xy.y()) <= t.half_v_m;
  };
  dtm::TriangleMesh out;
  out.source = name;
  for (std::size_t m = 0; m < meshes.size(); ++m) {
    const dtm::TriangleMesh& mesh = meshes[m];
    std::vector<char> covered(mesh.vertices_m.size(), 0);
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, mesh.vertices_m.size(), 4096),
                      [&](const tbb::blocked_range<std::size_t>& r) {
                        for (std::size_t v = r.begin(); v != r.end(); ++v)
                          for (std::size_t e = 0; e < m && !covered[v]; ++e)
                            covered[v] = inside(specs[e], mesh.vertices_m[v]) ? 1 : 0;
                      });
    const auto base = static_cast<std::uint32_t>(out.vertices_m.size());
    out.vertices_m.insert(out.vertices_m.end(), mesh.vertices_m.begin(), mesh.vertices_m.end());
    for (const auto& f : mesh.facets) {
      if (covered[f[0]] && covered[f[1]] && covered[f[2]]) continue;
      out.facets.push_back({f[0] + base, f[1] + base, f[2] + base});
    }
    meshes[m] = dtm::TriangleMesh();  // release as we go
  }
  // Drop the vertices no facet uses (keeps the PLY lean and the mesh checks clean).
  std::vector<std::uint32_t> remap(out.vertices_m.size(), UINT32_MAX);
  std::vector<Eigen::Vector3d> kept;
  kept.reserve(out.vertices_m.size());
  for (auto& f : out.facets)
    for (auto& v : f) {
      if (remap[v] == UINT32_MAX) {
        remap[v] = static_cast<std::uint32_t>(kept.size());
        kept.push_back(out.vertices_m[v]);
      }
      v = remap[v];
    }
  out.vertices_m = std::move(kept);
  return out;
}

struct TerrainProducts {
  std::vector<lidar::DtmConfig> dtms;  // campaign DTM list, priority order
  std::uint64_t bytes = 0;
  std::size_t truth_facets = 0, campaign_facets = 0;
};

using Footprints = std::vector<std::vector<Eigen::Vector3d>>;

Footprints find_footprints(const SimulationTruth& truth, const dtm::TriangleMesh& truth_global) {
  Footprints foot(truth.schedule.size());
  std::vector<dtm::TriangleMesh> coarse_meshes{truth_global};
  const dtm::RayScene coarse(std::move(coarse_meshes));
  for (std::size_t s = 0; s < truth.schedule.size(); ++s)
    foot[s] = truth.preset.limb.enabled ? limb_footprint_points(truth, truth.schedule[s], coarse)
                                        : footprint_points(truth, truth.schedule[s], coarse);
  return foot;
}

// Tiles: GNC strips (truth fine, campaign coarse), OLA footprints merged greedily in time.
struct TilePlan {
  std::vector<dtm::TileSpec> gnc_truth, gnc_campaign, ola_campaign;
};

TilePlan plan_tiles(const SimPreset& preset, const std::vector<ScanPlan>& schedule,
                    const Footprints& foot) {
  TilePlan plan;
  std::vector<Eigen::Vector3d> group;
  int tile_no = 0;
  auto close_group = [&]() {
    if (group.empty()) return;
    plan.ola_campaign.push_back(dtm::fit_tile(group, preset.campaign_margin_m,
                                              preset.campaign_tile_spacing_m,
                                              "ola_region_" + std::to_string(++tile_no)));
    group.clear();
  };
  for (std::size_t s = 0; s < schedule.size(); ++s) {
    const ScanPlan& scan = schedule[s];
    if (scan.flash && preset.limb.enabled) {
      plan_limb_tiles(preset, scan, foot[s], &plan.gnc_truth, &plan.gnc_campaign);
      continue;
    }
    if (scan.flash) {
      plan.gnc_truth.push_back(dtm::fit_tile(foot[s], preset.gnc_strip_margin_m,
                                             preset.truth_gnc_spacing_m, "truth_" + scan.stem));
      plan.gnc_campaign.push_back(dtm::fit_tile(
          foot[s], preset.campaign_margin_m, preset.campaign_tile_spacing_m, "tile_" + scan.stem));
      continue;
    }
    std::vector<Eigen::Vector3d> merged = group;
    merged.insert(merged.end(), foot[s].begin(), foot[s].end());
    const dtm::TileSpec trial = dtm::fit_tile(merged, preset.campaign_margin_m, 1.0);
    if (!group.empty() && std::max(trial.half_u_m, trial.half_v_m) > preset.max_tile_half_m)
      close_group();
    group.insert(group.end(), foot[s].begin(), foot[s].end());
  }
  close_group();
  return plan;
}

// Hard: boulders 1-4 m tall centred near random points of each GNC track (the footprint points
// of the scan), so that the spot crosses them.
std::vector<dtm::Boulder> draw_track_boulders(SimulationTruth* truth, const Footprints& foot) {
  const HardConditions& hc = truth->preset.hard;
  std::mt19937_64 g(mix(truth->seed, 0xB0D1));
  std::vector<dtm::Boulder> placed;
  for (std::size_t s = 0; s < truth->schedule.size(); ++s) {
    if (!truth->schedule[s].flash) continue;
    const int n =
        hc.track_boulders_min +
        static_cast<int>(uniform01(g) * (hc.track_boulders_max - hc.track_boulders_min + 1));
    for (int b = 0; b < n; ++b) {
      const auto pick = static_cast<std::size_t>(uniform01(g) * foot[s].size());
      const Eigen::Vector3d p = foot[s][std::min(pick, foot[s].size() - 1)];
      const double dx = uniform(g, -hc.track_boulder_offset_m, hc.track_boulder_offset_m);
      const double dy = uniform(g, -hc.track_boulder_offset_m, hc.track_boulder_offset_m);
      const Eigen::Vector3d e1 = p.unitOrthogonal(), e2 = p.normalized().cross(e1);
      dtm::Boulder bd;
      bd.dir_A = (p + dx * e1 + dy * e2).normalized();
      bd.height_m = uniform(g, hc.track_boulder_height_min_m, hc.track_boulder_height_max_m);
      const double ratio = uniform(g, hc.track_boulder_ratio_min, hc.track_boulder_ratio_max);
      bd.radius_m = 0.5 * bd.height_m / ratio;
      placed.push_back(bd);
      truth->track_boulders.emplace_back(truth->schedule[s].id, bd);
    }
  }
  return placed;
}

// Campaign DTM: all tiles merged into one mesh (written and dropped), then the global OBJ.
void write_campaign_dtm(SimulationTruth* truth, const TilePlan& plan, const std::string& out_dir,
                        Progress* progress, TerrainProducts* products) {
  const SimPreset& preset = truth->preset;
  const dtm::Terrain& terrain = *truth->terrain;
  const std::string dtm_dir = out_dir + "/dtm";
  std::vector<dtm::TileSpec> campaign_tiles = plan.gnc_campaign;
  campaign_tiles.insert(campaign_tiles.end(), plan.ola_campaign.begin(), plan.ola_campaign.end());
  {
    std::vector<dtm::TriangleMesh> meshes;
    for (std::size_t i = 0; i < campaign_tiles.size(); ++i) {
      progress->stage("campaign DTM " + campaign_tiles[i].name);
      meshes.push_back(dtm::make_tile_mesh(terrain, campaign_tiles[i], preset.campaign_dtm_error_m,
                                           mix(truth->seed, 0xD7A, i)));
    }
    dtm::TriangleMesh tiles =
        merge_tiles(std::move(meshes), campaign_tiles, "tiles", preset.tile_inside_min_cos);
    // Metres that are 1000 times a double (within one unit in the last place of the merged
    // mesh's), so that the DSK of a --spice campaign (km) holds exactly the PLY's vertices: the
    // two campaigns then see the same DTM to the bit.
    for (Eigen::Vector3d& v : tiles.vertices_m)
      for (int k = 0; k < 3; ++k) v[k] = lidar::spice::km_for_metres(v[k]) * 1000.0;
    const std::string path = dtm_dir + "/tiles.ply";
    dtm::write_ply(path, tiles);
    products->bytes += file_bytes(path);
    products->campaign_facets += tiles.num_facets();
    products->dtms.push_back({path, 1.0, "m"});
  }
  progress->stage("campaign global DTM");
  const dtm::TriangleMesh global = dtm::make_global_mesh(terrain, preset.campaign_global_cells);
  const std::string path = dtm_dir + "/global.obj";
  write_obj_km(path, global,
               {"xcal simulate: synthetic Bennu-like global shape model (A frame), km",
                "cube-sphere, " + std::to_string(preset.campaign_global_cells) +
                    " cells per edge, " + std::to_string(global.num_facets()) + " facets"});
  products->bytes += file_bytes(path);
  products->campaign_facets += global.num_facets();
  products->dtms.push_back({path, 1000.0, "km"});
  truth->campaign_tiles = campaign_tiles;
}

// Truth scene: GNC strips (fine) and OLA regions (grid shifted half a cell) merged into one
// mesh, then the truth global mesh.
void build_truth_scene(SimulationTruth* truth, const TilePlan& plan, dtm::TriangleMesh truth_global,
                       Progress* progress, TerrainProducts* products) {
  const dtm::Terrain& terrain = *truth->terrain;
  std::vector<dtm::TriangleMesh> tile_meshes;
  for (const auto& t : plan.gnc_truth) {
    progress->stage("truth terrain " + t.name);
    tile_meshes.push_back(dtm::make_tile_mesh(terrain, t));
    truth->truth_tiles.push_back(t);
  }
  for (auto t : plan.ola_campaign) {
    t.name = "truth_" + t.name;
    t.spacing_m = truth->preset.truth_ola_spacing_m;
    t.shift_u_m = t.shift_v_m = 0.5 * t.spacing_m;
    progress->stage("truth terrain " + t.name);
    tile_meshes.push_back(dtm::make_tile_mesh(terrain, t));
    truth->truth_tiles.push_back(t);
  }
  std::vector<dtm::TriangleMesh> truth_meshes;
  truth_meshes.push_back(merge_tiles(std::move(tile_meshes), truth->truth_tiles, "truth tiles",
                                     truth->preset.tile_inside_min_cos));
  truth_meshes.push_back(std::move(truth_global));
  for (const auto& m : truth_meshes) products->truth_facets += m.num_facets();
  progress->stage("truth ray scene");
  truth->truth_scene = std::make_unique<dtm::RayScene>(std::move(truth_meshes));
}

TerrainProducts build_terrain(SimulationTruth* truth, const std::string& out_dir,
                              Progress* progress) {
  const SimPreset& preset = truth->preset;
  TerrainProducts products;
  progress->stage("terrain");
  dtm::TerrainOptions topt;
  topt.seed = mix(truth->seed, 0x7E88A1);
  topt.roughness_min_wavelength_m = 2.0 * preset.truth_gnc_spacing_m;
  truth->terrain = std::make_unique<dtm::Terrain>(topt);
  dtm::TriangleMesh truth_global =
      dtm::make_global_mesh(*truth->terrain, preset.truth_global_cells);
  progress->stage("footprints");
  const Footprints foot = find_footprints(*truth, truth_global);
  if (preset.hard.enabled) {
    // The tracks move by centimetres when boulders are added under them: the footprints stand.
    progress->stage("terrain with track boulders");
    topt.placed_boulders = draw_track_boulders(truth, foot);
    truth->terrain = std::make_unique<dtm::Terrain>(topt);
    truth_global = dtm::make_global_mesh(*truth->terrain, preset.truth_global_cells);
  }
  const TilePlan plan = plan_tiles(preset, truth->schedule, foot);
  write_campaign_dtm(truth, plan, out_dir, progress, &products);
  build_truth_scene(truth, plan, std::move(truth_global), progress, &products);
  return products;
}

// ----------------------------------------------------------------------------------------------
// OLA scans.

struct WrittenScan {
  lidar::ScanConfig config;
  ScanTruth truth;
  std::uint64_t bytes = 0;
};

// Archive-pipeline geometry from the campaign's (OD) trajectory, B frame, no light time: s/c +
// lever arm + range along the a-priori line of sight.
void fill_archive_geometry(const lidar::World& od, const lidar::InstrumentGeometry& apriori,
                           const Eigen::Vector3d& los, double t, double range,
                           lidar::OlaRecord* r) {
  const Eigen::Matrix3d T_BN = lidar::T_B_from_N(od.body.rotation, t);
  const Eigen::Matrix3d R_NS = od.spacecraft.attitude.R_N_from_S(t);
  const Eigen::Vector3d sc_N = od.spacecraft.ephemeris_body.state(t).position_m;
  const Eigen::Vector3d u_N =
      R_NS * apriori.R_S_from_L *
      lidar::apply_boresight(los, apriori.boresight_rad.x(), apriori.boresight_rad.y());
  const Eigen::Vector3d spot_B =
      T_BN * (sc_N + R_NS * apriori.lever_arm_S_m + (range - apriori.range_bias_m) * u_N);
  const Eigen::Vector3d sc_B = T_BN * sc_N;
  r->x_m = spot_B.x();
  r->y_m = spot_B.y();
  r->z_m = spot_B.z();
  double lon = std::atan2(spot_B.y(), spot_B.x()) * 180.0 / kPi;
  if (lon < 0.0) lon += 360.0;
  r->elongitude_deg = lon;
  r->latitude_deg = std::asin(spot_B.z() / spot_B.norm()) * 180.0 / kPi;
  r->radius_km = spot_B.norm() / 1000.0;
  r->scx_m = sc_B.x();
  r->scy_m = sc_B.y();
  r->scz_m = sc_B.z();
}

// What one OLA shot needs that does not change within a scan.
struct OlaScanContext {
  const SimulationTruth& truth;
  const ScanPlan& scan;
  const lidar::InstrumentGeometry& geom;
  lidar::InstrumentGeometry apriori;
  Raster raster;
  std::uint64_t scan_seed = 0;
  double dt = 0.0;
};

// One shot: the record, its noise and noiseless range (NaN when no return); whether the model
// missed the terrain.
bool simulate_ola_shot(const OlaScanContext& ctx, std::size_t i, lidar::OlaRecord* r, float* noise,
                       double* clean_range) {
  const OlaNoiseModel& nm = ctx.truth.ola_noise;
  ShotRng rng(mix(ctx.scan_seed, i));
  const double t = ctx.scan.t_begin_tdb_s + static_cast<double>(i) * ctx.dt;
  double az, el;
  ctx.raster.angles(i, &az, &el);
  const Eigen::Vector3d los = lidar::scanning_los_L(az, el);
  const lidar::RangeResult res =
      lidar::compute_range(ctx.truth.truth_world, ctx.geom, *ctx.truth.truth_scene, t, los);
  sclk_of(t, &r->met, &r->met_offset);
  r->utc = utc_day_of_year(t);
  r->et = t;
  r->scan_ola_time = t - ctx.scan.t_begin_tdb_s;
  r->power_cycle = 1;
  r->laser_selection = 1;  // LELT
  r->scan_mode = 0;        // raster
  r->azimuth_mrad = az * 1e3;
  r->elevation_mrad = el * 1e3;
  r->intensity_t0 = nm.intensity_t0_dn + nm.intensity_t0_sd_dn * rng.normal();
  const double u_noreturn = rng.uniform();
  const double n = rng.normal(), n_int = rng.normal();
  const bool off_dtm = res.status != lidar::ShotStatus::kValid;
  if (off_dtm || u_noreturn < nm.no_return_fraction) {
    r->flag_status = 2;  // no return: range and positions 0
    return off_dtm;
  }
  const double e = nm.range_sd_m * n;
  const double range = res.range_m + e;
  *noise = static_cast<float>(e);
  *clean_range = res.range_m;
  r->flag_status = 0;
  r->range_mm = range * 1e3;
  r->intensity_trr = nm.intensity_trr_dn * std::pow(nm.intensity_trr_ref_range_m / range, 2) *
                     std::exp(nm.intensity_trr_log_sd * n_int);
  fill_archive_geometry(ctx.truth.od_world, ctx.apriori, los, t, range, r);
  return false;
}

// Noiseless-range statistics of a scan's returns (NaN-free entries only).
void set_range_stats(const std::vector<double>& clean_range, ScanTruth* st) {
  double sum = 0.0, lo = 1e300, hi = -1e300;
  std::size_t n = 0;
  for (double r : clean_range)
    if (std::isfinite(r)) sum += r, ++n, lo = std::min(lo, r), hi = std::max(hi, r);
  st->returns = n;
  st->mean_range_m = n ? sum / n : kNaN;
  st->min_range_m = n ? lo : kNaN;
  st->max_range_m = n ? hi : kNaN;
}

WrittenScan simulate_ola(const SimulationTruth& truth, const ScanPlan& scan,
                         const std::string& out_dir, Progress* progress) {
  const SimPreset& preset = truth.preset;
  const OlaScanContext ctx{truth,
                           scan,
                           truth.instruments.ola_truth,
                           lidar::instrument_geometry(truth.instruments.ola),
                           raster_of(preset, scan),
                           mix(truth.seed, 0x01A, scan.index),
                           1.0 / scan.rate_hz};
  const std::size_t shots = ctx.raster.shots;
  WrittenScan w;
  w.config.id = scan.id;
  w.config.instrument = scan.instrument;
  w.truth.id = scan.id;
  w.truth.instrument = scan.instrument;
  w.truth.flash = false;
  w.truth.shots = shots;
  w.truth.t_begin_tdb_s = scan.t_begin_tdb_s;
  w.truth.t_end_tdb_s = scan.t_begin_tdb_s + (shots - 1) * ctx.dt;
  std::vector<float> noise(shots, std::numeric_limits<float>::quiet_NaN());
  std::vector<double> clean_range(shots, kNaN);
  std::atomic<std::size_t> done{0}, off_dtm{0};
  const auto per_file = static_cast<std::size_t>(preset.ola_records_per_file);
  const std::size_t files = (shots + per_file - 1) / per_file;
  progress->stage(scan.id);
  for (std::size_t f = 0; f < files; ++f) {
    const std::size_t first = f * per_file, last = std::min(shots, first + per_file);
    std::vector<lidar::OlaRecord> records(last - first);
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(first, last, kOlaShotGrain),
        [&](const tbb::blocked_range<std::size_t>& range) {
          for (std::size_t i = range.begin(); i != range.end(); ++i)
            if (simulate_ola_shot(ctx, i, &records[i - first], &noise[i], &clean_range[i]))
              off_dtm.fetch_add(1);
          const std::size_t d = done.fetch_add(range.size()) + range.size();
          progress->fraction(static_cast<double>(d) / shots);
        });
    char suffix[16];
    std::snprintf(suffix, sizeof suffix, files > 1 ? "_%02zu" : "", f + 1);
    const std::string path = out_dir + "/lidar/" + scan.stem + suffix + ".dat";
    lidar::write_ola_l2(path, records, true);
    w.bytes += file_bytes(path) + file_bytes(lidar::ola_label_path(path));
    w.config.l2_paths.push_back(path);
  }
  std::vector<double> nd(noise.begin(), noise.end());
  w.truth.noise_sd_m = sd_ddof0(nd);
  set_range_stats(clean_range, &w.truth);
  w.truth.off_dtm = off_dtm.load();
  return w;
}

// ----------------------------------------------------------------------------------------------
// GNC scans.

// Scan-level sequences of a GNC scan: jump frames, window origins, spot wobble.
struct GncSequences {
  std::vector<char> jump;
  std::vector<std::array<int, 2>> jump_runs;  // (first frame, length)
  std::vector<std::array<std::int32_t, 2>> origin;
  double wobble_phase = 0.0;
  double wobble_period_s = 0.0;
};

// Runs of 1..max frames starting with a fixed probability per frame.
void draw_short_jump_runs(const FlashNoiseModel& nm, std::mt19937_64& g, GncSequences* q) {
  const std::size_t n_frames = q->jump.size();
  for (std::size_t k = 0; k < n_frames; ++k) {
    if (uniform01(g) < nm.jump_run_start_probability) {
      const int len = 1 + static_cast<int>(uniform01(g) * nm.jump_run_max_frames);
      for (int j = 0; j < len && k + j < n_frames; ++j) q->jump[k + j] = 1;
      k += len;  // runs are separated by at least one frame
    }
  }
}

// Hard: a jump fraction per scan, filled by runs of Pareto length (P(L > x) ~ x^-alpha on
// [1, max]) at random places, separated from each other by at least one frame.
void draw_heavy_tailed_jump_runs(const HardConditions& hc, std::mt19937_64& g, GncSequences* q) {
  const auto n_frames = static_cast<int>(q->jump.size());
  const double fraction = uniform(g, hc.jump_fraction_min, hc.jump_fraction_max);
  const int budget = static_cast<int>(std::lround(fraction * n_frames));
  const double a = hc.jump_run_tail_exponent;
  const double tail_max = std::pow(static_cast<double>(hc.jump_run_max_frames) + 1.0, -a);
  int placed = 0;
  while (placed < budget) {
    // Inverse CDF of the continuous Pareto on [1, max + 1), floored.
    const double x = std::pow(1.0 - uniform01(g) * (1.0 - tail_max), -1.0 / a);
    const int len = std::min({static_cast<int>(x), hc.jump_run_max_frames, budget - placed});
    bool ok = false;
    for (int attempt = 0; attempt < hc.jump_run_placement_tries && !ok; ++attempt) {
      const int first = static_cast<int>(uniform01(g) * (n_frames - len + 1));
      ok = true;
      for (int k = std::max(0, first - 1); k < std::min(n_frames, first + len + 1) && ok; ++k)
        ok = !q->jump[k];
      if (!ok) continue;
      for (int k = first; k < first + len; ++k) q->jump[k] = 1;
      q->jump_runs.push_back({first, len});
    }
    if (!ok) break;  // no room left for a run of this length
    placed += len;
  }
  std::sort(q->jump_runs.begin(), q->jump_runs.end());
}

GncSequences draw_gnc_sequences(const SimulationTruth& truth, const ScanPlan& scan,
                                const FlashNoiseModel& nm, std::size_t n_frames,
                                std::uint64_t scan_seed) {
  const FlashFrameSettings& fs = truth.preset.flash_frames;
  std::mt19937_64 g(scan_seed);
  GncSequences q;
  q.jump.assign(n_frames, 0);
  q.origin.assign(n_frames, {fs.window_origin_px, fs.window_origin_px});
  if (scan.instrument == "GNC-2") {
    if (truth.preset.hard.enabled)
      draw_heavy_tailed_jump_runs(truth.preset.hard, g, &q);
    else
      draw_short_jump_runs(nm, g, &q);
  }
  for (std::size_t k = 0; k < n_frames; ++k) {
    if (uniform01(g) < nm.window_shift_probability) {
      const int len = 1 + static_cast<int>(uniform01(g) * nm.window_shift_max_frames);
      const int axis = uniform01(g) < 0.5 ? 0 : 1;
      const int d = uniform01(g) < 0.5 ? -1 : 1;
      for (int j = 0; j < len && k + j < n_frames; ++j) q.origin[k + j][axis] += d;
      k += len;
    }
  }
  q.wobble_phase = uniform(g, 0.0, 2.0 * kPi);
  q.wobble_period_s = uniform(g, fs.wobble_period_min_s, fs.wobble_period_max_s);
  return q;
}

// Per-frame tallies, each frame written by one task.
struct GncFrameStats {
  explicit GncFrameStats(std::size_t n)
      : channel_noise(n, kNaN),
        jitter(n, 0.0),
        clean_sum(n, 0.0),
        clean_lo(n, 1e300),
        clean_hi(n, -1e300),
        clean_n(n, 0),
        valid_n(n, 0),
        outliers_n(n, 0),
        candidates_n(n, 0),
        off_n(n, 0) {}
  std::vector<double> channel_noise, jitter, clean_sum, clean_lo, clean_hi;
  std::vector<int> clean_n, valid_n, outliers_n, candidates_n, off_n;
};

struct GncScanContext {
  const SimulationTruth& truth;
  const ScanPlan& scan;
  const lidar::InstrumentGeometry& geom;
  const lidar::InstrumentConfig& config;
  const FlashNoiseModel& nm;
  const GncSequences& seq;
  std::uint64_t scan_seed = 0;
};

// The noiseless range of pixel (u, v): one ray at the pixel centre, or (beam footprint) the mean
// over n x n sub-rays spread evenly over the pixel. NaN when no ray meets the terrain.
double pixel_clean_range(const GncScanContext& ctx, double t, double u, double v) {
  const lidar::InstrumentConfig& c = ctx.config;
  const int n = ctx.truth.preset.flash_frames.beam_subrays_per_axis;
  auto trace = [&](double uu, double vv) {
    const Eigen::Vector3d los =
        lidar::flash_los_L(uu, vv, c.principal_point_px.x(), c.principal_point_px.y(), c.ifov_rad);
    const lidar::RangeResult res =
        lidar::compute_range(ctx.truth.truth_world, ctx.geom, *ctx.truth.truth_scene, t, los);
    return res.status == lidar::ShotStatus::kValid ? res.range_m : kNaN;
  };
  if (n <= 1) return trace(u, v);
  double sum = 0.0;
  int hits = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double r = trace(u + (i + 0.5) / n - 0.5, v + (j + 0.5) / n - 0.5);
      if (std::isfinite(r)) sum += r, ++hits;
    }
  return hits > 0 ? sum / hits : kNaN;
}

// Near-side outlier displacement (negative: shorter range) from uniforms in [0, 1).
double outlier_displacement_m(const FlashNoiseModel& nm, double u_exp,
                              const std::array<double, kMaxGammaShape>& u_more) {
  if (nm.outlier_shape == FlashNoiseModel::OutlierShape::kExponential) {
    const double outlier = -nm.outlier_mean_m * std::log1p(-u_exp);  // Exp(mean), then shorter
    return -outlier;
  }
  // Gamma(k, mean / k) as a sum of k exponentials: a mode away from zero, unlike Exp.
  double s = std::log1p(-u_exp);
  for (int i = 1; i < std::min(nm.outlier_gamma_shape, kMaxGammaShape); ++i)
    s += std::log1p(-u_more[i - 1]);
  return (nm.outlier_mean_m / std::min(nm.outlier_gamma_shape, kMaxGammaShape)) * s;
}

void simulate_gnc_frame(const GncScanContext& ctx, std::size_t k, lidar::FlashFrames* frames,
                        GncFrameStats* st) {
  const FlashNoiseModel& nm = ctx.nm;
  const FlashFrameSettings& fs = ctx.truth.preset.flash_frames;
  const int H = fs.window_px, W = fs.window_px;
  std::mt19937_64 fg(mix(ctx.scan_seed, k, 0xF7));
  const double t = ctx.scan.t_begin_tdb_s + static_cast<double>(k) / ctx.scan.rate_hz;
  frames->t_emit_tdb_s[k] = t;
  const double ts = t - ctx.scan.t_begin_tdb_s;
  const double wobble = 2 * kPi * ts / ctx.seq.wobble_period_s + ctx.seq.wobble_phase;
  const double uc =
      fs.spot_centre_px + fs.spot_wobble_px * std::sin(wobble) + fs.spot_jitter_px * normal(fg);
  const double vc =
      fs.spot_centre_px + fs.spot_wobble_px * std::cos(wobble) + fs.spot_jitter_px * normal(fg);
  const double frame_factor = std::exp(nm.frame_variation * normal(fg));
  frames->gain[k] = static_cast<std::int16_t>(std::clamp(
      static_cast<int>(
          std::lround(fs.nominal_gain - fs.gain_per_log_factor * std::log(frame_factor))),
      0, fs.max_gain));
  st->jitter[k] = nm.jitter_sd_m * normal(fg);
  const int u0 = ctx.seq.origin[k][0], v0 = ctx.seq.origin[k][1];
  const bool gamma = nm.outlier_shape == FlashNoiseModel::OutlierShape::kGamma;
  double ch_sum = 0.0;
  int ch_n = 0;
  for (int r = 0; r < H; ++r)
    for (int c = 0; c < W; ++c) {
      const double u = u0 + c, v = v0 + r;
      if (std::abs(u - uc) >= nm.spot_half_px || std::abs(v - vc) >= nm.spot_half_px) continue;
      ++st->candidates_n[k];
      const double r2 = (u - uc) * (u - uc) + (v - vc) * (v - vc);
      // Draw every number of the pixel whatever happens, so pixels stay independent.
      const double n_int = normal(fg), n_range = normal(fg), u_out = uniform01(fg),
                   u_exp = uniform01(fg);
      std::array<double, kMaxGammaShape> u_more{};
      if (gamma)
        for (int i = 1; i < std::min(nm.outlier_gamma_shape, kMaxGammaShape); ++i)
          u_more[i - 1] = uniform01(fg);
      const double intensity = nm.peak_dn * frame_factor *
                               std::exp(-r2 / (2.0 * nm.profile_sigma_px * nm.profile_sigma_px)) *
                               std::exp(nm.pixel_variation * n_int);
      if (intensity < nm.min_detect_dn) continue;
      const auto dn = static_cast<std::uint16_t>(std::lround(std::min(intensity, nm.max_dn)));
      const double clean = pixel_clean_range(ctx, t, u, v);
      if (!std::isfinite(clean)) {
        ++st->off_n[k];
        continue;
      }
      const double pixel_noise = nm.pixel_sd_m(dn) * n_range;
      double outlier = 0.0;
      if (u_out < nm.outlier_fraction) {
        outlier = outlier_displacement_m(nm, u_exp, u_more);
        ++st->outliers_n[k];
      }
      const double range =
          clean + st->jitter[k] + pixel_noise + outlier + (ctx.seq.jump[k] ? nm.jump_m : 0.0);
      const std::size_t at = (k * H + r) * W + c;
      frames->range_m[at] = static_cast<float>(range);
      frames->intensity_dn[at] = dn;
      ++st->valid_n[k];
      st->clean_sum[k] += clean;
      ++st->clean_n[k];
      st->clean_lo[k] = std::min(st->clean_lo[k], clean);
      st->clean_hi[k] = std::max(st->clean_hi[k], clean);
      if (dn >= ctx.config.intensity_threshold_dn) {
        ch_sum += pixel_noise + outlier;
        ++ch_n;
      }
    }
  if (ch_n > 0) st->channel_noise[k] = st->jitter[k] + ch_sum / ch_n;
}

lidar::FlashFrames empty_frames(const SimPreset& preset, const ScanPlan& scan, std::size_t n,
                                const GncSequences& seq) {
  const FlashFrameSettings& fs = preset.flash_frames;
  lidar::FlashFrames frames;
  frames.instrument = scan.instrument;
  frames.height = fs.window_px;
  frames.width = fs.window_px;
  frames.t_emit_tdb_s.resize(n);
  const std::size_t pixels = n * fs.window_px * fs.window_px;
  frames.range_m.assign(pixels, std::numeric_limits<float>::quiet_NaN());
  frames.intensity_dn.assign(pixels, 0);
  frames.window_origin_px = seq.origin;
  frames.gain.assign(n, static_cast<std::int16_t>(fs.nominal_gain));
  frames.doe_mode.assign(n, fs.doe_mode);
  return frames;
}

ScanTruth gnc_scan_truth(const ScanPlan& scan, const lidar::FlashFrames& frames,
                         const GncSequences& seq, const GncFrameStats& st) {
  ScanTruth out;
  const std::size_t n_frames = frames.t_emit_tdb_s.size();
  out.id = scan.id;
  out.instrument = scan.instrument;
  out.flash = true;
  out.shots = n_frames;
  out.t_begin_tdb_s = frames.t_emit_tdb_s.front();
  out.t_end_tdb_s = frames.t_emit_tdb_s.back();
  out.noise_sd_m = sd_ddof0(st.channel_noise);
  out.jitter_sd_m = sd_ddof0(st.jitter);
  for (std::size_t k = 0; k < n_frames; ++k)
    if (seq.jump[k]) out.jump_frames.push_back(static_cast<int>(k));
  out.jump_runs = seq.jump_runs;
  double sum = 0.0, lo = 1e300, hi = -1e300;
  std::size_t n = 0, outl = 0, off = 0;
  for (std::size_t k = 0; k < n_frames; ++k) {
    sum += st.clean_sum[k];
    n += st.clean_n[k];
    outl += st.outliers_n[k];
    off += st.off_n[k];
    lo = std::min(lo, st.clean_lo[k]);
    hi = std::max(hi, st.clean_hi[k]);
  }
  out.returns = n;
  out.off_dtm = off;
  out.mean_range_m = n ? sum / n : kNaN;
  out.min_range_m = n ? lo : kNaN;
  out.max_range_m = n ? hi : kNaN;
  out.outlier_fraction = n ? static_cast<double>(outl) / n : 0.0;
  return out;
}

WrittenScan simulate_gnc(const SimulationTruth& truth, const ScanPlan& scan,
                         const std::string& out_dir, Progress* progress) {
  const lidar::InstrumentConfig& config = config_of(truth, scan.instrument);
  const FlashNoiseModel& nm = noise_of(truth, scan.instrument);
  const auto n_frames = static_cast<std::size_t>(std::llround(scan.duration_s * scan.rate_hz));
  const std::uint64_t scan_seed = mix(truth.seed, 0x6C, scan.index);
  const GncSequences seq = draw_gnc_sequences(truth, scan, nm, n_frames, scan_seed);
  const GncScanContext ctx{truth, scan,     truth_geometry(truth, scan.instrument), config, nm,
                           seq,   scan_seed};
  lidar::FlashFrames frames = empty_frames(truth.preset, scan, n_frames, seq);
  GncFrameStats st(n_frames);
  std::atomic<std::size_t> done{0};
  progress->stage(scan.id);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n_frames, kGncFrameGrain),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t k = range.begin(); k != range.end(); ++k)
                        simulate_gnc_frame(ctx, k, &frames, &st);
                      const std::size_t d = done.fetch_add(range.size()) + range.size();
                      progress->fraction(static_cast<double>(d) / n_frames);
                    });

  WrittenScan w;
  w.config.id = scan.id;
  w.config.instrument = scan.instrument;
  const std::string frames_path = out_dir + "/lidar/" + scan.stem + ".h5";
  const std::string tel_path = out_dir + "/lidar/" + scan.stem + "_telemetry.csv";
  lidar::write_flash_frames(frames_path, frames, truth.preset.flash_frames.deflate_level);
  lidar::write_telemetry_csv(tel_path,
                             lidar::telemetry_from_frames(frames, config.intensity_threshold_dn));
  w.bytes = file_bytes(frames_path) + file_bytes(tel_path);
  w.config.frames_paths = {frames_path};
  w.config.telemetry_path = tel_path;
  w.truth = gnc_scan_truth(scan, frames, seq, st);
  return w;
}

// ----------------------------------------------------------------------------------------------
// truth.json

nlohmann::json vec(const Eigen::Vector2d& v) { return nlohmann::json::array({v.x(), v.y()}); }
nlohmann::json vec(const Eigen::Vector3d& v) {
  return nlohmann::json::array({v.x(), v.y(), v.z()});
}
nlohmann::json clock_json(const lidar::ClockModel& c) {
  return {{"a", c.a}, {"b", c.b}, {"c", c.c}, {"t_ref", c.t_ref_s}};
}
nlohmann::json num(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

nlohmann::json flash_noise_json(const FlashNoiseModel& nm) {
  return {{"jitter_sd_m", nm.jitter_sd_m},         {"sd_at_400_dn_m", nm.sd_at_400_dn_m},
          {"sd_at_1300_dn_m", nm.sd_at_1300_dn_m}, {"sd_floor_m", nm.sd_floor_m},
          {"sd_efold_dn", nm.sd_efold_dn},         {"outlier_fraction", nm.outlier_fraction},
          {"outlier_mean_m", nm.outlier_mean_m},   {"jump_m", nm.jump_m}};
}

// Hard: the unit's own noise (pixel SD law scaled, jitter, gamma-shaped outliers).
nlohmann::json hard_flash_noise_json(const FlashNoiseModel& nm) {
  nlohmann::json j = flash_noise_json(nm);
  j["pixel_sd_scale"] = nm.pixel_sd_scale;
  j["pixel_sd_at_1300_dn_m"] = nm.pixel_sd_m(nm.sd_linear_end_dn);
  j["pixel_sd_at_400_dn_m"] = nm.pixel_sd_m(nm.sd_knee_dn);
  j["outlier_shape"] =
      nm.outlier_shape == FlashNoiseModel::OutlierShape::kGamma ? "gamma" : "exponential";
  j["outlier_gamma_shape"] = nm.outlier_gamma_shape;
  return j;
}

nlohmann::json instruments_json(const SimulationTruth& t) {
  const SimInstruments& ins = t.instruments;
  nlohmann::json j;
  j["GNC-1"] = {{"range_bias_m", ins.gnc1_bias_m},
                {"boresight_mdeg", vec(ins.gnc1_boresight_mdeg)},
                {"clock", clock_json(ins.gnc1.clock)}};
  j["GNC-2"] = {{"range_bias_m", ins.gnc2_bias_m},
                {"boresight_mdeg", vec(ins.gnc2_boresight_mdeg)},
                {"clock", clock_json(ins.gnc2.clock)},
                {"jump_m", t.flash_noise.jump_m}};
  j["OLA"] = {{"range_bias_m", ins.ola.range_bias_m},
              {"boresight_mdeg", vec(ins.ola.boresight_mdeg)},
              {"clock", clock_json(ins.ola.clock)}};
  if (t.preset.hard.enabled) {
    j["GNC-1"]["noise"] = hard_flash_noise_json(ins.gnc1_noise);
    j["GNC-2"]["noise"] = hard_flash_noise_json(ins.gnc2_noise);
  }
  return j;
}

nlohmann::json scan_json(const ScanTruth& s, bool hard) {
  nlohmann::json o = {{"instrument", s.instrument},
                      {"noise_sd_m", num(s.noise_sd_m)},
                      {"t_begin_tdb_s", s.t_begin_tdb_s},
                      {"t_end_tdb_s", s.t_end_tdb_s},
                      {"mean_range_m", num(s.mean_range_m)},
                      {"min_range_m", num(s.min_range_m)},
                      {"max_range_m", num(s.max_range_m)},
                      {"returns", s.returns},
                      {"off_dtm", s.off_dtm}};
  if (!s.flash) {
    o["shots"] = s.shots;
    return o;
  }
  o["jump_frames"] = s.jump_frames;
  o["frames"] = s.shots;
  o["jitter_sd_m"] = num(s.jitter_sd_m);
  o["outlier_fraction"] = s.outlier_fraction;
  if (hard) {
    nlohmann::json runs = nlohmann::json::array();
    int longest = 0;
    for (const auto& r : s.jump_runs) {
      runs.push_back({r[0], r[1]});
      longest = std::max(longest, r[1]);
    }
    o["jump_runs"] = runs;
    o["longest_jump_run"] = longest;
    o["jump_fraction"] = s.shots ? static_cast<double>(s.jump_frames.size()) / s.shots : 0.0;
  }
  return o;
}

nlohmann::json trajectory_error_json(const OdErrorModel& od, bool hard) {
  nlohmann::json terms = nlohmann::json::array();
  for (const auto& term : od.terms)
    terms.push_back({{"period_s", term.period_s},
                     {"amplitude_m", vec(term.amplitude_m)},
                     {"phase_rad", vec(term.phase_rad)}});
  nlohmann::json j = {
      {"model", "written = truth + sum_k A_k sin(2 pi (t - t_ref) / P_k + phi_k), per N axis"},
      {"t_ref_tdb_s", od.t_ref_tdb_s},
      {"terms", terms}};
  if (hard) {
    j["model"] =
        "written = truth + sum_k A_k sin(2 pi (t - t_ref) / P_k + phi_k) + sum_j dv_j (t - t_j) "
        "for t > t_j, per N axis";
    nlohmann::json steps = nlohmann::json::array();
    for (const auto& s : od.steps)
      steps.push_back({{"t_tdb_s", s.t_tdb_s}, {"dv_m_s", vec(s.dv_m_s)}});
    j["steps"] = steps;
  }
  return j;
}

// Hard: attitude knowledge error (its per-scan offsets and drifts) and the track boulders.
void add_hard_json(const SimulationTruth& t, nlohmann::json* j) {
  const AttitudeErrorModel& a = t.attitude_error;
  nlohmann::json offsets = nlohmann::json::object(), drifts = nlohmann::json::object();
  for (const auto& seg : a.segments) {
    offsets[seg.scan_id] = vec(seg.offset_urad);
    drifts[seg.scan_id] = vec(seg.drift_urad);
  }
  (*j)["attitude_error"] = {
      {"model",
       "R_written = R_true exp([e]x), e per S axis = offset_s + drift_s (t - t_mid_s) / "
       "(duration_s / 2) + white jitter per sample, s the scan whose segment holds t (segment "
       "edges half-way between scans); offsets and drifts independent between scans"},
      {"sigma_urad", a.sigma_urad},
      {"drift_sd_urad", a.drift_sd_urad},
      {"jitter_sd_urad", a.jitter_sd_urad},
      {"realised_rms_urad", vec(a.realised_rms_urad)},
      {"scan_offset_urad", offsets},
      {"scan_drift_urad", drifts}};
  nlohmann::json boulders = nlohmann::json::array();
  for (const auto& [scan, b] : t.track_boulders)
    boulders.push_back({{"scan", scan},
                        {"dir_A", vec(b.dir_A)},
                        {"height_m", b.height_m},
                        {"diameter_m", 2.0 * b.radius_m}});
  (*j)["track_boulders"] = boulders;
  (*j)["conditions"] = {{"beam_subrays_per_pixel", t.preset.flash_frames.beam_subrays_per_axis *
                                                       t.preset.flash_frames.beam_subrays_per_axis},
                        {"outlier_shape", "gamma"},
                        {"jump_run_length", "Pareto: P(L > x) ~ x^-alpha"},
                        {"jump_run_tail_exponent", t.preset.hard.jump_run_tail_exponent},
                        {"jump_run_max_frames", t.preset.hard.jump_run_max_frames}};
}

nlohmann::json truth_json(const SimulationTruth& t, const SimulateOptions& options) {
  using nlohmann::json;
  const bool hard = t.preset.hard.enabled;
  json j;
  j["format"] = "xcal-truth";
  j["version"] = 1;
  j["preset"] = t.preset.name;
  j["seed"] = options.seed;
  j["instruments"] = instruments_json(t);
  json scans = json::object();
  for (const ScanTruth& s : t.scans) scans[s.id] = scan_json(s, hard);
  j["scans"] = scans;
  j["trajectory_error"] = trajectory_error_json(t.od_error, hard);
  j["noise_model"]["flash"] = flash_noise_json(t.flash_noise);
  j["noise_model"]["ola"] = {{"range_sd_m", t.ola_noise.range_sd_m},
                             {"no_return_fraction", t.ola_noise.no_return_fraction}};
  j["body"] = {{"shape_frame_ypr_mdeg", vec(t.body.shape_frame_ypr_mdeg)},
               {"cf_offset_m", vec(t.body.cf_offset_m)},
               {"mean_radius_m", t.terrain->options().mean_radius_m},
               {"terrain_seed", t.terrain->options().seed},
               {"boulders", t.terrain->boulders().size()}};
  json tiles = json::array();
  for (const auto& tile : t.truth_tiles)
    tiles.push_back({{"name", tile.name},
                     {"spacing_m", tile.spacing_m},
                     {"half_extent_m", {tile.half_u_m, tile.half_v_m}}});
  j["truth_terrain"] = {{"tiles", tiles}, {"global_cells_per_edge", t.preset.truth_global_cells}};
  if (hard) add_hard_json(t, &j);
  if (t.preset.limb.enabled) add_limb_json(t, &j);
  return j;
}

}  // namespace

std::vector<std::string> SimulateOptions::validate() const {
  std::vector<std::string> p;
  const auto& names = simulate_presets();
  if (std::find(names.begin(), names.end(), preset) == names.end())
    p.push_back("preset = '" + preset +
                "': must be one of quick, orbital-b, hard, limb-quick, limb-crossing");
  if (out_dir.empty()) p.push_back("out_dir = '': must name a folder");
  return p;
}

const std::vector<std::string>& simulate_presets() {
  static const std::vector<std::string> names{"quick", "orbital-b", "hard", "limb-quick",
                                              "limb-crossing"};
  return names;
}

namespace {

struct TablePaths {
  std::string body, spacecraft, attitude;
};

TablePaths write_tables(const Tables& tables, const std::string& out_dir, std::uint64_t* bytes) {
  TablePaths p{out_dir + "/ephemeris/body_ssb.csv", out_dir + "/ephemeris/sc_body.csv",
               out_dir + "/ephemeris/attitude.csv"};
  lidar::write_ephemeris_csv(p.body, tables.body,
                             {"xcal simulate: Bennu centre of mass wrt the SSB, J2000 (N) axes",
                              "Kepler orbit about the Sun (Sun at the SSB), sampled every 60 s"});
  lidar::write_ephemeris_csv(p.spacecraft, tables.sc_od,
                             {"xcal simulate: spacecraft wrt the body centre of mass, N axes",
                              "orbit-determination reconstruction (truth + smooth error, "
                              "truth.json trajectory_error), sampled every 10 s"});
  lidar::write_attitude_csv(p.attitude, tables.attitude_written,
                            {"xcal simulate: q_S_to_N, nadir pointing (+Z to the body centre, "
                             "+X toward the Sun), sampled every 1 s"});
  *bytes += file_bytes(p.body) + file_bytes(p.spacecraft) + file_bytes(p.attitude);
  return p;
}

lidar::Campaign campaign_of(const SimulationTruth& truth, const std::string& out_dir,
                            const TablePaths& tables, const TerrainProducts& terrain) {
  lidar::Campaign campaign;
  campaign.name = truth.preset.name;
  campaign.path = out_dir + "/campaign.toml";
  campaign.directory = out_dir;
  campaign.body = truth.body;
  campaign.body.ephemeris_path = tables.body;
  campaign.body.dtms = terrain.dtms;
  campaign.spacecraft.ephemeris_path = tables.spacecraft;
  campaign.spacecraft.attitude_path = tables.attitude;
  campaign.spacecraft.attitude_sigma_urad = truth.attitude_error.sigma_urad;
  campaign.instruments = {truth.instruments.ola, truth.instruments.gnc1, truth.instruments.gnc2};
  return campaign;
}

std::string summary_message(const SimulateSummary& s, const std::string& preset,
                            std::uint64_t seed) {
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "simulated %s (seed %llu): %d scans, %zu OLA shots, %zu GNC frames, %.1f MB in "
                "%.1f s",
                preset.c_str(), static_cast<unsigned long long>(seed), s.scans, s.ola_shots,
                s.flash_frames, s.bytes_written / 1e6, s.seconds);
  return buf;
}

}  // namespace

SimulateSummary simulate_campaign(const SimulateOptions& options,
                                  std::shared_ptr<SimulationTruth>* truth_out) {
  const std::vector<std::string> problems = options.validate();
  if (!problems.empty()) {
    std::string m = "simulate:";
    for (const auto& s : problems) m += " " + s + ";";
    throw std::invalid_argument(m);
  }
  const auto t_start = Clock::now();
  Progress progress(options.progress);
  auto truth = std::make_shared<SimulationTruth>();
  truth->preset = sim_preset(options.preset);
  truth->seed = options.seed;
  truth->flash_noise = truth->preset.flash_noise;
  truth->ola_noise = truth->preset.ola_noise;

  const fs::path out = fs::absolute(fs::path(options.out_dir)).lexically_normal();
  const std::string out_dir = out.string();
  for (const char* sub : {"", "/dtm", "/lidar"}) fs::create_directories(out_dir + sub);
  if (!options.spice) fs::create_directories(out_dir + "/ephemeris");

  SimulateSummary summary;
  progress.stage("world");
  const Tables tables = build_world(truth.get());
  const TablePaths table_paths =
      options.spice ? TablePaths{} : write_tables(tables, out_dir, &summary.bytes_written);
  const TerrainProducts terrain = build_terrain(truth.get(), out_dir, &progress);
  summary.bytes_written += terrain.bytes;
  lidar::Campaign campaign = campaign_of(*truth, out_dir, table_paths, terrain);
  if (options.spice) {
    write_spice_geometry(tables.body, tables.sc_od, tables.attitude_written, out_dir, &campaign,
                         &summary.bytes_written);
    write_spice_dtms(out_dir, &campaign, &summary.bytes_written);
  }

  for (const ScanPlan& scan : truth->schedule) {
    if (scan.flash && truth->preset.limb.enabled) {
      progress.stage(scan.id);
      LimbWrittenScan w = simulate_limb_scan(truth.get(), scan, out_dir);
      summary.bytes_written += w.bytes;
      summary.flash_frames += w.frames;
      campaign.scans.push_back(w.config);
      truth->scans.push_back(std::move(w.truth));
      continue;
    }
    WrittenScan w = scan.flash ? simulate_gnc(*truth, scan, out_dir, &progress)
                               : simulate_ola(*truth, scan, out_dir, &progress);
    summary.bytes_written += w.bytes;
    (scan.flash ? summary.flash_frames : summary.ola_shots) += w.truth.shots;
    campaign.scans.push_back(w.config);
    truth->scans.push_back(std::move(w.truth));
  }

  finish_limb_truth(truth.get());
  progress.stage("campaign.toml and truth.json");
  lidar::write_campaign(campaign.path, campaign);
  summary.bytes_written += file_bytes(campaign.path);
  const std::string truth_path = out_dir + "/truth.json";
  const std::string text = truth_json(*truth, options).dump(2) + "\n";
  lidar::write_file_atomically(truth_path, [&](std::ostream& o) { o << text; });
  summary.bytes_written += file_bytes(truth_path);
  progress.finish();

  summary.ok = true;
  summary.campaign_path = campaign.path;
  summary.truth_path = truth_path;
  summary.scans = static_cast<int>(campaign.scans.size());
  summary.seconds = std::chrono::duration<double>(Clock::now() - t_start).count();
  summary.message = summary_message(summary, truth->preset.name, options.seed);
  if (truth_out) *truth_out = truth;
  return summary;
}

}  // namespace xcal::pipelines
