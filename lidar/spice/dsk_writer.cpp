// File layout (what lidar/spice/dsk.cpp reads): record 1 the DAS file record, no reserved or
// comment records, record 2 the only directory record, then one cluster of double records and
// one of integer records, the order the toolkit's own DSK writer leaves after it segregates a
// file. Both clusters are contiguous, so a logical address maps to a byte offset directly and
// segments stream out one at a time (a 40 M-plate model never needs its whole file in memory).
// The integer area starts with the DLA header (format version, first and last descriptor);
// each segment is its 8-integer DLA descriptor followed by its integer component, its double
// component (DSK descriptor, index doubles, vertices) sitting at its DLA double base.
#include "lidar/spice/dsk_writer.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/io_util.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr std::int64_t kRecordBytes = 1024;
constexpr std::int64_t kDoublesPerRecord = 128;
constexpr std::int64_t kIntegersPerRecord = 256;
constexpr std::int32_t kDlaFormatVersion = 1000000;
constexpr std::int64_t kDlaHeaderSize = 3;
constexpr std::int64_t kDlaDescriptorSize = 8;
constexpr std::int64_t kDskDescriptorSize = 24;
constexpr std::int64_t kType2FixedIntegers = 10;  // NV, NP, NVXTOT, extents, scale, 3 sizes
constexpr std::int64_t kType2FixedDoubles = 10;   // vertex bounds, voxel origin, voxel size
constexpr int kDataType = 2;
constexpr int kLatitudinal = 1;
// A plate's box is grown by this fraction of a voxel so that plates on a voxel face are listed
// on both sides (the toolkit's tolerance).
constexpr double kVoxelTolerance = 1e-3;
constexpr double kMetresPerKm = 1000.0;
constexpr double kPi = 3.14159265358979323846;
// The FTP validation string of DAF and DAS file records: bytes a text-mode transfer would damage.
constexpr char kFtp[] = "FTPSTR:\r:\n:\r\n:\r\x00:\x81:\x10\xce:ENDFTP";
constexpr std::size_t kFtpOffset = 699;

bool host_is_little() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

// The grid for one voxel size and coarse scale (the toolkit's rule: the vertex box in coarse
// voxels, rounded and grown by one coarse voxel each way).
struct Grid {
  double voxel_km = 0.0;
  Eigen::Vector3d origin_km;
  std::array<std::int64_t, 3> n{};
  std::int64_t voxels() const { return n[0] * n[1] * n[2]; }
};

Grid grid_for(const std::array<double, 6>& bounds, double voxel_km, int coarse) {
  Grid g;
  g.voxel_km = voxel_km;
  const double coarse_km = voxel_km * coarse;
  for (int k = 0; k < 3; ++k) {
    const double lo = std::round(bounds[2 * k] / coarse_km - 1.0);
    const double hi = std::round(bounds[2 * k + 1] / coarse_km + 1.0);
    g.origin_km[k] = lo * coarse_km;
    g.n[k] = std::llround(hi - lo) * coarse;
  }
  return g;
}

// Closest distance from the origin to triangle abc (Ericson, Real-Time Collision Detection 5.1.5):
// the minimum radius of a plate model is reached inside a plate or on an edge, not only at
// vertices.
double distance_to_origin(const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                          const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = -a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) return a.norm();
  const Eigen::Vector3d bp = -b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0.0 && d4 <= d3) return b.norm();
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) return (a + d1 / (d1 - d3) * ab).norm();
  const Eigen::Vector3d cp = -c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0.0 && d5 <= d6) return c.norm();
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) return (a + d2 / (d2 - d6) * ac).norm();
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0)
    return (b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)).norm();
  const double denom = 1.0 / (va + vb + vc);
  return (a + ab * (vb * denom) + ac * (vc * denom)).norm();
}

