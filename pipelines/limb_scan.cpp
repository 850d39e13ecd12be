#include "pipelines/limb_scan.hpp"

#include <fmt/format.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <optional>

#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/telemetry.hpp"
#include "pipelines/isolated_decode.hpp"
#include "registration/robust_stats.hpp"
#include "registration/statistics.hpp"

namespace xcal::pipelines {

using lidar::ShotStatus;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr double kRadToMdeg = 180.0 / kPi * 1000.0;
// The SD of a median of n Gaussian values is sqrt(pi / 2) SD / sqrt(n).
constexpr double kMedianEfficiency = 1.2533141373155003;

// What the model says of one pixel sample.
enum class Sample : std::uint8_t { kHit, kMiss, kUnmodelled };

// A scan's frame files, apart (their windows may differ) and in time order.
struct LimbParts {
  std::vector<lidar::FlashFrames> frames;
  std::vector<std::string> paths;
};

// Every pixel sample of one part, compact: model hit/miss, incidence, model range, residual.
struct PartSamples {
  std::vector<Sample> sample;
  std::vector<ShotStatus> unmodelled_status;  // per sample (kValid unless kUnmodelled)
  std::vector<float> incidence_deg, model_range_m, residual_m;
  std::vector<int> n_valid, n_predicted;  // per frame
  std::vector<char> centre_hit;           // per frame: 1 hit, 0 miss, -1 unknown
  // Per frame, where the window's centre line of sight meets the body (NaN off it): the ground
  // track, body-fixed longitude and latitude (A frame, planetocentric) and the incidence there.
  std::vector<float> centre_lon_deg, centre_lat_deg, centre_incidence_deg;
};

LimbParts decode_parts(const RunContext& ctx, const lidar::ScanConfig& scan) {
  StageTimer timer(ctx, "decode");
  LimbParts in;
  std::vector<lidar::FlashFrames> parts;
  for (const std::string& path : scan.frames_paths) {
    parts.push_back(decode_flash({path}, std::nullopt, ctx.decoder).frames);
  }
  for (std::size_t k : lidar::order_flash_parts(parts, scan.frames_paths)) {
    in.frames.push_back(std::move(parts[k]));
    in.paths.push_back(scan.frames_paths[k]);
  }
  return in;
}

// The line of sight (L) of every pixel of a window at origin (u0, v0).
std::vector<Eigen::Vector3d> window_los_L(const lidar::FlashFrames& frames, std::size_t frame,
                                          const lidar::InstrumentConfig& inst) {
  std::vector<Eigen::Vector3d> los(frames.pixels_per_frame());
  const auto& o = frames.window_origin_px[frame];
  for (int row = 0; row < frames.height; ++row) {
    for (int col = 0; col < frames.width; ++col) {
      los[static_cast<std::size_t>(row) * frames.width + col] =
          lidar::flash_los_L(o[0] + col, o[1] + row, inst.principal_point_px.x(),
                             inst.principal_point_px.y(), inst.ifov_rad);
    }
  }
  return los;
}

lidar::ModelOptions no_partials(lidar::ModelOptions m) {
  m.compute_partials = false;
  return m;
}

// The model's pixels on the body for frames `frames_idx` at their epochs shifted by shift_s.
std::vector<double> predicted_counts(const RunContext& ctx, const lidar::World& world,
                                     const lidar::InstrumentGeometry& geom,
                                     const lidar::InstrumentConfig& inst,
                                     const lidar::FlashFrames& frames,
                                     const std::vector<std::size_t>& frames_idx, double shift_s) {
  std::vector<double> t;
  std::vector<Eigen::Vector3d> los;
  const std::size_t ppf = frames.pixels_per_frame();
  for (std::size_t f : frames_idx) {
    const auto l = window_los_L(frames, f, inst);
    for (std::size_t p = 0; p < ppf; ++p) {
      t.push_back(frames.t_emit_tdb_s[f] + shift_s);
      los.push_back(l[p]);
    }
  }
  const auto rr = lidar::compute_ranges(world, geom, *ctx.scene, t, los, no_partials(ctx.model));
  std::vector<double> n(frames_idx.size(), 0.0);
  for (std::size_t k = 0; k < frames_idx.size(); ++k) {
    for (std::size_t p = 0; p < ppf; ++p) n[k] += rr[k * ppf + p].status == ShotStatus::kValid;
  }
  return n;
}

// Model hit (1), miss (0) or neither (-1) of one line of sight at one epoch.
int hit_at(const RunContext& ctx, const lidar::World& world, const lidar::InstrumentGeometry& geom,
           double t, const Eigen::Vector3d& los_L) {
  const auto r = lidar::compute_range(world, geom, *ctx.scene, t, los_L, no_partials(ctx.model));
  if (r.status == ShotStatus::kValid) return 1;
  if (r.status == ShotStatus::kOffDtm) return 0;
  return -1;
}

// The epoch in [a, b] where the line of sight's hit status changes (hit_at(a) != hit_at(b)),
// bisected to `tolerance_s`; NaN when either end cannot be modelled or both agree.
double bisect_crossing(const RunContext& ctx, const lidar::World& world,
                       const lidar::InstrumentGeometry& geom, const Eigen::Vector3d& los_L,
                       double a, double b, double tolerance_s) {
  const int ha = hit_at(ctx, world, geom, a, los_L), hb = hit_at(ctx, world, geom, b, los_L);
  if (ha < 0 || hb < 0 || ha == hb) return kNaN;
  while (b - a > tolerance_s) {
    const double m = 0.5 * (a + b);
    const int hm = hit_at(ctx, world, geom, m, los_L);
    if (hm < 0) return kNaN;
    (hm == ha ? a : b) = m;
  }
  return 0.5 * (a + b);
}

// The lidar frame's rotation into the shape frame at epoch t.
Eigen::Matrix3d R_A_from_L_at(const lidar::World& world, const lidar::InstrumentGeometry& geom,
                              double t) {
  return lidar::R_N_from_A(world, t).transpose() * world.spacecraft.attitude.R_N_from_S(t) *
         geom.R_S_from_L;
}

// The angle between a surface normal and a line of sight (either sense), degrees.
float incidence_deg(const Eigen::Vector3d& normal_A, const Eigen::Vector3d& los_A) {
  return static_cast<float>(std::acos(std::min(1.0, std::abs(normal_A.dot(los_A)))) / kDeg);
}

// Frame f's ground-track point: the centre line of sight's hit `r` (kValid) as longitude,
// latitude and incidence (the hit facet's normal against the line of sight in A).
void ground_track_point(const lidar::World& world, const lidar::InstrumentGeometry& geom, double t,
                        const Eigen::Vector3d& los_L, const lidar::RangeResult& r, PartSamples* s,
                        std::size_t f) {
  const Eigen::Vector3d& p = r.point_A;
  s->centre_lon_deg[f] = static_cast<float>(std::atan2(p.y(), p.x()) / kDeg);
  s->centre_lat_deg[f] =
      static_cast<float>(std::asin(std::clamp(p.z() / p.norm(), -1.0, 1.0)) / kDeg);
  s->centre_incidence_deg[f] = incidence_deg(r.normal_A, R_A_from_L_at(world, geom, t) * los_L);
}

// Traces every pixel sample of a part with the campaign's geometry (the residual less the
// cross-calibration's bias correction) and every frame's centre line of sight.
PartSamples trace_part(const RunContext& ctx, const lidar::InstrumentConfig& inst,
                       const lidar::InstrumentGeometry& geom, double bias_correction_m,
                       const lidar::FlashFrames& frames) {
  PartSamples s;
  const std::size_t nf = frames.num_frames(), ppf = frames.pixels_per_frame(), n = nf * ppf;
  s.sample.assign(n, Sample::kUnmodelled);
  s.unmodelled_status.assign(n, ShotStatus::kValid);
  s.incidence_deg.assign(n, NAN);
  s.model_range_m.assign(n, NAN);
  s.residual_m.assign(n, NAN);
  s.n_valid.assign(nf, 0);
  s.n_predicted.assign(nf, 0);
  s.centre_hit.assign(nf, -1);
  const lidar::World& world = *ctx.world;
  // Frames in blocks: the model's results are ~150 bytes a ray, a limb sequence has millions.
  constexpr std::size_t kFramesPerBlock = 256;
  std::map<std::array<std::int32_t, 2>, std::vector<Eigen::Vector3d>> los_by_origin;
  for (std::size_t f = 0; f < nf; ++f) {
    if (!los_by_origin.count(frames.window_origin_px[f])) {
      los_by_origin[frames.window_origin_px[f]] = window_los_L(frames, f, inst);
    }
  }
  for (std::size_t f0 = 0; f0 < nf; f0 += kFramesPerBlock) {
    const std::size_t f1 = std::min(nf, f0 + kFramesPerBlock);
    std::vector<double> t, guess;
    std::vector<Eigen::Vector3d> los;
    t.reserve((f1 - f0) * ppf);
    for (std::size_t f = f0; f < f1; ++f) {
      const auto& l = los_by_origin.at(frames.window_origin_px[f]);
      for (std::size_t p = 0; p < ppf; ++p) {
        const float rho = frames.range_m[f * ppf + p];
        t.push_back(frames.t_emit_tdb_s[f]);
        los.push_back(l[p]);
        guess.push_back(lidar::is_valid_return(rho) ? rho : kNaN);
      }
    }
    const auto rr =
        lidar::compute_ranges(world, geom, *ctx.scene, t, los, guess, no_partials(ctx.model));
    tbb::parallel_for(f0, f1, [&](std::size_t f) {
      const double tf = frames.t_emit_tdb_s[f];
      // Only where the model hit the body (the attitude then covers the epoch).
      std::optional<Eigen::Matrix3d> R_A_from_L;
      for (std::size_t p = 0; p < ppf; ++p) {
        const std::size_t i = f * ppf + p, k = (f - f0) * ppf + p;
        const lidar::RangeResult& m = rr[k];
        const float rho = frames.range_m[i];
        const bool seen = lidar::is_valid_return(rho);
        s.n_valid[f] += seen;
        if (m.status == ShotStatus::kValid) {
          s.sample[i] = Sample::kHit;
          ++s.n_predicted[f];
          if (!R_A_from_L) R_A_from_L = R_A_from_L_at(world, geom, tf);
          s.incidence_deg[i] = incidence_deg(m.normal_A, *R_A_from_L * los[k]);
          s.model_range_m[i] = static_cast<float>(m.range_m);
          if (seen) s.residual_m[i] = static_cast<float>(rho - m.range_m - bias_correction_m);
        } else if (m.status == ShotStatus::kOffDtm) {
          s.sample[i] = Sample::kMiss;
        } else {
          s.unmodelled_status[i] = m.status;
        }
      }
    });
  }
  std::vector<double> tc(nf);
  std::vector<Eigen::Vector3d> lc(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    tc[f] = frames.t_emit_tdb_s[f];
    lc[f] = lidar::telemetry_los_L(frames, f, inst);
  }
  const auto rc = lidar::compute_ranges(world, geom, *ctx.scene, tc, lc, no_partials(ctx.model));
  s.centre_lon_deg.assign(nf, NAN);
  s.centre_lat_deg.assign(nf, NAN);
  s.centre_incidence_deg.assign(nf, NAN);
  for (std::size_t f = 0; f < nf; ++f) {
    s.centre_hit[f] = rc[f].status == ShotStatus::kValid    ? 1
                      : rc[f].status == ShotStatus::kOffDtm ? 0
                                                            : -1;
    if (s.centre_hit[f] == 1) ground_track_point(world, geom, tc[f], lc[f], rc[f], &s, f);
  }
  return s;
}

// Counts of every sample (n_used + rejected = n_shots), the confusion table by incidence bin,
// and the false- and missed-return rates (docs/formats.md, limb).
void count_samples(const LimbScanSettings& settings, const LimbParts& in,
                   const std::vector<PartSamples>& samples, FlashScanResult* r, LimbAnalysis* a) {
  const int nbins = static_cast<int>(std::ceil(90.0 / settings.incidence_bin_deg - 1e-9));
  std::vector<LimbConfusionRow> rows(static_cast<std::size_t>(nbins) + 1);
  for (int b = 0; b < nbins; ++b) {
    rows[b].where = fmt::format("{:g}-{:g} deg", b * settings.incidence_bin_deg,
                                std::min(90.0, (b + 1) * settings.incidence_bin_deg));
  }
  rows.back().where = "off body";
  std::size_t miss_with = 0, miss_total = 0, hit_low_without = 0, hit_low_total = 0;
  ShotCounts& counts = r->header.counts;
  for (std::size_t p = 0; p < in.frames.size(); ++p) {
    const auto& fr = in.frames[p];
    const auto& s = samples[p];
    for (std::size_t i = 0; i < s.sample.size(); ++i) {
      const float rho = fr.range_m[i];
      const bool seen = lidar::is_valid_return(rho);
      ++counts.n_shots;
      if (s.sample[i] == Sample::kUnmodelled) {
        counts.reject(s.unmodelled_status[i]);
        continue;
      }
      if (s.sample[i] == Sample::kMiss) {
        ++miss_total;
        miss_with += seen;
        (seen ? rows.back().return_seen : rows.back().no_return) += 1;
        if (seen) {
          counts.reject(ShotStatus::kOffDtm);
        } else {
          counts.reject(std::isnan(rho) ? ShotStatus::kNoReturn : ShotStatus::kBadValue);
        }
        continue;
      }
      const double inc = s.incidence_deg[i];
      const int b = std::clamp(static_cast<int>(inc / settings.incidence_bin_deg), 0, nbins - 1);
      (seen ? rows[b].return_seen : rows[b].no_return) += 1;
      if (inc < settings.missed_return_max_incidence_deg) {
        ++hit_low_total;
        hit_low_without += !seen;
      }
      if (seen) {
        ++counts.n_used;
      } else {
        counts.reject(std::isnan(rho) ? ShotStatus::kNoReturn : ShotStatus::kBadValue);
      }
    }
  }
  a->confusion = std::move(rows);
  a->false_return_rate = miss_total ? static_cast<double>(miss_with) / miss_total : kNaN;
  a->missed_return_rate =
      hit_low_total ? static_cast<double>(hit_low_without) / hit_low_total : kNaN;
}

LimbBin make_bin(double lo, double hi, std::vector<double>& values, double sum_x) {
  LimbBin b;
  b.lo = lo;
  b.hi = hi;
  b.n = values.size();
  if (values.empty()) return b;
  b.mean_x = sum_x / static_cast<double>(values.size());
  b.median_m = registration::median_of(values);
  b.robust_sd_m = registration::mad_sd_in_place(values);
  b.median_sigma_m = kMedianEfficiency * b.robust_sd_m / std::sqrt(static_cast<double>(b.n));
  return b;
}

// The residuals and model ranges of every sample, gathered by incidence bin and by gain state.
struct ResidualSets {
  std::vector<std::vector<double>> by_inc;  // per incidence bin
  std::vector<double> walk_x;               // per incidence bin: sum of range ifov tan(incidence)
  double rmin = 1e300, rmax = -1e300, rsum = 0.0;  // model ranges
  std::size_t rn = 0;
  std::vector<double> all;
  std::map<int, std::vector<double>> by_gain;
  std::map<int, LimbGainState> gains;  // intensity and valid-pixel sums until gain_states
};

ResidualSets collect_residuals(const LimbScanSettings& settings,
                               const lidar::InstrumentConfig& inst, const LimbParts& in,
                               const std::vector<PartSamples>& samples, int ni) {
  ResidualSets sets;
  sets.by_inc.resize(ni);
  sets.walk_x.assign(ni, 0.0);
  for (std::size_t p = 0; p < in.frames.size(); ++p) {
    const auto& fr = in.frames[p];
    const auto& s = samples[p];
    const std::size_t ppf = fr.pixels_per_frame();
    for (std::size_t f = 0; f < fr.num_frames(); ++f) {
      auto [it, fresh] = sets.gains.try_emplace(fr.gain[f]);
      LimbGainState& g = it->second;
      if (fresh) {
        g.gain = fr.gain[f];
        g.mean_intensity_dn = 0.0;  // sums until the end, then means
        g.mean_valid_pixels = 0.0;
      }
      ++g.n_frames;
      g.mean_valid_pixels += s.n_valid[f];
      for (std::size_t q = 0; q < ppf; ++q) {
        const std::size_t i = f * ppf + q;
        if (std::isfinite(s.model_range_m[i])) {
          sets.rmin = std::min<double>(sets.rmin, s.model_range_m[i]);
          sets.rmax = std::max<double>(sets.rmax, s.model_range_m[i]);
          sets.rsum += s.model_range_m[i];
          ++sets.rn;
        }
        if (lidar::is_valid_return(fr.range_m[i])) g.mean_intensity_dn += fr.intensity_dn[i];
        if (!std::isfinite(s.residual_m[i])) continue;
        const double res = s.residual_m[i], inc = s.incidence_deg[i];
        sets.all.push_back(res);
        sets.by_gain[g.gain].push_back(res);
        const int b = static_cast<int>(inc / settings.incidence_bin_deg);
        if (b < ni) {
          sets.by_inc[b].push_back(res);
          sets.walk_x[b] += s.model_range_m[i] * inst.ifov_rad * std::tan(inc * kDeg);
        }
      }
    }
  }
  return sets;
}

// The incidence bins and the range-walk law fitted on their medians.
void incidence_bins(const LimbScanSettings& settings, int ni, ResidualSets* sets, LimbAnalysis* a) {
  std::vector<double> x, y, sy;
  for (int b = 0; b < ni; ++b) {
    a->incidence_bins.push_back(
        make_bin(b * settings.incidence_bin_deg,
                 std::min(settings.incidence_max_deg, (b + 1) * settings.incidence_bin_deg),
                 sets->by_inc[b], sets->walk_x[b]));
    x.push_back(a->incidence_bins.back().mean_x);
    y.push_back(a->incidence_bins.back().median_m);
    sy.push_back(a->incidence_bins.back().median_sigma_m);
  }
  a->range_walk = registration::fit_range_walk(x, y, sy);
}

// Range bins: whole multiples of range_bin_m over the span of the residuals' model ranges, each
// with its requirement check.
void range_bins(const LimbScanSettings& settings, const lidar::InstrumentConfig& inst,
                const std::vector<PartSamples>& samples, const ResidualSets& sets,
                LimbAnalysis* a) {
  const double w = settings.range_bin_m;
  const double lo = std::floor(sets.rmin / w) * w;
  const int nr = std::max(1, static_cast<int>(std::ceil((sets.rmax - lo) / w - 1e-9)));
  std::vector<std::vector<double>> by_range(nr);
  std::vector<double> sum_range(nr, 0.0);
  for (const auto& s : samples) {
    for (std::size_t i = 0; i < s.residual_m.size(); ++i) {
      if (!std::isfinite(s.residual_m[i])) continue;
      const int b = std::clamp(static_cast<int>((s.model_range_m[i] - lo) / w), 0, nr - 1);
      by_range[b].push_back(s.residual_m[i]);
      sum_range[b] += s.model_range_m[i];
    }
  }
  for (int b = 0; b < nr; ++b) {
    LimbBin bin = make_bin(lo + b * w, lo + (b + 1) * w, by_range[b], sum_range[b]);
    if (bin.n) {
      bin.requirement = registration::check_requirement(bin.median_m, bin.robust_sd_m, bin.mean_x,
                                                        inst.requirement);
    }
    a->range_bins.push_back(std::move(bin));
  }
}

// Per gain state: mean intensity and valid pixels, the residuals' median and robust SD.
void gain_states(ResidualSets* sets, LimbAnalysis* a) {
  for (auto& [gain, g] : sets->gains) {
    std::vector<double>& v = sets->by_gain[gain];
    const double n_returns = g.mean_valid_pixels;
    g.mean_intensity_dn = n_returns > 0 ? g.mean_intensity_dn / n_returns : kNaN;
    g.mean_valid_pixels /= static_cast<double>(g.n_frames);
    g.n_residuals = v.size();
    if (!v.empty()) {
      g.median_m = registration::median_of(v);
      g.robust_sd_m = registration::mad_sd_in_place(v);
    }
    a->gain_states.push_back(g);
  }
}

// Residual bins by incidence and by range (with the requirement per range bin), the range-walk
// law on the incidence bins, and the gain states.
void bin_residuals(const LimbScanSettings& settings, const lidar::InstrumentConfig& inst,
                   const LimbParts& in, const std::vector<PartSamples>& samples, FlashScanResult* r,
                   LimbAnalysis* a) {
  const int ni =
      static_cast<int>(std::ceil(settings.incidence_max_deg / settings.incidence_bin_deg - 1e-9));
  ResidualSets sets = collect_residuals(settings, inst, in, samples, ni);
  if (sets.rn) r->header.range = {sets.rmin, sets.rmax, sets.rsum / static_cast<double>(sets.rn)};
  incidence_bins(settings, ni, &sets, a);
  if (sets.rn) range_bins(settings, inst, samples, sets, a);
  gain_states(&sets, a);
  if (!sets.all.empty()) {
    r->header.prefit = registration::mean_sd(sets.all);
    const double median = registration::median_of(sets.all);
    const double sd = registration::mad_sd_in_place(sets.all);
    r->header.requirement =
        registration::check_requirement(median, sd, r->header.range.mean_m, inst.requirement);
  }
}

// The AGC's runs of gain changes over the whole scan, in time order.
void agc_settling(const LimbScanSettings& settings, const LimbParts& in, LimbAnalysis* a) {
  std::optional<AgcSettling> run;
  int prev_gain = 0;
  bool have_prev = false;
  for (const auto& fr : in.frames) {
    for (std::size_t f = 0; f < fr.num_frames(); ++f) {
      const double t = fr.t_emit_tdb_s[f];
      const int g = fr.gain[f];
      if (run && t - run->t_settled_tdb_s > settings.agc_quiet_s) {
        a->agc.push_back(*run);
        run.reset();
      }
      if (have_prev && g != prev_gain) {
        if (!run) run = AgcSettling{t, t, prev_gain, g, 0};
        run->t_settled_tdb_s = t;
        run->gain_to = g;
        ++run->changes;
      }
      prev_gain = g;
      have_prev = true;
    }
  }
  if (run) a->agc.push_back(*run);
}

// The crossings the model predicts for the window centre, bisected on the model.
std::vector<LimbCrossing> predict_crossings(const RunContext& ctx,
                                            const lidar::InstrumentConfig& inst,
                                            const lidar::InstrumentGeometry& geom,
                                            const LimbParts& in,
                                            const std::vector<PartSamples>& samples,
                                            std::vector<std::pair<std::size_t, std::size_t>>* at) {
  const LimbScanSettings& settings = ctx.settings.limb;
  std::vector<LimbCrossing> out;
  for (std::size_t p = 0; p < in.frames.size(); ++p) {
    const auto& fr = in.frames[p];
    const auto& s = samples[p];
    for (std::size_t f = 0; f + 1 < fr.num_frames(); ++f) {
      if (s.centre_hit[f] < 0 || s.centre_hit[f + 1] < 0 || s.centre_hit[f] == s.centre_hit[f + 1])
        continue;
      if (fr.window_origin_px[f] != fr.window_origin_px[f + 1]) continue;
      if (fr.t_emit_tdb_s[f + 1] - fr.t_emit_tdb_s[f] > settings.crossing_max_gap_s) continue;
      LimbCrossing c;
      c.kind = s.centre_hit[f] == 1 ? "off" : "on";
      const Eigen::Vector3d los = lidar::telemetry_los_L(fr, f, inst);
      c.t_predicted_tdb_s = bisect_crossing(ctx, *ctx.world, geom, los, fr.t_emit_tdb_s[f],
                                            fr.t_emit_tdb_s[f + 1], settings.crossing_tolerance_s);
      if (!std::isfinite(c.t_predicted_tdb_s)) continue;
      out.push_back(c);
      at->push_back({p, f});
    }
  }
  return out;
}

// The partials of a crossing's predicted epoch with respect to the boresight (dx, dy) and the
// body's apparent size, by re-bisecting with each perturbed (a bracket of +-1 s about it).
Eigen::Vector3d crossing_partials(const RunContext& ctx, const lidar::World& world_scaled,
                                  const lidar::InstrumentGeometry& geom, const Eigen::Vector3d& los,
                                  double t0) {
  const LimbScanSettings& settings = ctx.settings.limb;
  constexpr double kBracketS = 1.0;
  Eigen::Vector3d d;
  for (int j = 0; j < 3; ++j) {
    lidar::InstrumentGeometry g = geom;
    const lidar::World* w = ctx.world;
    double step = settings.boresight_step_rad;
    if (j < 2) {
      g.boresight_rad(j) += step;
    } else {
      w = &world_scaled;
      step = settings.size_step;
    }
    const double t = bisect_crossing(ctx, *w, g, los, t0 - kBracketS, t0 + kBracketS,
                                     settings.crossing_tolerance_s);
    d(j) = (t - t0) / step;
  }
  return d;
}

// The observed epoch of one crossing: Gauss-Newton on the edge delay over the frames of its part
// within edge_half_window_s (those the model's edge crosses locate it; the others give the
// returns' level on and off the body).
void observe_crossing(const RunContext& ctx, const lidar::InstrumentConfig& inst,
                      const lidar::InstrumentGeometry& geom, const lidar::FlashFrames& fr,
                      const PartSamples& s, LimbCrossing* c) {
  const LimbScanSettings& settings = ctx.settings.limb;
  std::vector<std::size_t> idx;
  for (std::size_t f = 0; f < fr.num_frames(); ++f) {
    if (std::abs(fr.t_emit_tdb_s[f] - c->t_predicted_tdb_s) <= settings.edge_half_window_s) {
      idx.push_back(f);
    }
  }
  const double h = settings.edge_rate_step_s;
  const auto n_plus = predicted_counts(ctx, *ctx.world, geom, inst, fr, idx, h);
  const auto n_minus = predicted_counts(ctx, *ctx.world, geom, inst, fr, idx, -h);
  registration::EdgeFrames e;
  for (std::size_t k = 0; k < idx.size(); ++k) {
    e.n_rate_per_s.push_back((n_plus[k] - n_minus[k]) / (2.0 * h));
  }
  double delay = 0.0;
  registration::EdgeStep step;
  for (int it = 0; it < settings.edge_max_iterations; ++it) {
    e.n_predicted = it == 0 ? std::vector<double>()
                            : predicted_counts(ctx, *ctx.world, geom, inst, fr, idx, -delay);
    if (it == 0) {
      for (std::size_t f : idx) e.n_predicted.push_back(s.n_predicted[f]);
    }
    e.n_observed.clear();
    for (std::size_t f : idx) e.n_observed.push_back(s.n_valid[f]);
    step = registration::edge_delay_step(e);
    if (!step.ok) break;
    delay += step.step_s;
    if (std::abs(step.step_s) < settings.edge_tolerance_s) break;
  }
  c->frames_used = step.frames_used;
  if (!step.ok || !std::isfinite(delay)) {
    c->note = "edge not fitted: " + step.message;
    return;
  }
  c->t_observed_tdb_s = c->t_predicted_tdb_s + delay;
  c->sigma_s = step.sigma_s;
}

// The group of a crossing's limb point (the centre line of sight's hit on the body side of the
// crossing, 10 ms away): an existing group's when its first point lies within
// limb_point_group_m, else a new one; -1 when the model finds no hit there.
int limb_point_group(const RunContext& ctx, const lidar::InstrumentGeometry& geom,
                     const Eigen::Vector3d& los_L, const LimbCrossing& c,
                     std::vector<Eigen::Vector3d>* group_points_A) {
  constexpr double kBodySideS = 0.01;
  const double t = c.t_predicted_tdb_s + (c.kind == "off" ? -kBodySideS : kBodySideS);
  const auto r =
      lidar::compute_range(*ctx.world, geom, *ctx.scene, t, los_L, no_partials(ctx.model));
  if (r.status != ShotStatus::kValid) return -1;
  for (std::size_t g = 0; g < group_points_A->size(); ++g) {
    if (((*group_points_A)[g] - r.point_A).norm() <= ctx.settings.limb.limb_point_group_m) {
      return static_cast<int>(g);
    }
  }
  group_points_A->push_back(r.point_A);
  return static_cast<int>(group_points_A->size()) - 1;
}

void analyse_crossings(const RunContext& ctx, const lidar::InstrumentConfig& inst,
                       const lidar::InstrumentGeometry& geom, const LimbParts& in,
                       const std::vector<PartSamples>& samples, LimbAnalysis* a) {
  std::vector<std::pair<std::size_t, std::size_t>> at;
  a->crossings = predict_crossings(ctx, inst, geom, in, samples, &at);
  lidar::World world_scaled = *ctx.world;
  world_scaled.body.shape_scale *= 1.0 + ctx.settings.limb.size_step;
  std::vector<registration::CrossingDelay> delays;
  std::vector<Eigen::Vector3d> group_points_A;  // the first limb point of each group
  for (std::size_t k = 0; k < a->crossings.size(); ++k) {
    LimbCrossing& c = a->crossings[k];
    const auto& fr = in.frames[at[k].first];
    const Eigen::Vector3d los = lidar::telemetry_los_L(fr, at[k].second, inst);
    observe_crossing(ctx, inst, geom, fr, samples[at[k].first], &c);
    c.dt_d_param = crossing_partials(ctx, world_scaled, geom, los, c.t_predicted_tdb_s);
    if (!std::isfinite(c.t_observed_tdb_s)) continue;
    const double delay = c.t_observed_tdb_s - c.t_predicted_tdb_s;
    const double g = c.dt_d_param.head<2>().norm();
    c.pointing_offset_mdeg = g > 0 ? delay / g * kRadToMdeg : kNaN;
    // The limb's error: its own part at each crossing (the edge seen from another side) and a
    // part shared by the crossings of one limb point.
    const double limb_s = ctx.settings.limb.limb_position_sigma_rad * g;
    c.sigma_s = std::hypot(c.sigma_s, limb_s);
    registration::CrossingDelay cd{delay, c.sigma_s, c.dt_d_param};
    const int group = limb_point_group(ctx, geom, los, c, &group_points_A);
    if (group >= 0) {
      cd.group = group;
      cd.shared_s = (c.kind == "off" ? -1.0 : 1.0) * limb_s;
    }
    delays.push_back(cd);
  }
  a->pointing = registration::fit_limb_pointing(delays, ctx.settings.limb.pointing);
}

// limb_frames.csv and the decimated limb_pixels.csv.
void tabulate_limb(const LimbScanSettings& settings, const LimbParts& in,
                   const std::vector<PartSamples>& samples, LimbAnalysis* a) {
  std::size_t total = 0;
  for (const auto& s : samples) total += s.sample.size();
  const std::size_t every =
      std::max<std::size_t>(1, (total + settings.max_pixel_rows - 1) / settings.max_pixel_rows);
  std::size_t global = 0;
  for (std::size_t p = 0; p < in.frames.size(); ++p) {
    const auto& fr = in.frames[p];
    const auto& s = samples[p];
    const std::size_t ppf = fr.pixels_per_frame();
    for (std::size_t f = 0; f < fr.num_frames(); ++f) {
      LimbFrameRows& fw = a->frame_rows;
      fw.t_tdb_s.push_back(fr.t_emit_tdb_s[f]);
      fw.part.push_back(static_cast<int>(p));
      fw.width.push_back(fr.width);
      fw.gain.push_back(fr.gain[f]);
      fw.n_valid.push_back(s.n_valid[f]);
      fw.n_predicted.push_back(s.n_predicted[f]);
      fw.centre_hit.push_back(s.centre_hit[f]);
      fw.centre_lon_deg.push_back(s.centre_lon_deg[f]);
      fw.centre_lat_deg.push_back(s.centre_lat_deg[f]);
      fw.centre_incidence_deg.push_back(s.centre_incidence_deg[f]);
      double isum = 0.0;
      for (std::size_t q = 0; q < ppf; ++q) {
        const std::size_t i = f * ppf + q;
        const bool seen = lidar::is_valid_return(fr.range_m[i]);
        if (seen) isum += fr.intensity_dn[i];
        if (global++ % every != 0) continue;
        LimbPixelRows& pw = a->pixel_rows;
        pw.t_tdb_s.push_back(fr.t_emit_tdb_s[f]);
        pw.incidence_deg.push_back(s.incidence_deg[i]);
        pw.model_range_m.push_back(s.model_range_m[i]);
        pw.residual_m.push_back(s.residual_m[i]);
        pw.intensity_dn.push_back(seen ? fr.intensity_dn[i] : kNaN);
        pw.gain.push_back(fr.gain[f]);
        pw.predicted_hit.push_back(s.sample[i] == Sample::kHit    ? 1
                                   : s.sample[i] == Sample::kMiss ? 0
                                                                  : -1);
        pw.observed_return.push_back(seen);
      }
      fw.mean_intensity_dn.push_back(s.n_valid[f] ? isum / s.n_valid[f] : kNaN);
    }
  }
}

// Every part's pixel samples traced (trace_part).
std::vector<PartSamples> trace_parts(const RunContext& ctx, const std::string& scan_id,
                                     const lidar::InstrumentConfig& instrument,
                                     const lidar::InstrumentGeometry& geom,
                                     double bias_correction_m, const LimbParts& in) {
  StageTimer timer(ctx, "limb_trace");
  std::size_t n = 0;
  for (const auto& fr : in.frames) n += fr.range_m.size();
  ctx.progress.say(
      fmt::format("{}: ray tracing {} pixel samples of {} files", scan_id, n, in.frames.size()));
  std::vector<PartSamples> samples;
  for (const auto& fr : in.frames) {
    samples.push_back(trace_part(ctx, instrument, geom, bias_correction_m, fr));
  }
  return samples;
}

// The scan's frame count and epoch span over its parts (in time order).
void frame_span(const LimbParts& in, FlashScanResult* r) {
  for (const auto& fr : in.frames) {
    if (r->n_frames == 0)
      r->header.t_begin_s = fr.t_emit_tdb_s.empty() ? kNaN : fr.t_emit_tdb_s.front();
    r->n_frames += fr.num_frames();
    if (!fr.t_emit_tdb_s.empty()) r->header.t_end_s = fr.t_emit_tdb_s.back();
  }
}

}  // namespace

