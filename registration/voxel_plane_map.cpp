// VoxelPlaneMap: samples binned in a frame whose third axis is the target's mean normal, cells
// sorted by key (a counting layout: each cell's samples contiguous, in the target's order), an
// open-addressing hash of the 64-bit cell keys (three 21-bit indices), and the 27-cell query.
#include "registration/voxel_plane_map.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace xcal::registration {
namespace {

constexpr std::uint64_t kEmpty = std::numeric_limits<std::uint64_t>::max();
constexpr int kKeyBits = 21;
constexpr std::int64_t kIndexOffset = std::int64_t{1} << (kKeyBits - 1);
constexpr std::int64_t kIndexMask = (std::int64_t{1} << kKeyBits) - 1;

bool pack(const Eigen::Matrix<std::int64_t, 3, 1>& cell, std::uint64_t* key) {
  std::uint64_t k = 0;
  for (int a = 0; a < 3; ++a) {
    const std::int64_t v = cell(a) + kIndexOffset;
    if (v < 0 || v > kIndexMask) return false;
    k |= static_cast<std::uint64_t>(v) << (kKeyBits * a);
  }
  *key = k;
  return true;
}

std::uint64_t hash(std::uint64_t key) { return key * 0x9E3779B97F4A7C15ULL; }

}  // namespace

std::vector<std::string> VoxelPlaneMapOptions::validate() const {
  std::vector<std::string> errors;
  if (!(cell_across_m > 0.0) || !std::isfinite(cell_across_m)) {
    errors.push_back(fmt::format("cell_across_m = {}: must be > 0 and finite", cell_across_m));
  }
  if (!(cell_along_m > 0.0) || !std::isfinite(cell_along_m)) {
    errors.push_back(fmt::format("cell_along_m = {}: must be > 0 and finite", cell_along_m));
  }
  if (!view_A.allFinite()) errors.push_back("view_A: must be finite (zero: the mean normal)");
  return errors;
}

bool VoxelPlaneMap::cell_of(const Eigen::Vector3d& point_A,
                            Eigen::Matrix<std::int64_t, 3, 1>* cell) const {
  const Eigen::Vector3d local = axes_.transpose() * (point_A - origin_A_);
  const Eigen::Vector3d size(cell_across_m_, cell_across_m_, cell_along_m_);
  for (int a = 0; a < 3; ++a) {
    const double u = local(a) / size(a);
    if (!std::isfinite(u) || std::abs(u) >= static_cast<double>(kIndexOffset - 2)) return false;
    (*cell)(a) = static_cast<std::int64_t>(std::floor(u));
  }
  return true;
}

std::uint32_t VoxelPlaneMap::find(std::uint64_t key) const {
  if (slot_keys_.empty()) return kNoPlane;
  for (std::uint64_t slot = hash(key) & mask_;; slot = (slot + 1) & mask_) {
    if (slot_keys_[slot] == key) return slot_cells_[slot];
    if (slot_keys_[slot] == kEmpty) return kNoPlane;
  }
}