// Sequential writes of one area (doubles or integers) of the file in its byte order, through
// a buffer.
class AreaWriter {
 public:
  AreaWriter(std::fstream* out, std::int64_t first_byte, bool swap)
      : out_(out), next_(first_byte), swap_(swap) {}
  template <typename T>
  void put(const T* values, std::size_t count) {
    while (count > 0) {
      const std::size_t n = std::min(count, kChunk / sizeof(T));
      std::memcpy(buffer_, values, n * sizeof(T));
      if (swap_) {
        for (std::size_t k = 0; k < n; ++k) {
          unsigned char* b = buffer_ + k * sizeof(T);
          std::reverse(b, b + sizeof(T));
        }
      }
      out_->seekp(next_);
      out_->write(reinterpret_cast<const char*>(buffer_),
                  static_cast<std::streamsize>(n * sizeof(T)));
      next_ += static_cast<std::int64_t>(n * sizeof(T));
      values += n;
      count -= n;
    }
  }
  template <typename T>
  void put(const std::vector<T>& values) {
    put(values.data(), values.size());
  }
  template <typename T>
  void put_one(T value) {
    put(&value, 1);
  }
  std::int64_t next_byte() const { return next_; }

 private:
  static constexpr std::size_t kChunk = 1 << 16;
  std::fstream* out_;
  std::int64_t next_;
  bool swap_;
  alignas(8) unsigned char buffer_[kChunk];
};

std::int64_t records_for(std::int64_t words, std::int64_t per_record) {
  return (words + per_record - 1) / per_record;
}

}  // namespace

std::vector<std::string> DskIndexOptions::validate() const {
  std::vector<std::string> e;
  if (!(std::isfinite(fine_scale) && fine_scale > 0.0)) e.push_back("fine_scale must be > 0");
  if (coarse_scale < 1) e.push_back("coarse_scale must be >= 1");
  return e;
}

std::vector<std::string> DskWriteOptions::validate() const {
  std::vector<std::string> e = index.validate();
  if (internal_name.size() > 60) e.push_back("internal_name has more than 60 characters");
  if (data_class != 1 && data_class != 2) e.push_back("data_class must be 1 or 2");
  if (!(std::isfinite(start_et) && std::isfinite(stop_et) && start_et <= stop_et))
    e.push_back("start_et <= stop_et, both finite");
  return e;
}

namespace {

// The vertices' bounding box (ext: x min, x max, y min, ...) and the plates' mean extent. The
// mean is summed plate by plate in file order, as the toolkit does, so that the voxel size (and
// with it the grid) comes out the same to the last bit.
double bound_plates(const std::vector<Eigen::Vector3d>& vertices_km,
                    const std::vector<std::array<std::uint32_t, 3>>& plates,
                    std::array<double, 6>* ext) {
  const std::size_t nv = vertices_km.size();
  const double inf = std::numeric_limits<double>::infinity();
  *ext = {inf, -inf, inf, -inf, inf, -inf};
  double extent_sum = 0.0;
  for (std::size_t p = 0; p < plates.size(); ++p) {
    const auto& pl = plates[p];
    if (pl[0] >= nv || pl[1] >= nv || pl[2] >= nv) {
      throw std::invalid_argument("DSK spatial index: plate " + std::to_string(p + 1) +
                                  " names a vertex beyond the " + std::to_string(nv));
    }
    double box[3];
    for (int k = 0; k < 3; ++k) {
      const double a = vertices_km[pl[0]][k], b = vertices_km[pl[1]][k], c = vertices_km[pl[2]][k];
      const double lo = std::min({a, b, c}), hi = std::max({a, b, c});
      (*ext)[2 * k] = std::min((*ext)[2 * k], lo);
      (*ext)[2 * k + 1] = std::max((*ext)[2 * k + 1], hi);
      box[k] = std::abs(hi - lo);
    }
    extent_sum = extent_sum + box[0] + box[1] + box[2];
  }
  return extent_sum / static_cast<double>(3 * plates.size());
}

// The toolkit's grid: voxels of fine_scale x the mean plate extent, grown by 1.25 while there
// are too many voxels, the coarse scale raised while there are too many coarse voxels.
Grid fit_grid(const std::array<double, 6>& ext, double mean_extent, const DskIndexOptions& options,
              int* coarse) {
  double fine = options.fine_scale;
  *coarse = options.coarse_scale;
  for (int attempt = 0;; ++attempt) {
    const Grid g = grid_for(ext, fine * mean_extent, *coarse);
    const std::int64_t c3 = static_cast<std::int64_t>(*coarse) * *coarse * *coarse;
    if (!(g.voxel_km > 0.0) || attempt > 1000) {
      throw std::invalid_argument(
          "DSK spatial index: no voxel grid fits the toolkit's limits (degenerate plates?)");
    }
    if (g.voxels() > kDskMaxVoxels) {
      fine *= 1.25;
    } else if (g.voxels() / c3 > kDskMaxCoarseVoxels) {
      ++*coarse;
    } else {
      return g;
    }
  }
}

// The voxels each plate's box (grown by the toolkit's tolerance, clamped to the grown vertex box
// and the grid) touches, as (coarse voxel, offset inside it), x fastest.
struct PlateVoxels {
  const std::vector<Eigen::Vector3d>& vertices_km;
  const std::vector<std::array<std::uint32_t, 3>>& plates;
  const std::array<double, 6>& ext;
  const Grid& g;
  int coarse;
  double tol;
  std::int64_t cn[3];

