// A triangle mesh in metres (double vertices, 32-bit facets), the unit every DTM routine shares.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>  // cross(), AlignedBox: every mesh routine uses them
#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace xcal::dtm {

struct TriangleMesh {
  std::vector<Eigen::Vector3d> vertices_m;           ///< A frame, metres
  std::vector<std::array<std::uint32_t, 3>> facets;  ///< counter-clockwise from outside
  std::string source;                                ///< file it was read from, if any
  /// Bookkeeping of the readers and weld_vertices (dtm/mesh_checks.hpp): vertices merged into an
  /// earlier vertex at exactly the same position, and facets dropped because two of their
  /// corners were the same vertex (in the file, or after welding).
  std::size_t welded_vertices = 0;
  std::size_t dropped_facets = 0;

  std::size_t num_vertices() const { return vertices_m.size(); }
  std::size_t num_facets() const { return facets.size(); }
};

}  // namespace xcal::dtm
