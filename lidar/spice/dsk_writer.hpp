// A DSK writer: DAS files (`DAS/DSK`) holding DSK type 2 (triangular plate model) segments with
// the spatial index the format requires (voxel grid, coarse grid, voxel-plate lists), laid out as
// NAIF's DSK Required Reading and dsk02 describe so that the toolkit's dskx02 and sincpt can use
// them. For `xcal simulate --spice` and the benchmark's large shape models.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "lidar/spice/dsk.hpp"

namespace xcal::lidar::spice {

/// The toolkit's capacity limits for one type 2 segment (dsk02): a larger model must be split
/// into several segments.
constexpr std::int64_t kDskMaxVertices = 16000002;
constexpr std::int64_t kDskMaxPlates = 2 * (kDskMaxVertices - 2);
constexpr std::int64_t kDskMaxVoxels = 100000000;
constexpr std::int64_t kDskMaxCoarseVoxels = 100000;

/// How the spatial index is sized (dskmi2's FINSCL and CORSCL): a voxel's edge is
/// `fine_scale` times the plates' mean extent, a coarse voxel holds coarse_scale^3 voxels. When
/// the grid would exceed the toolkit's voxel or coarse-voxel limits, the writer raises the
/// coarse scale first, then the fine scale, until it fits (both stay as given when they fit).
struct DskIndexOptions {
  double fine_scale = 5.0;
  int coarse_scale = 4;
  /// One message per broken rule: fine_scale > 0 and finite, coarse_scale >= 1.
  std::vector<std::string> validate() const;
};

struct DskWriteOptions {
  std::string internal_name = "xcal";  ///< the DAS file record's internal file name (60 chars)
  bool big_endian = false;             ///< BIG-IEEE instead of LTL-IEEE
  /// Data class of every segment: 1 a single-valued surface (every ray from the centre crosses
  /// it once), 2 a general surface.
  int data_class = 2;
  double start_et = -1.57788e9;  ///< coverage (TDB seconds past J2000): +-50 Julian years
  double stop_et = 1.57788e9;
  DskIndexOptions index;
  /// One message per broken rule (and the index's), each naming its field.
  std::vector<std::string> validate() const;
};

/// A type 2 segment's spatial index, as the toolkit's dskmi2 builds it (addresses 1-based, the
/// arrays as they are stored in the segment).
struct DskSpatialIndex {
  std::array<double, 6> vertex_bounds_km{};  ///< x min, x max, y min, y max, z min, z max
  Eigen::Vector3d voxel_origin_km = Eigen::Vector3d::Zero();
  double voxel_size_km = 0.0;
  std::array<std::int32_t, 3> grid_extent{};  ///< voxels along x, y, z
  std::int32_t coarse_scale = 1;
  /// Per non-empty coarse voxel, coarse_scale^3 entries (x fastest): -1 for an empty voxel,
  /// else the address in voxel_plates of the voxel's plate count, its plates (1-based) following.
  std::vector<std::int32_t> voxel_pointers;
  std::vector<std::int32_t> voxel_plates;
  /// Per coarse voxel (x fastest): 0 when empty, else the address in voxel_pointers of its block.
  std::vector<std::int32_t> coarse_pointers;
};

/// The spatial index of `plates` (0-based) over `vertices_km`: every plate is listed in each
/// voxel its bounding box, grown by a thousandth of a voxel, touches. Throws
/// std::invalid_argument for invalid options, no plates, a plate naming no vertex, or a grid that
/// cannot fit the toolkit's limits.
DskSpatialIndex make_dsk_index(const std::vector<Eigen::Vector3d>& vertices_km,
                               const std::vector<std::array<std::uint32_t, 3>>& plates,
                               const DskIndexOptions& options = {});

/// The km value whose product with 1000 is `metres` exactly when one exists (the reader's
/// conversion), else metres / 1000: so a model read, written and read again keeps its metres.
double km_for_metres(double metres);

/// `model` as DSK segments of at most `max_plates` plates and `max_vertices` vertices each:
/// itself when it fits, else its plates in order, a new segment begun when the next plate would
/// pass either limit; each segment holds the vertices its plates use (in order of first use;
/// vertices on a cut appear in both segments).
std::vector<DskPlateModel> split_dsk_segments(DskPlateModel model,
                                              std::int64_t max_plates = kDskMaxPlates,
                                              std::int64_t max_vertices = kDskMaxVertices);

/// Writes `segments` (vertices in metres, as read_dsk gives them; ids and frame from each) as a
/// DSK file of type 2 segments in this order. Throws std::invalid_argument for invalid options,
/// a segment beyond
/// the toolkit's limits (kDskMaxPlates, kDskMaxVertices) or one without plates, naming it, and
/// lidar::InputError when the file cannot be written. Whole-or-nothing (temporary + rename).
void write_dsk(const std::string& path, const std::vector<DskPlateModel>& segments,
               const DskWriteOptions& options = {});

}  // namespace xcal::lidar::spice
