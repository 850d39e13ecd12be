#include "pipelines/ola_scan.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "registration/savitzky_golay.hpp"
#include "registration/statistics.hpp"

namespace xcal::pipelines {

using lidar::ShotStatus;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The scan's shots as the steps need them: the valid decoded shots (t, rho, los), their model
// results, and the subset inside the residual gate ("used").
struct OlaShots {
  std::size_t num_records = 0;     // the decoded table's size (its columns are not kept)
  std::vector<std::size_t> valid;  // indices into the decoded table
  std::vector<double> t, rho;      // per valid shot
  std::vector<Eigen::Vector3d> los;
  std::vector<std::uint32_t> record;           // per valid shot: the record index in the scan
  std::vector<float> intensity_dn;             // per valid shot
  std::vector<lidar::RangeResult> model;       // per valid shot, a-priori trajectory (until
                                               // the trajectory fit; then the three below)
  std::vector<double> used_model_range_m;      // per used shot: the a-priori model range
  std::vector<Eigen::Vector3d> used_normal_A;  // per used shot: the hit facet's normal
  int model_mesh = -1;                         // the mesh most valid shots hit
  std::vector<std::size_t> used;               // indices into valid
  std::vector<double> residual_m;              // per used shot
  std::vector<double> residual_corrected_m;    // per used shot, NaN where not re-traced
};

lidar::ModelOptions ranges_only(const RunContext& ctx) {
  // OLA's residuals need no boresight partials (its calibration is the reference).
  lidar::ModelOptions m = ctx.model;
  m.compute_partials = false;
  return m;
}

// Decodes the Level 2 files and keeps the shots with a range (the others counted by reason).
OlaShots decode_ola(const RunContext& ctx, const lidar::ScanConfig& scan,
                    const lidar::InstrumentConfig& instrument, OlaScanResult* r,
                    std::vector<std::string>* warnings) {
  StageTimer timer(ctx, "decode");
  lidar::OlaScan ola = lidar::read_ola_scan(scan.l2_paths, instrument);
  for (const auto& w : ola.warnings) warnings->push_back(scan.id + ": " + w);
  OlaShots s;
  const lidar::ShotTable& table = ola.shots;
  s.num_records = table.size();
  r->header.counts.n_shots = table.size();
  for (std::size_t i = 0; i < table.size(); ++i) {
    if (table.status[i] == ShotStatus::kValid) {
      s.valid.push_back(i);
    } else {
      r->header.counts.reject(table.status[i]);
    }
  }
  const std::size_t n = s.valid.size();
  s.t.resize(n);
  s.rho.resize(n);
  s.los.resize(n);
  s.record.resize(n);
  s.intensity_dn.resize(n);
  for (std::size_t k = 0; k < n; ++k) {
    const std::size_t i = s.valid[k];
    s.t[k] = table.t_emit_tdb_s[i];
    s.rho[k] = table.range_m[i];
    s.los[k] = table.los(i);
    s.record[k] = table.index[i];
    s.intensity_dn[k] = table.intensity_dn[i];
  }
  // The decoded table (about 50 bytes a record, 3.2 M records a scan on orbital-b) goes here:
  // what the scan needs later is copied above, and two scans run at once.
  return s;
}

// Ray-traces the valid shots with the campaign's trajectory (eqs. 1-9, 11) and gates the
// residuals; the pre-fit statistics and the range span come from the shots inside the gate.
void prefit_ola(const RunContext& ctx, const lidar::InstrumentGeometry& geom, OlaShots* s,
                OlaScanResult* r) {
  {
    StageTimer timer(ctx, "prefit");
    s->model =
        lidar::compute_ranges(*ctx.world, geom, *ctx.scene, s->t, s->los, s->rho, ranges_only(ctx));
  }
  double range_min = 1e300, range_max = -1e300, range_sum = 0;
  for (std::size_t k = 0; k < s->valid.size(); ++k) {
    if (s->model[k].status != ShotStatus::kValid) {
      r->header.counts.reject(s->model[k].status);
      continue;
    }
    const double res = s->rho[k] - s->model[k].range_m;
    if (std::abs(res) > ctx.settings.ola.residual_gate_m) {
      r->header.counts.reject(ShotStatus::kOutlier5m);
      continue;
    }
    s->used.push_back(k);
    s->residual_m.push_back(res);
    range_min = std::min(range_min, s->model[k].range_m);
    range_max = std::max(range_max, s->model[k].range_m);
    range_sum += s->model[k].range_m;
  }
  r->header.counts.n_used = s->used.size();
  if (s->used.empty()) return;
  r->header.range = {range_min, range_max, range_sum / s->used.size()};
  r->header.prefit = registration::mean_sd(s->residual_m);
  r->header.t_begin_s = s->t[s->used.front()];
  r->header.t_end_s = s->t[s->used.back()];
}

// The shots of the precision statistics (indices into used): whole blocks of consecutive shots,
// every k-th block, at most max_precision_shots. OLA shots of one scan line are 0.1 ms apart:
// the SG window runs over shot order, with gaps (no-return runs, skipped blocks) splitting it.
std::vector<std::size_t> precision_selection(const OlaScanSettings& settings, std::size_t n_used) {
  const std::size_t block = settings.precision_block_shots;
  const std::size_t blocks = (n_used + block - 1) / block;
  const std::size_t keep_blocks = std::max<std::size_t>(1, settings.max_precision_shots / block);
  const std::size_t block_stride =
      std::max<std::size_t>(1, (blocks + keep_blocks - 1) / keep_blocks);
  std::vector<std::size_t> sel;
  for (std::size_t b = 0; b < blocks; b += block_stride)
    for (std::size_t i = b * block; i < std::min(n_used, (b + 1) * block); ++i) sel.push_back(i);
  return sel;
}

registration::DetrendedPrecision sg_precision(const std::vector<double>& t,
                                              const std::vector<double>& residual_m) {
  return registration::sg_detrended_sd(t, residual_m, std::vector<char>(residual_m.size(), 0));
}

// Gauss-Newton trajectory correction on every k-th used shot (at most max_fit_shots).
registration::TrajectoryFitResult fit_trajectory(const RunContext& ctx,
                                                 const lidar::InstrumentGeometry& geom,
                                                 const OlaShots& s, const OlaScanResult& r,
                                                 const std::string& scan_id) {
  StageTimer timer(ctx, "trajectory");
  const OlaScanSettings& settings = ctx.settings.ola;
  const std::size_t stride =
      std::max<std::size_t>(1, s.used.size() / std::max<std::size_t>(1, settings.max_fit_shots));
  registration::TrajectoryFitShots fit;
  for (std::size_t i = 0; i < s.used.size(); i += stride) {
    const std::size_t k = s.used[i];
    fit.t_tdb_s.push_back(s.t[k]);
    fit.los_L.push_back(s.los[k]);
    fit.range_m.push_back(s.rho[k]);
    fit.model.push_back(s.model[k]);
  }
  fit.t_begin_s = r.header.t_begin_s;
  fit.t_end_s = r.header.t_end_s;
  return registration::fit_trajectory_correction(*ctx.world, geom, *ctx.scene, ranges_only(ctx),
                                                 std::move(fit), scan_id, settings.trajectory);
}

// The attitude knowledge error of the OLA scan (constant over it) turns its lines of sight: the
// fit reads that as a lateral offset of R sigma_att per axis across the mean line of sight (R the
// mean range), which the flash scans bracketed by this one inherit with the correction.
void add_attitude_error(const RunContext& ctx, const lidar::InstrumentGeometry& geom,
                        const ScanHeader& h, registration::TrajectoryAnchor* anchor) {
  const double sigma_rad = ctx.campaign->spacecraft.attitude_sigma_urad * 1e-6;
  const double t_mid = 0.5 * (h.t_begin_s + h.t_end_s);
  if (!(sigma_rad > 0.0) || !ctx.world->spacecraft.attitude.covers(t_mid)) return;
  const Eigen::Vector3d u_N =
      ctx.world->spacecraft.attitude.R_N_from_S(t_mid) * geom.R_S_from_L * Eigen::Vector3d::UnitZ();
  const double lateral_m = sigma_rad * h.range.mean_m;
  anchor->covariance.topLeftCorner<3, 3>() +=
      lateral_m * lateral_m * (Eigen::Matrix3d::Identity() - u_N * u_N.transpose());
}

// Precision after the trajectory correction. With the a-priori trajectory the terrain's
// facet-to-facet slopes turn its 0.1-0.5 m error into shot-to-shot range scatter (dr = -n.c /
// n.u varies with n at the DTM's 20 cm scale, far below the SG window's ~1 m at 10 kHz), which
// is not the instrument's; re-tracing with the corrected trajectory removes it (docs/
// pipeline.md, "OLA precision"). Without a correction the a-priori residuals are used.
OlaPrecision measure_precision(const RunContext& ctx, const lidar::InstrumentGeometry& geom,
                               const lidar::World& world_c, bool corrected, OlaShots* s) {
  StageTimer timer(ctx, "precision");
  const std::vector<std::size_t> sel = precision_selection(ctx.settings.ola, s->used.size());
  std::vector<double> t_sel(sel.size()), r_sel(sel.size()), rho_sel(sel.size());
  std::vector<Eigen::Vector3d> los_sel(sel.size());
  for (std::size_t j = 0; j < sel.size(); ++j) {
    const std::size_t k = s->used[sel[j]];
    t_sel[j] = s->t[k];
    r_sel[j] = s->residual_m[sel[j]];
    rho_sel[j] = s->rho[k];
    los_sel[j] = s->los[k];
  }
  OlaPrecision p;
  p.apriori = sg_precision(t_sel, r_sel);
  p.sg = p.apriori;
  p.trajectory_corrected = corrected;
  s->residual_corrected_m = s->residual_m;
  if (!corrected) return p;
  const std::vector<lidar::RangeResult> rr_c =
      lidar::compute_ranges(world_c, geom, *ctx.scene, t_sel, los_sel, rho_sel, ranges_only(ctx));
  s->residual_corrected_m.assign(s->used.size(), kNaN);
  std::vector<double> t_c, r_c;  // the re-traced shots still on the model, in shot order
  for (std::size_t j = 0; j < sel.size(); ++j) {
    const double v = rho_sel[j] - rr_c[j].range_m;
    if (rr_c[j].status != ShotStatus::kValid || std::abs(v) > ctx.settings.ola.residual_gate_m)
      continue;
    s->residual_corrected_m[sel[j]] = v;
    t_c.push_back(t_sel[j]);
    r_c.push_back(v);
  }
  if (r_c.size() >= ctx.settings.ola.min_corrected_precision_shots) p.sg = sg_precision(t_c, r_c);
  return p;
}

// After the trajectory fit the scan needs of its 128-byte model results only each used shot's
// range and normal and the dominant mesh: keep those and free the rest (0.4 GB a scan on
// orbital-b, two scans at once).
void compact_model(OlaShots* s) {
  s->model_mesh = dominant_mesh(s->model);
  s->used_model_range_m.resize(s->used.size());
  s->used_normal_A.resize(s->used.size());
  for (std::size_t i = 0; i < s->used.size(); ++i) {
    s->used_model_range_m[i] = s->model[s->used[i]].range_m;
    s->used_normal_A[i] = s->model[s->used[i]].normal_A;
  }
  std::vector<lidar::RangeResult>().swap(s->model);
}

// The trajectory-corrected cloud (every k-th used shot, at most max_cloud_points) with the
// ray-traced facet normals, for the flash scans' registration targets.
OlaCloud project_cloud(const RunContext& ctx, const lidar::InstrumentGeometry& geom,
                       const lidar::World& world_c, const OlaShots& s, const OlaScanResult& r) {
  StageTimer timer(ctx, "cloud");
  const std::size_t stride =
      std::max<std::size_t>(1, s.used.size() / ctx.settings.ola.max_cloud_points);
  std::vector<double> tc, rc;
  std::vector<Eigen::Vector3d> lc, nc;
  for (std::size_t i = 0; i < s.used.size(); i += stride) {
    tc.push_back(s.t[s.used[i]]);
    rc.push_back(s.rho[s.used[i]]);
    lc.push_back(s.los[s.used[i]]);
    nc.push_back(s.used_normal_A[i]);
  }
  const auto proj = lidar::project_ranges(world_c, geom, tc, lc, rc, ctx.model);
  OlaCloud cloud;
  cloud.t_begin_s = r.header.t_begin_s;
  cloud.t_end_s = r.header.t_end_s;
  for (std::size_t i = 0; i < proj.size(); ++i) {
    if (proj[i].status == ShotStatus::kValid) {
      cloud.points_A.push_back(proj[i].point_A);
      cloud.normals_A.push_back(nc[i]);
    }
  }
  return cloud;
}

// The registration check: after the trajectory correction the OLA cloud should sit on the DTM.
RegistrationCheck check_registration(const RunContext& ctx, const OlaCloud& cloud,
                                     const OlaShots& s) {
  const OlaScanSettings& settings = ctx.settings.ola;
  const std::size_t stride =
      std::max<std::size_t>(1, cloud.points_A.size() / settings.max_check_points);
  RegistrationCheck c;
  for (std::size_t i = 0; i < cloud.points_A.size(); i += stride)
    c.points_A.push_back(cloud.points_A[i]);
  StageTimer target_timer(ctx, "registration_target");
  const dtm::VoxelDtm target =
      build_target(ctx,
                   {s.model_mesh, bounding_box(c.points_A, settings.check_margin_m),
                    settings.check_voxel_m, settings.check_samples_per_voxel},
                   {});
  target_timer.stop();
  StageTimer timer(ctx, "registration");
  if (target.size() < settings.min_target_voxels) {
    c.icp.termination = registration::Termination::kTooFewPoints;
    c.icp.message = "no DTM under the scan";
    c.point_to_plane_m.assign(c.points_A.size(), kNaN);
    return c;
  }
  const registration::PlaneTarget plane(target);
  c.icp = registration::align(c.points_A, plane, Eigen::Isometry3d::Identity(), settings.icp);
  std::vector<Eigen::Vector3d> moved(c.points_A.size());
  for (std::size_t i = 0; i < c.points_A.size(); ++i)
    moved[i] = c.icp.T_target_from_scan * c.points_A[i];
  c.point_to_plane_m = registration::point_to_plane_distances(moved, plane);
  return c;
}

// prefit.csv's rows (every k-th used shot, at most max_prefit_rows) and the residual-vs-range
// bins of the corrected residuals.
void tabulate(const OlaScanSettings& settings, const OlaShots& s, OlaScanResult* r) {
  const std::size_t stride =
      std::max<std::size_t>(1, s.used.size() / std::max<std::size_t>(1, settings.max_prefit_rows));
  OlaPrefitRows& rows = r->prefit_rows;
  for (std::size_t i = 0; i < s.used.size(); i += stride) {
    const std::size_t k = s.used[i];
    rows.t_tdb_s.push_back(s.t[k]);
    rows.record.push_back(s.record[k]);
    rows.range_m.push_back(s.rho[k]);
    rows.residual_m.push_back(s.residual_m[i]);
    rows.intensity_dn.push_back(static_cast<double>(s.intensity_dn[k]));
    rows.residual_corrected_m.push_back(s.residual_corrected_m[i]);
  }
  std::vector<double> range_m(s.used.size());
  for (std::size_t i = 0; i < s.used.size(); ++i) range_m[i] = s.used_model_range_m[i];
  std::vector<double> edges;
  const double w = settings.range_bin_m;
  for (double e = std::floor(r->header.range.min_m / w) * w; e <= r->header.range.max_m + w; e += w)
    edges.push_back(e);
  r->header.bins.range = registration::binned_stats(range_m, s.residual_corrected_m, edges);
}

}  // namespace

