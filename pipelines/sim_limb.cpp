// The limb-crossing checkout of `xcal simulate` (docs/simulate.md "The limb-crossing presets").
// Frames are simulated in time order (the AGC's gain of a frame depends on the frame before);
// the ray tracing of a chunk of frames runs in parallel (lidar::compute_ranges), the noise and
// the AGC after it in one thread, with one std::mt19937_64 per frame (seeded by seed, scan,
// part and frame), so the output does not depend on the thread count.
#include "pipelines/sim_limb.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>
#include <random>
#include <stdexcept>

#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/measurement_model.hpp"
#include "pipelines/sim_random.hpp"

namespace xcal::pipelines {
namespace {

using sim_random::mix;
using sim_random::normal;
using sim_random::splitmix64;
using sim_random::uniform01;

constexpr double kPi = 3.14159265358979323846;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kDegToRad = kPi / 180.0;
constexpr int kWalkBins = 9;                  // 0-90 deg of incidence, 10 deg each
constexpr int kWalkFitBins = 7;               // the fitted k uses incidence < 70 deg
constexpr double kCrossingStepS = 0.05;       // coarse search step of the centre line of sight
constexpr double kCrossingToleranceS = 1e-5;  // bisection to this
constexpr std::size_t kRaysPerChunk = 65536;  // rays traced per compute_ranges call

// The lidar's origin in the A frame at t (no light time: used for directions and incidence only,
// where the microseconds of light time move nothing that matters).
Eigen::Vector3d lidar_origin_A(const lidar::World& w, const lidar::InstrumentGeometry& g,
                               double t) {
  const Eigen::Vector3d sc_N = w.spacecraft.ephemeris_body.state(t).position_m;
  const Eigen::Vector3d p_N = sc_N + w.spacecraft.attitude.R_N_from_S(t) * g.lever_arm_S_m;
  const Eigen::Matrix3d T_BN = lidar::T_B_from_N(w.body.rotation, t);
  return w.body.T_A_from_B * (T_BN * p_N - w.body.cf_offset_B_m) / w.body.shape_scale;
}

// The slew's rotation vector (S, rad) at tau after the scan's start: between slews and after
// the last, the previous slew's end.
Eigen::Vector3d slew_rotation(const LimbSettings& l, const LimbTimeline& tl, double tau) {
  auto vec = [](const LimbSlew& s, double deg) -> Eigen::Vector3d {
    const double a = s.axis_deg * kDegToRad;
    return Eigen::Vector3d(std::cos(a), std::sin(a), 0.0) * (deg * kDegToRad);
  };
  if (l.slews.empty()) return Eigen::Vector3d::Zero();
  if (tau < tl.slews_begin_s) return vec(l.slews[0], l.slews[0].from_deg);
  Eigen::Vector3d r = vec(l.slews[0], l.slews[0].from_deg);
  for (std::size_t k = 0; k < l.slews.size(); ++k) {
    const LimbSlew& s = l.slews[k];
    const double t0 = tl.slew_begin_s[k];
    if (tau < t0) return r;  // dwelling after slew k - 1
    if (tau < t0 + s.duration_s) {
      const double f = 0.5 * (1.0 - std::cos(kPi * (tau - t0) / s.duration_s));
      return vec(s, s.from_deg + (s.to_deg - s.from_deg) * f);
    }
    r = vec(s, s.to_deg);
  }
  return r;
}

int window_origin(const lidar::InstrumentConfig& c, int size) {
  return (c.array_width_px - size) / 2;
}

// Lower median of the returns' DN (0 without returns).
double lower_median(std::vector<double>* v) {
  if (v->empty()) return 0.0;
  const std::size_t m = (v->size() - 1) / 2;
  std::nth_element(v->begin(), v->begin() + static_cast<std::ptrdiff_t>(m), v->end());
  return (*v)[m];
}

}  // namespace

bool is_limb_preset(const std::string& name) {
  return name == "limb-quick" || name == "limb-crossing";
}

SimPreset limb_preset(const std::string& name) {
  if (!is_limb_preset(name))
    throw std::invalid_argument("simulate: '" + name + "' is not a limb-crossing preset");
  SimPreset p;
  p.name = name;
  p.limb.enabled = true;
  // Closer orbit: 900 m from the centre puts the surface at 640-660 m at nadir and the limb at
  // about 860 m (sqrt(900^2 - 260^2)), the paper's 650-850 m.
  p.world.orbit_radius_m = 900.0;
  p.world.orbit_radius_spread_m = 5.0;
  // No trajectory error: without OLA scans in the campaign nothing measures it, and a lateral
  // trajectory error is indistinguishable from a pointing error in the limb timing.
  p.world.od_terms = 0;
  // Footprints sweep from nadir to the limb: tiles of 0.3 m truth, 0.5 m campaign (a pixel's
  // footprint is 0.55-0.7 m), so that ten sequences fit in memory.
  p.truth_gnc_spacing_m = 0.3;
  p.campaign_tile_spacing_m = 0.5;
  p.gnc_strip_margin_m = 3.0;
  p.flash_frames.doe_mode = 0;  // full-array illumination: every pixel can return
  // Full-array illumination spreads the pulse over 16 384 pixels: the detection threshold is
  // higher than one-spot mode's 60 DN, so that returns vanish toward grazing incidence.
  p.flash_noise.min_detect_dn = 150.0;
  if (name == "limb-crossing") {
    p.days = 2;  // five sequences with GNC-1 on day 0, five with GNC-2 on day 1
    p.day_offset_s = 86400.0;
    p.limb.sequences_per_day = 5;
    p.limb.sequence_spacing_s = 3600.0;
    return p;
  }
  // limb-quick: one short sequence per unit, GNC-2's an hour after GNC-1's (short tables).
  p.days = 2;
  p.day_offset_s = 3600.0;
  p.limb.sequences_per_day = 1;
  p.limb.nadir_full_s = 30.0;  // three full frames
  p.limb.nadir_window_s = 20.0;
  p.limb.hold_s = 2.0;
  p.limb.dwell_s = 2.0;
  p.limb.end_hold_s = 0.0;
  // Off one limb, across the body, off the other and back to nadir about S +X (a limb on each
  // side: the boresight along the slew and the body's apparent size then differ in the timing;
  // off and back across one limb they move both crossings alike), then off a limb and back about
  // S +Y: both boresight angles show.
  p.limb.slews = {{0.0, 22.0, 40.0, 0.0},
                  {22.0, -22.0, 80.0, 0.0},
                  {-22.0, 0.0, 40.0, 0.0},
                  {0.0, 22.0, 40.0, 90.0},
                  {22.0, 0.0, 40.0, 90.0}};
  p.truth_global_cells = 160;
  p.campaign_global_cells = 80;
  return p;
}

std::vector<ScanPlan> make_limb_schedule(const SimPreset& preset, double t0_tdb_s) {
  const LimbSettings& l = preset.limb;
  const LimbTimeline tl = limb_timeline(l);
  std::vector<ScanPlan> scans;
  int index = 0;
  for (int day = 0; day < preset.days; ++day) {
    const int unit = 1 + day % 2;
    for (int k = 0; k < l.sequences_per_day; ++k) {
      ScanPlan s;
      s.id = "GNC-" + std::to_string(unit) + "-" + std::to_string(k + 1);
      s.stem = "gnc" + std::to_string(unit) + "_" + std::to_string(k + 1);
      s.instrument = "GNC-" + std::to_string(unit);
      s.flash = true;
      s.index = index++;
      s.t_begin_tdb_s = t0_tdb_s + day * preset.day_offset_s + k * l.sequence_spacing_s;
      s.duration_s = tl.end_s;
      s.rate_hz = l.window_rate_hz;
      scans.push_back(s);
    }
  }
  return scans;
}

LimbTimeline limb_timeline(const LimbSettings& l) {
  LimbTimeline tl;
  tl.full_end_s = l.nadir_full_s;
  tl.agc_end_s = l.nadir_full_s + l.nadir_window_s;
  tl.slews_begin_s = tl.agc_end_s + l.hold_s;
  double t = tl.slews_begin_s;
  for (std::size_t k = 0; k < l.slews.size(); ++k) {
    if (k > 0) t += l.dwell_s;
    tl.slew_begin_s.push_back(t);
    t += l.slews[k].duration_s;
  }
  tl.end_s = t + l.end_hold_s;
  return tl;
}

Eigen::Vector3d limb_slew_rotation_S(const SimPreset& preset, const std::vector<ScanPlan>& schedule,
                                     double t_tdb_s) {
  if (!preset.limb.enabled) return Eigen::Vector3d::Zero();
  const LimbTimeline tl = limb_timeline(preset.limb);
  for (const ScanPlan& s : schedule) {
    const double tau = t_tdb_s - s.t_begin_tdb_s;
    if (tau >= 0.0 && tau <= s.duration_s) return slew_rotation(preset.limb, tl, tau);
  }
  return Eigen::Vector3d::Zero();
}

std::vector<double> limb_frame_epochs(const LimbSettings& l, const ScanPlan& scan, int part) {
  const LimbTimeline tl = limb_timeline(l);
  std::vector<double> t;
  if (part == 0) {
    for (int k = 0; k / l.full_rate_hz < tl.full_end_s - 1e-9; ++k)
      t.push_back(scan.t_begin_tdb_s + k / l.full_rate_hz);
  } else {
    for (int k = 0; tl.full_end_s + k / l.window_rate_hz < tl.end_s - 1e-9; ++k)
      t.push_back(scan.t_begin_tdb_s + (tl.full_end_s + k / l.window_rate_hz));
  }
  return t;
}

std::vector<Eigen::Vector3d> limb_footprint_points(const SimulationTruth& truth,
                                                   const ScanPlan& scan,
                                                   const lidar::SurfaceIntersector& coarse) {
  const LimbSettings& l = truth.preset.limb;
  const lidar::InstrumentConfig& c = config_of(truth, scan.instrument);
  const LimbTimeline tl = limb_timeline(l);
  std::vector<double> times;
  std::vector<Eigen::Vector3d> los;
  const int n = std::max(2, static_cast<int>(std::ceil(scan.duration_s / l.footprint_step_s)) + 1);
  for (int k = 0; k < n; ++k) {
    const double tau = scan.duration_s * k / (n - 1);
    const int size = tau < tl.full_end_s ? l.full_px : l.window_px;
    const double lo = window_origin(c, size), hi = lo + size - 1, mid = 0.5 * (lo + hi);
    for (double u : {lo, mid, hi})
      for (double v : {lo, mid, hi}) {
        times.push_back(scan.t_begin_tdb_s + tau);
        los.push_back(lidar::flash_los_L(u, v, c.principal_point_px.x(), c.principal_point_px.y(),
                                         c.ifov_rad));
      }
  }
  const auto results = lidar::compute_ranges(
      truth.truth_world, truth_geometry(truth, scan.instrument), coarse, times, los);
  std::vector<Eigen::Vector3d> points;
  for (const auto& r : results)
    if (r.status == lidar::ShotStatus::kValid) points.push_back(r.point_A);
  if (points.empty())
    throw std::runtime_error("simulate: limb scan " + scan.id + " sees no terrain (geometry bug)");
  return points;
}

void plan_limb_tiles(const SimPreset& preset, const ScanPlan& scan,
                     const std::vector<Eigen::Vector3d>& points, std::vector<dtm::TileSpec>* truth,
                     std::vector<dtm::TileSpec>* campaign) {
  const double max_half = preset.limb.tile_max_half_m;
  std::vector<dtm::TileSpec> mine;  // this scan's truth tiles
  std::vector<Eigen::Vector3d> group;
  auto inside_any = [&](const Eigen::Vector3d& p) {
    for (const dtm::TileSpec& t : mine) {
      if (p.normalized().dot(t.centre_dir_A) < 0.5) continue;
      const Eigen::Vector2d xy = dtm::tile_coordinates(t, p);
      if (std::abs(xy.x()) <= t.half_u_m - 1.0 && std::abs(xy.y()) <= t.half_v_m - 1.0) return true;
    }
    return false;
  };
  auto close_group = [&]() {
    if (group.empty()) return;
    const std::string no = std::to_string(mine.size() + 1);
    mine.push_back(dtm::fit_tile(group, preset.gnc_strip_margin_m, preset.truth_gnc_spacing_m,
                                 "truth_" + scan.stem + "_" + no));
    truth->push_back(mine.back());
    campaign->push_back(dtm::fit_tile(group, preset.campaign_margin_m,
                                      preset.campaign_tile_spacing_m,
                                      "tile_" + scan.stem + "_" + no));
    group.clear();
  };
  for (const Eigen::Vector3d& p : points) {
    if (inside_any(p)) continue;
    group.push_back(p);
    if (group.size() < 2) continue;
    const dtm::TileSpec trial = dtm::fit_tile(group, preset.campaign_margin_m, 1.0);
    if (std::max(trial.half_u_m, trial.half_v_m) > max_half) {
      group.pop_back();
      close_group();
      group.push_back(p);
    }
  }
  close_group();
}

std::vector<LimbCrossing> limb_crossings(const SimulationTruth& truth, const ScanPlan& scan,
                                         double t_first, double t_last) {
  const lidar::InstrumentConfig& c = config_of(truth, scan.instrument);
  const lidar::InstrumentGeometry& geom = truth_geometry(truth, scan.instrument);
  // The window's centre (u0 + (W - 1) / 2, v0 + (H - 1) / 2) is the principal point for both
  // window sizes (they are centred).
  const double centre =
      window_origin(c, truth.preset.limb.window_px) + 0.5 * (truth.preset.limb.window_px - 1);
  const Eigen::Vector3d los = lidar::flash_los_L(centre, centre, c.principal_point_px.x(),
                                                 c.principal_point_px.y(), c.ifov_rad);
  auto hits = [&](double t) {
    return lidar::compute_range(truth.truth_world, geom, *truth.truth_scene, t, los).status ==
           lidar::ShotStatus::kValid;
  };
  const auto n = static_cast<std::size_t>(std::floor((t_last - t_first) / kCrossingStepS)) + 1;
  std::vector<double> times(n);
  for (std::size_t k = 0; k < n; ++k) times[k] = t_first + k * kCrossingStepS;
  if (times.back() < t_last) times.push_back(t_last);
  const std::vector<Eigen::Vector3d> dirs(times.size(), los);
  const auto coarse =
      lidar::compute_ranges(truth.truth_world, geom, *truth.truth_scene, times, dirs);
  std::vector<LimbCrossing> out;
  for (std::size_t k = 1; k < times.size(); ++k) {
    const bool a_hit = coarse[k - 1].status == lidar::ShotStatus::kValid;
    const bool b_hit = coarse[k].status == lidar::ShotStatus::kValid;
    if (a_hit == b_hit) continue;
    double a = times[k - 1], b = times[k];
    while (b - a > kCrossingToleranceS) {
      const double m = 0.5 * (a + b);
      (hits(m) == a_hit ? a : b) = m;
    }
    out.push_back({a_hit ? "off" : "on", 0.5 * (a + b)});
  }
  return out;
}

namespace {

// What one frame's pixels need from the scan.
struct LimbFrameContext {
  const SimulationTruth& truth;
  const LimbSettings& l;
  const lidar::InstrumentConfig& config;
  const lidar::InstrumentGeometry& geom;
  const FlashNoiseModel& nm;
  int size = 40, origin = 44, rays_per_pixel = 5;
};

struct AgcState {
  int gain = 0;
  double t_change = -std::numeric_limits<double>::infinity();  // first epoch of this gain
};

// Per-scan tallies.
struct LimbTallies {
  std::vector<double> channel_noise, jitter;
  double clean_sum = 0.0, clean_lo = 1e300, clean_hi = -1e300;
  std::size_t clean_n = 0;
};

// One pixel's random numbers, drawn in this order whatever happens, so pixels stay independent.
struct PixelDraws {
  double n_int, n_range, u_out, u_exp, u_false, u_frange, u_fdn;
};

PixelDraws draw_pixel(std::mt19937_64& fg) {
  PixelDraws d;
  d.n_int = normal(fg);
  d.n_range = normal(fg);
  d.u_out = uniform01(fg);
  d.u_exp = uniform01(fg);
  d.u_false = uniform01(fg);
  d.u_frange = uniform01(fg);
  d.u_fdn = uniform01(fg);
  return d;
}

// What one frame shares across its pixels: its draws, gain and the lidar's position.
struct FrameState {
  double t = 0.0;
  double frame_factor = 1.0, jitter_m = 0.0, gain_factor = 1.0;
  Eigen::Vector3d L_A;
};

// The frame's returns, for the AGC and the channel's noise.
struct FrameReturns {
  int n_ret = 0, n_sat = 0;
  std::vector<double> dns;
  double ch_sum = 0.0;  // pixel noise + outlier of the returns above the intensity threshold
  int ch_n = 0;
};

// A pixel off the body: a false return (uniform range and DN) with false_return_rate.
void false_return(const LimbFrameContext& ctx, const PixelDraws& d, std::size_t at,
                  lidar::FlashFrames* frames, FrameReturns* fr, LimbScanTruth* lt) {
  const LimbSettings& l = ctx.l;
  ++lt->off_body_samples;
  if (!(d.u_false < l.false_return_rate)) return;
  const double range =
      l.false_range_min_m + (l.false_range_max_m - l.false_range_min_m) * d.u_frange;
  const double dn = ctx.nm.min_detect_dn + (l.false_dn_max - ctx.nm.min_detect_dn) * d.u_fdn;
  frames->range_m[at] = static_cast<float>(range);
  frames->intensity_dn[at] = static_cast<std::uint16_t>(std::lround(dn));
  fr->dns.push_back(frames->intensity_dn[at]);
  ++fr->n_ret;
  ++lt->false_returns;
}

// A pixel's footprint on the body from its sub-rays: mean range, walk (from the range spread),
// Lambertian cosines and the incidence on the plane through the four corner sub-rays (NaN
// unless all hit).
struct Footprint {
  double mean_m = 0.0, walk_m = 0.0, cos_sum = 0.0, incidence_rad = kNaN;
};

Footprint footprint_of(const LimbFrameContext& ctx, const lidar::RangeResult* px,
                       const Eigen::Vector3d& L_A) {
  const int n = ctx.l.subrays_per_axis, nn = n * n;
  double sum_r = 0.0, r_lo = 1e300, r_hi = -1e300, cos_sum = 0.0;
  int hits = 0;
  for (int j = 1; j <= nn; ++j) {
    const lidar::RangeResult& s = px[j];
    if (s.status != lidar::ShotStatus::kValid) continue;
    const Eigen::Vector3d dir = (s.point_A - L_A).normalized();
    cos_sum += std::max(0.0, -dir.dot(s.normal_A));
    sum_r += s.range_m;
    r_lo = std::min(r_lo, s.range_m);
    r_hi = std::max(r_hi, s.range_m);
    ++hits;
  }
  const Eigen::Vector3d dir_c = (px[0].point_A - L_A).normalized();
  if (hits == 0) {  // the centre hits where no sub-ray does (a sliver): the centre alone
    cos_sum = nn * std::max(0.0, -dir_c.dot(px[0].normal_A));
    sum_r = r_lo = r_hi = px[0].range_m;
    hits = 1;
  }
  Footprint f;
  f.mean_m = sum_r / hits;
  f.walk_m = std::min(ctx.l.walk_per_spread * (r_hi - r_lo), ctx.l.walk_cap_m);
  f.cos_sum = cos_sum;
  const lidar::RangeResult &c00 = px[1], &c11 = px[nn], &c10 = px[1 + (n - 1) * n], &c01 = px[n];
  if (hits == nn && n >= 2) {
    Eigen::Vector3d normal_fp =
        (c11.point_A - c00.point_A).cross(c10.point_A - c01.point_A).normalized();
    f.incidence_rad = std::acos(std::min(1.0, std::abs(normal_fp.dot(dir_c))));
  }
  return f;
}

// The walk-vs-incidence sums of the instrument's truth (x = footprint length across).
void tally_walk(const LimbFrameContext& ctx, const Footprint& fp, LimbScanTruth* lt,
                LimbInstrumentTruth* it) {
  const double deg = fp.incidence_rad / kDegToRad;
  lt->incidence_max_deg = std::max(lt->incidence_max_deg, deg);
  const int b = std::min(kWalkBins - 1, static_cast<int>(deg / 10.0));
  const double x = fp.mean_m * ctx.config.ifov_rad * std::tan(fp.incidence_rad);
  it->sum_xw[b] += x * fp.walk_m;
  it->sum_xx[b] += x * x;
  it->sum_w[b] += fp.walk_m;
  it->sum_x[b] += x;
  it->bins[b].n += 1;
}

// A pixel on the body: its intensity (gain, beam, Lambert, range, frame and pixel variation)
// and, when detected, its range (mean, walk, jitter, pixel noise, outlier) and the tallies.
void body_return(const LimbFrameContext& ctx, const FrameState& fs, const PixelDraws& d,
                 const Footprint& fp, double u, double v, std::size_t at,
                 lidar::FlashFrames* frames, FrameReturns* fr, LimbScanTruth* lt,
                 LimbInstrumentTruth* it, LimbTallies* tally) {
  const LimbSettings& l = ctx.l;
  const FlashNoiseModel& nm = ctx.nm;
  const int nn = l.subrays_per_axis * l.subrays_per_axis;
  const double mean = fp.mean_m;
  const double du = u - ctx.config.principal_point_px.x(),
               dv = v - ctx.config.principal_point_px.y();
  const double beam = std::exp(-(du * du + dv * dv) / (2.0 * l.beam_sigma_px * l.beam_sigma_px));
  const double intensity = l.intensity_ref_dn * fs.gain_factor * beam * (fp.cos_sum / nn) *
                           (l.range_ref_m / mean) * (l.range_ref_m / mean) * fs.frame_factor *
                           std::exp(nm.pixel_variation * d.n_int);
  if (intensity < nm.min_detect_dn) return;
  const bool saturated = intensity >= nm.max_dn;
  const auto dn = static_cast<std::uint16_t>(std::lround(std::min(intensity, nm.max_dn)));
  const double pixel_noise = nm.pixel_sd_m(dn) * d.n_range;
  const double outlier =
      d.u_out < nm.outlier_fraction ? nm.outlier_mean_m * std::log1p(-d.u_exp) : 0.0;
  frames->range_m[at] = static_cast<float>(mean + fp.walk_m + fs.jitter_m + pixel_noise + outlier);
  frames->intensity_dn[at] = dn;
  fr->dns.push_back(dn);
  ++fr->n_ret;
  ++lt->returns;
  if (saturated) ++fr->n_sat;
  tally->clean_sum += mean;
  ++tally->clean_n;
  tally->clean_lo = std::min(tally->clean_lo, mean);
  tally->clean_hi = std::max(tally->clean_hi, mean);
  if (dn >= ctx.config.intensity_threshold_dn) fr->ch_sum += pixel_noise + outlier, ++fr->ch_n;
  if (std::isfinite(fp.incidence_rad)) tally_walk(ctx, fp, lt, it);
}

// The AGC: after a settling time since the last change, more gain when few pixels return or
// the returns are dim, less when they saturate or are bright.
void agc_step(const LimbFrameContext& ctx, std::size_t k, double t, FrameReturns* fr,
              lidar::FlashFrames* frames, AgcState* agc, LimbScanTruth* lt) {
  const LimbSettings& l = ctx.l;
  if (t - agc->t_change < l.agc_settle_s) return;
  const double median = lower_median(&fr->dns);
  const int N = ctx.size * ctx.size;
  int next = agc->gain;
  std::string why;
  if (fr->n_ret < l.agc_min_return_fraction * N || median < l.agc_low_median_dn) {
    next = std::min(l.max_gain, agc->gain + l.agc_up_step);
    why = "few or dim returns";
  } else if (fr->n_sat > l.agc_max_saturated_fraction * N || median > l.agc_high_median_dn) {
    next = std::max(0, agc->gain - l.agc_down_step);
    why = "saturated or bright returns";
  }
  if (next != agc->gain && k + 1 < frames->num_frames()) {
    lt->gain_changes.push_back({frames->t_emit_tdb_s[k + 1], agc->gain, next, why});
    agc->gain = next;
    agc->t_change = frames->t_emit_tdb_s[k + 1];
  } else if (next != agc->gain) {
    agc->gain = next;      // takes effect on the next part's first frame
    agc->t_change = kNaN;  // set when that frame is known
    lt->gain_changes.push_back({kNaN, frames->gain[k], next, why});
  }
}

// One frame: pixels from the traced rays (res, rays_per_pixel per pixel, centre first), noise,
// returns; then the AGC's decision for the next frame.
void simulate_limb_frame(const LimbFrameContext& ctx, const lidar::RangeResult* res,
                         std::uint64_t frame_seed, std::size_t k, bool agc_on,
                         lidar::FlashFrames* frames, AgcState* agc, LimbScanTruth* lt,
                         LimbInstrumentTruth* it, LimbTallies* tally) {
  const LimbSettings& l = ctx.l;
  const int S = ctx.size;
  std::mt19937_64 fg(frame_seed);
  FrameState fs;
  fs.t = frames->t_emit_tdb_s[k];
  fs.frame_factor = std::exp(ctx.nm.frame_variation * normal(fg));
  fs.jitter_m = ctx.nm.jitter_sd_m * normal(fg);
  fs.gain_factor = std::pow(10.0, (frames->gain[k] - l.gain_ref) * l.gain_db_per_step / 10.0);
  fs.L_A = lidar_origin_A(ctx.truth.truth_world, ctx.geom, fs.t);
  FrameReturns fr;
  for (int r = 0; r < S; ++r)
    for (int c = 0; c < S; ++c) {
      const PixelDraws d = draw_pixel(fg);
      const lidar::RangeResult* px =
          res + (static_cast<std::size_t>(r) * S + c) * ctx.rays_per_pixel;
      const std::size_t at = (k * S + r) * S + c;
      if (px[0].status != lidar::ShotStatus::kValid) {
        false_return(ctx, d, at, frames, &fr, lt);
        continue;
      }
      body_return(ctx, fs, d, footprint_of(ctx, px, fs.L_A), ctx.origin + c, ctx.origin + r, at,
                  frames, &fr, lt, it, tally);
    }
  tally->channel_noise.push_back(fr.ch_n > 0 ? fs.jitter_m + fr.ch_sum / fr.ch_n : kNaN);
  tally->jitter.push_back(fs.jitter_m);
  if (agc_on) agc_step(ctx, k, fs.t, &fr, frames, agc, lt);
}

// The instrument's walk-vs-incidence bins, on its first scan.
void init_walk_bins(LimbInstrumentTruth* it) {
  if (!it->bins.empty()) return;
  it->bins.resize(kWalkBins);
  for (int b = 0; b < kWalkBins; ++b) {
    it->bins[b].incidence_deg_min = 10.0 * b;
    it->bins[b].incidence_deg_max = 10.0 * (b + 1);
  }
  it->sum_xw.assign(kWalkBins, 0.0);
  it->sum_xx.assign(kWalkBins, 0.0);
  it->sum_w.assign(kWalkBins, 0.0);
  it->sum_x.assign(kWalkBins, 0.0);
}

// A part's frames before any pixel: epochs, window, no returns, gain 0.
lidar::FlashFrames empty_part_frames(const SimPreset& preset, const ScanPlan& scan, int part,
                                     const LimbFrameContext& ctx) {
  lidar::FlashFrames frames;
  frames.instrument = scan.instrument;
  frames.height = frames.width = ctx.size;
  frames.t_emit_tdb_s = limb_frame_epochs(preset.limb, scan, part);
  const std::size_t N = frames.num_frames(), P = frames.pixels_per_frame();
  frames.range_m.assign(N * P, std::numeric_limits<float>::quiet_NaN());
  frames.intensity_dn.assign(N * P, 0);
  frames.window_origin_px.assign(N, {ctx.origin, ctx.origin});
  frames.gain.assign(N, 0);
  frames.doe_mode.assign(N, static_cast<std::uint8_t>(preset.flash_frames.doe_mode));
  return frames;
}

// The rays of frames [k0, k1): per pixel its centre, then the sub-rays (i, j) at index 1 + i n +
// j.
void chunk_rays(const LimbFrameContext& ctx, const lidar::FlashFrames& frames, std::size_t k0,
                std::size_t k1, std::vector<double>* times, std::vector<Eigen::Vector3d>* los) {
  const lidar::InstrumentConfig& config = ctx.config;
  const int n = ctx.l.subrays_per_axis;
  times->clear();
  los->clear();
  for (std::size_t k = k0; k < k1; ++k)
    for (int r = 0; r < ctx.size; ++r)
      for (int c = 0; c < ctx.size; ++c) {
        const double u = ctx.origin + c, v = ctx.origin + r;
        auto add = [&](double uu, double vv) {
          times->push_back(frames.t_emit_tdb_s[k]);
          los->push_back(lidar::flash_los_L(uu, vv, config.principal_point_px.x(),
                                            config.principal_point_px.y(), config.ifov_rad));
        };
        add(u, v);
        for (int i = 0; i < n; ++i)
          for (int j = 0; j < n; ++j) add(u + (i + 0.5) / n - 0.5, v + (j + 0.5) / n - 0.5);
      }
}

// What a scan's frames share while they are simulated.
struct LimbScanState {
  AgcState agc;
  LimbScanTruth lt;
  LimbTallies tally;
};

// Every frame of one part in time order: the rays traced a chunk of frames at a time, then each
// frame's gain (the reconfiguration to the fixed gain once the AGC phase ends) and pixels.
void simulate_part(SimulationTruth* truth, const ScanPlan& scan, int part,
                   const LimbFrameContext& ctx, std::uint64_t scan_seed, lidar::FlashFrames* frames,
                   LimbInstrumentTruth* it, LimbScanState* state) {
  const LimbSettings& l = ctx.l;
  const LimbTimeline tl = limb_timeline(l);
  AgcState& agc = state->agc;
  LimbScanTruth& lt = state->lt;
  // A change decided after the last full frame takes effect on the first window frame.
  if (!lt.gain_changes.empty() && std::isnan(lt.gain_changes.back().t_tdb_s)) {
    lt.gain_changes.back().t_tdb_s = frames->t_emit_tdb_s.front();
    agc.t_change = frames->t_emit_tdb_s.front();
  }
  const std::size_t N = frames->num_frames();
  const std::size_t rays_per_frame = frames->pixels_per_frame() * ctx.rays_per_pixel;
  const std::size_t chunk = std::max<std::size_t>(1, kRaysPerChunk / rays_per_frame);
  std::vector<double> times;
  std::vector<Eigen::Vector3d> los;
  for (std::size_t k0 = 0; k0 < N; k0 += chunk) {
    const std::size_t k1 = std::min(N, k0 + chunk);
    chunk_rays(ctx, *frames, k0, k1, &times, &los);
    const std::vector<lidar::RangeResult> res =
        lidar::compute_ranges(truth->truth_world, ctx.geom, *truth->truth_scene, times, los);
    for (std::size_t k = k0; k < k1; ++k) {
      const double tau = frames->t_emit_tdb_s[k] - scan.t_begin_tdb_s;
      const bool agc_on = tau < tl.agc_end_s;
      if (!agc_on && agc.gain != l.fixed_gain) {  // the reconfiguration
        lt.gain_changes.push_back(
            {frames->t_emit_tdb_s[k], agc.gain, l.fixed_gain, "reconfiguration"});
        agc.gain = l.fixed_gain;
        agc.t_change = frames->t_emit_tdb_s[k];
      }
      frames->gain[k] = static_cast<std::int16_t>(agc.gain);
      simulate_limb_frame(ctx, res.data() + (k - k0) * rays_per_frame,
                          mix(scan_seed, static_cast<std::uint64_t>(part), k), k, agc_on, frames,
                          &agc, &lt, it, &state->tally);
    }
  }
}

// The scan's entry of truth.json's scans from its tallies.
ScanTruth limb_scan_truth(const SimulationTruth& truth, const ScanPlan& scan,
                          const LimbWrittenScan& w, const LimbScanState& state, double t_first,
                          double t_last) {
  const LimbScanTruth& lt = state.lt;
  const LimbTallies& tally = state.tally;
  ScanTruth st;
  st.id = scan.id;
  st.instrument = scan.instrument;
  st.flash = true;
  st.shots = w.frames;
  st.t_begin_tdb_s = t_first;
  st.t_end_tdb_s = t_last;
  st.noise_sd_m = sd_ddof0(tally.channel_noise);
  st.jitter_sd_m = sd_ddof0(tally.jitter);
  st.returns = lt.returns + lt.false_returns;
  st.off_dtm = lt.off_body_samples;
  st.mean_range_m = tally.clean_n ? tally.clean_sum / tally.clean_n : kNaN;
  st.min_range_m = tally.clean_n ? tally.clean_lo : kNaN;
  st.max_range_m = tally.clean_n ? tally.clean_hi : kNaN;
  st.outlier_fraction = noise_of(truth, scan.instrument).outlier_fraction;
  return st;
}

}  // namespace

LimbWrittenScan simulate_limb_scan(SimulationTruth* truth, const ScanPlan& scan,
                                   const std::string& out_dir) {
  const SimPreset& preset = truth->preset;
  const LimbSettings& l = preset.limb;
  const lidar::InstrumentConfig& config = config_of(*truth, scan.instrument);
  const lidar::InstrumentGeometry& geom = truth_geometry(*truth, scan.instrument);
  if (!truth->limb) truth->limb = std::make_shared<LimbTruth>();
  LimbInstrumentTruth& it = scan.instrument == "GNC-1" ? truth->limb->gnc1 : truth->limb->gnc2;
  init_walk_bins(&it);
  const std::uint64_t scan_seed = mix(truth->seed, 0x11B, scan.index);
  LimbScanState state;
  state.lt.id = scan.id;
  state.lt.instrument = scan.instrument;
  LimbWrittenScan w;
  w.config.id = scan.id;
  w.config.instrument = scan.instrument;
  w.config.activity = lidar::ScanActivity::kLimbCrossing;
  std::vector<std::string> paths(2);
  double t_first = kNaN, t_last = kNaN;
  for (int part = 0; part < 2; ++part) {  // the full frames, then the window's
    LimbFrameContext ctx{*truth, l, config, geom, noise_of(*truth, scan.instrument)};
    ctx.size = part == 0 ? l.full_px : l.window_px;
    ctx.origin = window_origin(config, ctx.size);
    ctx.rays_per_pixel = 1 + l.subrays_per_axis * l.subrays_per_axis;
    lidar::FlashFrames frames = empty_part_frames(preset, scan, part, ctx);
    if (part == 0) t_first = frames.t_emit_tdb_s.front();
    t_last = frames.t_emit_tdb_s.back();
    simulate_part(truth, scan, part, ctx, scan_seed, &frames, &it, &state);
    const char* suffix = part == 0 ? "_full.h5" : "_win.h5";
    paths[part] = out_dir + "/lidar/" + scan.stem + suffix;
    lidar::write_flash_frames(paths[part], frames, preset.flash_frames.deflate_level);
    std::error_code ec;
    const auto bytes = std::filesystem::file_size(paths[part], ec);
    w.bytes += ec ? 0 : bytes;
    w.frames += frames.num_frames();
    state.lt.files.push_back("lidar/" + scan.stem + suffix);
    state.lt.file_frames.push_back(static_cast<int>(frames.num_frames()));
    state.lt.file_window_px.push_back(ctx.size);
  }
  // The 40x40 file first: the reader merges the parts in epoch order whatever the list's order.
  w.config.frames_paths = {paths[1], paths[0]};
  state.lt.crossings = limb_crossings(*truth, scan, t_first, t_last);
  w.truth = limb_scan_truth(*truth, scan, w, state, t_first, t_last);
  truth->limb->scans.push_back(std::move(state.lt));
  return w;
}

void finish_limb_truth(SimulationTruth* truth) {
  if (!truth->limb) return;
  for (LimbInstrumentTruth* it : {&truth->limb->gnc1, &truth->limb->gnc2}) {
    double xw = 0.0, xx = 0.0;
    it->n_fit = 0;
    for (std::size_t b = 0; b < it->bins.size(); ++b) {
      RangeWalkBin& bin = it->bins[b];
      if (bin.n == 0) continue;
      bin.mean_walk_m = it->sum_w[b] / bin.n;
      bin.mean_x_m = it->sum_x[b] / bin.n;
      bin.k = it->sum_xx[b] > 0.0 ? it->sum_xw[b] / it->sum_xx[b] : kNaN;
      if (static_cast<int>(b) < kWalkFitBins) {
        xw += it->sum_xw[b];
        xx += it->sum_xx[b];
        it->n_fit += bin.n;
      }
    }
    it->k_fit = xx > 0.0 ? xw / xx : kNaN;
  }
}

namespace {

// A finite number, else JSON null.
nlohmann::json finite_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

// truth.json instruments.<name>: the range-walk, AGC and intensity laws with their settings, and
// the walk bins fitted on the simulated pixels.
void add_limb_instrument_json(const SimulationTruth& t, const char* name,
                              const LimbInstrumentTruth& it, nlohmann::json* ins_out) {
  using nlohmann::json;
  const LimbSettings& l = t.preset.limb;
  json& ins = *ins_out;
  json bins = json::array();
  for (const RangeWalkBin& b : it.bins)
    bins.push_back({{"incidence_deg_min", b.incidence_deg_min},
                    {"incidence_deg_max", b.incidence_deg_max},
                    {"n", b.n},
                    {"mean_walk_m", b.n ? finite_or_null(b.mean_walk_m) : json()},
                    {"mean_range_ifov_tan_incidence_m", b.n ? finite_or_null(b.mean_x_m) : json()},
                    {"k", b.n ? finite_or_null(b.k) : json()}});
  ins["range_walk"] = {
      {"law",
       "measured range = mean of the n x n sub-ray ranges over the pixel's footprint + walk, "
       "walk_m = walk_per_spread x (max - min of the sub-ray ranges), capped at walk_cap_m; "
       "on a plane this is walk_m = k range_m ifov_rad tan(incidence), k fitted here on the "
       "simulated pixels with incidence < 70 deg (incidence on the plane through the corner "
       "sub-rays' hits; bins of 10 deg give k per bin)"},
      {"subrays_per_pixel", l.subrays_per_axis * l.subrays_per_axis},
      {"walk_per_spread", l.walk_per_spread},
      {"walk_cap_m", l.walk_cap_m},
      {"ifov_rad", config_of(t, name).ifov_rad},
      {"k", finite_or_null(it.k_fit)},
      {"n_fit", it.n_fit},
      {"bins", bins}};
  ins["agc"] = {
      {"law",
       "after each frame with the AGC on, unless less than settle_s has passed since the "
       "frame that first used the current gain: gain + up_step (at most max_gain) when fewer "
       "than min_return_fraction of the window's pixels return or the returns' lower median "
       "DN is below low_median_dn; else gain - down_step (at least 0) when more than "
       "max_saturated_fraction of the pixels saturate (DN = max_dn) or the median is above "
       "high_median_dn; the new gain applies from the next frame. Starts at gain 0; at the "
       "reconfiguration the gain is set to fixed_gain and the AGC is off"},
      {"start_gain", 0},
      {"up_step", l.agc_up_step},
      {"down_step", l.agc_down_step},
      {"settle_s", l.agc_settle_s},
      {"min_return_fraction", l.agc_min_return_fraction},
      {"low_median_dn", l.agc_low_median_dn},
      {"high_median_dn", l.agc_high_median_dn},
      {"max_saturated_fraction", l.agc_max_saturated_fraction},
      {"max_dn", noise_of(t, name).max_dn},
      {"max_gain", l.max_gain},
      {"fixed_gain", l.fixed_gain}};
  ins["intensity"] = {
      {"law",
       "I_dn = ref_dn x 10^((gain - gain_ref) x db_per_step / 10) x beam x (sum over the "
       "sub-rays that hit of max(0, cos incidence on their facet)) / n^2 x (range_ref_m / "
       "range)^2 x lognormal(pixel) x lognormal(frame); beam = exp(-r^2 / (2 "
       "beam_sigma_px^2)), r from the principal point; no return where I_dn < min_detect_dn; "
       "clipped (saturated) at max_dn"},
      {"ref_dn", l.intensity_ref_dn},
      {"gain_ref", l.gain_ref},
      {"db_per_step", l.gain_db_per_step},
      {"range_ref_m", l.range_ref_m},
      {"beam_sigma_px", l.beam_sigma_px},
      {"min_detect_dn", noise_of(t, name).min_detect_dn},
      {"pixel_log_sd", noise_of(t, name).pixel_variation},
      {"frame_log_sd", noise_of(t, name).frame_variation}};
  ins["false_return_rate"] = l.false_return_rate;
}

// truth.json scans.<id> of a limb scan: its crossings, false returns, files and gain changes.
void add_limb_scan_json(const LimbScanTruth& s, const LimbSettings& l, nlohmann::json* o_out) {
  using nlohmann::json;
  json& o = *o_out;
  o["activity"] = "limb-crossing";
  json crossings = json::array();
  for (const LimbCrossing& c : s.crossings)
    crossings.push_back({{"kind", c.kind}, {"t_tdb_s", c.t_tdb_s}});
  o["crossings"] = crossings;
  o["false_return_rate"] = l.false_return_rate;
  o["off_body_samples"] = s.off_body_samples;
  o["false_returns"] = s.false_returns;
  o["false_return_rate_realised"] =
      s.off_body_samples ? finite_or_null(static_cast<double>(s.false_returns) / s.off_body_samples)
                         : json();
  o["incidence_max_deg"] = s.incidence_max_deg;
  json files = json::array();
  for (std::size_t f = 0; f < s.files.size(); ++f)
    files.push_back(
        {{"path", s.files[f]}, {"frames", s.file_frames[f]}, {"window_px", s.file_window_px[f]}});
  o["files"] = files;
  json changes = json::array();
  for (const auto& g : s.gain_changes)
    changes.push_back(
        {{"t_tdb_s", finite_or_null(g.t_tdb_s)}, {"from", g.from}, {"to", g.to}, {"why", g.why}});
  o["gain_changes"] = changes;
}

// truth.json limb_profile: the attitude sequence of a limb scan and its settings.
nlohmann::json limb_profile_json(const LimbSettings& l) {
  using nlohmann::json;
  json slews = json::array();
  for (const LimbSlew& s : l.slews)
    slews.push_back({{"from_deg", s.from_deg},
                     {"to_deg", s.to_deg},
                     {"duration_s", s.duration_s},
                     {"axis_deg", s.axis_deg}});
  return {{"sequence",
           "nadir full frames (AGC from gain 0), nadir windows (AGC on), reconfiguration to the "
           "fixed gain, hold, slews about the spacecraft axis (cos axis_deg, sin axis_deg, 0) in S "
           "(angle(tau) = from + (to - from) (1 - cos(pi tau / duration)) / 2; attitude = nadir "
           "attitude turned by that rotation; dwell between slews), end hold"},
          {"nadir_full_s", l.nadir_full_s},
          {"full_rate_hz", l.full_rate_hz},
          {"full_px", l.full_px},
          {"nadir_window_s", l.nadir_window_s},
          {"window_rate_hz", l.window_rate_hz},
          {"window_px", l.window_px},
          {"hold_s", l.hold_s},
          {"dwell_s", l.dwell_s},
          {"end_hold_s", l.end_hold_s},
          {"slews", slews},
          {"false_range_m", {l.false_range_min_m, l.false_range_max_m}},
          {"false_dn_max", l.false_dn_max}};
}

}  // namespace

void add_limb_json(const SimulationTruth& t, nlohmann::json* out) {
  if (!t.limb) return;
  nlohmann::json& j = *out;
  for (const char* name : {"GNC-1", "GNC-2"}) {
    const LimbInstrumentTruth& it = std::string(name) == "GNC-1" ? t.limb->gnc1 : t.limb->gnc2;
    add_limb_instrument_json(t, name, it, &j["instruments"][name]);
  }
  for (const LimbScanTruth& s : t.limb->scans)
    add_limb_scan_json(s, t.preset.limb, &j["scans"][s.id]);
  j["limb_profile"] = limb_profile_json(t.preset.limb);
}

}  // namespace xcal::pipelines
