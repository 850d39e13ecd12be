// The limb-crossing checkout of `xcal simulate` (presets limb-quick and limb-crossing, issue 21,
// docs/simulate.md "The limb-crossing presets"): the sequence's timeline and slews, the pixel
// physics off nadir (intensity with incidence, range and gain; range walk from the footprint's
// range spread; false returns off the limb), the AGC, the truth limb crossings, and the
// frames files (one per window size, consecutive in time). simulate.cpp calls these hooks.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "dtm/terrain.hpp"
#include "lidar/campaign.hpp"
#include "lidar/surface.hpp"
#include "pipelines/sim_world.hpp"

namespace xcal::pipelines {

/// The limb presets' numbers ("limb-quick", "limb-crossing"); std::invalid_argument otherwise.
SimPreset limb_preset(const std::string& name);
bool is_limb_preset(const std::string& name);

/// The schedule of a limb preset: per day sequences_per_day scans of one unit (day 0 GNC-1,
/// day 1 GNC-2), each one sequence.
std::vector<ScanPlan> make_limb_schedule(const SimPreset& preset, double t0_tdb_s);

/// A sequence's phases, as offsets from the scan's start (s).
struct LimbTimeline {
  double full_end_s = 0.0;     ///< full frames in [0, full_end_s)
  double agc_end_s = 0.0;      ///< windows with AGC in [full_end_s, agc_end_s)
  double slews_begin_s = 0.0;  ///< after the hold at the fixed gain
  std::vector<double> slew_begin_s;
  double end_s = 0.0;  ///< the sequence's duration
};
LimbTimeline limb_timeline(const LimbSettings& limb);

/// The slew at t_tdb_s as a rotation vector in S (axis times angle, rad): the attitude is nadir
/// turned by it. Zero outside the limb scans' slews (and in other presets).
Eigen::Vector3d limb_slew_rotation_S(const SimPreset& preset, const std::vector<ScanPlan>& schedule,
                                     double t_tdb_s);

/// Frame epochs of a limb scan, per file: part 0 the full frames, part 1 the windows.
std::vector<double> limb_frame_epochs(const LimbSettings& limb, const ScanPlan& scan, int part);

/// One truth limb crossing of the window's centre line of sight.
struct LimbCrossing {
  std::string kind;  ///< "off" (hit -> miss) or "on"
  double t_tdb_s = 0.0;
};

/// The range-walk law as simulated, fitted on the simulated pixels (per incidence bin).
struct RangeWalkBin {
  double incidence_deg_min = 0.0, incidence_deg_max = 10.0;
  std::size_t n = 0;
  double mean_walk_m = 0.0;
  double mean_x_m = 0.0;  ///< mean of range x ifov x tan(incidence)
  double k = 0.0;         ///< sum(x walk) / sum(x^2) in the bin
};

struct LimbScanTruth {
  std::string id, instrument;
  std::vector<LimbCrossing> crossings;
  std::size_t off_body_samples = 0;  ///< samples whose centre line of sight misses the body
  std::size_t false_returns = 0;     ///< of those, with a (false) return
  std::size_t returns = 0;
  std::vector<std::string> files;
  std::vector<int> file_frames, file_window_px;
  struct GainChange {
    double t_tdb_s = 0.0;
    int from = 0, to = 0;
    std::string why;  ///< "few returns", "saturation or bright", "reconfiguration"
  };
  std::vector<GainChange> gain_changes;
  double incidence_max_deg = 0.0;  ///< largest incidence with a return
};

struct LimbInstrumentTruth {
  std::vector<RangeWalkBin> bins;  ///< 0-90 deg in 10-deg bins
  double k_fit = 0.0;              ///< walk = k range ifov tan(incidence), incidence < 70 deg
  std::size_t n_fit = 0;
  // Accumulators over all pixels (sum of x walk, x^2 per bin).
  std::vector<double> sum_xw, sum_xx, sum_w, sum_x;
};

struct LimbTruth {
  std::vector<LimbScanTruth> scans;
  LimbInstrumentTruth gnc1, gnc2;
};

/// Footprint points (A frame, time order) of a limb scan for tile planning: the window's corners,
/// edge midpoints and centre (the full array's for the full frames) every footprint_step_s.
std::vector<Eigen::Vector3d> limb_footprint_points(const SimulationTruth& truth,
                                                   const ScanPlan& scan,
                                                   const lidar::SurfaceIntersector& coarse);

/// Tiles along a limb scan's footprints: points taken in time order into tiles of at most
/// tile_max_half_m half-extent, points already inside a tile of the scan skipped.
void plan_limb_tiles(const SimPreset& preset, const ScanPlan& scan,
                     const std::vector<Eigen::Vector3d>& points, std::vector<dtm::TileSpec>* truth,
                     std::vector<dtm::TileSpec>* campaign);

/// The truth crossings of the centre line of sight in [t_first, t_last] (bisection to 1e-5 s).
std::vector<LimbCrossing> limb_crossings(const SimulationTruth& truth, const ScanPlan& scan,
                                         double t_first, double t_last);

/// One limb scan simulated and written (OUT/lidar/STEM_full.h5 and STEM_win.h5): its campaign
/// entry, its ScanTruth (the keys of any flash scan), bytes and frames written; appends the
/// scan's limb truth to truth->limb and its pixels to the instrument's range-walk sums.
struct LimbWrittenScan {
  lidar::ScanConfig config;
  ScanTruth truth;
  std::uint64_t bytes = 0;
  std::size_t frames = 0;
};
LimbWrittenScan simulate_limb_scan(SimulationTruth* truth, const ScanPlan& scan,
                                   const std::string& out_dir);

/// Finishes the per-instrument fits after every scan (range-walk bins and k).
void finish_limb_truth(SimulationTruth* truth);

/// truth.json's limb keys: per instrument range_walk, agc, intensity; per scan crossings,
/// false_return_rate and the files; the profile.
void add_limb_json(const SimulationTruth& truth, nlohmann::json* json);

}  // namespace xcal::pipelines
