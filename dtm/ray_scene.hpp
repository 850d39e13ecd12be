// The production ray tracer: one Embree scene per mesh (priority order), float geometry relative
// to a mesh-local centre, every hit refined in double precision on the hit triangle so that the
// distance is exact to double rounding. See docs/dtm.md.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <memory>
#include <string>
#include <vector>

#include "dtm/mesh.hpp"
#include "lidar/surface.hpp"

namespace xcal::dtm {

/// Upper bound of RaySceneOptions::facet_copy_max_facets (4.8 GB of facet copies): a larger
/// value is more likely a typo than a plan.
inline constexpr std::size_t kMaxFacetCopyFacets = 50'000'000;

struct RaySceneOptions {
  /// Meshes with more facets than this are built with RTC_SCENE_FLAG_COMPACT (about half the
  /// memory, somewhat slower rays), so that a 40-million-facet global model fits.
  std::size_t compact_above_facets = 8'000'000;
  /// Barycentric slack of intersect_facet: the ray may leave the facet by this much (in units
  /// of the barycentric coordinates) and still count as on it.
  double facet_tolerance = 1e-9;
  /// Meshes with at most this many facets get a facet-major double copy of each facet's corner,
  /// edges and unit normal (96 bytes per facet, 768 MB at the default), read by the refinement
  /// and intersect_facet instead of the indexed mesh (two adjacent cache lines instead of four
  /// random loads); larger meshes use the indexed mesh, so that a 40-million-facet global model
  /// stays within memory. Results are bitwise the same either way. 0 turns the copy off.
  std::size_t facet_copy_max_facets = 8'000'000;
  std::vector<std::string> validate() const;
};

/// Thread-safe for concurrent const calls. Not copyable (owns the Embree device and scenes).
class RayScene final : public lidar::SurfaceIntersector {
 public:
  /// Meshes in priority order (moved in and kept for the double refinement). Throws
  /// std::invalid_argument on an empty list, an empty mesh, a facet index out of range, a
  /// non-finite vertex or invalid options; std::runtime_error when Embree fails.
  explicit RayScene(std::vector<TriangleMesh> meshes, const RaySceneOptions& options = {});
  ~RayScene() override;
  RayScene(const RayScene&) = delete;
  RayScene& operator=(const RayScene&) = delete;

  bool intersect(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                 lidar::SurfaceHit* hit) const override;
  bool intersect_facet(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                       int mesh, std::uint32_t facet, lidar::SurfaceHit* hit) const override;

  /// Ray streams: the rays go to Embree in blocks of 256 (coherent mode for a narrow beam such
  /// as a flash frame), each result refined exactly as intersect() refines it.
  void intersect_block(std::size_t n, const Eigen::Vector3d* origins_A,
                       const Eigen::Vector3d* directions_A, lidar::SurfaceHit* hits,
                       char* hit_flags) const override;

  /// intersect_block() over many rays in parallel (TBB), in fixed blocks of 256 consecutive rays:
  /// results do not depend on the thread count.
  /// hits and hit_flags are resized to origins.size(); (*hit_flags)[i] is 1 on a hit.
  void intersect_many(const std::vector<Eigen::Vector3d>& origins_A,
                      const std::vector<Eigen::Vector3d>& directions_A,
                      std::vector<lidar::SurfaceHit>* hits, std::vector<char>* hit_flags) const;

  std::size_t num_meshes() const;
  const TriangleMesh& mesh(int index) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The hit of a ray with the plane of triangle (a, b, c) in double precision (Moller and
/// Trumbore 1997). Returns false when the ray is parallel to the plane. barycentric_uv are the
/// weights of b and c; the hit is inside the triangle when u >= 0, v >= 0, u + v <= 1.
bool intersect_triangle_plane(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                              const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                              const Eigen::Vector3d& c, double* distance,
                              Eigen::Vector2d* barycentric_uv);

}  // namespace xcal::dtm
