#include "pipelines/flash_scan.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <optional>

#include "lidar/flash_frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/telemetry.hpp"
#include "pipelines/isolated_decode.hpp"
#include "registration/calibration_icp.hpp"
#include "registration/outliers.hpp"
#include "registration/savitzky_golay.hpp"
#include "registration/statistics.hpp"
#include "registration/voxel_plane_map.hpp"

namespace xcal::pipelines {

using lidar::ShotStatus;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The decoded scan: frames, their pixel returns as shots, the un-filtered telemetry channel.
struct FlashData {
  lidar::FlashFrames frames;
  lidar::ShotTable shots;
  std::vector<double> channel_m;
};

// The pixels as the steps need them: the valid returns (t, rho, los), the jump-corrected ranges
// of the cloud and the fit, the model results, the projected points on the model, the kept ones.
struct FlashPixels {
  std::vector<std::size_t> valid;  // indices into shots
  std::vector<double> t, rho, rho_fit;
  std::vector<Eigen::Vector3d> los;
  std::vector<lidar::RangeResult> model;
  std::vector<lidar::ProjectionResult> projected;
  std::vector<std::size_t> on_model;       // indices into valid: traced and projected
  std::vector<Eigen::Vector3d> points_A;   // per on_model
  std::vector<double> gate_m;              // per on_model: distance gate (noise_scaled_gates)
  std::vector<ShotStatus> outlier_status;  // per on_model
  std::vector<std::size_t> kept;           // indices into valid, outlier filter passed
};

// Decodes the frames and the telemetry; the telemetry's un-filtered channel replaces the one
// recomputed from the frames when it matches them frame for frame.
FlashData decode_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                      const lidar::InstrumentConfig& instrument, FlashScanResult* r,
                      std::vector<std::string>* warnings) {
  StageTimer timer(ctx, "decode");
  const FlashScanSettings& settings = ctx.settings.flash;
  FlashData d;
  // Frames and telemetry, decoded in a child process with limits (isolated_decode.hpp): a file
  // that crashes libhdf5 fails this scan with an InputError, like any bad file.
  DecodedFlash decoded = decode_flash(scan.frames_paths, scan.telemetry_path, ctx.decoder);
  d.frames = std::move(decoded.frames);
  d.shots = lidar::flash_to_shots(d.frames, instrument);
  d.channel_m = lidar::unfiltered_channel(d.frames, instrument.intensity_threshold_dn);
  r->channel_note = "recomputed from the frames (no telemetry file)";
  if (scan.telemetry_path) {
    const auto rows = std::move(decoded.telemetry);
    const auto check = lidar::check_telemetry(d.frames, rows, instrument.intensity_threshold_dn,
                                              settings.telemetry_range_tolerance_m,
                                              settings.telemetry_epoch_tolerance_s);
    if (!check.ok) {
      warnings->push_back(scan.id + ": telemetry disagrees with the frames: " + check.message);
    }
    if (rows.size() == d.frames.num_frames() && check.epoch_mismatches == 0) {
      for (std::size_t f = 0; f < rows.size(); ++f) d.channel_m[f] = rows[f].range_unfiltered_m;
      r->channel_note = "from " + std::filesystem::path(*scan.telemetry_path).filename().string() +
                        " (" + check.message + ")";
    }
  }
  r->n_frames = d.frames.num_frames();
  r->header.counts.n_shots = d.shots.size();
  return d;
}

