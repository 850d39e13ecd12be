// What every scan stage of `xcal run` shares: the campaign, the world, the DTM scene, the model
// and scan settings, the progress lines, the stage timings, and the registration targets' facet
// grids (built once per mesh, shared by the scans that use it).
#pragma once

#include <Eigen/Geometry>
#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "dtm/ray_scene.hpp"
#include "dtm/voxel_dtm.hpp"
#include "lidar/campaign.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/world.hpp"
#include "pipelines/isolated_decode.hpp"
#include "pipelines/scan_results.hpp"
#include "pipelines/scan_settings.hpp"

namespace xcal::pipelines {

/// Progress lines on stderr, only for a person at a terminal.
/// Progress on stderr, on a terminal only (a pipe or a log stays clean): whole lines (say) and a
/// bar with the time left, redrawn in place (start, advance). Copies share one bar; every call
/// is thread-safe (scans finish on worker threads).
class Progress {
 public:
  Progress() = default;
  /// On when `wanted` and stderr is a terminal.
  explicit Progress(bool wanted);
  bool on() const { return state_ != nullptr; }
  void say(const std::string& line) const;
  /// A bar over `total` units of work (input bytes, say) named `what`.
  void start(const std::string& what, double total) const;
  /// `units` more done (the last finished item `label`): the bar, the elapsed time and the time
  /// left at the mean rate so far.
  void advance(double units, const std::string& label) const;
  /// Ends the bar's line.
  void finish() const;

 private:
  struct State;
  std::shared_ptr<State> state_;
};

/// Seconds per stage, summed over the scans (scans of a pass run concurrently: a sum can exceed
/// the wall time). Thread-safe.
class StageTimes {
 public:
  void add(const std::string& stage, double seconds);
  std::map<std::string, double> snapshot() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::string, double> seconds_;
};

struct RunContext {
  const lidar::Campaign* campaign = nullptr;
  const lidar::World* world = nullptr;
  const dtm::RayScene* scene = nullptr;
  lidar::ModelOptions model;
  ScanSettings settings;
  Progress progress;
  std::string out_dir;
  IsolationOptions decoder;  ///< how flash files are decoded (a child process by default)
  StageTimes* times = nullptr;

  /// The facets of a mesh on a coarse grid, built on first use: a registration target then
  /// visits the facets near its region, not all 16 M of a tile. Scans run concurrently: the
  /// first to ask builds it (under the lock; the grid is the same whoever builds it).
  const dtm::FacetGrid& facet_grid(int mesh) const;

 private:
  mutable std::mutex facet_grids_mutex_;
  mutable std::map<int, std::unique_ptr<dtm::FacetGrid>> facet_grids_;
};

/// Adds the seconds from construction to destruction (or to stop()) to a stage.
class StageTimer {
 public:
  StageTimer(const RunContext& ctx, std::string stage);
  ~StageTimer();
  StageTimer(const StageTimer&) = delete;
  StageTimer& operator=(const StageTimer&) = delete;
  void stop();

 private:
  StageTimes* times_;
  std::string stage_;
  std::chrono::steady_clock::time_point t0_;
  bool running_ = true;
};


/// The mesh hit most often (ties: the higher priority, i.e. the lower index); -1 without hits.
int dominant_mesh(const std::vector<lidar::RangeResult>& results);

/// The points' box grown by margin_m on every side (empty without points).
Eigen::AlignedBox3d bounding_box(const std::vector<Eigen::Vector3d>& points, double margin_m);

/// The registration target of a region: the voxelised DTM of `mesh` (the one most of the scan's
/// rays hit: the priority rule already chose it per shot) plus the OLA clouds' points inside it.
struct TargetSpec {
  int mesh = -1;
  Eigen::AlignedBox3d roi_A;
  double voxel_m = 0.10;
  double samples_per_voxel = 1.0;
};
dtm::VoxelDtm build_target(const RunContext& ctx, const TargetSpec& spec,
                           const std::vector<const OlaCloud*>& clouds);

}  // namespace xcal::pipelines
