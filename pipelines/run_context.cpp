#include "pipelines/run_context.hpp"

#include <cstdio>

namespace xcal::pipelines {

void Progress::say(const std::string& line) const {
  if (on) std::fprintf(stderr, "xcal run: %s\n", line.c_str());  // one call: whole lines
}

void StageTimes::add(const std::string& stage, double seconds) {
  const std::lock_guard<std::mutex> lock(mutex_);
  seconds_[stage] += seconds;
}

std::map<std::string, double> StageTimes::snapshot() const {
  const std::lock_guard<std::mutex> lock(mutex_);
  return seconds_;
}

const dtm::FacetGrid& RunContext::facet_grid(int mesh) const {
  const std::lock_guard<std::mutex> lock(facet_grids_mutex_);
  auto& g = facet_grids_[mesh];
  if (!g) g = std::make_unique<dtm::FacetGrid>(scene->mesh(mesh));
  return *g;
}

StageTimer::StageTimer(const RunContext& ctx, std::string stage)
    : times_(ctx.times), stage_(std::move(stage)), t0_(std::chrono::steady_clock::now()) {}

StageTimer::~StageTimer() { stop(); }

void StageTimer::stop() {
  if (!running_) return;
  running_ = false;
  if (times_) {
    times_->add(stage_,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count());
  }
}

std::vector<double> model_ranges_m(const std::vector<lidar::RangeResult>& results) {
  std::vector<double> out(results.size());
  for (std::size_t i = 0; i < results.size(); ++i) out[i] = results[i].range_m;
  return out;
}

int dominant_mesh(const std::vector<lidar::RangeResult>& results) {
  std::map<int, std::size_t> count;
  for (const auto& r : results) {
    if (r.status == lidar::ShotStatus::kValid) ++count[r.mesh];
  }
  int best = -1;
  std::size_t best_n = 0;
  for (const auto& [m, n] : count) {
    if (n > best_n) {
      best = m;
      best_n = n;
    }
  }
  return best;
}

Eigen::AlignedBox3d bounding_box(const std::vector<Eigen::Vector3d>& points, double margin_m) {
  Eigen::AlignedBox3d box;
  for (const auto& p : points) box.extend(p);
  if (!box.isEmpty()) {
    box.min().array() -= margin_m;
    box.max().array() += margin_m;
  }
  return box;
}

dtm::VoxelDtm build_target(const RunContext& ctx, const TargetSpec& spec,
                           const std::vector<const OlaCloud*>& clouds) {
  dtm::VoxelDtm target;
  target.voxel_m = spec.voxel_m;
  if (spec.mesh >= 0 && static_cast<std::size_t>(spec.mesh) < ctx.scene->num_meshes()) {
    dtm::VoxelDtmOptions voxel_options;
    voxel_options.voxel_m = spec.voxel_m;
    voxel_options.samples_per_voxel = spec.samples_per_voxel;
    target = dtm::voxelize_mesh(ctx.facet_grid(spec.mesh), spec.roi_A, voxel_options);
  }
  for (const OlaCloud* c : clouds) {
    std::vector<Eigen::Vector3d> p, n;
    for (std::size_t i = 0; i < c->points_A.size(); ++i) {
      if (spec.roi_A.contains(c->points_A[i])) {
        p.push_back(c->points_A[i]);
        n.push_back(c->normals_A[i]);
      }
    }
    if (!p.empty()) dtm::merge_cloud(&target, p, n);
  }
  return target;
}

}  // namespace xcal::pipelines
