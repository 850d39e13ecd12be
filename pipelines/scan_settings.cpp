#include "pipelines/scan_settings.hpp"

#include <fmt/format.h>

namespace xcal::pipelines {

void append_prefixed(std::vector<std::string>* all, const std::string& prefix,
                     const std::vector<std::string>& part) {
  for (const auto& m : part) all->push_back(prefix + m);
}

namespace {

template <typename T>
void require_at_least(std::vector<std::string>* e, const char* name, T value, T min) {
  if (!(value >= min)) e->push_back(fmt::format("{} = {}: must be >= {}", name, value, min));
}

void require_positive(std::vector<std::string>* e, const char* name, double value) {
  if (!(value > 0.0)) e->push_back(fmt::format("{} = {}: must be > 0", name, value));
}

}  // namespace

std::vector<std::string> OlaScanSettings::validate() const {
  std::vector<std::string> e;
  require_at_least<std::size_t>(&e, "min_valid_shots", min_valid_shots, 1);
  require_positive(&e, "residual_gate_m", residual_gate_m);
  require_at_least<std::size_t>(&e, "max_prefit_rows", max_prefit_rows, 1);
  require_at_least<std::size_t>(&e, "max_fit_shots", max_fit_shots, 100);
  require_at_least<std::size_t>(&e, "precision_block_shots", precision_block_shots, 100);
  require_at_least<std::size_t>(&e, "max_precision_shots", max_precision_shots, 1000);
  require_at_least<std::size_t>(&e, "min_corrected_precision_shots", min_corrected_precision_shots,
                                1);
  require_at_least<std::size_t>(&e, "max_cloud_points", max_cloud_points, 1);
  require_at_least<std::size_t>(&e, "max_check_points", max_check_points, 1);
  require_positive(&e, "check_voxel_m", check_voxel_m);
  require_positive(&e, "check_samples_per_voxel", check_samples_per_voxel);
  require_positive(&e, "check_margin_m", check_margin_m);
  require_positive(&e, "range_bin_m", range_bin_m);
  append_prefixed(&e, "trajectory.", trajectory.validate());
  append_prefixed(&e, "icp.", icp.validate());
  return e;
}

std::vector<std::string> FlashScanSettings::validate() const {
  std::vector<std::string> e;
  require_at_least<std::size_t>(&e, "min_telemetry_frames", min_telemetry_frames, 1);
  require_at_least<std::size_t>(&e, "min_valid_pixels", min_valid_pixels, 1);
  require_positive(&e, "telemetry_range_tolerance_m", telemetry_range_tolerance_m);
  require_positive(&e, "telemetry_epoch_tolerance_s", telemetry_epoch_tolerance_s);
  require_positive(&e, "target_voxel_m", target_voxel_m);
  require_positive(&e, "target_samples_per_voxel", target_samples_per_voxel);
  require_positive(&e, "target_margin_m", target_margin_m);
  require_positive(&e, "target_cloud_window_s", target_cloud_window_s);
  require_at_least<std::size_t>(&e, "max_icp_points", max_icp_points, 1000);
  require_positive(&e, "intensity_bin_dn", intensity_bin_dn);
  require_positive(&e, "intensity_max_dn", intensity_max_dn);
  require_positive(&e, "range_bin_m", range_bin_m);
  append_prefixed(&e, "icp.", icp.validate());
  append_prefixed(&e, "gate.", gate.validate());
  require_at_least<std::size_t>(&e, "max_calibration_icp_pixels", max_calibration_icp_pixels, 1000);
  append_prefixed(&e, "calibration_icp_map.", calibration_icp_map.validate());
  append_prefixed(&e, "calibration_icp.", calibration_icp.validate());
  require_positive(&e, "icp_agreement_sigmas", icp_agreement_sigmas);
  append_prefixed(&e, "jumps.", jumps.validate());
  append_prefixed(&e, "calibration.", calibration.validate());
  return e;
}

std::vector<std::string> LimbScanSettings::validate() const {
  std::vector<std::string> e;
  require_positive(&e, "incidence_bin_deg", incidence_bin_deg);
  if (!(incidence_max_deg > 0.0 && incidence_max_deg <= 90.0)) {
    e.push_back(fmt::format("incidence_max_deg = {}: must be in (0, 90]", incidence_max_deg));
  }
  require_positive(&e, "range_bin_m", range_bin_m);
  require_positive(&e, "missed_return_max_incidence_deg", missed_return_max_incidence_deg);
  require_positive(&e, "crossing_max_gap_s", crossing_max_gap_s);
  require_positive(&e, "crossing_tolerance_s", crossing_tolerance_s);
  require_positive(&e, "edge_half_window_s", edge_half_window_s);
  require_positive(&e, "edge_rate_step_s", edge_rate_step_s);
  require_at_least(&e, "edge_max_iterations", edge_max_iterations, 1);
  require_positive(&e, "edge_tolerance_s", edge_tolerance_s);
  require_positive(&e, "boresight_step_rad", boresight_step_rad);
  require_at_least(&e, "limb_position_sigma_rad", limb_position_sigma_rad, 0.0);
  require_positive(&e, "limb_point_group_m", limb_point_group_m);
  require_positive(&e, "size_step", size_step);
  require_positive(&e, "agc_quiet_s", agc_quiet_s);
  require_at_least<std::size_t>(&e, "min_pixel_returns", min_pixel_returns, 1);
  require_at_least<std::size_t>(&e, "max_pixel_rows", max_pixel_rows, 1);
  if (!(track_map_cell_deg > 0.0 && track_map_cell_deg <= 10.0)) {
    e.push_back(fmt::format("track_map_cell_deg = {}: must be in (0, 10]", track_map_cell_deg));
  }
  append_prefixed(&e, "pointing.", pointing.validate());
  return e;
}

std::vector<std::string> HillshadeSettings::validate() const {
  std::vector<std::string> e;
  require_at_least(&e, "margin_fraction", margin_fraction, 0.0);
  require_positive(&e, "min_extent_m", min_extent_m);
  require_at_least(&e, "max_cells", max_cells, 8.0);
  require_positive(&e, "min_cell_m", min_cell_m);
  require_at_least(&e, "min_cells", min_cells, 1);
  require_positive(&e, "origin_height_m", origin_height_m);
  return e;
}

std::vector<std::string> OutputSettings::validate() const {
  std::vector<std::string> e;
  require_at_least<std::size_t>(&e, "summary_max_rows", summary_max_rows, 1);
  return e;
}

std::vector<std::string> ScanSettings::validate() const {
  std::vector<std::string> e;
  append_prefixed(&e, "ola.", ola.validate());
  append_prefixed(&e, "flash.", flash.validate());
  append_prefixed(&e, "limb.", limb.validate());
  append_prefixed(&e, "hillshade.", hillshade.validate());
  append_prefixed(&e, "outputs.", outputs.validate());
  return e;
}

}  // namespace xcal::pipelines