  PlateVoxels(const std::vector<Eigen::Vector3d>& v,
              const std::vector<std::array<std::uint32_t, 3>>& p, const std::array<double, 6>& e,
              const Grid& grid, int c)
      : vertices_km(v),
        plates(p),
        ext(e),
        g(grid),
        coarse(c),
        tol(grid.voxel_km * kVoxelTolerance),
        cn{grid.n[0] / c, grid.n[1] / c, grid.n[2] / c} {}

  void range(std::size_t p, std::int64_t lo[3], std::int64_t hi[3]) const {
    for (int k = 0; k < 3; ++k) {
      const double a = vertices_km[plates[p][0]][k], b = vertices_km[plates[p][1]][k],
                   c = vertices_km[plates[p][2]][k];
      const double emin = ext[2 * k] - tol, emax = ext[2 * k + 1] + tol;
      const double bmin = std::clamp(std::min({a, b, c}) - tol, emin, emax);
      const double bmax = std::clamp(std::max({a, b, c}) + tol, emin, emax);
      auto cell = [&](double x) {
        const double f = std::floor((x - g.origin_km[k]) / g.voxel_km);
        return std::clamp(static_cast<std::int64_t>(f), std::int64_t{0}, g.n[k] - 1);
      };
      lo[k] = cell(bmin);
      hi[k] = cell(bmax);
    }
  }

  template <typename Visit>
  void for_each(std::size_t p, Visit&& visit) const {
    std::int64_t lo[3], hi[3];
    range(p, lo, hi);
    for (std::int64_t iz = lo[2]; iz <= hi[2]; ++iz) {
      for (std::int64_t iy = lo[1]; iy <= hi[1]; ++iy) {
        for (std::int64_t ix = lo[0]; ix <= hi[0]; ++ix) {
          const std::int64_t cid = ix / coarse + cn[0] * (iy / coarse + cn[1] * (iz / coarse));
          const std::int64_t offset = ix % coarse + coarse * (iy % coarse + coarse * (iz % coarse));
          visit(cid, offset);
        }
      }
    }
  }
};

// Pass 1: each coarse voxel's block of voxel pointers, allocated when a plate first touches it
// (plate order, as the toolkit does), and the plates of every voxel counted. Returns the counts;
// *list_size the voxel-plate pairs.
std::vector<std::int32_t> count_voxel_plates(const PlateVoxels& walk, DskSpatialIndex* index,
                                             std::int64_t* list_size) {
  const std::int64_t block = static_cast<std::int64_t>(walk.coarse) * walk.coarse * walk.coarse;
  std::vector<std::int32_t>& cgr = index->coarse_pointers;
  cgr.assign(walk.cn[0] * walk.cn[1] * walk.cn[2], 0);
  std::vector<std::int32_t> counts;
  *list_size = 0;
  for (std::size_t p = 0; p < walk.plates.size(); ++p) {
    walk.for_each(p, [&](std::int64_t cid, std::int64_t offset) {
      if (cgr[cid] == 0) {
        cgr[cid] = static_cast<std::int32_t>(counts.size() + 1);
        counts.resize(counts.size() + block, 0);
      }
      ++counts[cgr[cid] - 1 + offset];
      ++*list_size;
    });
  }
  return counts;
}

// Pass 2: each voxel's list, its count then its plates in decreasing order (the toolkit's
// linked-list order); `counts` becomes each list's fill cursor.
void fill_voxel_lists(const PlateVoxels& walk, std::vector<std::int32_t> counts,
                      std::int64_t list_size, DskSpatialIndex* index) {
  std::int64_t nonempty = 0;
  for (const std::int32_t c : counts) nonempty += c > 0;
  if (list_size + nonempty > std::numeric_limits<std::int32_t>::max()) {
    throw std::invalid_argument("DSK spatial index: voxel-plate list of " +
                                std::to_string(list_size + nonempty) +
                                " entries overflows 32-bit addresses; split the model");
  }
  index->voxel_pointers.assign(counts.size(), -1);
  index->voxel_plates.assign(list_size + nonempty, 0);
  std::int32_t at = 0;
  for (std::size_t k = 0; k < counts.size(); ++k) {
    if (counts[k] == 0) continue;
    index->voxel_pointers[k] = at + 1;
    index->voxel_plates[at] = counts[k];
    const std::int32_t n = counts[k];
    counts[k] = at + 1;
    at += 1 + n;
  }
  const std::vector<std::int32_t>& cgr = index->coarse_pointers;
  for (std::size_t p = walk.plates.size(); p-- > 0;) {
    walk.for_each(p, [&](std::int64_t cid, std::int64_t offset) {
      index->voxel_plates[counts[cgr[cid] - 1 + offset]++] = static_cast<std::int32_t>(p + 1);
    });
  }
}

}  // namespace

