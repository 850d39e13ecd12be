// VoxelPlaneMap: samples binned in a frame whose third axis is the target's mean normal, cells
// sorted by key (a counting layout: each cell's samples contiguous, in the target's order, with
// a copy of their planes in that order), a dense index of the cells' starts over their index
// box when it is small (a query then reads nine contiguous ranges), else an open-addressing hash
// of the 64-bit cell keys (three 21-bit indices), and the 27-cell query.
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
/// The dense layout's largest index box: 4 M cells, 16 MB of offsets (a flash strip's 10 cm
/// target spans about 0.6 M cells of 0.3 m x 0.3 m x 3 m); beyond it the hash alone.
constexpr std::int64_t kMaxDenseCells = std::int64_t{1} << 22;

std::int64_t unpack(std::uint64_t key, int axis) {
  return static_cast<std::int64_t>((key >> (kKeyBits * axis)) & kIndexMask) - kIndexOffset;
}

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
  const Eigen::Vector3d view = set_frame(target, options);
  index_samples(target, view);
  fit_cell_planes(view);
  build_dense_index();
  build_hash();
}

// Checks the samples and sets the map's frame; returns its view axis.
Eigen::Vector3d VoxelPlaneMap::set_frame(const dtm::VoxelDtm& target,
                                         const VoxelPlaneMapOptions& options) {
  const std::size_t n = target.points_A.size();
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

  return view;
}

// Each sample's plane and cell key; the cells in key order with their member ranges.
void VoxelPlaneMap::index_samples(const dtm::VoxelDtm& target, const Eigen::Vector3d& view) {
  const std::size_t n = target.points_A.size();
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
  member_planes_.resize(n);
  for (std::size_t m = 0; m < n; ++m) member_planes_[m] = planes_[members_[m]];
}

void VoxelPlaneMap::fit_cell_planes(const Eigen::Vector3d& view) {
  // Each cell's plane: the mean of its samples (on the surface to the voxelisation's accuracy)
  // and the normalised sum of their normals (the facets' area-weighted mean orientation; a
  // least-squares normal of a few samples in a 0.3 m patch is noisier).
  cell_planes_.resize(cell_keys_.size());
  for (std::size_t c = 0; c < cell_keys_.size(); ++c) {
    Eigen::Vector3d sum_point = Eigen::Vector3d::Zero(), sum_normal = Eigen::Vector3d::Zero();
    for (std::uint32_t m = cell_begin_[c]; m < cell_begin_[c + 1]; ++m) {
      sum_point += member_planes_[m].centroid_A;
      sum_normal += member_planes_[m].normal_A;
    }
    cell_planes_[c].centroid_A =
        sum_point / static_cast<double>(cell_begin_[c + 1] - cell_begin_[c]);
    cell_planes_[c].normal_A =
        sum_normal.norm() > 0.0 ? Eigen::Vector3d(sum_normal.normalized()) : view;
  }
}

void VoxelPlaneMap::build_dense_index() {
  const std::size_t n = members_.size();
  // The dense layout over the cells' index box, when it is small enough.
  Eigen::Matrix<std::int64_t, 3, 1> lo, hi;
  for (int a = 0; a < 3; ++a) lo(a) = hi(a) = unpack(cell_keys_.front(), a);
  for (std::uint64_t key : cell_keys_) {
    for (int a = 0; a < 3; ++a) {
      lo(a) = std::min(lo(a), unpack(key, a));
      hi(a) = std::max(hi(a), unpack(key, a));
    }
  }
  const Eigen::Matrix<std::int64_t, 3, 1> size =
      hi - lo + Eigen::Matrix<std::int64_t, 3, 1>::Ones();
  if (size(0) * size(1) * size(2) <= kMaxDenseCells) {
    dense_ = true;
    dense_lo_ = lo;
    dense_size_ = size;
    const std::int64_t num_dense = size(0) * size(1) * size(2);
    dense_begin_.assign(static_cast<std::size_t>(num_dense) + 1, static_cast<std::uint32_t>(n));
    dense_cell_.assign(static_cast<std::size_t>(num_dense), kNoPlane);
    // Keys sort by (z, y, x), as the dense index does: fill each cell's start backwards so that
    // an empty cell starts where the next non-empty one does.
    std::size_t c = cell_keys_.size();
    std::uint32_t next = static_cast<std::uint32_t>(n);
    for (std::int64_t d = num_dense - 1; d >= 0; --d) {
      if (c > 0) {
        const std::uint64_t key = cell_keys_[c - 1];
        const std::int64_t dk =
            (unpack(key, 0) - lo(0)) +
            size(0) * ((unpack(key, 1) - lo(1)) + size(1) * (unpack(key, 2) - lo(2)));
        if (dk == d) {
          next = cell_begin_[c - 1];
          dense_cell_[static_cast<std::size_t>(d)] = static_cast<std::uint32_t>(c - 1);
          --c;
        }
      }
      dense_begin_[static_cast<std::size_t>(d)] = next;
    }
  }
}