// Pre-fit of the un-filtered channel along the window centre's line of sight (a-priori
// geometry, the campaign's trajectory), and the mean intensity of the returns it averages.
// Returns the model results per frame (the range to the surface).
std::vector<lidar::RangeResult> prefit_telemetry(const RunContext& ctx,
                                                 const lidar::InstrumentConfig& instrument,
                                                 const FlashData& d, FlashScanResult* r) {
  StageTimer timer(ctx, "prefit");
  const std::size_t nf = d.frames.num_frames(), ppf = d.frames.pixels_per_frame();
  FlashFrameRows& rows = r->frame_rows;
  rows.t_tdb_s.assign(d.frames.t_emit_tdb_s.begin(), d.frames.t_emit_tdb_s.end());
  rows.channel_m = d.channel_m;
  std::vector<Eigen::Vector3d> los(nf);
  for (std::size_t f = 0; f < nf; ++f) los[f] = lidar::telemetry_los_L(d.frames, f, instrument);
  const auto rr = lidar::compute_ranges(*ctx.world, lidar::instrument_geometry(instrument),
                                        *ctx.scene, rows.t_tdb_s, los, ctx.model);
  rows.residual_m.assign(nf, kNaN);
  rows.intensity_dn.assign(nf, kNaN);
  rows.jump.assign(nf, 0);
  for (std::size_t f = 0; f < nf; ++f) {
    if (rr[f].status == ShotStatus::kValid && std::isfinite(d.channel_m[f])) {
      rows.residual_m[f] = d.channel_m[f] - rr[f].range_m;
    }
    double s = 0;
    int n = 0;
    for (std::size_t p = 0; p < ppf; ++p) {
      const std::size_t i = f * ppf + p;
      if (lidar::is_valid_return(d.frames.range_m[i]) &&
          d.frames.intensity_dn[i] >= instrument.intensity_threshold_dn) {
        s += d.frames.intensity_dn[i];
        ++n;
      }
    }
    if (n > 0) rows.intensity_dn[f] = s / n;
  }
  double range_min = 1e300, range_max = -1e300, range_sum = 0;
  std::size_t range_n = 0;
  for (const auto& m : rr) {
    if (m.status != ShotStatus::kValid) continue;
    range_min = std::min(range_min, m.range_m);
    range_max = std::max(range_max, m.range_m);
    range_sum += m.range_m;
    ++range_n;
  }
  if (range_n) r->header.range = {range_min, range_max, range_sum / range_n};
  r->header.t_begin_s = rows.t_tdb_s.front();
  r->header.t_end_s = rows.t_tdb_s.back();
  return rr;
}

// Range jumps and precision from the frame series (docs/formats.md: jump frames left out).
void jumps_and_precision(const RunContext& ctx, FlashScanResult* r) {
  StageTimer timer(ctx, "jumps_precision");
  FlashFrameRows& rows = r->frame_rows;
  FlashJumps j;
  j.detected =
      registration::detect_range_jumps(rows.t_tdb_s, rows.residual_m, ctx.settings.flash.jumps);
  for (std::size_t f : j.detected.frames) rows.jump[f] = 1;
  if (j.detected.count > 0) {
    j.size_m = j.detected.size_m;
    j.size_sigma_m = j.detected.size_sigma_m;
  }
  r->jumps = j;
  r->precision = registration::sg_detrended_sd(rows.t_tdb_s, rows.residual_m, rows.jump);
  r->header.prefit = registration::mean_sd(rows.residual_m);
}

// The campaign's attitude knowledge, 1 sigma per axis (0 when it does not say).
double attitude_sigma_rad(const RunContext& ctx) {
  return ctx.campaign->spacecraft.attitude_sigma_urad * 1e-6;
}

bool jumps_found(const FlashScanResult& r) {
  return r.jumps && r.jumps->detected.count > 0 && std::isfinite(r.jumps->detected.size_m);
}