DskSpatialIndex make_dsk_index(const std::vector<Eigen::Vector3d>& vertices_km,
                               const std::vector<std::array<std::uint32_t, 3>>& plates,
                               const DskIndexOptions& options) {
  throw_if_invalid("DskIndexOptions", options.validate());
  if (plates.empty()) throw std::invalid_argument("DSK spatial index: no plates");
  DskSpatialIndex index;
  const double mean_extent = bound_plates(vertices_km, plates, &index.vertex_bounds_km);
  int coarse = 0;
  const Grid g = fit_grid(index.vertex_bounds_km, mean_extent, options, &coarse);
  index.voxel_size_km = g.voxel_km;
  index.voxel_origin_km = g.origin_km;
  for (int k = 0; k < 3; ++k) index.grid_extent[k] = static_cast<std::int32_t>(g.n[k]);
  index.coarse_scale = coarse;
  const PlateVoxels walk(vertices_km, plates, index.vertex_bounds_km, g, coarse);
  std::int64_t list_size = 0;
  std::vector<std::int32_t> counts = count_voxel_plates(walk, &index, &list_size);
  fill_voxel_lists(walk, std::move(counts), list_size, &index);
  return index;
}

double km_for_metres(double metres) {
  const double km = metres / kMetresPerKm;
  if (km * kMetresPerKm == metres) return km;
  const double inf = std::numeric_limits<double>::infinity();
  const double up = std::nextafter(km, inf), down = std::nextafter(km, -inf);
  if (up * kMetresPerKm == metres) return up;
  if (down * kMetresPerKm == metres) return down;
  return km;
}

std::vector<DskPlateModel> split_dsk_segments(DskPlateModel model, std::int64_t max_plates,
                                              std::int64_t max_vertices) {
  if (max_plates < 1 || max_vertices < 3)
    throw std::invalid_argument("split_dsk_segments: max_plates >= 1, max_vertices >= 3");
  const std::int64_t np = static_cast<std::int64_t>(model.plates.size());
  std::vector<DskPlateModel> out;
  if (np <= max_plates && static_cast<std::int64_t>(model.vertices_m.size()) <= max_vertices) {
    out.push_back(std::move(model));
    return out;
  }
  constexpr std::uint32_t kUnused = std::numeric_limits<std::uint32_t>::max();
  std::vector<std::uint32_t> local(model.vertices_m.size(), kUnused);
  std::int64_t first = 0;  // the current segment's first plate
  auto start_segment = [&]() {
    DskPlateModel seg;
    seg.surface_id = model.surface_id;
    seg.center_id = model.center_id;
    seg.frame_id = model.frame_id;
    seg.file = model.file;
    seg.segment = static_cast<int>(out.size());
    out.push_back(std::move(seg));
  };
  auto close_segment = [&](std::int64_t end) {
    for (std::int64_t p = first; p < end; ++p)
      for (int c = 0; c < 3; ++c) local[model.plates[p][c]] = kUnused;
    first = end;
  };
  start_segment();
  for (std::int64_t p = 0; p < np; ++p) {
    int fresh = 0;
    for (int c = 0; c < 3; ++c) {
      if (model.plates[p][c] >= local.size()) {
        throw std::invalid_argument("split_dsk_segments: plate " + std::to_string(p + 1) +
                                    " names a vertex beyond the " + std::to_string(local.size()));
      }
      fresh += local[model.plates[p][c]] == kUnused;
    }
    DskPlateModel* seg = &out.back();
    if (static_cast<std::int64_t>(seg->plates.size()) == max_plates ||
        static_cast<std::int64_t>(seg->vertices_m.size()) + fresh > max_vertices) {
      close_segment(p);
      start_segment();
      seg = &out.back();
    }
    std::array<std::uint32_t, 3> q;
    for (int c = 0; c < 3; ++c) {
      std::uint32_t& l = local[model.plates[p][c]];
      if (l == kUnused) {
        l = static_cast<std::uint32_t>(seg->vertices_m.size());
        seg->vertices_m.push_back(model.vertices_m[model.plates[p][c]]);
      }
      q[c] = l;
    }
    seg->plates.push_back(q);
  }
  return out;
}