VoxelPlaneMap::VoxelPlaneMap(const dtm::VoxelDtm& target, const VoxelPlaneMapOptions& options) {
  const std::vector<std::string> errors = options.validate();
  if (!errors.empty()) {
    std::string all;
    for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
    throw std::invalid_argument("VoxelPlaneMapOptions: " + all);
  }
  if (target.points_A.size() != target.normals_A.size()) {
    throw std::invalid_argument(fmt::format("VoxelPlaneMap: {} points but {} normals",
                                            target.points_A.size(), target.normals_A.size()));
  }
  const std::size_t n = target.points_A.size();
  if (n >= kNoPlane) {
    throw std::invalid_argument(
        fmt::format("VoxelPlaneMap: {} samples (at most {})", n, kNoPlane - 1));
  }
  cell_across_m_ = options.cell_across_m;
  cell_along_m_ = options.cell_along_m;
  if (n == 0) return;
  Eigen::Vector3d sum_p = Eigen::Vector3d::Zero(), sum_n = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    if (!target.points_A[i].allFinite() || !target.normals_A[i].allFinite()) {
      throw std::invalid_argument(
          fmt::format("VoxelPlaneMap: point or normal {} is not finite", i));
    }
    sum_p += target.points_A[i];
    sum_n += target.normals_A[i];
  }
  // The frame: origin at the samples' centroid (a few hundred metres from any sample at most),
  // third axis the mean normal (or A's z when the normals cancel), the other two across it.
  origin_A_ = sum_p / static_cast<double>(n);
  const Eigen::Vector3d view = options.view_A.norm() > 0.0 ? options.view_A.normalized()
                               : sum_n.norm() > 1e-9 * static_cast<double>(n)
                                   ? sum_n.normalized()
                                   : Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d seed =
      std::abs(view.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  const Eigen::Vector3d e1 = (seed - view * view.dot(seed)).normalized();
  axes_.col(0) = e1;
  axes_.col(1) = view.cross(e1);
  axes_.col(2) = view;

  planes_.resize(n);
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(n);
  for (std::size_t i = 0; i < n; ++i) {
    planes_[i].centroid_A = target.points_A[i];
    const double norm = target.normals_A[i].norm();
    planes_[i].normal_A = norm > 0.0 ? Eigen::Vector3d(target.normals_A[i] / norm) : view;
    Eigen::Matrix<std::int64_t, 3, 1> cell;
    std::uint64_t key = 0;
    if (!cell_of(target.points_A[i], &cell) || !pack(cell, &key)) {
      throw std::invalid_argument(fmt::format(
          "VoxelPlaneMap: sample {} is more than 2^20 cells from the target's centroid", i));
    }
    keyed[i] = {key, static_cast<std::uint32_t>(i)};
  }
  std::sort(keyed.begin(), keyed.end());  // by key, then by sample index: deterministic
  members_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (i == 0 || keyed[i].first != keyed[i - 1].first) {
      cell_keys_.push_back(keyed[i].first);
      cell_begin_.push_back(static_cast<std::uint32_t>(i));
    }
    members_[i] = keyed[i].second;
  }
  cell_begin_.push_back(static_cast<std::uint32_t>(n));
  std::size_t capacity = 16;
  while (capacity < 2 * cell_keys_.size()) capacity *= 2;
  slot_keys_.assign(capacity, kEmpty);
  slot_cells_.assign(capacity, kNoPlane);
  mask_ = capacity - 1;
  for (std::uint32_t c = 0; c < cell_keys_.size(); ++c) {
    std::uint64_t slot = hash(cell_keys_[c]) & mask_;
    while (slot_keys_[slot] != kEmpty) slot = (slot + 1) & mask_;
    slot_keys_[slot] = cell_keys_[c];
    slot_cells_[slot] = c;
  }
}

VoxelPlaneMap::Match VoxelPlaneMap::under(const Eigen::Vector3d& point_A,
                                          double max_normal_m) const {
  return under(point_A, Eigen::Vector3d::Zero(), max_normal_m);
}

VoxelPlaneMap::Match VoxelPlaneMap::under(const Eigen::Vector3d& point_A,
                                          const Eigen::Vector3d& axis_A,
                                          double max_normal_m) const {
  Match best;
  Eigen::Matrix<std::int64_t, 3, 1> cell;
  if (planes_.empty() || !cell_of(point_A, &cell)) return best;
  const bool own_normal = !(axis_A.squaredNorm() > 0.0);
  double best_d2 = std::numeric_limits<double>::infinity();
  for (std::int64_t dz = -1; dz <= 1; ++dz) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        std::uint64_t key = 0;
        if (!pack(cell + Eigen::Matrix<std::int64_t, 3, 1>(dx, dy, dz), &key)) continue;
        const std::uint32_t c = find(key);
        if (c == kNoPlane) continue;
        for (std::uint32_t m = cell_begin_[c]; m < cell_begin_[c + 1]; ++m) {
          const std::uint32_t j = members_[m];
          const Eigen::Vector3d d = point_A - planes_[j].centroid_A;
          const double h = planes_[j].normal_A.dot(d);
          if (std::abs(h) > max_normal_m) continue;
          const double along = own_normal ? h : axis_A.dot(d);
          const double d2 = std::max(0.0, d.squaredNorm() - along * along);
          if (d2 < best_d2 || (d2 == best_d2 && j < best.plane)) {
            best_d2 = d2;
            best.plane = j;
          }
        }
      }
    }
  }
  if (best.plane != kNoPlane) best.distance_m = std::sqrt(best_d2);
  return best;
}

}  // namespace xcal::registration