// The valid pixel returns, ray-traced with partials (corrected trajectory, a-priori geometry).
// On detected jump frames the cloud and the fit take the range less the telemetry's jump size:
// uncorrected, a jump frame's points lie 2.9 m under the terrain and the statistical filter
// strips the longest fifth of them, which biased the jump size measured on what was left by
// -0.25 m. The fit then refines the size (a parameter).
FlashPixels trace_pixels(const RunContext& ctx, const lidar::InstrumentConfig& instrument,
                         const lidar::World& world_c, const FlashData& d, FlashScanResult* r) {
  FlashPixels px;
  for (std::size_t i = 0; i < d.shots.size(); ++i) {
    if (d.shots.status[i] == ShotStatus::kValid) {
      px.valid.push_back(i);
    } else {
      r->header.counts.reject(d.shots.status[i]);
    }
  }
  if (px.valid.size() < ctx.settings.flash.min_valid_pixels) return px;
  StageTimer timer(ctx, "pixels");
  const double jump_m = jumps_found(*r) ? r->jumps->detected.size_m : 0.0;
  for (std::size_t i : px.valid) {
    px.t.push_back(d.shots.t_emit_tdb_s[i]);
    px.rho.push_back(d.shots.range_m[i]);
    px.los.push_back(d.shots.los(i));
    px.rho_fit.push_back(px.rho.back() - (r->frame_rows.jump[d.shots.index[i]] ? jump_m : 0.0));
  }
  ctx.progress.say(fmt::format("{}: ray tracing {} pixels of {} frames", r->header.id,
                               px.valid.size(), d.frames.num_frames()));
  const lidar::InstrumentGeometry geom = lidar::instrument_geometry(instrument);
  px.model = lidar::compute_ranges(world_c, geom, *ctx.scene, px.t, px.los, px.rho, ctx.model);
  px.projected = lidar::project_ranges(world_c, geom, px.t, px.los, px.rho_fit, ctx.model);
  for (std::size_t k = 0; k < px.valid.size(); ++k) {
    if (px.model[k].status != ShotStatus::kValid) {
      r->header.counts.reject(px.model[k].status);
    } else if (px.projected[k].status != ShotStatus::kValid) {
      r->header.counts.reject(px.projected[k].status);
    } else {
      px.on_model.push_back(k);
      px.points_A.push_back(px.projected[k].point_A);
    }
  }
  // The outlier gate widens with the pixel's noise class (its line-of-sight residual's spread).
  std::vector<double> residual_m;
  std::vector<int> noise_class;
  for (std::size_t k : px.on_model) {
    residual_m.push_back(px.rho_fit[k] - px.model[k].range_m);
    noise_class.push_back(
        registration::intensity_class(d.shots.intensity_dn[px.valid[k]],
                                      ctx.settings.flash.calibration.intensity_class_edges_dn));
  }
  px.gate_m = registration::noise_scaled_gates(residual_m, noise_class, ctx.settings.flash.gate);
  return px;
}

// The scan's mean line of sight in A (unit, instrument to surface; zero without pixels), from a
// few hundred pixels projected at their range and 1 m further: the voxel map's cells are
// elongated along it, the direction of the pixels' noise.
Eigen::Vector3d mean_line_of_sight_A(const RunContext& ctx,
                                     const lidar::InstrumentConfig& instrument,
                                     const lidar::World& world_c, const FlashPixels& px) {
  constexpr std::size_t kSamples = 256;
  std::vector<double> t, near_m, far_m;
  std::vector<Eigen::Vector3d> los;
  const std::size_t step = std::max<std::size_t>(1, px.on_model.size() / kSamples);
  for (std::size_t k = 0; k < px.on_model.size(); k += step) {
    const std::size_t i = px.on_model[k];
    t.push_back(px.t[i]);
    los.push_back(px.los[i]);
    near_m.push_back(px.rho_fit[i]);
    far_m.push_back(px.rho_fit[i] + 1.0);
  }
  const lidar::InstrumentGeometry geom = lidar::instrument_geometry(instrument);
  const auto a = lidar::project_ranges(world_c, geom, t, los, near_m, ctx.model);
  const auto b = lidar::project_ranges(world_c, geom, t, los, far_m, ctx.model);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (std::size_t k = 0; k < a.size(); ++k) {
    if (a[k].status == ShotStatus::kValid && b[k].status == ShotStatus::kValid)
      sum += b[k].point_A - a[k].point_A;
  }
  return sum.squaredNorm() > 0.0 ? Eigen::Vector3d(sum.normalized()) : Eigen::Vector3d::Zero();
}