namespace {

// The segments' checks (plates, vertices, a type 2 segment's limits); returns the double words
// of the file's double area.
std::int64_t check_segments(const std::vector<DskPlateModel>& segments) {
  if (segments.empty()) throw std::invalid_argument("write_dsk: no segments");
  std::int64_t double_words = 0;
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const DskPlateModel& m = segments[s];
    const std::string name = "write_dsk: segment " + std::to_string(s);
    if (m.plates.empty() || m.vertices_m.size() < 3)
      throw std::invalid_argument(name + " has no plates or fewer than 3 vertices");
    if (static_cast<std::int64_t>(m.plates.size()) > kDskMaxPlates ||
        static_cast<std::int64_t>(m.vertices_m.size()) > kDskMaxVertices) {
      throw std::invalid_argument(
          name + ": " + std::to_string(m.plates.size()) + " plates, " +
          std::to_string(m.vertices_m.size()) + " vertices exceed a DSK type 2 segment's " +
          std::to_string(kDskMaxPlates) + " and " + std::to_string(kDskMaxVertices) +
          "; split the model into several segments");
    }
    double_words += kDskDescriptorSize + kType2FixedDoubles +
                    3 * static_cast<std::int64_t>(m.vertices_m.size());
  }
  if (double_words > std::numeric_limits<std::int32_t>::max())
    throw std::invalid_argument(
        "write_dsk: double addresses overflow 32 bits; write fewer segments");
  return double_words;
}

// Where the next segment goes in the DLA chain and the double area.
struct SegmentChain {
  std::int64_t descriptor = kDlaHeaderSize + 1;  // integer address of the next DLA descriptor
  std::int64_t previous = -1;                    // of the last one written
  std::int64_t double_base = 0;
};

// The type 2 integer component: the fixed integers, the plates (1-based corners), the voxel
// index, no vertex-plate lists, the coarse voxels.
void put_type2_integers(const DskPlateModel& m, const DskSpatialIndex& index,
                        AreaWriter* integers) {
  const std::int64_t nv = static_cast<std::int64_t>(m.vertices_m.size());
  const std::int64_t np = static_cast<std::int64_t>(m.plates.size());
  const std::int32_t head[kType2FixedIntegers] = {
      static_cast<std::int32_t>(nv),
      static_cast<std::int32_t>(np),
      static_cast<std::int32_t>(static_cast<std::int64_t>(index.grid_extent[0]) *
                                index.grid_extent[1] * index.grid_extent[2]),
      index.grid_extent[0],
      index.grid_extent[1],
      index.grid_extent[2],
      index.coarse_scale,
      static_cast<std::int32_t>(index.voxel_pointers.size()),
      static_cast<std::int32_t>(index.voxel_plates.size()),
      0};  // no vertex-plate list (the toolkit's dskmi2 without MAKVTL)
  integers->put(head, kType2FixedIntegers);
  std::vector<std::int32_t> corners(3 * std::min<std::int64_t>(np, 1 << 16));
  for (std::int64_t first = 0; first < np; first += 1 << 16) {
    const std::int64_t n = std::min<std::int64_t>(np - first, 1 << 16);
    for (std::int64_t p = 0; p < n; ++p)
      for (int c = 0; c < 3; ++c)
        corners[3 * p + c] = static_cast<std::int32_t>(m.plates[first + p][c] + 1);
    integers->put(corners.data(), 3 * n);
  }
  integers->put(index.voxel_pointers);
  integers->put(index.voxel_plates);
  const std::vector<std::int32_t> no_vertex_lists(nv, -1);
  integers->put(no_vertex_lists);
  integers->put(index.coarse_pointers);
}

