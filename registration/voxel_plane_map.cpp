// VoxelPlaneMap: per-cell sums in the target's order (deterministic), an open-addressing hash of
// 64-bit cell keys (three 21-bit indices), and the 27-cell nearest-centroid query.
#include "registration/voxel_plane_map.hpp"

#include <fmt/format.h>

#include <cmath>
#include <stdexcept>

namespace xcal::registration {
namespace {

constexpr std::uint64_t kEmpty = std::numeric_limits<std::uint64_t>::max();
constexpr int kKeyBits = 21;
constexpr std::int64_t kIndexOffset = std::int64_t{1} << (kKeyBits - 1);
constexpr std::int64_t kIndexMask = (std::int64_t{1} << kKeyBits) - 1;

// The cell's indices, offset into 21 bits each; false outside the key range.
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
  if (!(cell_m > 0.0) || !std::isfinite(cell_m)) {
    errors.push_back(fmt::format("cell_m = {}: must be > 0 and finite", cell_m));
  }
  if (min_points < 1) errors.push_back(fmt::format("min_points = {}: must be >= 1", min_points));
  return errors;
}

bool VoxelPlaneMap::cell_of(const Eigen::Vector3d& point_A,
                            Eigen::Matrix<std::int64_t, 3, 1>* cell) const {
  const Eigen::Vector3d u = (point_A - origin_A_) / cell_m_;
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(u(a)) || std::abs(u(a)) >= static_cast<double>(kIndexOffset - 2)) {
      return false;
    }
    (*cell)(a) = static_cast<std::int64_t>(std::floor(u(a)));
  }
  return true;
}

std::uint32_t VoxelPlaneMap::find(std::uint64_t key) const {
  if (keys_.empty()) return kNoPlane;
  for (std::uint64_t slot = hash(key) & mask_;; slot = (slot + 1) & mask_) {
    if (keys_[slot] == key) return slots_[slot];
    if (keys_[slot] == kEmpty) return kNoPlane;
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
  cell_m_ = options.cell_m;
  num_target_points_ = target.points_A.size();
  const std::size_t n = target.points_A.size();
  if (n == 0) return;
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  for (std::size_t i = 0; i < n; ++i) {
    if (!target.points_A[i].allFinite() || !target.normals_A[i].allFinite()) {
      throw std::invalid_argument(
          fmt::format("VoxelPlaneMap: point or normal {} is not finite", i));
    }
    lo = lo.cwiseMin(target.points_A[i]);
  }
  // The grid's corner on a multiple of the cell: the same cells whatever part of a target.
  origin_A_ = (lo / cell_m_).array().floor().matrix() * cell_m_;

  // Cells in order of first appearance; sums relative to the origin (a few hundred metres at
  // most from every sample: no loss of the samples' resolution).
  struct Sum {
    Eigen::Vector3d position = Eigen::Vector3d::Zero();
    Eigen::Vector3d normal = Eigen::Vector3d::Zero();
    std::uint32_t count = 0;
  };
  std::vector<Sum> sums;
  std::size_t capacity = 16;
  while (capacity < 2 * n / 8 + 16) capacity *= 2;  // a first guess; grown below when needed
  auto rebuild = [&](std::size_t new_capacity, const std::vector<std::uint64_t>& cell_keys) {
    keys_.assign(new_capacity, kEmpty);
    slots_.assign(new_capacity, kNoPlane);
    mask_ = new_capacity - 1;
    for (std::uint32_t c = 0; c < cell_keys.size(); ++c) {
      std::uint64_t slot = hash(cell_keys[c]) & mask_;
      while (keys_[slot] != kEmpty) slot = (slot + 1) & mask_;
      keys_[slot] = cell_keys[c];
      slots_[slot] = c;
    }
  };
  std::vector<std::uint64_t> cell_keys;
  rebuild(capacity, cell_keys);
  for (std::size_t i = 0; i < n; ++i) {
    Eigen::Matrix<std::int64_t, 3, 1> cell;
    std::uint64_t key = 0;
    if (!cell_of(target.points_A[i], &cell) || !pack(cell, &key)) {
      throw std::invalid_argument(fmt::format(
          "VoxelPlaneMap: point {} is more than 2^20 cells of {} m from the target's corner", i,
          cell_m_));
    }
    std::uint32_t c = find(key);
    if (c == kNoPlane) {
      c = static_cast<std::uint32_t>(cell_keys.size());
      cell_keys.push_back(key);
      sums.emplace_back();
      if (2 * cell_keys.size() > keys_.size()) {
        rebuild(2 * keys_.size(), cell_keys);
      } else {
        std::uint64_t slot = hash(key) & mask_;
        while (keys_[slot] != kEmpty) slot = (slot + 1) & mask_;
        keys_[slot] = key;
        slots_[slot] = c;
      }
    }
    sums[c].position += target.points_A[i] - origin_A_;
    sums[c].normal += target.normals_A[i];
    ++sums[c].count;
  }
  // Planes of the cells with enough samples and a defined mean normal; the others leave the map.
  std::vector<std::uint64_t> kept_keys;
  for (std::size_t c = 0; c < sums.size(); ++c) {
    const Sum& s = sums[c];
    const double normal_norm = s.normal.norm();
    if (s.count < options.min_points || !(normal_norm > 0.0)) continue;
    VoxelPlane p;
    p.centroid_A = origin_A_ + s.position / static_cast<double>(s.count);
    p.normal_A = s.normal / normal_norm;
    p.num_points = s.count;
    planes_.push_back(p);
    kept_keys.push_back(cell_keys[c]);
  }
  capacity = 16;
  while (capacity < 2 * kept_keys.size()) capacity *= 2;
  rebuild(capacity, kept_keys);
}

VoxelPlaneMap::Match VoxelPlaneMap::nearest(const Eigen::Vector3d& point_A) const {
  Match best;
  Eigen::Matrix<std::int64_t, 3, 1> cell;
  if (planes_.empty() || !cell_of(point_A, &cell)) return best;
  double best_d2 = std::numeric_limits<double>::infinity();
  for (std::int64_t dz = -1; dz <= 1; ++dz) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        std::uint64_t key = 0;
        if (!pack(cell + Eigen::Matrix<std::int64_t, 3, 1>(dx, dy, dz), &key)) continue;
        const std::uint32_t c = find(key);
        if (c == kNoPlane) continue;
        const double d2 = (point_A - planes_[c].centroid_A).squaredNorm();
        if (d2 < best_d2 || (d2 == best_d2 && c < best.plane)) {
          best_d2 = d2;
          best.plane = c;
        }
      }
    }
  }
  if (best.plane != kNoPlane) best.distance_m = std::sqrt(best_d2);
  return best;
}

}  // namespace xcal::registration
