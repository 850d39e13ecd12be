// The one thing the ray-traced model needs from a terrain model: rays against the surface, in the
// shape-model (A) frame, metres, unscaled. dtm::RayScene implements it with Embree (double
// refinement), dtm::CgalReference with CGAL; tests may implement analytic surfaces.
#pragma once

#include <cstdint>

#include <Eigen/Core>

namespace xcal::lidar {

struct SurfaceHit {
  double distance_m = 0.0;                              ///< along the unit direction
  Eigen::Vector3d point_A = Eigen::Vector3d::Zero();    ///< origin + distance * direction
  Eigen::Vector3d normal_A = Eigen::Vector3d::Zero();   ///< unit, outward (facet normal)
  int mesh = -1;                                        ///< index in priority order
  std::uint32_t facet = 0;                              ///< facet index in that mesh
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
  virtual bool intersect_facet(const Eigen::Vector3d& origin_A,
                               const Eigen::Vector3d& direction_A, int mesh, std::uint32_t facet,
                               SurfaceHit* hit) const = 0;
};

}  // namespace xcal::lidar