void VoxelPlaneMap::build_hash() {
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

std::uint32_t VoxelPlaneMap::cell_index(const Eigen::Matrix<std::int64_t, 3, 1>& cell) const {
  if (dense_) {
    const Eigen::Matrix<std::int64_t, 3, 1> c = cell - dense_lo_;
    for (int a = 0; a < 3; ++a) {
      if (c(a) < 0 || c(a) >= dense_size_(a)) return kNoPlane;
    }
    return dense_cell_[static_cast<std::size_t>(c(0) +
                                                dense_size_(0) * (c(1) + dense_size_(1) * c(2)))];
  }
  std::uint64_t key = 0;
  return pack(cell, &key) ? find(key) : kNoPlane;
}

template <class Visit>
void VoxelPlaneMap::for_each_neighbour_range(const Eigen::Matrix<std::int64_t, 3, 1>& cell,
                                             const Visit& visit) const {
  if (dense_) {
    const Eigen::Matrix<std::int64_t, 3, 1> c = cell - dense_lo_;
    const std::int64_t x0 = std::max<std::int64_t>(c(0) - 1, 0);
    const std::int64_t x1 = std::min<std::int64_t>(c(0) + 1, dense_size_(0) - 1);
    if (x0 > x1) return;
    for (std::int64_t z = c(2) - 1; z <= c(2) + 1; ++z) {
      if (z < 0 || z >= dense_size_(2)) continue;
      for (std::int64_t y = c(1) - 1; y <= c(1) + 1; ++y) {
        if (y < 0 || y >= dense_size_(1)) continue;
        const std::int64_t row = dense_size_(0) * (y + dense_size_(1) * z);
        visit(dense_begin_[static_cast<std::size_t>(row + x0)],
              dense_begin_[static_cast<std::size_t>(row + x1 + 1)]);
      }
    }
    return;
  }
  for (std::int64_t dz = -1; dz <= 1; ++dz) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        std::uint64_t key = 0;
        if (!pack(cell + Eigen::Matrix<std::int64_t, 3, 1>(dx, dy, dz), &key)) continue;
        const std::uint32_t c = find(key);
        if (c != kNoPlane) visit(cell_begin_[c], cell_begin_[c + 1]);
      }
    }
  }
}

VoxelPlaneMap::Match VoxelPlaneMap::under(const Eigen::Vector3d& point_A,
                                          const Eigen::Vector3d& axis_A,
                                          double max_normal_m) const {
  Match best;
  Eigen::Matrix<std::int64_t, 3, 1> cell;
  if (planes_.empty() || !cell_of(point_A, &cell)) return best;
  const bool own_normal = !(axis_A.squaredNorm() > 0.0);
  double best_d2 = std::numeric_limits<double>::infinity();
  for_each_neighbour_range(cell, [&](std::uint32_t begin, std::uint32_t end) {
    for (std::uint32_t m = begin; m < end; ++m) {
      const VoxelPlane& plane = member_planes_[m];
      const Eigen::Vector3d d = point_A - plane.centroid_A;
      const double h = plane.normal_A.dot(d);
      if (std::abs(h) > max_normal_m) continue;
      const double along = own_normal ? h : axis_A.dot(d);
      const double d2 = std::max(0.0, d.squaredNorm() - along * along);
      const std::uint32_t j = members_[m];
      if (d2 < best_d2 || (d2 == best_d2 && j < best.plane)) {
        best_d2 = d2;
        best.plane = j;
      }
    }
  });
  if (best.plane != kNoPlane) best.distance_m = std::sqrt(best_d2);
  return best;
}

VoxelPlaneMap::Match VoxelPlaneMap::cell_plane_under(const Eigen::Vector3d& point_A,
                                                     const Eigen::Vector3d& axis_A,
                                                     double max_normal_m) const {
  Match best;
  Eigen::Matrix<std::int64_t, 3, 1> cell;
  if (cell_planes_.empty() || !cell_of(point_A, &cell)) return best;
  double best_d2 = std::numeric_limits<double>::infinity();
  auto consider = [&](const Eigen::Matrix<std::int64_t, 3, 1>& at) {
    const std::uint32_t c = cell_index(at);
    if (c == kNoPlane) return;
    const VoxelPlane& plane = cell_planes_[c];
    const Eigen::Vector3d d = point_A - plane.centroid_A;
    if (std::abs(plane.normal_A.dot(d)) > max_normal_m) return;
    const double along = axis_A.dot(d);
    const double d2 = std::max(0.0, d.squaredNorm() - along * along);
    if (d2 < best_d2 || (d2 == best_d2 && c < best.plane)) {
      best_d2 = d2;
      best.plane = c;
    }
  };
  // The point's column first: the surface under a point displaced along the view by its noise
  // is in its cell or the one beside it along the view (the cells are 3 m long).
  for (std::int64_t dz = -1; dz <= 1; ++dz)
    consider(cell + Eigen::Matrix<std::int64_t, 3, 1>(0, 0, dz));
  if (best.plane == kNoPlane) {
    for (std::int64_t dz = -1; dz <= 1; ++dz) {
      for (std::int64_t dy = -1; dy <= 1; ++dy) {
        for (std::int64_t dx = -1; dx <= 1; ++dx) {
          if (dx != 0 || dy != 0) consider(cell + Eigen::Matrix<std::int64_t, 3, 1>(dx, dy, dz));
        }
      }
    }
  }
  if (best.plane != kNoPlane) best.distance_m = std::sqrt(best_d2);
  return best;
}

}  // namespace xcal::registration