FlashScanResult process_limb_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                                  const lidar::InstrumentConfig& instrument,
                                  const InstrumentCalibration& calibration,
                                  std::vector<std::string>* warnings) {
  const LimbScanSettings& settings = ctx.settings.limb;
  FlashScanResult r;
  r.header = scan_header(scan.id, instrument.name, true);
  const LimbParts in = decode_parts(ctx, scan);
  r.channel_note = "per-pixel residuals of the returns on the body (limb-crossing scan)";
  LimbAnalysis a;
  a.n_parts = in.frames.size();
  a.apriori_boresight_mdeg = instrument.boresight_mdeg;
  a.xcal_boresight_mdeg = calibration.boresight_mdeg;
  a.xcal_boresight_sigma_mdeg = calibration.boresight_sigma_mdeg;
  // The predictions use the campaign's geometry; the residuals also lose the cross-calibration's
  // correction of the bias where this campaign measured one.
  const lidar::InstrumentGeometry geom = lidar::instrument_geometry(instrument);
  const bool has_xcal = std::isfinite(calibration.range_bias_m);
  a.bias_removed_m = has_xcal ? calibration.range_bias_m : kNaN;
  if (!has_xcal) {
    warnings->push_back(scan.id + ": no cross-calibration of " + instrument.name +
                        " in this campaign: limb residuals carry its a-priori bias only");
  }
  const double bias_correction_m =
      has_xcal ? calibration.range_bias_m - instrument.range_bias_m : 0.0;
  const std::vector<PartSamples> samples =
      trace_parts(ctx, scan.id, instrument, geom, bias_correction_m, in);
  frame_span(in, &r);
  count_samples(settings, in, samples, &r, &a);
  if (r.header.counts.n_used < settings.min_pixel_returns) {
    r.limb = std::move(a);
    return failed(std::move(r), fmt::format("too few returns on the body: {} of {} pixel samples "
                                            "(at least {} needed)",
                                            r.header.counts.n_used, r.header.counts.n_shots,
                                            settings.min_pixel_returns));
  }
  bin_residuals(settings, instrument, in, samples, &r, &a);
  agc_settling(settings, in, &a);
  {
    StageTimer timer(ctx, "limb_crossings");
    analyse_crossings(ctx, instrument, geom, in, samples, &a);
  }
  if (a.crossings.empty()) {
    warnings->push_back(scan.id + ": the window centre never crosses the limb in the model");
  }
  tabulate_limb(settings, in, samples, &a);
  r.limb = std::move(a);
  r.header.ok = true;
  return r;
}

}  // namespace xcal::pipelines
