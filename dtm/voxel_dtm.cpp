// Voxelised DTM: facets sampled at sub-triangle centroids, samples pre-summed per (facet, voxel),
// the partial sums sorted by (voxel key, facet) and added in that order, so that the result is
// bitwise the same for any thread count.
#include "dtm/voxel_dtm.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/errors.hpp"

namespace xcal::dtm {
namespace {

constexpr std::uint64_t kFieldMask = (std::uint64_t{1} << kVoxelKeyBits) - 1;

std::uint64_t pack(std::int64_t ix, std::int64_t iy, std::int64_t iz) {
  const auto field = [](std::int64_t i) {
    return static_cast<std::uint64_t>(i + kVoxelIndexLimit) & kFieldMask;
  };
  return (field(ix) << (2 * kVoxelKeyBits)) | (field(iy) << kVoxelKeyBits) | field(iz);
}

bool index_of(double x, double voxel_m, std::int64_t* i) {
  const double f = std::floor(x / voxel_m);
  if (!std::isfinite(f) || f < -static_cast<double>(kVoxelIndexLimit) ||
      f >= static_cast<double>(kVoxelIndexLimit))
    return false;
  *i = static_cast<std::int64_t>(f);
  return true;
}

/// Per-(facet, voxel) partial sums; weights are facet area shares (m^2).
struct Partial {
  std::uint64_t key;
  std::uint32_t facet;
  Eigen::Vector3d sum_wp;
  Eigen::Vector3d sum_wn;
  double sum_w;
};

struct CloudSample {
  std::uint64_t key;
  std::uint32_t index;
};

}  // namespace

bool voxel_key(const Eigen::Vector3d& p_A, double voxel_m, std::uint64_t* key) {
  std::int64_t ix, iy, iz;
  if (!index_of(p_A.x(), voxel_m, &ix) || !index_of(p_A.y(), voxel_m, &iy) ||
      !index_of(p_A.z(), voxel_m, &iz))
    return false;
  *key = pack(ix, iy, iz);
  return true;
}

Eigen::Matrix<std::int64_t, 3, 1> voxel_index(std::uint64_t key) {
  return Eigen::Matrix<std::int64_t, 3, 1>(
      static_cast<std::int64_t>((key >> (2 * kVoxelKeyBits)) & kFieldMask) - kVoxelIndexLimit,
      static_cast<std::int64_t>((key >> kVoxelKeyBits) & kFieldMask) - kVoxelIndexLimit,
      static_cast<std::int64_t>(key & kFieldMask) - kVoxelIndexLimit);
}

std::vector<std::string> VoxelDtmOptions::validate() const {
  std::vector<std::string> errors;
  if (!(std::isfinite(voxel_m) && voxel_m > 0.0))
    errors.push_back("voxel_m = " + std::to_string(voxel_m) + ": must be finite and > 0");
  if (!(std::isfinite(samples_per_voxel) && samples_per_voxel >= 1.0))
    errors.push_back("samples_per_voxel = " + std::to_string(samples_per_voxel) + ": must be >= 1");
  if (max_subdivisions < 1)
    errors.push_back("max_subdivisions = " + std::to_string(max_subdivisions) + ": must be >= 1");
  return errors;
}

namespace {
VoxelDtm voxelize_facets(const TriangleMesh& mesh, const std::vector<std::uint32_t>* candidates,
                         const Eigen::AlignedBox3d& roi_A, const VoxelDtmOptions& options);
}  // namespace

VoxelDtm voxelize_mesh(const TriangleMesh& mesh, const Eigen::AlignedBox3d& roi_A,
                       const VoxelDtmOptions& options) {
  return voxelize_facets(mesh, nullptr, roi_A, options);
}

VoxelDtm voxelize_mesh(const FacetGrid& grid, const Eigen::AlignedBox3d& roi_A,
                       const VoxelDtmOptions& options) {
  const std::vector<std::uint32_t> candidates =
      roi_A.isEmpty() ? std::vector<std::uint32_t>{} : grid.facets_near(roi_A);
  return voxelize_facets(grid.mesh(), &candidates, roi_A, options);
}

// The grid's cells are voxels of edge cell_m: the same keys (voxel_key, pack), which sort by
// (ix, iy, iz), so the cells of one (ix, iy) column are one key range.
FacetGrid::FacetGrid(const TriangleMesh& mesh, double cell_m) : mesh_(&mesh), cell_m_(cell_m) {
  if (!(cell_m > 0.0) || !std::isfinite(cell_m))
    throw std::invalid_argument("FacetGrid: cell_m must be finite and > 0");
  const std::size_t nf = mesh.facets.size();
  if (nf >= 0xFFFFFFFFu) throw std::invalid_argument("FacetGrid: more than 2^32 - 1 facets");
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(nf);
  std::vector<Eigen::Vector3d> half(nf);
  tbb::parallel_for(std::size_t{0}, nf, [&](std::size_t f) {
    const auto& tri = mesh.facets[f];
    Eigen::AlignedBox3d box(mesh.vertices_m[tri[0]]);
    box.extend(mesh.vertices_m[tri[1]]);
    box.extend(mesh.vertices_m[tri[2]]);
    half[f] = 0.5 * box.sizes();
    std::uint64_t key;
    if (!voxel_key(box.center(), cell_m, &key))
      throw std::invalid_argument("FacetGrid: facet " + std::to_string(f) +
                                  " is outside the grid's range (+-2^20 cells)");
    keyed[f] = {key, static_cast<std::uint32_t>(f)};
  });
  for (const auto& h : half) half_extent_max_m_ = half_extent_max_m_.cwiseMax(h);
  tbb::parallel_sort(keyed.begin(), keyed.end());
  cell_keys_.resize(nf);
  cell_facets_.resize(nf);
  for (std::size_t i = 0; i < nf; ++i) {
    cell_keys_[i] = keyed[i].first;
    cell_facets_[i] = keyed[i].second;
  }
}

std::vector<std::uint32_t> FacetGrid::facets_near(const Eigen::AlignedBox3d& roi_A) const {
  std::vector<std::uint32_t> out;
  if (roi_A.isEmpty() || cell_keys_.empty()) return out;
  // A facet's box meets the ROI only if its centre lies within the ROI grown by its half-size.
  const Eigen::Vector3d lo = roi_A.min() - half_extent_max_m_;
  const Eigen::Vector3d hi = roi_A.max() + half_extent_max_m_;
  // Cell indices of the grown ROI, clamped to the key range (no facet lies beyond it).
  const auto cell = [&](double x) {
    const double i = std::floor(x / cell_m_);
    return static_cast<std::int64_t>(std::clamp(i, -static_cast<double>(kVoxelIndexLimit),
                                                static_cast<double>(kVoxelIndexLimit - 1)));
  };
  const std::int64_t x0 = cell(lo.x()), x1 = cell(hi.x());
  const std::int64_t y0 = cell(lo.y()), y1 = cell(hi.y());
  const std::int64_t z0 = cell(lo.z()), z1 = cell(hi.z());
  for (std::int64_t ix = x0; ix <= x1; ++ix)
    for (std::int64_t iy = y0; iy <= y1; ++iy) {
      const auto b = std::lower_bound(cell_keys_.begin(), cell_keys_.end(), pack(ix, iy, z0));
      const auto e = std::upper_bound(b, cell_keys_.end(), pack(ix, iy, z1));
      for (auto it = b; it != e; ++it) out.push_back(cell_facets_[it - cell_keys_.begin()]);
    }
  std::sort(out.begin(), out.end());
  return out;
}

namespace {

// Facet f's area-weighted samples in each voxel of the ROI (appended to *out, in key order): the
// centroids of n^2 similar sub-triangles, n from the facet's longest edge and samples_per_voxel.
// *samples is scratch space.
void facet_partials(const TriangleMesh& mesh, std::size_t f, const Eigen::AlignedBox3d& roi_A,
                    const VoxelDtmOptions& options,
                    std::vector<std::pair<std::uint64_t, Eigen::Vector3d>>* samples,
                    std::vector<Partial>* out) {
  const double voxel_m = options.voxel_m;
  const auto& tri = mesh.facets[f];
  const Eigen::Vector3d& a = mesh.vertices_m[tri[0]];
  const Eigen::Vector3d& bb = mesh.vertices_m[tri[1]];
  const Eigen::Vector3d& c = mesh.vertices_m[tri[2]];
  Eigen::AlignedBox3d box(a);
  box.extend(bb);
  box.extend(c);
  if (!box.intersects(roi_A)) return;
  const Eigen::Vector3d e1 = bb - a, e2 = c - a;
  const Eigen::Vector3d cross = e1.cross(e2);
  const double area = 0.5 * cross.norm();
  if (!(area > 0.0)) return;  // degenerate: no area, no normal
  const Eigen::Vector3d normal = cross.normalized();
  const double longest = std::max({e1.norm(), e2.norm(), (c - bb).norm()});
  const double nd = std::ceil(longest * options.samples_per_voxel / voxel_m);
  if (nd > options.max_subdivisions)
    throw std::invalid_argument("voxelize_mesh: facet " + std::to_string(f) + " needs " +
                                std::to_string(nd) + " subdivisions per edge (max_subdivisions " +
                                std::to_string(options.max_subdivisions) +
                                "); is the mesh in metres?");
  const int n = std::max(1, static_cast<int>(nd));
  samples->clear();
  // n^2 similar sub-triangles: n(n+1)/2 upright, n(n-1)/2 inverted; centroids in barycentric
  // coordinates ((i + 1/3) / n, (j + 1/3) / n) and ((i + 2/3) / n, (j + 2/3) / n).
  for (int i = 0; i < n; ++i) {
    for (int j = 0; i + j < n; ++j) {
      for (int inverted = 0; inverted < 2; ++inverted) {
        if (inverted && i + j > n - 2) continue;
        const double off = inverted ? 2.0 / 3.0 : 1.0 / 3.0;
        const double u = (i + off) / n, v = (j + off) / n;
        const Eigen::Vector3d p = a + u * e1 + v * e2;
        if (!roi_A.contains(p)) continue;
        std::uint64_t key;
        if (!voxel_key(p, voxel_m, &key)) continue;
        samples->emplace_back(key, p);
      }
    }
  }
  if (samples->empty()) return;
  std::stable_sort(samples->begin(), samples->end(),
                   [](const auto& x, const auto& y) { return x.first < y.first; });
  const double w = area / (static_cast<double>(n) * n);
  for (std::size_t s = 0; s < samples->size();) {
    Partial part{(*samples)[s].first, static_cast<std::uint32_t>(f), Eigen::Vector3d::Zero(),
                 Eigen::Vector3d::Zero(), 0.0};
    std::size_t count = 0;
    for (; s < samples->size() && (*samples)[s].first == part.key; ++s, ++count)
      part.sum_wp += (*samples)[s].second;
    part.sum_wp *= w;
    part.sum_w = w * count;
    part.sum_wn = part.sum_w * normal;
    out->push_back(part);
  }
}

// Every candidate facet's partials, in blocks of a fixed size (so that their order never
// depends on the threads), then sorted by (key, facet).
std::vector<Partial> all_partials(const TriangleMesh& mesh,
                                  const std::vector<std::uint32_t>* candidates,
                                  const Eigen::AlignedBox3d& roi_A,
                                  const VoxelDtmOptions& options) {
  const std::size_t nf = candidates ? candidates->size() : mesh.facets.size();
  constexpr std::size_t kBlock = 2048;
  const std::size_t num_blocks = (nf + kBlock - 1) / kBlock;
  std::vector<std::vector<Partial>> block_partials(num_blocks);
  tbb::parallel_for(std::size_t{0}, num_blocks, [&](std::size_t b) {
    std::vector<std::pair<std::uint64_t, Eigen::Vector3d>> samples;
    for (std::size_t q = b * kBlock; q < std::min(nf, (b + 1) * kBlock); ++q) {
      facet_partials(mesh, candidates ? (*candidates)[q] : q, roi_A, options, &samples,
                     &block_partials[b]);
    }
  });
  std::size_t total = 0;
  for (const auto& bp : block_partials) total += bp.size();
  std::vector<Partial> partials;
  partials.reserve(total);
  for (auto& bp : block_partials) {
    partials.insert(partials.end(), bp.begin(), bp.end());
    std::vector<Partial>().swap(bp);
  }
  // (key, facet) is unique per partial: a total order, so any sort gives the same sequence.
  tbb::parallel_sort(partials.begin(), partials.end(), [](const Partial& x, const Partial& y) {
    return x.key < y.key || (x.key == y.key && x.facet < y.facet);
  });
  return partials;
}

VoxelDtm voxelize_facets(const TriangleMesh& mesh, const std::vector<std::uint32_t>* candidates,
                         const Eigen::AlignedBox3d& roi_A, const VoxelDtmOptions& options) {
  lidar::throw_if_invalid("VoxelDtmOptions", options.validate());
  if (roi_A.isEmpty()) throw std::invalid_argument("voxelize_mesh: empty region of interest");
  std::uint64_t unused;
  if (!voxel_key(roi_A.min(), options.voxel_m, &unused) ||
      !voxel_key(roi_A.max(), options.voxel_m, &unused))
    throw std::invalid_argument(
        "voxelize_mesh: region of interest outside the voxel key range "
        "(+-2^20 voxels per axis)");
  const std::vector<Partial> partials = all_partials(mesh, candidates, roi_A, options);
  VoxelDtm dtm;
  dtm.voxel_m = options.voxel_m;
  for (std::size_t s = 0; s < partials.size();) {
    const std::uint64_t key = partials[s].key;
    Eigen::Vector3d sum_wp = Eigen::Vector3d::Zero(), sum_wn = Eigen::Vector3d::Zero();
    double sum_w = 0.0;
    for (; s < partials.size() && partials[s].key == key; ++s) {
      sum_wp += partials[s].sum_wp;
      sum_wn += partials[s].sum_wn;
      sum_w += partials[s].sum_w;
    }
    const double nn = sum_wn.norm();
    if (!(nn > 0.0)) continue;  // facets of opposite normals cancelling exactly: no normal
    dtm.keys.push_back(key);
    dtm.points_A.push_back(sum_wp / sum_w);
    dtm.normals_A.push_back(sum_wn / nn);
    dtm.num_sources.push_back(1);
  }
  dtm.num_from_mesh = dtm.keys.size();
  return dtm;
}

}  // namespace

void merge_cloud(VoxelDtm* dtm, const std::vector<Eigen::Vector3d>& points_A,
                 const std::vector<Eigen::Vector3d>& normals_A) {
  if (points_A.size() != normals_A.size())
    throw std::invalid_argument("merge_cloud: " + std::to_string(points_A.size()) + " points but " +
                                std::to_string(normals_A.size()) + " normals");
  if (!(std::isfinite(dtm->voxel_m) && dtm->voxel_m > 0.0))
    throw std::invalid_argument("merge_cloud: voxel_m must be finite and > 0");
  if (points_A.size() >= 0xFFFFFFFFu)
    throw std::invalid_argument("merge_cloud: more than 2^32 - 1 points");
  std::vector<CloudSample> samples;
  samples.reserve(points_A.size());
  for (std::size_t i = 0; i < points_A.size(); ++i) {
    const double nn = normals_A[i].norm();
    std::uint64_t key;
    if (!points_A[i].allFinite() || !std::isfinite(nn) || !(nn > 0.0) ||
        !voxel_key(points_A[i], dtm->voxel_m, &key)) {
      ++dtm->num_rejected_points;
      continue;
    }
    samples.push_back({key, static_cast<std::uint32_t>(i)});
  }
  tbb::parallel_sort(samples.begin(), samples.end(),
                     [](const CloudSample& x, const CloudSample& y) {
                       return x.key < y.key || (x.key == y.key && x.index < y.index);
                     });
  // Per cloud voxel: mean point, normalised sum of unit normals.
  std::vector<std::uint64_t> keys;
  std::vector<Eigen::Vector3d> points, normals;
  for (std::size_t s = 0; s < samples.size();) {
    const std::uint64_t key = samples[s].key;
    Eigen::Vector3d sp = Eigen::Vector3d::Zero(), sn = Eigen::Vector3d::Zero();
    const Eigen::Vector3d first_n = normals_A[samples[s].index].normalized();
    std::size_t count = 0;
    for (; s < samples.size() && samples[s].key == key; ++s, ++count) {
      sp += points_A[samples[s].index];
      sn += normals_A[samples[s].index].normalized();
    }
    keys.push_back(key);
    points.push_back(sp / static_cast<double>(count));
    // Normals cancelling exactly (a voxel seen from both sides): keep the first point's normal.
    normals.push_back(sn.norm() > 0.0 ? Eigen::Vector3d(sn.normalized()) : first_n);
  }
  // Merge two sorted key lists.
  VoxelDtm out;
  out.voxel_m = dtm->voxel_m;
  out.num_from_mesh = dtm->num_from_mesh;
  out.num_from_clouds = dtm->num_from_clouds;
  out.num_rejected_points = dtm->num_rejected_points;
  const std::size_t n_old = dtm->keys.size();
  if (dtm->num_sources.size() != n_old || dtm->points_A.size() != n_old ||
      dtm->normals_A.size() != n_old)
    throw std::invalid_argument(
        "merge_cloud: DTM arrays (keys, points, normals, num_sources) "
        "differ in size");
  out.keys.reserve(n_old + keys.size());
  out.points_A.reserve(n_old + keys.size());
  out.normals_A.reserve(n_old + keys.size());
  out.num_sources.reserve(n_old + keys.size());
  std::size_t i = 0, j = 0;
  while (i < n_old || j < keys.size()) {
    if (j == keys.size() || (i < n_old && dtm->keys[i] < keys[j])) {
      out.keys.push_back(dtm->keys[i]);
      out.points_A.push_back(dtm->points_A[i]);
      out.normals_A.push_back(dtm->normals_A[i]);
      out.num_sources.push_back(dtm->num_sources[i]);
      ++i;
    } else if (i == n_old || keys[j] < dtm->keys[i]) {
      out.keys.push_back(keys[j]);
      out.points_A.push_back(points[j]);
      out.normals_A.push_back(normals[j]);
      out.num_sources.push_back(1);
      ++out.num_from_clouds;
      ++j;
    } else {
      // Equal weight per source: new = (k old + cloud) / (k + 1).
      const double k = dtm->num_sources[i];
      out.keys.push_back(keys[j]);
      out.points_A.push_back((k * dtm->points_A[i] + points[j]) / (k + 1.0));
      const Eigen::Vector3d n = k * dtm->normals_A[i] + normals[j];
      out.normals_A.push_back(n.norm() > 0.0 ? Eigen::Vector3d(n.normalized()) : dtm->normals_A[i]);
      out.num_sources.push_back(dtm->num_sources[i] + 1);
      ++i;
      ++j;
    }
  }
  *dtm = std::move(out);
}

VoxelDtm voxelize_points(const std::vector<Eigen::Vector3d>& points_A,
                         const std::vector<Eigen::Vector3d>& normals_A, double voxel_m) {
  VoxelDtm dtm;
  dtm.voxel_m = voxel_m;
  merge_cloud(&dtm, points_A, normals_A);
  return dtm;
}

}  // namespace xcal::dtm