// The type 2 double component: the DSK descriptor (latitudinal, the radii the plates span), the
// index doubles, the vertices (km).
void put_type2_doubles(const DskPlateModel& m, const std::vector<Eigen::Vector3d>& km,
                       const DskSpatialIndex& index, const DskWriteOptions& options,
                       AreaWriter* doubles) {
  double r_min = std::numeric_limits<double>::infinity(), r_max = 0.0;
  for (const auto& p : m.plates) {
    r_min = std::min(r_min, distance_to_origin(km[p[0]], km[p[1]], km[p[2]]));
    for (int c = 0; c < 3; ++c) r_max = std::max(r_max, km[p[c]].norm());
  }
  double dsk[kDskDescriptorSize] = {};
  dsk[0] = m.surface_id;
  dsk[1] = m.center_id;
  dsk[2] = options.data_class;
  dsk[3] = kDataType;
  dsk[4] = m.frame_id;
  dsk[5] = kLatitudinal;  // 10 coordinate parameters follow, unused (zero) for latitudinal
  dsk[16] = -kPi;
  dsk[17] = kPi;
  dsk[18] = -kPi / 2;
  dsk[19] = kPi / 2;
  dsk[20] = r_min;
  dsk[21] = r_max;
  dsk[22] = options.start_et;
  dsk[23] = options.stop_et;
  doubles->put(dsk, kDskDescriptorSize);
  doubles->put(index.vertex_bounds_km.data(), 6);
  doubles->put(index.voxel_origin_km.data(), 3);
  doubles->put_one(index.voxel_size_km);
  static_assert(sizeof(Eigen::Vector3d) == 3 * sizeof(double));
  doubles->put(km[0].data(), 3 * km.size());
}

// Segment s: its DLA descriptor (linked to the previous and, unless last, the next), then its
// integer and double components.
void put_segment(const DskPlateModel& m, std::size_t s, bool last, const DskWriteOptions& options,
                 SegmentChain* chain, AreaWriter* integers, AreaWriter* doubles) {
  const std::int64_t nv = static_cast<std::int64_t>(m.vertices_m.size());
  const std::int64_t np = static_cast<std::int64_t>(m.plates.size());
  std::vector<Eigen::Vector3d> km(nv);
  for (std::int64_t v = 0; v < nv; ++v)
    for (int k = 0; k < 3; ++k) km[v][k] = km_for_metres(m.vertices_m[v][k]);
  const DskSpatialIndex index = make_dsk_index(km, m.plates, options.index);
  const std::int64_t int_size = kType2FixedIntegers + 3 * np +
                                static_cast<std::int64_t>(index.voxel_pointers.size()) +
                                static_cast<std::int64_t>(index.voxel_plates.size()) + nv +
                                static_cast<std::int64_t>(index.coarse_pointers.size());
  const std::int64_t double_size = kDskDescriptorSize + kType2FixedDoubles + 3 * nv;
  const std::int64_t descriptor = chain->descriptor;
  const std::int64_t next = !last ? descriptor + kDlaDescriptorSize + int_size : -1;
  if (descriptor + kDlaDescriptorSize + int_size > std::numeric_limits<std::int32_t>::max())
    throw std::invalid_argument("write_dsk: integer addresses overflow 32 bits at segment " +
                                std::to_string(s));
  const std::int32_t dla[kDlaDescriptorSize] = {
      static_cast<std::int32_t>(chain->previous),
      static_cast<std::int32_t>(next),
      static_cast<std::int32_t>(descriptor + kDlaDescriptorSize - 1),
      static_cast<std::int32_t>(int_size),
      static_cast<std::int32_t>(chain->double_base),
      static_cast<std::int32_t>(double_size),
      0,
      0};
  integers->put(dla, kDlaDescriptorSize);
  put_type2_integers(m, index, integers);
  put_type2_doubles(m, km, index, options, doubles);
  chain->previous = descriptor;
  chain->descriptor = descriptor + kDlaDescriptorSize + int_size;
  chain->double_base += double_size;
}