OlaScanResult process_ola_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                               const lidar::InstrumentConfig& instrument,
                               std::vector<std::string>* warnings) {
  const OlaScanSettings& settings = ctx.settings.ola;
  const lidar::InstrumentGeometry geom = lidar::instrument_geometry(instrument);
  OlaScanResult r;
  r.header = scan_header(scan.id, instrument.name, false);
  r.reference_bias_m = geom.range_bias_m;
  r.reference_boresight_mdeg = instrument.boresight_mdeg;

  OlaShots s = decode_ola(ctx, scan, instrument, &r, warnings);
  if (s.valid.size() < settings.min_valid_shots) {
    return failed(std::move(r), fmt::format("too few valid returns ({} of {} shots)",
                                            s.valid.size(), s.num_records));
  }
  ctx.progress.say(fmt::format("{}: ray tracing {} OLA shots", scan.id, s.valid.size()));
  prefit_ola(ctx, geom, &s, &r);
  if (s.used.size() < settings.min_valid_shots) {
    return failed(std::move(r), fmt::format("too few shots on the DTM ({} of {} valid)",
                                            s.used.size(), s.valid.size()));
  }
  r.trajectory = fit_trajectory(ctx, geom, s, r, scan.id);
  compact_model(&s);
  add_attitude_error(ctx, geom, r.header, &r.trajectory->anchor);
  if (!r.trajectory->ok()) {
    warnings->push_back(
        scan.id + ": trajectory correction not estimated: " + r.trajectory->last_step.message);
  }
  const bool corrected = r.trajectory->ok();
  const lidar::World world_c = registration::corrected_world(
      *ctx.world, corrected ? std::vector<registration::TrajectoryAnchor>{r.trajectory->anchor}
                            : std::vector<registration::TrajectoryAnchor>{});
  r.precision = measure_precision(ctx, geom, world_c, corrected, &s);
  r.cloud = project_cloud(ctx, geom, world_c, s, r);
  r.header.registration = check_registration(ctx, r.cloud, s);
  tabulate(settings, s, &r);
  r.header.requirement = registration::check_requirement(
      geom.range_bias_m, r.precision->sg.sd_m, r.header.range.mean_m, instrument.requirement);
  r.header.ok = true;
  return r;
}

}  // namespace xcal::pipelines
