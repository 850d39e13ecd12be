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
#include "lidar/telemetry.hpp"
#include "lidar/time.hpp"
#include "pipelines/sim_world.hpp"

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
constexpr double kPi = 3.14159265358979323846;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// ----------------------------------------------------------------------------------------------
// Random numbers.

std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

std::uint64_t mix(std::uint64_t a, std::uint64_t b, std::uint64_t c = 0) {
  return splitmix64(splitmix64(splitmix64(a) ^ b) ^ c);
}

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
double uniform01(std::mt19937_64& g) { return static_cast<double>(g() >> 11) * 0x1.0p-53; }
double uniform(std::mt19937_64& g, double lo, double hi) { return lo + (hi - lo) * uniform01(g); }
double normal(std::mt19937_64& g) {
  const double u1 = uniform01(g) + 0x1.0p-54, u2 = uniform01(g);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
}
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
    std::fprintf(stderr, "\r\033[Ksimulate: %s %3.0f%%", what_.c_str(), 100.0 * f);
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

double sd_ddof0(const std::vector<double>& v) {
  double sum = 0.0, n = 0.0;
  for (double x : v)
    if (std::isfinite(x)) sum += x, n += 1.0;
  if (n == 0.0) return kNaN;
  const double mean = sum / n;
  double ss = 0.0;
  for (double x : v)
    if (std::isfinite(x)) ss += (x - mean) * (x - mean);
  return std::sqrt(ss / n);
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

struct Tables {
  std::vector<lidar::StateSample> body, sc_truth, sc_od;
  std::vector<lidar::AttitudeSample> attitude;
};

Tables build_world(SimulationTruth* truth) {
  const SimPreset& preset = truth->preset;
  std::mt19937_64 g(mix(truth->seed, 0x3011D));
  const double t0 = et_of_utc(preset.start_utc);
  truth->schedule = make_schedule(preset, t0);
  const double t_first = truth->schedule.front().t_begin_tdb_s;
  const double t_last = truth->schedule.back().t_begin_tdb_s + truth->schedule.back().duration_s;
  const double margin = 600.0;
  const double t_begin = std::floor((t_first - margin) / 60.0) * 60.0;
  const double t_end = std::ceil((t_last + margin) / 60.0) * 60.0;

  // Body: Bennu's IAU model (SPEC section 4 example), a small shape-frame and cf offset.
  lidar::BodyConfig& body = truth->body;
  body.name = "Bennu";
  body.rotation.pole_ra_deg = 86.6388;
  body.rotation.pole_dec_deg = -65.1086;
  body.rotation.pm_w0_deg = 89.6456;
  body.rotation.pm_rate_deg_day = 2010.489449;
  body.shape_frame_ypr_mdeg =
      Eigen::Vector3d(uniform(g, -30, 30), uniform(g, -30, 30), uniform(g, -30, 30));
  body.cf_offset_m =
      Eigen::Vector3d(uniform(g, -0.5, 0.5), uniform(g, -0.5, 0.5), uniform(g, -0.5, 0.5));
  body.shape_scale = 1.0;

  Tables tables;
  for (double t = t_begin; t <= t_end + 1e-6; t += 60.0)
    tables.body.push_back(bennu_heliocentric_state(t));

  // Terminator orbit: normal along the Sun direction at t0 (tilted 2 deg), starting at
  // latitude ~ -15 deg so that the periods see the mid-latitudes and the ridge.
  const Eigen::Vector3d sun0 = -bennu_heliocentric_state(t0).position_m.normalized();
  const double ra = body.rotation.pole_ra_deg * kPi / 180.0,
               dec = body.rotation.pole_dec_deg * kPi / 180.0;
  const Eigen::Vector3d pole(std::cos(dec) * std::cos(ra), std::cos(dec) * std::sin(ra),
                             std::sin(dec));
  Eigen::Vector3d h = sun0;
  const Eigen::Vector3d tilt_axis = h.cross(pole).normalized();
  h = Eigen::AngleAxisd(2.0 * kPi / 180.0, tilt_axis) * h;
  TerminatorOrbit orbit;
  orbit.radius_m = 950.0 + uniform(g, -10.0, 10.0);
  orbit.gm_m3_s2 = 4.9;
  orbit.q_N = (pole - pole.dot(h) * h).normalized();
  orbit.p_N = orbit.q_N.cross(h);
  orbit.t_ref_tdb_s = t0;
  orbit.theta0_rad = (-15.0 + uniform(g, -3.0, 3.0)) * kPi / 180.0;

  // OD error: three sinusoids per axis, periods 2.5-8 h, amplitudes 3-9 cm (|e| <= ~0.47 m).
  truth->od_error.t_ref_tdb_s = t0;
  for (int k = 0; k < 3; ++k) {
    OdErrorModel::Term term;
    term.period_s = uniform(g, 2.5, 8.0) * 3600.0;
    for (int a = 0; a < 3; ++a) {
      term.amplitude_m[a] = uniform(g, 0.03, 0.09);
      term.phase_rad[a] = uniform(g, 0.0, 2.0 * kPi);
    }
    truth->od_error.terms.push_back(term);
  }
  for (double t = t_begin; t <= t_end + 1e-6; t += 10.0) {
    const lidar::StateSample s = orbit.state(t);
    tables.sc_truth.push_back(s);
    lidar::StateSample od = s;
    od.position_m += truth->od_error.error_m(t);
    od.velocity_m_s += truth->od_error.rate_m_s(t);
    tables.sc_od.push_back(od);
  }
  // Attitude every second from the true position (star trackers do not need the OD).
  const lidar::EphemerisTable body_table(tables.body);
  for (double t = t_begin; t <= t_end + 1e-6; t += 1.0) {
    const Eigen::Vector3d sun = -body_table.state(t).position_m.normalized();
    tables.attitude.push_back({t, nadir_attitude_q(orbit.state(t).position_m, sun)});
  }
  // Sign continuity of the written quaternions (the reader enforces it too).
  for (std::size_t i = 1; i < tables.attitude.size(); ++i)
    if (tables.attitude[i].q_wxyz.dot(tables.attitude[i - 1].q_wxyz) < 0.0)
      tables.attitude[i].q_wxyz = -tables.attitude[i].q_wxyz;

  for (lidar::World* w : {&truth->truth_world, &truth->od_world}) {
    w->body.ephemeris_ssb = lidar::EphemerisTable(tables.body);
    w->body.rotation = body.rotation;
    w->body.T_A_from_B = lidar::T_A_from_B(body.shape_frame_ypr_mdeg);
    w->body.cf_offset_B_m = body.cf_offset_m;
    w->body.shape_scale = body.shape_scale;
    w->spacecraft.attitude = lidar::AttitudeTable(tables.attitude);
  }
  truth->truth_world.spacecraft.ephemeris_body = lidar::EphemerisTable(tables.sc_truth);
  truth->od_world.spacecraft.ephemeris_body = lidar::EphemerisTable(tables.sc_od);

  // Instruments. OLA: the reference (a-priori = truth = 0). GNC: bias, boresight, clock drawn.
  SimInstruments& ins = truth->instruments;
  ins.ola.name = "OLA";
  ins.ola.kind = lidar::InstrumentKind::kScanning;
  ins.ola.lever_arm_m = Eigen::Vector3d(-0.60, 0.30, 1.50);
  auto flash = [&](const std::string& name, const Eigen::Vector3d& lever) {
    lidar::InstrumentConfig c;
    c.name = name;
    c.kind = lidar::InstrumentKind::kFlash;
    c.lever_arm_m = lever;
    c.array_width_px = c.array_height_px = 128;
    c.principal_point_px = Eigen::Vector2d(63.5, 63.5);
    c.ifov_rad = 0.818e-3;
    c.intensity_threshold_dn = 500.0;
    c.clock.a = 0.0;
    c.clock.b = sign(g) * uniform(g, 0.5e-7, 2.0e-7);
    c.clock.c = uniform(g, -1e-3, 1e-3);
    c.clock.t_ref_s = t0;
    return c;
  };
  ins.gnc1 = flash("GNC-1", Eigen::Vector3d(0.50, 0.80, 1.20));
  ins.gnc2 = flash("GNC-2", Eigen::Vector3d(0.50, -0.80, 1.20));
  ins.gnc1_bias_m = uniform(g, 0.25, 0.45);
  ins.gnc2_bias_m = -uniform(g, 0.20, 0.40);
  auto boresight = [&]() {
    return Eigen::Vector2d(sign(g) * uniform(g, 1.5, 5.0), sign(g) * uniform(g, 1.5, 5.0));
  };
  ins.gnc1_boresight_mdeg = boresight();
  ins.gnc2_boresight_mdeg = boresight();
  ins.ola_truth = lidar::instrument_geometry(ins.ola);
  ins.gnc1_truth = lidar::instrument_geometry(ins.gnc1);
  ins.gnc1_truth.range_bias_m = ins.gnc1_bias_m;
  ins.gnc1_truth.boresight_rad = ins.gnc1_boresight_mdeg * lidar::kMdegToRad;
  ins.gnc2_truth = lidar::instrument_geometry(ins.gnc2);
  ins.gnc2_truth.range_bias_m = ins.gnc2_bias_m;
  ins.gnc2_truth.boresight_rad = ins.gnc2_boresight_mdeg * lidar::kMdegToRad;
  return tables;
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

// ----------------------------------------------------------------------------------------------
// OLA raster: the fast axis sweeps elevation -5..+5 deg and back (one line per ola_line_s),
// the slow axis steps azimuth from -5 to +5 deg over the lasing period.

struct Raster {
  std::size_t shots = 0, per_line = 1, lines = 1;
  double half_rad = 5.0 * kPi / 180.0;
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
  r.shots = static_cast<std::size_t>(std::llround(scan.duration_s * scan.rate_hz));
  r.per_line = std::max<std::size_t>(2, std::llround(preset.ola_line_s * scan.rate_hz));
  r.lines = std::max<std::size_t>(1, (r.shots + r.per_line - 1) / r.per_line);
  return r;
}

// ----------------------------------------------------------------------------------------------
// Footprints and tiles.

std::vector<Eigen::Vector3d> footprint_points(const SimulationTruth& truth, const ScanPlan& scan,
                                              const lidar::SurfaceIntersector& coarse) {
  const lidar::InstrumentGeometry& geom = truth_geometry(truth, scan.instrument);
  std::vector<double> times;
  std::vector<Eigen::Vector3d> los;
  const double step = scan.flash ? 2.0 : 3.0;
  const int n = std::max(2, static_cast<int>(std::ceil(scan.duration_s / step)) + 1);
  for (int k = 0; k < n; ++k) {
    const double t = scan.t_begin_tdb_s + scan.duration_s * k / (n - 1);
    if (scan.flash) {
      const lidar::InstrumentConfig& c = config_of(truth, scan.instrument);
      for (double du : {-4.5, 0.0, 4.5})
        for (double dv : {-4.5, 0.0, 4.5}) {
          times.push_back(t);
          los.push_back(lidar::flash_los_L(63.5 + du, 63.5 + dv, c.principal_point_px.x(),
                                           c.principal_point_px.y(), c.ifov_rad));
        }
    } else {
      const double h = 5.0 * kPi / 180.0;
      for (double a : {-h, 0.0, h})
        for (double e : {-h, 0.0, h}) {
          times.push_back(t);
          los.push_back(lidar::scanning_los_L(a, e));
        }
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
                              const std::vector<dtm::TileSpec>& specs, const std::string& name) {
  auto inside = [](const dtm::TileSpec& t, const Eigen::Vector3d& p) {
    if (p.normalized().dot(t.centre_dir_A) <= 0.2) return false;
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

TerrainProducts build_terrain(SimulationTruth* truth, const std::string& out_dir,
                              Progress* progress) {
  const SimPreset& preset = truth->preset;
  TerrainProducts products;
  progress->stage("terrain");
  dtm::TerrainOptions topt;
  topt.seed = mix(truth->seed, 0x7E88A1);
  topt.roughness_min_wavelength_m = 2.0 * preset.truth_gnc_spacing_m;
  truth->terrain = std::make_unique<dtm::Terrain>(topt);
  const dtm::Terrain& terrain = *truth->terrain;

  dtm::TriangleMesh truth_global = dtm::make_global_mesh(terrain, preset.truth_global_cells);
  progress->stage("footprints");
  std::vector<std::vector<Eigen::Vector3d>> foot(truth->schedule.size());
  {
    std::vector<dtm::TriangleMesh> coarse_meshes{truth_global};
    const dtm::RayScene coarse(std::move(coarse_meshes));
    for (std::size_t s = 0; s < truth->schedule.size(); ++s)
      foot[s] = footprint_points(*truth, truth->schedule[s], coarse);
  }

  // Tiles: GNC strips (truth 5 cm, campaign 20 cm), OLA footprints merged greedily in time.
  std::vector<dtm::TileSpec> gnc_truth, gnc_campaign, ola_campaign;
  std::vector<Eigen::Vector3d> group;
  int tile_no = 0;
  auto close_group = [&]() {
    if (group.empty()) return;
    ola_campaign.push_back(dtm::fit_tile(group, preset.campaign_margin_m,
                                         preset.campaign_tile_spacing_m,
                                         "ola_region_" + std::to_string(++tile_no)));
    group.clear();
  };
  for (std::size_t s = 0; s < truth->schedule.size(); ++s) {
    const ScanPlan& scan = truth->schedule[s];
    if (scan.flash) {
      gnc_truth.push_back(dtm::fit_tile(foot[s], preset.gnc_strip_margin_m,
                                        preset.truth_gnc_spacing_m, "truth_" + scan.stem));
      gnc_campaign.push_back(dtm::fit_tile(foot[s], preset.campaign_margin_m,
                                           preset.campaign_tile_spacing_m, "tile_" + scan.stem));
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

  // Campaign DTM: all tiles merged into one mesh (written and dropped), then the global OBJ.
  const std::string dtm_dir = out_dir + "/dtm";
  std::vector<dtm::TileSpec> campaign_tiles = gnc_campaign;
  campaign_tiles.insert(campaign_tiles.end(), ola_campaign.begin(), ola_campaign.end());
  {
    std::vector<dtm::TriangleMesh> meshes;
    for (std::size_t i = 0; i < campaign_tiles.size(); ++i) {
      progress->stage("campaign DTM " + campaign_tiles[i].name);
      meshes.push_back(dtm::make_tile_mesh(terrain, campaign_tiles[i], preset.campaign_dtm_error_m,
                                           mix(truth->seed, 0xD7A, i)));
    }
    const dtm::TriangleMesh tiles = merge_tiles(std::move(meshes), campaign_tiles, "tiles");
    const std::string path = dtm_dir + "/tiles.ply";
    dtm::write_ply(path, tiles);
    products.bytes += file_bytes(path);
    products.campaign_facets += tiles.num_facets();
    products.dtms.push_back({path, 1.0, "m"});
  }
  {
    progress->stage("campaign global DTM");
    const dtm::TriangleMesh global = dtm::make_global_mesh(terrain, preset.campaign_global_cells);
    const std::string path = dtm_dir + "/global.obj";
    write_obj_km(path, global,
                 {"xcal simulate: synthetic Bennu-like global shape model (A frame), km",
                  "cube-sphere, " + std::to_string(preset.campaign_global_cells) +
                      " cells per edge, " + std::to_string(global.num_facets()) + " facets"});
    products.bytes += file_bytes(path);
    products.campaign_facets += global.num_facets();
    products.dtms.push_back({path, 1000.0, "km"});
  }
  truth->campaign_tiles = campaign_tiles;

  // Truth scene: GNC strips (fine) and OLA regions (grid shifted half a cell) merged into one
  // mesh, then the truth global mesh.
  std::vector<dtm::TriangleMesh> tile_meshes;
  for (const auto& t : gnc_truth) {
    progress->stage("truth terrain " + t.name);
    tile_meshes.push_back(dtm::make_tile_mesh(terrain, t));
    truth->truth_tiles.push_back(t);
  }
  for (auto t : ola_campaign) {
    t.name = "truth_" + t.name;
    t.spacing_m = preset.truth_ola_spacing_m;
    t.shift_u_m = t.shift_v_m = 0.5 * t.spacing_m;
    progress->stage("truth terrain " + t.name);
    tile_meshes.push_back(dtm::make_tile_mesh(terrain, t));
    truth->truth_tiles.push_back(t);
  }
  std::vector<dtm::TriangleMesh> truth_meshes;
  truth_meshes.push_back(merge_tiles(std::move(tile_meshes), truth->truth_tiles, "truth tiles"));
  truth_meshes.push_back(std::move(truth_global));
  for (const auto& m : truth_meshes) products.truth_facets += m.num_facets();
  progress->stage("truth ray scene");
  truth->truth_scene = std::make_unique<dtm::RayScene>(std::move(truth_meshes));
  return products;
}

// ----------------------------------------------------------------------------------------------
// OLA scans.

struct WrittenScan {
  lidar::ScanConfig config;
  ScanTruth truth;
  std::uint64_t bytes = 0;
};

WrittenScan simulate_ola(const SimulationTruth& truth, const ScanPlan& scan,
                         const std::string& out_dir, Progress* progress) {
  const SimPreset& preset = truth.preset;
  const lidar::InstrumentGeometry& geom = truth.instruments.ola_truth;
  const lidar::InstrumentConfig& config = truth.instruments.ola;
  const lidar::InstrumentGeometry apriori = lidar::instrument_geometry(config);
  const Raster raster = raster_of(preset, scan);
  const std::uint64_t scan_seed = mix(truth.seed, 0x01A, scan.index);
  const double dt = 1.0 / scan.rate_hz;
  WrittenScan w;
  w.config.id = scan.id;
  w.config.instrument = scan.instrument;
  w.truth.id = scan.id;
  w.truth.instrument = scan.instrument;
  w.truth.flash = false;
  w.truth.shots = raster.shots;
  w.truth.t_begin_tdb_s = scan.t_begin_tdb_s;
  w.truth.t_end_tdb_s = scan.t_begin_tdb_s + (raster.shots - 1) * dt;
  std::vector<float> noise(raster.shots, std::numeric_limits<float>::quiet_NaN());
  std::vector<double> clean_range(raster.shots, kNaN);
  std::atomic<std::size_t> done{0}, off_dtm{0};
  const auto per_file = static_cast<std::size_t>(preset.ola_records_per_file);
  const std::size_t files = (raster.shots + per_file - 1) / per_file;
  progress->stage(scan.id);
  for (std::size_t f = 0; f < files; ++f) {
    const std::size_t first = f * per_file, last = std::min(raster.shots, first + per_file);
    std::vector<lidar::OlaRecord> records(last - first);
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(first, last, 2048),
        [&](const tbb::blocked_range<std::size_t>& range) {
          for (std::size_t i = range.begin(); i != range.end(); ++i) {
            ShotRng rng(mix(scan_seed, i));
            const double t = scan.t_begin_tdb_s + static_cast<double>(i) * dt;
            double az, el;
            raster.angles(i, &az, &el);
            const Eigen::Vector3d los = lidar::scanning_los_L(az, el);
            const lidar::RangeResult res =
                lidar::compute_range(truth.truth_world, geom, *truth.truth_scene, t, los);
            lidar::OlaRecord& r = records[i - first];
            sclk_of(t, &r.met, &r.met_offset);
            r.utc = utc_day_of_year(t);
            r.et = t;
            r.scan_ola_time = t - scan.t_begin_tdb_s;
            r.power_cycle = 1;
            r.laser_selection = 1;  // LELT
            r.scan_mode = 0;        // raster
            r.azimuth_mrad = az * 1e3;
            r.elevation_mrad = el * 1e3;
            r.intensity_t0 = 1000.0 + 20.0 * rng.normal();
            const double u_noreturn = rng.uniform();
            const double n = rng.normal(), n_int = rng.normal();
            if (res.status != lidar::ShotStatus::kValid) off_dtm.fetch_add(1);
            if (res.status != lidar::ShotStatus::kValid ||
                u_noreturn < truth.ola_noise.no_return_fraction) {
              r.flag_status = 2;  // no return: range and positions 0
              continue;
            }
            const double e = truth.ola_noise.range_sd_m * n;
            const double range = res.range_m + e;
            noise[i] = static_cast<float>(e);
            clean_range[i] = res.range_m;
            r.flag_status = 0;
            r.range_mm = range * 1e3;
            r.intensity_trr = 500.0 * std::pow(700.0 / range, 2) * std::exp(0.2 * n_int);
            // Archive-pipeline geometry from the campaign's (OD) trajectory, B frame, no light
            // time: s/c + lever arm + range along the a-priori line of sight.
            const lidar::World& od = truth.od_world;
            const Eigen::Matrix3d T_BN = lidar::T_B_from_N(od.body.rotation, t);
            const Eigen::Matrix3d R_NS = od.spacecraft.attitude.R_N_from_S(t);
            const Eigen::Vector3d sc_N = od.spacecraft.ephemeris_body.state(t).position_m;
            const Eigen::Vector3d u_N =
                R_NS * apriori.R_S_from_L *
                lidar::apply_boresight(los, apriori.boresight_rad.x(), apriori.boresight_rad.y());
            const Eigen::Vector3d spot_B =
                T_BN * (sc_N + R_NS * apriori.lever_arm_S_m + (range - apriori.range_bias_m) * u_N);
            const Eigen::Vector3d sc_B = T_BN * sc_N;
            r.x_m = spot_B.x();
            r.y_m = spot_B.y();
            r.z_m = spot_B.z();
            double lon = std::atan2(spot_B.y(), spot_B.x()) * 180.0 / kPi;
            if (lon < 0.0) lon += 360.0;
            r.elongitude_deg = lon;
            r.latitude_deg = std::asin(spot_B.z() / spot_B.norm()) * 180.0 / kPi;
            r.radius_km = spot_B.norm() / 1000.0;
            r.scx_m = sc_B.x();
            r.scy_m = sc_B.y();
            r.scz_m = sc_B.z();
          }
          const std::size_t d = done.fetch_add(range.size()) + range.size();
          progress->fraction(static_cast<double>(d) / raster.shots);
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
  double sum = 0.0, lo = 1e300, hi = -1e300;
  std::size_t n = 0;
  for (double r : clean_range)
    if (std::isfinite(r)) sum += r, ++n, lo = std::min(lo, r), hi = std::max(hi, r);
  w.truth.returns = n;
  w.truth.off_dtm = off_dtm.load();
  w.truth.mean_range_m = n ? sum / n : kNaN;
  w.truth.min_range_m = n ? lo : kNaN;
  w.truth.max_range_m = n ? hi : kNaN;
  return w;
}

// ----------------------------------------------------------------------------------------------
// GNC scans.

WrittenScan simulate_gnc(const SimulationTruth& truth, const ScanPlan& scan,
                         const std::string& out_dir, Progress* progress) {
  const lidar::InstrumentGeometry& geom = truth_geometry(truth, scan.instrument);
  const lidar::InstrumentConfig& config = config_of(truth, scan.instrument);
  const FlashNoiseModel& nm = truth.flash_noise;
  const bool jumps = scan.instrument == "GNC-2";
  const auto n_frames = static_cast<std::size_t>(std::llround(scan.duration_s * scan.rate_hz));
  const int H = 32, W = 32;
  const std::uint64_t scan_seed = mix(truth.seed, 0x6C, scan.index);

  // Scan-level sequences: jump runs, window shifts, spot wobble.
  std::mt19937_64 g(scan_seed);
  std::vector<char> jump(n_frames, 0);
  std::vector<std::array<std::int32_t, 2>> origin(n_frames, {48, 48});
  for (std::size_t k = 0; k < n_frames; ++k) {
    if (jumps && uniform01(g) < nm.jump_run_start_probability) {
      const int len = 1 + static_cast<int>(uniform01(g) * nm.jump_run_max_frames);
      for (int j = 0; j < len && k + j < n_frames; ++j) jump[k + j] = 1;
      k += len;  // runs are separated by at least one frame
    }
  }
  for (std::size_t k = 0; k < n_frames; ++k) {
    if (uniform01(g) < nm.window_shift_probability) {
      const int len = 1 + static_cast<int>(uniform01(g) * 20);
      const int axis = uniform01(g) < 0.5 ? 0 : 1;
      const int d = uniform01(g) < 0.5 ? -1 : 1;
      for (int j = 0; j < len && k + j < n_frames; ++j) origin[k + j][axis] += d;
      k += len;
    }
  }
  const double wobble_phase = uniform(g, 0.0, 2.0 * kPi);
  const double wobble_period_s = uniform(g, 20.0, 60.0);

  lidar::FlashFrames frames;
  frames.instrument = scan.instrument;
  frames.height = H;
  frames.width = W;
  frames.t_emit_tdb_s.resize(n_frames);
  frames.range_m.assign(n_frames * H * W, std::numeric_limits<float>::quiet_NaN());
  frames.intensity_dn.assign(n_frames * H * W, 0);
  frames.window_origin_px = origin;
  frames.gain.assign(n_frames, 10);
  frames.doe_mode.assign(n_frames, 2);
  std::vector<double> channel_noise(n_frames, kNaN), jitter(n_frames, 0.0);
  std::vector<double> clean_sum(n_frames, 0.0);
  std::vector<int> clean_n(n_frames, 0), valid_n(n_frames, 0), outliers_n(n_frames, 0),
      candidates_n(n_frames, 0), off_n(n_frames, 0);
  std::vector<double> clean_lo(n_frames, 1e300), clean_hi(n_frames, -1e300);
  std::atomic<std::size_t> done{0};
  progress->stage(scan.id);
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, n_frames, 8),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t k = range.begin(); k != range.end(); ++k) {
          std::mt19937_64 fg(mix(scan_seed, k, 0xF7));
          const double t = scan.t_begin_tdb_s + static_cast<double>(k) / scan.rate_hz;
          frames.t_emit_tdb_s[k] = t;
          const double ts = t - scan.t_begin_tdb_s;
          const double uc = 63.5 + 0.15 * std::sin(2 * kPi * ts / wobble_period_s + wobble_phase) +
                            0.03 * normal(fg);
          const double vc = 63.5 + 0.15 * std::cos(2 * kPi * ts / wobble_period_s + wobble_phase) +
                            0.03 * normal(fg);
          const double frame_factor = std::exp(nm.frame_variation * normal(fg));
          frames.gain[k] = static_cast<std::int16_t>(std::clamp(
              static_cast<int>(std::lround(10.0 - 8.0 * std::log(frame_factor))), 0, 20));
          jitter[k] = nm.jitter_sd_m * normal(fg);
          const int u0 = origin[k][0], v0 = origin[k][1];
          double ch_sum = 0.0;
          int ch_n = 0;
          for (int r = 0; r < H; ++r)
            for (int c = 0; c < W; ++c) {
              const double u = u0 + c, v = v0 + r;
              if (std::abs(u - uc) >= nm.spot_half_px || std::abs(v - vc) >= nm.spot_half_px)
                continue;
              ++candidates_n[k];
              const double r2 = (u - uc) * (u - uc) + (v - vc) * (v - vc);
              // Draw every number of the pixel whatever happens, so pixels stay independent.
              const double n_int = normal(fg), n_range = normal(fg), u_out = uniform01(fg),
                           u_exp = uniform01(fg);
              const double intensity =
                  nm.peak_dn * frame_factor *
                  std::exp(-r2 / (2.0 * nm.profile_sigma_px * nm.profile_sigma_px)) *
                  std::exp(nm.pixel_variation * n_int);
              if (intensity < nm.min_detect_dn) continue;
              const auto dn =
                  static_cast<std::uint16_t>(std::lround(std::min(intensity, nm.max_dn)));
              const Eigen::Vector3d los =
                  lidar::flash_los_L(u, v, config.principal_point_px.x(),
                                     config.principal_point_px.y(), config.ifov_rad);
              const lidar::RangeResult res =
                  lidar::compute_range(truth.truth_world, geom, *truth.truth_scene, t, los);
              if (res.status != lidar::ShotStatus::kValid) {
                ++off_n[k];
                continue;
              }
              const double pixel_noise = nm.pixel_sd_m(dn) * n_range;
              double outlier = 0.0;
              if (u_out < nm.outlier_fraction) {
                outlier = -nm.outlier_mean_m * std::log1p(-u_exp);  // Exp(mean), then shorter
                outlier = -outlier;
                ++outliers_n[k];
              }
              const double range =
                  res.range_m + jitter[k] + pixel_noise + outlier + (jump[k] ? nm.jump_m : 0.0);
              const std::size_t at = (k * H + r) * W + c;
              frames.range_m[at] = static_cast<float>(range);
              frames.intensity_dn[at] = dn;
              ++valid_n[k];
              clean_sum[k] += res.range_m;
              ++clean_n[k];
              clean_lo[k] = std::min(clean_lo[k], res.range_m);
              clean_hi[k] = std::max(clean_hi[k], res.range_m);
              if (dn >= config.intensity_threshold_dn) {
                ch_sum += pixel_noise + outlier;
                ++ch_n;
              }
            }
          if (ch_n > 0) channel_noise[k] = jitter[k] + ch_sum / ch_n;
        }
        const std::size_t d = done.fetch_add(range.size()) + range.size();
        progress->fraction(static_cast<double>(d) / n_frames);
      });

  WrittenScan w;
  w.config.id = scan.id;
  w.config.instrument = scan.instrument;
  const std::string frames_path = out_dir + "/lidar/" + scan.stem + ".h5";
  const std::string tel_path = out_dir + "/lidar/" + scan.stem + "_telemetry.csv";
  lidar::write_flash_frames(frames_path, frames, 4);
  lidar::write_telemetry_csv(tel_path,
                             lidar::telemetry_from_frames(frames, config.intensity_threshold_dn));
  w.bytes = file_bytes(frames_path) + file_bytes(tel_path);
  w.config.frames_path = frames_path;
  w.config.telemetry_path = tel_path;

  ScanTruth& st = w.truth;
  st.id = scan.id;
  st.instrument = scan.instrument;
  st.flash = true;
  st.shots = n_frames;
  st.t_begin_tdb_s = frames.t_emit_tdb_s.front();
  st.t_end_tdb_s = frames.t_emit_tdb_s.back();
  st.noise_sd_m = sd_ddof0(channel_noise);
  st.jitter_sd_m = sd_ddof0(jitter);
  for (std::size_t k = 0; k < n_frames; ++k)
    if (jump[k]) st.jump_frames.push_back(static_cast<int>(k));
  double sum = 0.0, lo = 1e300, hi = -1e300;
  std::size_t n = 0, outl = 0, off = 0;
  for (std::size_t k = 0; k < n_frames; ++k) {
    sum += clean_sum[k];
    n += clean_n[k];
    outl += outliers_n[k];
    off += off_n[k];
    lo = std::min(lo, clean_lo[k]);
    hi = std::max(hi, clean_hi[k]);
  }
  st.returns = n;
  st.off_dtm = off;
  st.mean_range_m = n ? sum / n : kNaN;
  st.min_range_m = n ? lo : kNaN;
  st.max_range_m = n ? hi : kNaN;
  st.outlier_fraction = n ? static_cast<double>(outl) / n : 0.0;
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

nlohmann::json truth_json(const SimulationTruth& t, const SimulateOptions& options) {
  using nlohmann::json;
  const SimInstruments& ins = t.instruments;
  json j;
  j["format"] = "xcal-truth";
  j["version"] = 1;
  j["preset"] = t.preset.name;
  j["seed"] = options.seed;
  j["instruments"]["GNC-1"] = {{"range_bias_m", ins.gnc1_bias_m},
                               {"boresight_mdeg", vec(ins.gnc1_boresight_mdeg)},
                               {"clock", clock_json(ins.gnc1.clock)}};
  j["instruments"]["GNC-2"] = {{"range_bias_m", ins.gnc2_bias_m},
                               {"boresight_mdeg", vec(ins.gnc2_boresight_mdeg)},
                               {"clock", clock_json(ins.gnc2.clock)},
                               {"jump_m", t.flash_noise.jump_m}};
  j["instruments"]["OLA"] = {{"range_bias_m", ins.ola.range_bias_m},
                             {"boresight_mdeg", vec(ins.ola.boresight_mdeg)},
                             {"clock", clock_json(ins.ola.clock)}};
  json scans = json::object();
  for (const ScanTruth& s : t.scans) {
    json o = {{"instrument", s.instrument},
              {"noise_sd_m", num(s.noise_sd_m)},
              {"t_begin_tdb_s", s.t_begin_tdb_s},
              {"t_end_tdb_s", s.t_end_tdb_s},
              {"mean_range_m", num(s.mean_range_m)},
              {"min_range_m", num(s.min_range_m)},
              {"max_range_m", num(s.max_range_m)},
              {"returns", s.returns},
              {"off_dtm", s.off_dtm}};
    if (s.flash) {
      o["jump_frames"] = s.jump_frames;
      o["frames"] = s.shots;
      o["jitter_sd_m"] = num(s.jitter_sd_m);
      o["outlier_fraction"] = s.outlier_fraction;
    } else {
      o["shots"] = s.shots;
    }
    scans[s.id] = o;
  }
  j["scans"] = scans;
  json od = json::array();
  for (const auto& term : t.od_error.terms)
    od.push_back({{"period_s", term.period_s},
                  {"amplitude_m", vec(term.amplitude_m)},
                  {"phase_rad", vec(term.phase_rad)}});
  j["trajectory_error"] = {
      {"model", "written = truth + sum_k A_k sin(2 pi (t - t_ref) / P_k + phi_k), per N axis"},
      {"t_ref_tdb_s", t.od_error.t_ref_tdb_s},
      {"terms", od}};
  const FlashNoiseModel& nm = t.flash_noise;
  j["noise_model"]["flash"] = {
      {"jitter_sd_m", nm.jitter_sd_m},         {"sd_at_400_dn_m", nm.sd_at_400_dn_m},
      {"sd_at_1300_dn_m", nm.sd_at_1300_dn_m}, {"sd_floor_m", nm.sd_floor_m},
      {"sd_efold_dn", nm.sd_efold_dn},         {"outlier_fraction", nm.outlier_fraction},
      {"outlier_mean_m", nm.outlier_mean_m},   {"jump_m", nm.jump_m}};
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
  return j;
}

}  // namespace

std::vector<std::string> SimulateOptions::validate() const {
  std::vector<std::string> p;
  const auto& names = simulate_presets();
  if (std::find(names.begin(), names.end(), preset) == names.end())
    p.push_back("preset = '" + preset + "': must be one of quick, orbital-b");
  if (out_dir.empty()) p.push_back("out_dir = '': must name a folder");
  return p;
}

const std::vector<std::string>& simulate_presets() {
  static const std::vector<std::string> names{"quick", "orbital-b"};
  return names;
}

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

  const fs::path out = fs::absolute(fs::path(options.out_dir)).lexically_normal();
  const std::string out_dir = out.string();
  for (const char* sub : {"", "/ephemeris", "/dtm", "/lidar"})
    fs::create_directories(out_dir + sub);

  SimulateSummary summary;
  progress.stage("world");
  const Tables tables = build_world(truth.get());
  const std::string body_path = out_dir + "/ephemeris/body_ssb.csv";
  const std::string sc_path = out_dir + "/ephemeris/sc_body.csv";
  const std::string att_path = out_dir + "/ephemeris/attitude.csv";
  lidar::write_ephemeris_csv(body_path, tables.body,
                             {"xcal simulate: Bennu centre of mass wrt the SSB, J2000 (N) axes",
                              "Kepler orbit about the Sun (Sun at the SSB), sampled every 60 s"});
  lidar::write_ephemeris_csv(sc_path, tables.sc_od,
                             {"xcal simulate: spacecraft wrt the body centre of mass, N axes",
                              "orbit-determination reconstruction (truth + smooth error, "
                              "truth.json trajectory_error), sampled every 10 s"});
  lidar::write_attitude_csv(att_path, tables.attitude,
                            {"xcal simulate: q_S_to_N, nadir pointing (+Z to the body centre, "
                             "+X toward the Sun), sampled every 1 s"});
  summary.bytes_written += file_bytes(body_path) + file_bytes(sc_path) + file_bytes(att_path);

  const TerrainProducts terrain = build_terrain(truth.get(), out_dir, &progress);
  summary.bytes_written += terrain.bytes;

  lidar::Campaign campaign;
  campaign.name = truth->preset.name;
  campaign.path = out_dir + "/campaign.toml";
  campaign.directory = out_dir;
  campaign.body = truth->body;
  campaign.body.ephemeris_path = body_path;
  campaign.body.dtms = terrain.dtms;
  campaign.spacecraft.ephemeris_path = sc_path;
  campaign.spacecraft.attitude_path = att_path;
  campaign.instruments = {truth->instruments.ola, truth->instruments.gnc1, truth->instruments.gnc2};

  for (const ScanPlan& scan : truth->schedule) {
    WrittenScan w = scan.flash ? simulate_gnc(*truth, scan, out_dir, &progress)
                               : simulate_ola(*truth, scan, out_dir, &progress);
    summary.bytes_written += w.bytes;
    if (scan.flash)
      summary.flash_frames += w.truth.shots;
    else
      summary.ola_shots += w.truth.shots;
    campaign.scans.push_back(w.config);
    truth->scans.push_back(std::move(w.truth));
  }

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
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "simulated %s (seed %llu): %d scans, %zu OLA shots, %zu GNC frames, %.1f MB in "
                "%.1f s",
                truth->preset.name.c_str(), static_cast<unsigned long long>(options.seed),
                summary.scans, summary.ola_shots, summary.flash_frames, summary.bytes_written / 1e6,
                summary.seconds);
  summary.message = buf;
  if (truth_out) *truth_out = truth;
  return summary;
}

}  // namespace xcal::pipelines
