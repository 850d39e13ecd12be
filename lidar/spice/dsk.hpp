// DSK type 2 (triangular plate model) segments of DAS files (NAIF "DAS" and "DSK Required
// Reading"): plates and vertices, in metres in the segment's body-fixed frame.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace xcal::lidar::spice {

struct DskPlateModel {
  int surface_id = 0;
  int center_id = 0;                                 ///< the body
  int frame_id = 0;                                  ///< body-fixed frame the vertices are given in
  std::vector<Eigen::Vector3d> vertices_m;           ///< km in the file, metres here
  std::vector<std::array<std::uint32_t, 3>> plates;  ///< 0-based vertex indices
  std::string file;
  int segment = 0;  ///< 0-based segment index in the file
};

/// Every segment of a DSK file. Throws lidar::InputError naming the file and the record, byte
/// or segment for a truncated file, a wrong ID word, an unsupported binary format, a segment of a
/// type other than 2, or plates that index no vertex.
std::vector<DskPlateModel> read_dsk(const std::string& path);
/// Every segment's plates in one model, as read_dsk reads them but straight into the joined
/// arrays (a segment's vertex indices shifted past the earlier segments' vertices; ids and frame
/// the first segment's; `segment` 0). The shape-model reader's entry (dtm::read_mesh).
DskPlateModel read_dsk_joined(const std::string& path);
/// As read_dsk, from bytes in memory (the fuzzer's entry).
std::vector<DskPlateModel> parse_dsk(const std::vector<unsigned char>& bytes,
                                     const std::string& path);

}  // namespace xcal::lidar::spice