// Target (voxelised DTM + nearby OLA clouds, and its voxel plane map for the calibration ICP),
// outliers (5 m from the terrain, statistical) and the rigid ICP of the kept points (reported,
// not used). False when the target or the cloud is too small.
bool register_cloud(const RunContext& ctx, const std::vector<OlaCloud>& ola_clouds, FlashPixels* px,
                    FlashScanResult* r, std::size_t* target_voxels, const Eigen::Vector3d& view_A,
                    std::optional<registration::VoxelPlaneMap>* map) {
  const FlashScanSettings& settings = ctx.settings.flash;
  std::vector<const OlaCloud*> near;
  for (const auto& c : ola_clouds) {
    if (c.t_end_s >= r->header.t_begin_s - settings.target_cloud_window_s &&
        c.t_begin_s <= r->header.t_end_s + settings.target_cloud_window_s) {
      near.push_back(&c);
    }
  }
  StageTimer target_timer(ctx, "registration_target");
  const dtm::VoxelDtm target =
      build_target(ctx,
                   {dominant_mesh(px->model), bounding_box(px->points_A, settings.target_margin_m),
                    settings.target_voxel_m, settings.target_samples_per_voxel},
                   near);
  if (target.size() >= settings.min_target_voxels) {
    registration::VoxelPlaneMapOptions map_options = settings.calibration_icp_map;
    if (!(map_options.view_A.squaredNorm() > 0.0)) map_options.view_A = view_A;
    map->emplace(target, map_options);
  }
  target_timer.stop();
  *target_voxels = target.size();
  if (target.size() < settings.min_target_voxels ||
      px->points_A.size() < settings.min_target_voxels)
    return false;
  const registration::PlaneTarget plane(target);
  {
    StageTimer timer(ctx, "outliers");
    const registration::OutlierResult outl =
        registration::remove_outliers(px->points_A, plane, {}, px->gate_m);
    px->outlier_status = outl.status;
  }
  std::vector<Eigen::Vector3d> kept_points;
  for (std::size_t i = 0; i < px->on_model.size(); ++i) {
    if (px->outlier_status[i] == ShotStatus::kValid) {
      px->kept.push_back(px->on_model[i]);
      kept_points.push_back(px->points_A[i]);
    } else {
      r->header.counts.reject(px->outlier_status[i]);
    }
  }
  StageTimer timer(ctx, "icp");
  const std::size_t stride = std::max<std::size_t>(
      1, (kept_points.size() + settings.max_icp_points - 1) / settings.max_icp_points);
  std::vector<Eigen::Vector3d> icp_points;
  for (std::size_t i = 0; i < kept_points.size(); i += stride) icp_points.push_back(kept_points[i]);
  RegistrationCheck c;
  c.icp = registration::align(icp_points, plane, Eigen::Isometry3d::Identity(), settings.icp);
  // The figures' cloud is the calibration ICP's (set by check_with_icp).
  r->header.registration = std::move(c);
  return true;
}

// Range bias, boresight, jump size and clock terms from the kept pixels (the grouped robust GLS
// with re-traced outer passes); the kept pixels' model results become the last pass's.
void calibrate(const RunContext& ctx, const lidar::InstrumentConfig& instrument,
               const lidar::World& world_c, const FlashData& d, const std::string& bracket,
               FlashPixels* px, FlashScanResult* r) {
  StageTimer timer(ctx, "estimation");
  const bool with_jumps = jumps_found(*r);
  registration::FlashFitRows rows;
  for (std::size_t k : px->kept) {
    const std::size_t i = px->valid[k];
    rows.t_tdb_s.push_back(px->t[k]);
    rows.los_L.push_back(px->los[k]);
    rows.range_m.push_back(px->rho_fit[k]);
    rows.frame.push_back(d.shots.index[i]);
    rows.intensity_dn.push_back(d.shots.intensity_dn[i]);
    rows.on_jump_frame.push_back(with_jumps && r->frame_rows.jump[d.shots.index[i]]);
    rows.model.push_back(px->model[k]);
  }
  r->pixel_rows.prefit_residual_m.assign(px->valid.size(), kNaN);
  for (std::size_t k : px->kept)
    r->pixel_rows.prefit_residual_m[k] = px->rho[k] - px->model[k].range_m;
  const lidar::InstrumentGeometry apriori = lidar::instrument_geometry(instrument);
  FlashCalibration cal;
  cal.clock_asked = ctx.settings.flash.calibration.clock;
  cal.apriori_clock = apriori.clock;
  cal.trajectory_from = bracket;
  cal.fit = registration::fit_flash_calibration(world_c, apriori, *ctx.scene, ctx.model, rows,
                                                ctx.settings.flash.calibration);
  for (std::size_t j = 0; j < px->kept.size(); ++j) px->model[px->kept[j]] = cal.fit.model[j];
  if (with_jumps && std::isfinite(cal.fit.jump_increment_m)) {
    r->jumps->size_m = r->jumps->detected.size_m + cal.fit.jump_increment_m;
    r->jumps->size_sigma_m = cal.fit.jump_increment_sigma_m;
  }
  ShotCounts& counts = r->header.counts;
  counts.n_used = cal.fit.ok() ? cal.fit.fit.num_used : 0;
  // n_used + rejected == n_shots: pixels kept but not in the fit (no partial) are counted too.
  if (cal.fit.ok() && counts.n_used + counts.rejected_total() < counts.n_shots) {
    counts.rejected["no_partial"] += counts.n_shots - counts.n_used - counts.rejected_total();
  }
  r->calibration = std::move(cal);
}

