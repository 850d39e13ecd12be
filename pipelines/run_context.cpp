#include "pipelines/run_context.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>

namespace xcal::pipelines {

struct Progress::State {
  std::mutex mutex;
  std::string what;
  double total = 0.0, done = 0.0;
  bool bar = false;  // a bar line is on the terminal (a say() first ends it)
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
};

Progress::Progress(bool wanted) {
  if (wanted && ::isatty(2)) state_ = std::make_shared<State>();
}

void Progress::say(const std::string& line) const {
  if (!state_) return;
  const std::lock_guard<std::mutex> lock(state_->mutex);
  std::fprintf(stderr, "%sxcal run: %s\n", state_->bar ? "\n" : "", line.c_str());
  state_->bar = false;
}

void Progress::start(const std::string& what, double total) const {
  if (!state_) return;
  const std::lock_guard<std::mutex> lock(state_->mutex);
  state_->what = what;
  state_->total = total > 0.0 ? total : 1.0;
  state_->done = 0.0;
  state_->t0 = std::chrono::steady_clock::now();
}

void Progress::advance(double units, const std::string& label) const {
  if (!state_) return;
  const std::lock_guard<std::mutex> lock(state_->mutex);
  State& st = *state_;
  st.done = std::min(st.total, st.done + units);
  const double f = st.done / st.total;
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - st.t0).count();
  constexpr int kBarWidth = 24;
  const int filled = static_cast<int>(f * kBarWidth + 0.5);
  const std::string bar = std::string(filled, '#') + std::string(kBarWidth - filled, '.');
  const std::string left = f > 0.0 && f < 1.0
                               ? fmt::format(", about {:.0f} s left", elapsed * (1.0 - f) / f)
                               : "";
  // \r and clear to the end of the line: one line redrawn in place.
  std::fprintf(stderr, "\rxcal run: %s [%s] %3.0f%% %.0f s%s (%s)\033[K", st.what.c_str(),
               bar.c_str(), 100.0 * f, elapsed, left.c_str(), label.c_str());
  st.bar = true;
}

void Progress::finish() const {
  if (!state_) return;
  const std::lock_guard<std::mutex> lock(state_->mutex);
  if (state_->bar) std::fprintf(stderr, "\n");
  state_->bar = false;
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
