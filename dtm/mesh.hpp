// A triangle mesh in metres (double vertices, 32-bit facets), the unit every DTM routine shares.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace xcal::dtm {

struct TriangleMesh {
  std::vector<Eigen::Vector3d> vertices_m;                 ///< A frame, metres
  std::vector<std::array<std::uint32_t, 3>> facets;        ///< counter-clockwise from outside
  std::string source;                                      ///< file it was read from, if any

  std::size_t num_vertices() const { return vertices_m.size(); }
  std::size_t num_facets() const { return facets.size(); }
};

}  // namespace xcal::dtm