// The errors every pixel of the scan shares: the bracketing OLA corrections' covariance at
// mid-scan (in the L frame) and the campaign's attitude knowledge.
void add_shared_errors(const RunContext& ctx, const lidar::InstrumentConfig& instrument,
                       const registration::Bracket& bracket, FlashScanResult* r) {
  const double t_mid = 0.5 * (r->header.t_begin_s + r->header.t_end_s);
  const Eigen::Matrix3d cov_N = registration::correction_covariance(bracket.anchors, t_mid);
  Eigen::Matrix3d R_N_from_L = lidar::instrument_geometry(instrument).R_S_from_L;
  if (ctx.world->spacecraft.attitude.covers(t_mid))
    R_N_from_L = ctx.world->spacecraft.attitude.R_N_from_S(t_mid) * R_N_from_L;
  const Eigen::Matrix3d cov_L = R_N_from_L.transpose() * cov_N * R_N_from_L;
  registration::add_shared_errors(cov_L, r->header.range.mean_m, attitude_sigma_rad(ctx),
                                  &r->calibration->fit);
}

// The GLS's statistical sigmas (bias m, dx rad, dy rad): max(formal, jackknife) per parameter.
// The trajectory and attitude parts of its budget are shared by both estimates (the same
// corrected world and pointing), so they do not enter their difference.
Eigen::Vector3d gls_statistical_sigma(const registration::FlashCalibrationResult& fit) {
  const registration::SigmaBudget& b = fit.sigma_budget;
  return {std::max(b.formal.bias_m, b.jackknife.bias_m),
          std::max(b.formal.dx_rad, b.jackknife.dx_rad),
          std::max(b.formal.dy_rad, b.jackknife.dy_rad)};
}

