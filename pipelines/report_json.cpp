#include "pipelines/report_json.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "lidar/frames.hpp"
#include "lidar/time.hpp"
#include "registration/statistics.hpp"

namespace xcal::pipelines {

using json = nlohmann::json;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kRadToMdeg = 180.0e3 / lidar::kPi;
// Savitzky-Golay settings reported for a scan whose precision was not measured (docs/formats.md).
constexpr int kDefaultSgWindow = 51;
constexpr int kDefaultSgOrder = 3;

json vec2(const Eigen::Vector2d& v) { return {json_number(v.x()), json_number(v.y())}; }
json vec3(const Eigen::Vector3d& v) {
  return {json_number(v.x()), json_number(v.y()), json_number(v.z())};
}

json counts_json(const ShotCounts& c) {
  json r = json::object();
  for (const char* key : {"no_return", "off_dtm", "outlier_5m", "statistical"}) r[key] = 0;
  for (const auto& [k, v] : c.rejected) r[k] = v;
  return r;
}

json registration_json(const std::optional<RegistrationCheck>& reg) {
  if (!reg) {
    return {{"translation_m", {nullptr, nullptr, nullptr}},
            {"rotation_mdeg", {nullptr, nullptr, nullptr}},
            {"iterations", 0},
            {"converged", false},
            {"weak_directions", json::array()},
            {"median_abs_point_to_plane_m", nullptr}};
  }
  const registration::IcpResult& icp = reg->icp;
  json j;
  // The translation of the scan's centroid (the rotation turns about it), not of the A origin
  // 250 m away, whose motion a tiny rotation would dominate.
  const Eigen::Vector3d c = icp.scan_centroid_target_m;
  const Eigen::Vector3d t = icp.T_target_from_scan * c - c;
  const Eigen::AngleAxisd aa(icp.T_target_from_scan.rotation());
  const Eigen::Vector3d rv = aa.angle() * aa.axis() * kRadToMdeg;
  j["translation_m"] = vec3(t);
  j["rotation_mdeg"] = vec3(rv);
  j["iterations"] = icp.iterations;
  j["converged"] = icp.termination == registration::Termination::kConverged;
  j["termination"] = registration::termination_name(icp.termination);
  j["message"] = icp.message;
  json weak = json::array();
  for (const auto& d : icp.weak_directions) weak.push_back({d[0], d[1], d[2], d[3], d[4], d[5]});
  j["weak_directions"] = weak;
  json held = json::array();
  for (std::size_t k = 0; k < icp.weak_directions.size(); ++k)
    held.push_back(k < icp.weak_held.size() && icp.weak_held[k]);
  j["weak_directions_held"] = held;
  j["median_abs_point_to_plane_m"] = json_number(icp.median_abs_point_to_plane_m);
  j["num_correspondences"] = icp.num_correspondences;
  j["num_above_surface"] = icp.num_above;
  j["num_below_surface"] = icp.num_below;
  json sig = json::array();
  for (int k = 0; k < 6; ++k) sig.push_back(json_number(std::sqrt(icp.covariance(k, k))));
  j["sigma_rotation_rad_translation_m"] = sig;
  return j;
}

json bins_json(const std::vector<registration::BinStat>& bins) {
  json a = json::array();
  for (const auto& b : bins) {
    a.push_back({{"lo", json_number(b.lo)},
                 {"hi", json_number(b.hi)},
                 {"n", b.n},
                 {"median", json_number(b.median)},
                 {"mean", json_number(b.mean)},
                 {"sd", json_number(b.sd)},
                 {"p05", json_number(b.p05)},
                 {"p95", json_number(b.p95)}});
  }
  return a;
}

json requirement_json(const std::optional<registration::RequirementCheck>& req) {
  if (!req) return {{"limit_3sigma_m", nullptr}, {"mean_error_ok", false}, {"variation_ok", false}};
  return {{"limit_3sigma_m", json_number(req->limit_3sigma_m)},
          {"mean_error_ok", req->mean_error_ok},
          {"variation_ok", req->variation_ok}};
}

json no_jumps_json() {
  return {{"count", 0},
          {"fraction", 0.0},
          {"size_m", nullptr},
          {"size_sigma_m", nullptr},
          {"frames", json::array()}};
}

// The keys every scan has, whatever its kind and however far it got.
json header_json(const ScanHeader& h, const json& tables) {
  json j;
  j["id"] = h.id;
  j["instrument"] = h.instrument;
  j["kind"] = h.flash ? "flash" : "scanning";
  j["status"] = h.ok ? "ok" : "failed";
  if (!h.ok) j["reason"] = h.reason;
  j["n_shots"] = h.counts.n_shots;
  j["n_used"] = h.ok || h.flash ? h.counts.n_used : 0;
  j["rejected"] = counts_json(h.counts);
  j["range_to_surface_m"] = {{"min", json_number(h.range.min_m)},
                             {"max", json_number(h.range.max_m)},
                             {"mean", json_number(h.range.mean_m)}};
  if (h.prefit) {
    j["prefit"] = {{"mean_m", json_number(h.prefit->mean)},
                   {"sd_m", json_number(h.prefit->sd)},
                   {"n", h.prefit->n}};
  } else {
    j["prefit"] = {{"mean_m", nullptr}, {"sd_m", nullptr}};
  }
  j["precision"] = {
      {"sg_sd_m", nullptr}, {"sg_window", kDefaultSgWindow}, {"sg_order", kDefaultSgOrder}};
  j["registration"] = registration_json(h.registration);
  j["requirement"] = requirement_json(h.requirement);
  j["range_jumps"] = no_jumps_json();
  if (std::isfinite(h.t_begin_s)) {
    j["t_start_tdb_s"] = h.t_begin_s;
    j["t_end_tdb_s"] = h.t_end_s;
    j["utc_start"] = lidar::format_utc(lidar::tdb_s_to_utc(h.t_begin_s), 3);
  }
  if (!tables.is_null()) j["tables"] = tables;
  return j;
}

json precision_json(const registration::DetrendedPrecision& p) {
  return {{"sg_sd_m", json_number(p.sd_m)},
          {"sg_window", p.window ? p.window : kDefaultSgWindow},
          {"sg_order", p.order ? p.order : kDefaultSgOrder},
          {"n", p.n},
          {"message", p.message}};
}

json ola_calibration_json(const OlaScanResult& r) {
  json cal;
  cal["range_bias_m"] = r.reference_bias_m;
  cal["range_bias_sigma_m"] = 0.0;
  cal["boresight_mdeg"] = {r.reference_boresight_mdeg.x(), r.reference_boresight_mdeg.y()};
  cal["boresight_sigma_mdeg"] = {0.0, 0.0};
  cal["trajectory_correction_m"] = {nullptr, nullptr, nullptr};
  if (!r.trajectory) return cal;
  const registration::TrajectoryFitResult& t = *r.trajectory;
  if (t.ok()) {
    const registration::TrajectoryAnchor& a = t.anchor;
    cal["trajectory_correction_m"] = {a.c0_m.x(), a.c0_m.y(), a.c0_m.z()};
    cal["trajectory_correction_rate_m_s"] = {a.c1_m_s.x(), a.c1_m_s.y(), a.c1_m_s.z()};
    cal["trajectory_correction_sigma_m"] = {std::sqrt(a.covariance(0, 0)),
                                            std::sqrt(a.covariance(1, 1)),
                                            std::sqrt(a.covariance(2, 2))};
    cal["trajectory_correction_formal_sigma_m"] = {std::sqrt(t.last_step.covariance(0, 0)),
                                                   std::sqrt(t.last_step.covariance(1, 1)),
                                                   std::sqrt(t.last_step.covariance(2, 2))};
    cal["trajectory_correction_jackknife"] = t.jackknife.message;
    cal["trajectory_correction_epoch_tdb_s"] = a.t_mid_s;
    cal["trajectory_correction_frame"] = "N";
  }
  cal["trajectory_fit"] = t.message;
  return cal;
}

json clock_json(const FlashCalibration& c) {
  const registration::FlashCalibrationResult& f = c.fit;
  json j = {{"estimated", registration::clock_terms_name(f.clock_estimated)},
            {"asked", registration::clock_terms_name(c.clock_asked)},
            {"message", f.clock_message.empty() ? json(nullptr) : json(f.clock_message)},
            {"a", c.apriori_clock.a},
            {"b", c.apriori_clock.b},
            {"c", c.apriori_clock.c},
            {"t_ref", c.apriori_clock.t_ref_s},
            {"a_sigma", nullptr},
            {"b_sigma", nullptr}};
  if (f.layout.clock_b >= 0 && f.ok() && f.fit.x.size() == f.layout.size) {
    j["b"] = f.clock_b;
    j["b_sigma"] = json_number(f.clock_b_sigma);
  }
  if (f.layout.clock_a >= 0 && f.ok() && f.fit.x.size() == f.layout.size) {
    j["a"] = f.clock_a;
    j["a_sigma"] = json_number(f.clock_a_sigma);
  }
  return j;
}

// Where the sigmas come from (m, mdeg): docs/statistics.md, "Honest uncertainties".
json sigma_budget_json(const registration::SigmaBudget& b) {
  auto triple = [](const registration::SigmaTriple& t) {
    return json{{"range_bias_m", json_number(t.bias_m)},
                {"boresight_mdeg",
                 {json_number(t.dx_rad * kRadToMdeg), json_number(t.dy_rad * kRadToMdeg)}}};
  };
  return {{"formal", triple(b.formal)},
          {"jackknife", triple(b.jackknife)},
          {"trajectory", triple(b.trajectory)},
          {"attitude", triple(b.attitude)},
          {"total", triple(b.total)}};
}

json flash_calibration_json(const std::optional<FlashCalibration>& c) {
  if (!c) {
    return {{"range_bias_m", nullptr},
            {"range_bias_sigma_m", nullptr},
            {"boresight_mdeg", {nullptr, nullptr}},
            {"boresight_sigma_mdeg", {nullptr, nullptr}}};
  }
  const registration::FlashCalibrationResult& f = c->fit;
  return {{"range_bias_m", json_number(f.range_bias_m)},
          {"range_bias_sigma_m", json_number(f.range_bias_sigma_m)},
          {"boresight_mdeg", vec2(f.boresight_rad * kRadToMdeg)},
          {"boresight_sigma_mdeg", vec2(f.boresight_sigma_rad * kRadToMdeg)},
          {"frame_jitter_sd_m", json_number(f.fit.sigma_group_m)},
          {"outlier_fraction", json_number(f.fit.outlier_fraction)},
          {"outlier_mean_m", json_number(f.fit.outlier_mean_m)},
          {"fit", f.fit.message},
          {"clock", clock_json(*c)},
          {"sigma_budget", sigma_budget_json(f.sigma_budget)},
          {"trajectory_from", c->trajectory_from}};
}

json flash_jumps_json(const std::optional<FlashJumps>& jumps) {
  if (!jumps) return no_jumps_json();
  const registration::RangeJumpResult& d = jumps->detected;
  json frames = json::array();
  for (std::size_t f : d.frames) frames.push_back(f);
  return {{"count", d.count},
          {"fraction", json_number(d.fraction)},
          {"size_m", json_number(d.count ? jumps->size_m : kNaN)},
          {"size_sigma_m", json_number(d.count ? jumps->size_sigma_m : kNaN)},
          {"telemetry_size_m", json_number(d.count ? d.size_m : kNaN)},
          {"telemetry_size_sigma_m", json_number(d.count ? d.size_sigma_m : kNaN)},
          {"frames", frames},
          {"message", d.message}};
}

// The calibration ICP beside the GLS (docs/formats.md, "registration" of flash scans).
json calibration_icp_json(const CalibrationIcpCheck& c) {
  const registration::CalibrationIcpResult& f = c.icp;
  return {{"range_bias_m", json_number(f.range_bias_m)},
          {"range_bias_sigma_m", json_number(f.range_bias_sigma_m)},
          {"boresight_mdeg", vec2(f.boresight_rad * kRadToMdeg)},
          {"boresight_sigma_mdeg", vec2(f.boresight_sigma_rad * kRadToMdeg)},
          {"formal_sigma",
           {{"range_bias_m", json_number(std::sqrt(f.covariance_formal(0, 0)))},
            {"boresight_mdeg",
             {json_number(std::sqrt(f.covariance_formal(1, 1)) * kRadToMdeg),
              json_number(std::sqrt(f.covariance_formal(2, 2)) * kRadToMdeg)}}}},
          {"iterations", f.iterations},
          {"converged", f.status == registration::CalibrationIcpStatus::kConverged},
          {"status", registration::calibration_icp_status_name(f.status)},
          {"message", f.message},
          {"num_pixels", f.points_A.size()},
          {"num_correspondences", f.num_correspondences},
          {"residual_scale_m", json_number(f.residual_scale_m)},
          {"median_abs_point_to_plane_m", json_number(f.median_abs_point_to_plane_m)},
          {"projections", f.num_projections},
          {"map_cell_m", {c.map_cell_across_m, c.map_cell_along_m}},
          {"map_cells", c.map_cells},
          {"map_samples", c.map_samples}};
}

json agreement_json(const CalibrationIcpCheck& c) {
  return {{"range_bias_difference_m", json_number(c.difference(0))},
          {"boresight_difference_mdeg",
           {json_number(c.difference(1) * kRadToMdeg), json_number(c.difference(2) * kRadToMdeg)}},
          {"range_bias_combined_sigma_m", json_number(c.combined_sigma(0))},
          {"boresight_combined_sigma_mdeg",
           {json_number(c.combined_sigma(1) * kRadToMdeg),
            json_number(c.combined_sigma(2) * kRadToMdeg)}},
          {"range_bias_sigmas", json_number(c.difference_sigmas(0))},
          {"boresight_sigmas",
           {json_number(c.difference_sigmas(1)), json_number(c.difference_sigmas(2))}},
          {"threshold_sigmas", c.threshold_sigmas},
          {"agrees", c.agrees}};
}

}  // namespace

