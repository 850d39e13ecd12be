// The double-precision reference ray tracer: a CGAL AABB tree (Simple_cartesian<double>) per
// mesh, first intersection along the ray, the same priority semantics as RayScene. Slow; for
// tests and as the benchmark peer.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <vector>

#include "dtm/mesh.hpp"
#include "lidar/surface.hpp"

namespace xcal::dtm {

/// Thread-safe for concurrent const calls (trees are built in the constructor).
class CgalReference final : public lidar::SurfaceIntersector {
 public:
  /// Meshes in priority order. Throws std::invalid_argument on an empty list or a facet index
  /// out of range.
  explicit CgalReference(std::vector<TriangleMesh> meshes);
  ~CgalReference() override;
  CgalReference(const CgalReference&) = delete;
  CgalReference& operator=(const CgalReference&) = delete;

  bool intersect(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                 lidar::SurfaceHit* hit) const override;
  bool intersect_facet(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                       int mesh, std::uint32_t facet, lidar::SurfaceHit* hit) const override;

  std::size_t num_meshes() const;
  const TriangleMesh& mesh(int index) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace xcal::dtm