// The calibration ICP of the kept pixels (jump frames left out) at the corrected trajectory,
// its agreement with the GLS, and the figures' cloud at its parameters. A disagreement beyond
// the threshold, or an ICP that does not converge, is a warning naming the scan.
void check_with_icp(const RunContext& ctx, const lidar::InstrumentConfig& instrument,
                    const lidar::World& world_c, const FlashData& d, const FlashPixels& px,
                    const registration::VoxelPlaneMap& map, FlashScanResult* r,
                    std::vector<std::string>* warnings) {
  StageTimer timer(ctx, "calibration_icp");
  const FlashScanSettings& settings = ctx.settings.flash;
  const bool with_jumps = jumps_found(*r);
  std::vector<std::size_t> use;
  for (std::size_t k : px.kept) {
    if (!(with_jumps && r->frame_rows.jump[d.shots.index[px.valid[k]]])) use.push_back(k);
  }
  const std::size_t stride =
      std::max<std::size_t>(1, (use.size() + settings.max_calibration_icp_pixels - 1) /
                                   settings.max_calibration_icp_pixels);
  registration::CalibrationIcpRows rows;
  for (std::size_t u = 0; u < use.size(); u += stride) {
    const std::size_t k = use[u];
    rows.t_tdb_s.push_back(px.t[k]);
    rows.los_L.push_back(px.los[k]);
    rows.range_m.push_back(px.rho_fit[k]);
    rows.group.push_back(d.shots.index[px.valid[k]]);  // the frame: its jitter is shared
  }
  CalibrationIcpCheck c;
  c.map_cell_across_m = map.cell_across_m();
  c.map_cell_along_m = map.cell_along_m();
  c.map_cells = map.num_cells();
  c.map_samples = map.size();
  c.threshold_sigmas = settings.icp_agreement_sigmas;
  c.icp = registration::calibration_icp(world_c, lidar::instrument_geometry(instrument), ctx.model,
                                        rows, map, settings.calibration_icp);
  const registration::FlashCalibrationResult& fit = r->calibration->fit;
  if (!c.icp.ok()) {
    warnings->push_back(r->header.id + ": calibration ICP: " + c.icp.message);
  } else if (fit.ok()) {
    const Eigen::Vector3d icp(c.icp.range_bias_m, c.icp.boresight_rad.x(), c.icp.boresight_rad.y());
    const Eigen::Vector3d gls(fit.range_bias_m, fit.boresight_rad.x(), fit.boresight_rad.y());
    const Eigen::Vector3d icp_sigma(c.icp.range_bias_sigma_m, c.icp.boresight_sigma_rad.x(),
                                    c.icp.boresight_sigma_rad.y());
    c.difference = icp - gls;
    c.combined_sigma = (icp_sigma.cwiseAbs2() + gls_statistical_sigma(fit).cwiseAbs2()).cwiseSqrt();
    c.difference_sigmas = c.difference.cwiseQuotient(c.combined_sigma);
    c.agrees = (c.difference_sigmas.cwiseAbs().array() <= c.threshold_sigmas).all();
    if (!c.agrees) {
      warnings->push_back(fmt::format(
          "{}: the calibration ICP disagrees with the GLS beyond {} combined sigmas: bias {:+.1f}, "
          "boresight dx {:+.1f}, dy {:+.1f} sigmas (ICP: {})",
          r->header.id, c.threshold_sigmas, c.difference_sigmas(0), c.difference_sigmas(1),
          c.difference_sigmas(2), c.icp.message));
    }
  }
  if (r->header.registration) {
    r->header.registration->points_A = c.icp.points_A;
    r->header.registration->point_to_plane_m = c.icp.point_to_plane_m;
  }
  r->calibration_icp = std::move(c);
}

// pixels.csv's rows and the residual-vs-intensity and -range bins (post-fit pixel residuals:
// the noise, not the bias).
void tabulate(const FlashScanSettings& settings, const FlashData& d, const FlashPixels& px,
              FlashScanResult* r) {
  FlashPixelRows& rows = r->pixel_rows;
  const std::size_t n = px.valid.size();
  rows.postfit_residual_m.assign(n, kNaN);
  rows.status.assign(n, ShotStatus::kValid);
  const registration::FlashCalibrationResult& fit = r->calibration->fit;
  for (std::size_t j = 0; j < px.kept.size(); ++j)
    rows.postfit_residual_m[px.kept[j]] = fit.postfit_m[j];
  for (std::size_t k = 0; k < n; ++k) {
    if (px.model[k].status != ShotStatus::kValid) {
      rows.status[k] = px.model[k].status;
    } else if (px.projected[k].status != ShotStatus::kValid) {
      rows.status[k] = px.projected[k].status;
    }
  }
  for (std::size_t i = 0; i < px.on_model.size(); ++i)
    rows.status[px.on_model[i]] = px.outlier_status[i];
  std::vector<double> x_intensity, x_range, y;
  for (std::size_t k = 0; k < n; ++k) {
    const std::size_t i = px.valid[k];
    const std::uint32_t f = d.shots.index[i];
    rows.t_tdb_s.push_back(px.t[k]);
    rows.frame.push_back(f);
    rows.row.push_back(d.shots.pixel[i] / d.frames.width);
    rows.col.push_back(d.shots.pixel[i] % d.frames.width);
    rows.range_m.push_back(px.rho[k]);
    rows.intensity_dn.push_back(static_cast<double>(d.shots.intensity_dn[i]));
    rows.jump.push_back(r->frame_rows.jump[f]);
    if (!std::isfinite(rows.postfit_residual_m[k])) continue;
    x_intensity.push_back(d.shots.intensity_dn[i]);
    x_range.push_back(px.model[k].range_m);
    y.push_back(rows.postfit_residual_m[k]);
  }
  std::vector<double> intensity_edges, range_edges;
  for (double e = 0; e <= settings.intensity_max_dn; e += settings.intensity_bin_dn)
    intensity_edges.push_back(e);
  if (std::isfinite(r->header.range.min_m)) {
    const double w = settings.range_bin_m;
    for (double e = std::floor(r->header.range.min_m / w) * w; e <= r->header.range.max_m + w;
         e += w)
      range_edges.push_back(e);
  }
  r->header.bins.intensity = registration::binned_stats(x_intensity, y, intensity_edges);
  r->header.bins.range = registration::binned_stats(x_range, y, range_edges);
}

}  // namespace