// The directory record (one cluster of doubles, one of integers) and the file record (ID word,
// internal name, binary format, FTP string).
void put_file_and_directory_records(std::fstream* out, const DskWriteOptions& options, bool swap,
                                    std::int64_t double_words, std::int64_t double_records,
                                    std::int64_t integer_words, std::int64_t integer_records) {
  std::int32_t dir[kIntegersPerRecord] = {};
  dir[4] = 1;
  dir[5] = static_cast<std::int32_t>(double_words);
  dir[6] = 1;
  dir[7] = static_cast<std::int32_t>(integer_words);
  dir[8] = 2;  // the first cluster holds doubles, the next (positive count) integers
  dir[9] = static_cast<std::int32_t>(double_records);
  dir[10] = static_cast<std::int32_t>(integer_records);
  AreaWriter directory(out, kRecordBytes, swap);
  directory.put(dir, kIntegersPerRecord);
  unsigned char record[kRecordBytes] = {};
  std::memcpy(record, "DAS/DSK ", 8);
  for (std::size_t k = 0; k < 60; ++k)
    record[8 + k] = k < options.internal_name.size() ? options.internal_name[k] : ' ';
  std::memcpy(record + 84, options.big_endian ? "BIG-IEEE" : "LTL-IEEE", 8);
  std::memcpy(record + kFtpOffset, kFtp, sizeof kFtp - 1);
  out->seekp(0);
  out->write(reinterpret_cast<const char*>(record), kRecordBytes);
}

}  // namespace

void write_dsk(const std::string& path, const std::vector<DskPlateModel>& segments,
               const DskWriteOptions& options) {
  throw_if_invalid("DskWriteOptions", options.validate());
  const std::int64_t double_words = check_segments(segments);
  const std::int64_t double_records = records_for(double_words, kDoublesPerRecord);
  const std::int64_t double_first_byte = 2 * kRecordBytes;
  const std::int64_t integer_first_byte = double_first_byte + double_records * kRecordBytes;
  const bool swap = options.big_endian == host_is_little();

  const std::string tmp = temporary_path_for(path);
  try {
    std::fstream out(tmp, std::ios::binary | std::ios::in | std::ios::out | std::ios::trunc);
    if (!out) throw InputError(path, "", "cannot write the DSK file");
    AreaWriter doubles(&out, double_first_byte, swap);
    AreaWriter integers(&out, integer_first_byte, swap);
    integers.put_one(kDlaFormatVersion);
    integers.put_one(static_cast<std::int32_t>(kDlaHeaderSize + 1));
    integers.put_one(std::int32_t{0});  // the last descriptor: patched below
    SegmentChain chain;
    for (std::size_t s = 0; s < segments.size(); ++s) {
      put_segment(segments[s], s, s + 1 == segments.size(), options, &chain, &integers, &doubles);
    }
    const std::int64_t integer_words = (integers.next_byte() - integer_first_byte) / 4;
    const std::int64_t integer_records = records_for(integer_words, kIntegersPerRecord);
    // Zero the unused ends of the last double and integer records.
    const std::vector<double> zeros(kDoublesPerRecord, 0.0);
    doubles.put(zeros.data(), double_records * kDoublesPerRecord - double_words);
    const std::vector<std::int32_t> izeros(kIntegersPerRecord, 0);
    integers.put(izeros.data(), integer_records * kIntegersPerRecord - integer_words);
    AreaWriter last(&out, integer_first_byte + 8, swap);
    last.put_one(static_cast<std::int32_t>(chain.previous));
    put_file_and_directory_records(&out, options, swap, double_words, double_records, integer_words,
                                   integer_records);
    out.flush();
    if (!out) throw InputError(path, "", "writing the DSK file failed (disk full?)");
    out.close();
    commit_temporary(tmp, path);
  } catch (...) {
    std::remove(tmp.c_str());
    throw;
  }
}

}  // namespace xcal::lidar::spice
