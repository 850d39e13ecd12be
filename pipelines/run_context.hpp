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
struct Progress {
  bool on = false;
  void say(const std::string& line) const;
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

/// An earlier model run's ranges (NaN where it rejected the shot): the guesses with which
/// compute_ranges traces each chunk's first rays together (ray streams).
std::vector<double> model_ranges_m(const std::vector<lidar::RangeResult>& results);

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
