// Topology and geometry checks of a triangle mesh (closed, consistently and outward oriented,
// volume and area) and exact-position vertex welding.
#pragma once

#include <cstddef>
#include <string>

#include "dtm/mesh.hpp"

namespace xcal::dtm {

struct MeshReport {
  std::size_t welded_vertices = 0;     ///< from the mesh's bookkeeping (reader, weld_vertices)
  std::size_t dropped_facets = 0;      ///< from the mesh's bookkeeping (reader, weld_vertices)
  std::size_t boundary_edges = 0;      ///< edges used by exactly one facet
  std::size_t non_manifold_edges = 0;  ///< edges used by three or more facets
  std::size_t misoriented_edges = 0;   ///< two-facet edges traversed the same way by both
  std::size_t unreferenced_vertices = 0;
  bool closed = false;     ///< no boundary and no non-manifold edge (and at least one facet)
  bool outward = false;    ///< closed, consistently oriented and volume_m3 > 0
  double volume_m3 = 0.0;  ///< signed (divergence theorem); positive when facets face outward
  double area_m2 = 0.0;
  std::string message;  ///< one line summary, e.g. "closed, outward, 12288 facets"
};

/// Edges are keyed by vertex index (weld first if the mesh may hold seam duplicates).
MeshReport check_mesh(const TriangleMesh& mesh);

/// Merges vertices at exactly the same position (-0 equals +0) into the first of them, remaps
/// the facets, drops facets with a repeated corner, and adds both counts to the mesh's
/// bookkeeping. Vertex order of the survivors is kept. Returns the number of vertices removed.
std::size_t weld_vertices(TriangleMesh* mesh);

}  // namespace xcal::dtm
