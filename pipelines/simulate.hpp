// `xcal simulate` (docs/simulate.md): writes a complete simulated campaign (campaign.toml, the
// ephemerides, the DTM, OLA Level 2, GNC flash frames and telemetry) and its truth.json. Every
// measurement is computed by the project's ray-traced model against the truth terrain, which is
// finer than the DTM written to the campaign. docs/simulate.md gives the world, the noise models
// and every number.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace xcal::pipelines {

/// What to simulate and where. Defaults: the quick preset, seed 1.
struct SimulateOptions {
  std::string preset = "quick";  ///< "quick", "orbital-b", "hard", "limb-quick", "limb-crossing"
  std::uint64_t seed = 1;        ///< everything is a deterministic function of it
  std::string out_dir;           ///< created if missing; must not be empty
  bool progress = true;          ///< progress on stderr (only when stderr is a terminal)
  /// Geometry as SPICE kernels (OUT/kernels, pipelines/sim_spice.hpp) instead of CSV tables.
  bool spice = false;
  /// One message per broken rule, e.g. "preset = 'x': must be one of quick, orbital-b, hard, limb-quick, limb-crossing".
  std::vector<std::string> validate() const;
};

struct SimulateSummary {
  bool ok = false;
  std::string message;              ///< what was written, or why it failed
  std::string campaign_path;        ///< OUT/campaign.toml
  std::string truth_path;           ///< OUT/truth.json
  double seconds = 0.0;             ///< wall time
  std::uint64_t bytes_written = 0;  ///< all files written
  int scans = 0;                    ///< scans in the campaign
  std::size_t ola_shots = 0;
  std::size_t flash_frames = 0;
};

struct SimulationTruth;  // pipelines/sim_world.hpp: the in-memory truth (for tests)

/// The preset names, in documentation order.
const std::vector<std::string>& simulate_presets();

/// Simulates and writes the campaign. Throws std::invalid_argument when options.validate() is
/// not empty, std::runtime_error when a file cannot be written. When truth is not null it
/// receives the in-memory truth (world, instruments, truth terrain scene) for checks.
SimulateSummary simulate_campaign(const SimulateOptions& options,
                                  std::shared_ptr<SimulationTruth>* truth = nullptr);

}  // namespace xcal::pipelines