json json_number(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

std::string report_text(const json& report) {
  return report.dump(2, ' ', false, json::error_handler_t::replace) + "\n";
}

std::size_t ShotCounts::rejected_total() const {
  std::size_t n = 0;
  for (const auto& [k, v] : rejected) n += v;
  return n;
}

json scan_json(const OlaScanResult& r, const json& tables) {
  json j = header_json(r.header, tables);
  j["registration"]["calibration_icp"] = nullptr;  // flash scans only
  j["registration"]["agreement"] = nullptr;
  if (r.precision) {
    j["precision"] = precision_json(r.precision->sg);
    j["precision"]["trajectory_corrected"] = r.precision->trajectory_corrected;
    j["precision"]["apriori_sg_sd_m"] = json_number(r.precision->apriori.sd_m);
  }
  j["calibration"] = r.header.ok ? ola_calibration_json(r) : flash_calibration_json(std::nullopt);
  if (r.header.ok) j["residuals_vs_range"] = bins_json(r.header.bins.range);
  return j;
}

namespace {

json limb_bin_json(const LimbBin& b, const char* lo_key, const char* hi_key) {
  json j = {{lo_key, b.lo},
            {hi_key, b.hi},
            {"n", b.n},
            {"median_m", json_number(b.median_m)},
            {"robust_sd_m", json_number(b.robust_sd_m)},
            {"median_sigma_m", json_number(b.median_sigma_m)}};
  if (b.requirement) {
    j["mean_range_m"] = json_number(b.mean_x);
    j["limit_3sigma_m"] = json_number(b.requirement->limit_3sigma_m);
    j["mean_error_ok"] = b.requirement->mean_error_ok;
    j["variation_ok"] = b.requirement->variation_ok;
  }
  return j;
}

json limb_json(const LimbAnalysis& a) {
  json crossings = json::array();
  for (const auto& c : a.crossings) {
    crossings.push_back({{"kind", c.kind},
                         {"t_predicted_tdb_s", json_number(c.t_predicted_tdb_s)},
                         {"t_observed_tdb_s", json_number(c.t_observed_tdb_s)},
                         {"sigma_s", json_number(c.sigma_s)},
                         {"pointing_offset_mdeg", json_number(c.pointing_offset_mdeg)},
                         {"dt_d_boresight_s_per_mdeg", vec2(c.dt_d_param.head<2>() / kRadToMdeg)},
                         {"dt_d_size_s", json_number(c.dt_d_param(2))},
                         {"frames_used", c.frames_used},
                         {"note", c.note}});
  }
  const auto& f = a.pointing;
  const Eigen::Vector2d correction = f.boresight_rad * kRadToMdeg;
  const Eigen::Vector2d sigma = f.boresight_sigma_rad * kRadToMdeg;
  const Eigen::Vector2d total = a.apriori_boresight_mdeg + correction;
  Eigen::Vector2d diff_sigmas;
  for (int k = 0; k < 2; ++k) {
    const double s = std::hypot(sigma(k), a.xcal_boresight_sigma_mdeg(k));
    diff_sigmas(k) = (total(k) - a.xcal_boresight_mdeg(k)) / s;
  }
  json confusion = json::array();
  for (const auto& row : a.confusion) {
    confusion.push_back(
        {{"where", row.where}, {"return", row.return_seen}, {"no_return", row.no_return}});
  }
  json weak = f.weak;
  return {{"crossings", crossings},
          {"timing_offset_s", json_number(f.timing_offset_s)},
          {"timing_offset_sigma_s", json_number(f.timing_offset_sigma_s)},
          {"boresight_mdeg", vec2(total)},
          {"boresight_sigma_mdeg", vec2(sigma)},
          {"boresight_correction_mdeg", vec2(correction)},
          {"size_offset", json_number(f.size_offset)},
          {"size_offset_sigma", json_number(f.size_offset_sigma)},
          {"reduced_chi2", json_number(f.reduced_chi2)},
          {"weak", weak},
          {"fit", f.ok ? f.message : "not fitted: " + f.message},
          {"cross_calibration",
           {{"boresight_mdeg", vec2(a.xcal_boresight_mdeg)},
            {"boresight_sigma_mdeg", vec2(a.xcal_boresight_sigma_mdeg)},
            {"difference_sigmas", vec2(diff_sigmas)}}},
          {"false_return_rate", json_number(a.false_return_rate)},
          {"missed_return_rate", json_number(a.missed_return_rate)},
          {"confusion", confusion},
          {"n_files", a.n_parts}};
}

void add_limb_json(const LimbAnalysis& a, json* j) {
  json inc = json::array(), range = json::array(), gains = json::array(), agc = json::array();
  for (const auto& b : a.incidence_bins) {
    inc.push_back(limb_bin_json(b, "incidence_deg_min", "incidence_deg_max"));
  }
  for (const auto& b : a.range_bins)
    range.push_back(limb_bin_json(b, "range_m_min", "range_m_max"));
  for (const auto& g : a.gain_states) {
    gains.push_back({{"gain", g.gain},
                     {"n_frames", g.n_frames},
                     {"n_residuals", g.n_residuals},
                     {"median_m", json_number(g.median_m)},
                     {"robust_sd_m", json_number(g.robust_sd_m)},
                     {"mean_intensity_dn", json_number(g.mean_intensity_dn)},
                     {"mean_valid_pixels", json_number(g.mean_valid_pixels)}});
  }
  for (const auto& s : a.agc) {
    agc.push_back({{"t_start_tdb_s", s.t_start_tdb_s},
                   {"t_settled_tdb_s", s.t_settled_tdb_s},
                   {"settling_s", s.t_settled_tdb_s - s.t_start_tdb_s},
                   {"gain_from", s.gain_from},
                   {"gain_to", s.gain_to},
                   {"changes", s.changes}});
  }
  const auto& w = a.range_walk;
  (*j)["incidence_bins"] = inc;
  (*j)["range_bins"] = range;
  (*j)["gain_states"] = gains;
  (*j)["agc"] = agc;
  (*j)["range_walk"] = {{"law",
                         "residual_m = offset_m + coefficient * range_m * ifov_rad * "
                         "tan(incidence)"},
                        {"offset_m", json_number(w.offset_m)},
                        {"offset_sigma_m", json_number(w.offset_sigma_m)},
                        {"coefficient", json_number(w.coefficient)},
                        {"coefficient_sigma", json_number(w.coefficient_sigma)},
                        {"reduced_chi2", json_number(w.reduced_chi2)},
                        {"fit", w.ok ? w.message : "not fitted: " + w.message},
                        {"bias_removed_m", json_number(a.bias_removed_m)}};
}

}  // namespace

json scan_json(const FlashScanResult& r, const json& tables) {
  json j = header_json(r.header, tables);
  if (r.header.prefit) j["prefit"]["channel"] = r.channel_note;
  if (r.precision) j["precision"] = precision_json(*r.precision);
  j["calibration"] = flash_calibration_json(r.calibration);
  j["range_jumps"] = flash_jumps_json(r.jumps);
  j["registration"]["calibration_icp"] =
      r.calibration_icp ? calibration_icp_json(*r.calibration_icp) : json(nullptr);
  j["registration"]["agreement"] =
      r.calibration_icp ? agreement_json(*r.calibration_icp) : json(nullptr);
  if (r.calibration) {
    j["residuals_vs_intensity"] = bins_json(r.header.bins.intensity);
    j["residuals_vs_range"] = bins_json(r.header.bins.range);
  }
  if (r.n_frames > 0) j["n_frames"] = r.n_frames;
  if (r.limb) {
    j["activity"] = "limb-crossing";
    j["limb"] = limb_json(*r.limb);
    add_limb_json(*r.limb, &j);
  }
  return j;
}

ScanEstimate scan_estimate(const OlaScanResult& r) {
  ScanEstimate e;
  e.instrument = r.header.instrument;
  e.ok = r.header.ok;
  e.reference = true;
  if (!e.ok) return e;
  e.bias_m = r.reference_bias_m;
  e.bias_sigma_m = 0.0;
  e.boresight_mdeg = r.reference_boresight_mdeg;
  e.boresight_sigma_mdeg = Eigen::Vector2d::Zero();
  if (r.precision) e.sg_sd_m = r.precision->sg.sd_m;
  return e;
}

ScanEstimate scan_estimate(const FlashScanResult& r) {
  ScanEstimate e;
  e.instrument = r.header.instrument;
  // A limb-crossing scan does not calibrate the instrument: it is set beside the calibration.
  e.ok = r.header.ok && !r.limb;
  if (r.calibration) {
    const auto& f = r.calibration->fit;
    e.bias_m = f.range_bias_m;
    e.bias_sigma_m = f.range_bias_sigma_m;
    e.boresight_mdeg = f.boresight_rad * kRadToMdeg;
    e.boresight_sigma_mdeg = f.boresight_sigma_rad * kRadToMdeg;
  }
  if (r.precision) e.sg_sd_m = r.precision->sd_m;
  if (r.jumps) {
    e.jump_count = r.jumps->detected.count;
    e.jump_size_m = r.jumps->size_m;
    e.jump_size_sigma_m = r.jumps->size_sigma_m;
  }
  return e;
}

namespace {

// The floor of a jump size's sigma in the combination (a fit that reports 0 would otherwise
// take all the weight).
constexpr double kMinJumpSigma_m = 1e-6;

json combined_json(const lidar::InstrumentConfig& inst, const std::vector<ScanEstimate>& scans) {
  json ji;
  std::vector<double> b, bs, dx, dxs, dy, dys, sg, jsize, jsig;
  std::size_t jumps = 0, nscans = 0;
  for (const auto& r : scans) {
    if (r.instrument != inst.name) continue;
    ++nscans;
    if (!r.ok) continue;
    b.push_back(r.bias_m);
    bs.push_back(r.bias_sigma_m);
    dx.push_back(r.boresight_mdeg.x());
    dxs.push_back(r.boresight_sigma_mdeg.x());
    dy.push_back(r.boresight_mdeg.y());
    dys.push_back(r.boresight_sigma_mdeg.y());
    if (std::isfinite(r.sg_sd_m)) sg.push_back(r.sg_sd_m);
    jumps += r.jump_count;
    if (r.jump_count > 0 && std::isfinite(r.jump_size_m)) {
      jsize.push_back(r.jump_size_m);
      jsig.push_back(std::max(kMinJumpSigma_m, r.jump_size_sigma_m));
    }
  }
  if (inst.kind == lidar::InstrumentKind::kScanning) {
    ji["range_bias_m"] = inst.range_bias_m;
    ji["range_bias_sigma_m"] = 0.0;
    ji["boresight_mdeg"] = {inst.boresight_mdeg.x(), inst.boresight_mdeg.y()};
    ji["boresight_sigma_mdeg"] = {0.0, 0.0};
    ji["reference"] = true;
  } else if (!b.empty()) {
    const auto cb = registration::combine_estimates(b, bs);
    const auto cx = registration::combine_estimates(dx, dxs);
    const auto cy = registration::combine_estimates(dy, dys);
    ji["range_bias_m"] = json_number(cb.value);
    ji["range_bias_sigma_m"] = json_number(cb.sigma);
    ji["boresight_mdeg"] = {json_number(cx.value), json_number(cy.value)};
    ji["boresight_sigma_mdeg"] = {json_number(cx.sigma), json_number(cy.sigma)};
    ji["chi2_per_dof"] = {json_number(cb.chi2_per_dof), json_number(cx.chi2_per_dof),
                          json_number(cy.chi2_per_dof)};
  } else {
    ji["range_bias_m"] = nullptr;
    ji["range_bias_sigma_m"] = nullptr;
    ji["boresight_mdeg"] = {nullptr, nullptr};
    ji["boresight_sigma_mdeg"] = {nullptr, nullptr};
  }
  ji["sg_sd_m_max"] = sg.empty() ? json(nullptr) : json(*std::max_element(sg.begin(), sg.end()));
  registration::WeightedMean cj;
  if (!jsize.empty()) cj = registration::combine_estimates(jsize, jsig);
  ji["range_jumps"] = {
      {"count", jumps}, {"size_m", json_number(cj.value)}, {"size_sigma_m", json_number(cj.sigma)}};
  ji["n_scans"] = nscans;
  ji["n_scans_ok"] = b.size();
  return ji;
}

}  // namespace

json instruments_json(const lidar::Campaign& campaign, const std::vector<ScanEstimate>& scans) {
  json instruments = json::array();
  for (const auto& inst : campaign.instruments) {
    json ji = combined_json(inst, scans);
    ji["name"] = inst.name;
    ji["kind"] = inst.kind == lidar::InstrumentKind::kFlash ? "flash" : "scanning";
    instruments.push_back(ji);
  }
  return instruments;
}

json truth_comparison_json(const json& truth, const json& instruments, const json& scans) {
  json cmp = json::object();
  for (const auto& ji : instruments) {
    const std::string name = ji["name"];
    if (!truth.contains("instruments") || !truth["instruments"].contains(name)) continue;
    const json& ti = truth["instruments"][name];
    json c;
    c["range_bias_m"] = {{"estimate", ji["range_bias_m"]},
                         {"truth", ti.value("range_bias_m", 0.0)}};
    if (ji["range_bias_m"].is_number()) {
      c["range_bias_m"]["error"] = ji["range_bias_m"].get<double>() - ti.value("range_bias_m", 0.0);
    }
    if (ti.contains("boresight_mdeg")) {
      c["boresight_mdeg"] = {{"estimate", ji["boresight_mdeg"]}, {"truth", ti["boresight_mdeg"]}};
      if (ji["boresight_mdeg"][0].is_number()) {
        c["boresight_mdeg"]["error"] = {
            ji["boresight_mdeg"][0].get<double>() - ti["boresight_mdeg"][0].get<double>(),
            ji["boresight_mdeg"][1].get<double>() - ti["boresight_mdeg"][1].get<double>()};
      }
    }
    cmp[name] = c;
  }
  json scans_cmp = json::object();
  if (truth.contains("scans")) {
    for (const auto& s : scans) {
      const std::string id = s["id"];
      if (!truth["scans"].contains(id)) continue;
      scans_cmp[id] = {{"noise_sd_m", truth["scans"][id].value("noise_sd_m", kNaN)},
                       {"sg_sd_m", s["precision"]["sg_sd_m"]}};
    }
  }
  return {{"instruments", cmp}, {"scans", scans_cmp}};
}

}  // namespace xcal::pipelines