FlashScanResult process_flash_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                                   const lidar::InstrumentConfig& instrument,
                                   const std::vector<registration::TrajectoryAnchor>& anchors,
                                   const std::vector<OlaCloud>& ola_clouds,
                                   std::vector<std::string>* warnings) {
  const FlashScanSettings& settings = ctx.settings.flash;
  FlashScanResult r;
  r.header = scan_header(scan.id, instrument.name, true);
  const FlashData d = decode_scan(ctx, scan, instrument, &r, warnings);
  prefit_telemetry(ctx, instrument, d, &r);
  const std::size_t n_frames_prefit = static_cast<std::size_t>(
      std::count_if(r.frame_rows.residual_m.begin(), r.frame_rows.residual_m.end(),
                    [](double v) { return std::isfinite(v); }));
  if (n_frames_prefit < settings.min_telemetry_frames) {
    std::size_t n_valid = 0;
    for (ShotStatus s : d.shots.status) n_valid += s == ShotStatus::kValid;
    for (ShotStatus s : d.shots.status)
      if (s != ShotStatus::kValid) r.header.counts.reject(s);
    return failed(std::move(r), fmt::format("too few frames with returns on the DTM ({} of {} "
                                            "frames; {} valid pixel returns)",
                                            n_frames_prefit, r.n_frames, n_valid));
  }
  jumps_and_precision(ctx, &r);
  const registration::Bracket bracket =
      registration::bracketing_anchors(anchors, r.header.t_begin_s, r.header.t_end_s);
  if (bracket.anchors.empty()) {
    warnings->push_back(scan.id +
                        ": no OLA scan brackets it: bias and boresight are not relative to OLA");
  }
  const lidar::World world_c = registration::corrected_world(*ctx.world, bracket.anchors);
  FlashPixels px = trace_pixels(ctx, instrument, world_c, d, &r);
  if (px.valid.size() < settings.min_valid_pixels) {
    return failed(std::move(r), fmt::format("no returns: {} of {} pixel samples have a valid "
                                            "range (the frames are empty)",
                                            px.valid.size(), d.shots.size()));
  }
  std::size_t target_voxels = 0;
  std::optional<registration::VoxelPlaneMap> map;
  if (!register_cloud(ctx, ola_clouds, &px, &r, &target_voxels,
                      mean_line_of_sight_A(ctx, instrument, world_c, px), &map)) {
    return failed(std::move(r), fmt::format("degenerate: {} projected returns, {} DTM voxels "
                                            "under them",
                                            px.points_A.size(), target_voxels));
  }
  calibrate(ctx, instrument, world_c, d, bracket.scan_ids, &px, &r);
  {
    // A jackknife that could not be used leaves the formal sigmas alone: say so, not silently.
    const registration::FlashCalibrationResult& fit = r.calibration->fit;
    if (ctx.settings.flash.calibration.jackknife && fit.ok() && !fit.jackknife.ok) {
      warnings->push_back(scan.id + ": the jackknife of the sigmas was not used (" +
                          fit.jackknife.message + "): the statistical sigmas are the formal ones");
    }
  }
  add_shared_errors(ctx, instrument, bracket, &r);
  check_with_icp(ctx, instrument, world_c, d, px, *map, &r, warnings);
  tabulate(settings, d, px, &r);
  const auto& fit = r.calibration->fit;
  r.header.requirement =
      registration::check_requirement(fit.ok() ? fit.range_bias_m : kNaN, r.precision->sd_m,
                                      r.header.range.mean_m, instrument.requirement);
  r.header.ok = fit.ok();
  if (!fit.ok()) r.header.reason = "calibration fit: " + fit.fit.message;
  return r;
}

}  // namespace xcal::pipelines
