// The one thing the ray-traced model needs from a terrain model: rays against the surface, in the
// shape-model (A) frame, metres, unscaled. dtm::RayScene implements it with Embree (double
// refinement), dtm::CgalReference with CGAL; tests may implement analytic surfaces.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>

namespace xcal::lidar {

struct SurfaceHit {
  double distance_m = 0.0;                             ///< along the unit direction
  Eigen::Vector3d point_A = Eigen::Vector3d::Zero();   ///< origin + distance * direction
  Eigen::Vector3d normal_A = Eigen::Vector3d::Zero();  ///< unit, outward (facet normal)
  int mesh = -1;                                       ///< index in priority order
  std::uint32_t facet = 0;                             ///< facet index in that mesh
};

/// Thread-safe for concurrent const calls.
class SurfaceIntersector {
 public:
  virtual ~SurfaceIntersector() = default;
  /// First hit along origin + s * direction_A, s > 0 (direction unit). Meshes are searched in
  /// priority order: the first mesh that the ray hits wins, wherever the others are hit.
  /// Returns false on a miss.
  virtual bool intersect(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                         SurfaceHit* hit) const = 0;
  /// The hit of the ray with the plane of one known facet (double precision), used to refine a
  /// light-time iteration without a new cast. Returns false when the ray leaves that facet
  /// (by more than a tiny tolerance) or is parallel to it; the caller then casts again.
  virtual bool intersect_facet(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                               int mesh, std::uint32_t facet, SurfaceHit* hit) const = 0;
  /// intersect() for the n rays (origins_A[i], directions_A[i]), one thread: hits[i] and
  /// hit_flags[i] (1 on a hit, else 0). An implementation may trace the rays together (Embree
  /// ray streams), so callers pass rays in acquisition order, where neighbours are alike; each
  /// result is still what intersect() gives for that ray, up to which facet wins a ray that meets
  /// an edge or vertex exactly (the same point and distance). The default loops over intersect().
  virtual void intersect_block(std::size_t n, const Eigen::Vector3d* origins_A,
                               const Eigen::Vector3d* directions_A, SurfaceHit* hits,
                               char* hit_flags) const {
    for (std::size_t i = 0; i < n; ++i)
      hit_flags[i] = intersect(origins_A[i], directions_A[i], &hits[i]) ? 1 : 0;
  }
};

}  // namespace xcal::lidar
