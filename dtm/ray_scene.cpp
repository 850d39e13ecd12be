// RayScene: Embree 3 (float) finds the facet, double precision (Moller-Trumbore with the double
// ray origin) gives the distance. When the float hit lands on a neighbour of the true
// facet (float vertices and origins are off by ~1e-5 m at 1 km), the facets around the hit
// facet's corners are tried in double and the one the ray really crosses is returned.
#include "dtm/ray_scene.hpp"

#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

namespace xcal::dtm {

namespace {

/// Moller and Trumbore (1997), "Fast, minimum storage ray-triangle intersection", eqs. 4-5, on
/// the corner a and the edges e1 = b - a, e2 = c - a. The one implementation of the arithmetic,
/// so that the facet copies (edges stored) and the indexed path (edges computed) give the same
/// bits.
inline bool plane_hit_from_edges(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                                 const Eigen::Vector3d& a, const Eigen::Vector3d& e1,
                                 const Eigen::Vector3d& e2, double* distance,
                                 Eigen::Vector2d* barycentric_uv) {
  const Eigen::Vector3d p = direction.cross(e2);
  const double det = e1.dot(p);
  if (!(std::abs(det) > 0.0) || !std::isfinite(det)) return false;
  const double inv = 1.0 / det;
  const Eigen::Vector3d s = origin - a;
  const Eigen::Vector3d q = s.cross(e1);
  *distance = e2.dot(q) * inv;
  (*barycentric_uv) << s.dot(p) * inv, direction.dot(q) * inv;
  return std::isfinite(*distance);
}

}  // namespace

bool intersect_triangle_plane(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                              const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                              const Eigen::Vector3d& c, double* distance,
                              Eigen::Vector2d* barycentric_uv) {
  const Eigen::Vector3d e1 = b - a, e2 = c - a;
  return plane_hit_from_edges(origin, direction, a, e1, e2, distance, barycentric_uv);
}

namespace {

/// How far (in barycentric units) a point is outside the triangle; <= 0 inside.
double outside_by(const Eigen::Vector2d& uv) {
  return std::max({-uv.x(), -uv.y(), uv.x() + uv.y() - 1.0});
}

/// What the refinement reads of one facet, in double and in one place: the indexed mesh costs a
/// facet load then three random vertex loads, all cold after Embree's traversal (its BVH leaves
/// hold their own float copies); a record is two adjacent cache lines (96 bytes, 32-aligned).
/// The values are the ones the indexed path computes (corner, edges by the same subtraction,
/// normal by the same cross product and norm), so both paths give the same bits.
struct alignas(32) FacetRecord {
  Eigen::Vector3d a_m;          // corner 0
  Eigen::Vector3d e1_m;         // corner 1 - corner 0
  Eigen::Vector3d e2_m;         // corner 2 - corner 0
  Eigen::Vector3d unit_normal;  // e1 x e2 / |e1 x e2|; zero for a degenerate facet
};
static_assert(sizeof(FacetRecord) == 96);

/// e1 x e2 normalised as the refinement always did it (zero when the cross product is zero).
Eigen::Vector3d unit_normal_from_edges(const Eigen::Vector3d& e1, const Eigen::Vector3d& e2) {
  const Eigen::Vector3d n = e1.cross(e2);
  const double nn = n.norm();
  return nn > 0.0 ? Eigen::Vector3d(n / nn) : Eigen::Vector3d::Zero();
}

/// The 13 directions of a 26-sided discrete oriented polytope (axes, face and body diagonals of
/// a cube, unit): a bound that hugs a roundish body far closer than its sphere or box.
const std::array<Eigen::Vector3d, 13>& kDopDirections() {
  static const std::array<Eigen::Vector3d, 13> dirs = [] {
    std::array<Eigen::Vector3d, 13> d;
    int n = 0;
    for (int x = -1; x <= 1; ++x)
      for (int y = -1; y <= 1; ++y)
        for (int z = -1; z <= 1; ++z) {
          const int first = x != 0 ? x : (y != 0 ? y : z);  // one of each +- pair
          if (first > 0) d[n++] = Eigen::Vector3d(x, y, z).normalized();
        }
    return d;
  }();
  return dirs;
}

/// Embree intersection filter that accepts every candidate hit and prefetches its facet's
/// entry of an array of T (the facet records, else the index triples): the refinement's first
/// load is a cache miss (the records are not what Embree's traversal reads), and Embree names
/// the facet only when rtcIntersect1 returns, while the first candidate is known partway through
/// the traversal, which then hides part of the miss. It pays where the records do not fit in
/// the cache (docs/performance.md, ray tracing).
/// The cache lines of one entry (its first and last byte).
template <typename T>
void prefetch_entry(const T* entry) {
  const char* p = reinterpret_cast<const char*>(entry);
  __builtin_prefetch(p);
  __builtin_prefetch(p + sizeof(T) - 1);
}

template <typename T>
void prefetch_candidate(const RTCFilterFunctionNArguments* args) {
  const T* entries = static_cast<const T*>(args->geometryUserPtr);
  for (unsigned i = 0; i < args->N; ++i)
    if (args->valid[i] != 0) prefetch_entry(entries + RTCHitN_primID(args->hit, args->N, i));
}

/// An Embree ray from origin_rel (relative to the mesh's centre) along direction, from tnear
/// to infinity, with no hit yet: single rays and streams fill theirs alike.
void fill_ray(const Eigen::Vector3d& origin_rel, const Eigen::Vector3d& direction, float tnear,
              RTCRayHit* rh) {
  rh->ray.org_x = static_cast<float>(origin_rel.x());
  rh->ray.org_y = static_cast<float>(origin_rel.y());
  rh->ray.org_z = static_cast<float>(origin_rel.z());
  rh->ray.dir_x = static_cast<float>(direction.x());
  rh->ray.dir_y = static_cast<float>(direction.y());
  rh->ray.dir_z = static_cast<float>(direction.z());
  rh->ray.tnear = tnear;
  rh->ray.tfar = std::numeric_limits<float>::infinity();
  rh->ray.time = 0.0f;
  rh->ray.mask = 0xFFFFFFFFu;
  rh->ray.id = 0;
  rh->ray.flags = 0;
  rh->hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
}

struct MeshScene {
  RTCScene scene = nullptr;
  Eigen::Vector3d centre_m = Eigen::Vector3d::Zero();
  // Bounds of the mesh about centre_m, for clear_of_mesh: the largest vertex distance, and the
  // vertex extent along each of the 13 k-DOP directions (kDopDirections).
  double radius_m = 0.0;
  std::array<double, 13> dop_lo_m{}, dop_hi_m{};
  std::vector<float> vertices_f;  // relative to centre_m, padded for Embree's 16-byte loads
  // Facets around each vertex (compressed rows), for the neighbour search of the refinement.
  std::vector<std::uint32_t> vertex_facet_begin;
  std::vector<std::uint32_t> vertex_facets;
  // One per facet when the mesh has at most RaySceneOptions::facet_copy_max_facets facets, else
  // empty (the indexed mesh is read).
  std::vector<FacetRecord> records;
  // prefetch_candidate for this mesh's layout, run as the context filter of single rays only.
  RTCFilterFunctionN prefetch = nullptr;
};

}  // namespace

std::vector<std::string> RaySceneOptions::validate() const {
  std::vector<std::string> errors;
  if (!(facet_tolerance >= 0.0 && facet_tolerance < 0.1))
    errors.push_back("facet_tolerance = " + std::to_string(facet_tolerance) +
                     ": must be in [0, 0.1)");
  if (facet_copy_max_facets > kMaxFacetCopyFacets)
    errors.push_back("facet_copy_max_facets = " + std::to_string(facet_copy_max_facets) +
                     ": must be at most " + std::to_string(kMaxFacetCopyFacets) +
                     " (96 bytes per facet)");
  return errors;
}

struct RayScene::Impl {
  RaySceneOptions options;
  RTCDevice device = nullptr;
  std::vector<TriangleMesh> meshes;
  std::vector<MeshScene> scenes;

  ~Impl() {
    for (auto& s : scenes)
      if (s.scene != nullptr) rtcReleaseScene(s.scene);
    if (device != nullptr) rtcReleaseDevice(device);
  }

  void check_device(const char* what) const {
    const RTCError e = rtcGetDeviceError(device);
    if (e != RTC_ERROR_NONE)
      throw std::runtime_error(std::string("RayScene: Embree error ") + std::to_string(e) + " in " +
                               what);
  }

  /// The refined hit on mesh m for a ray whose Embree hit is facet f at float distance t_f.
  /// Returns false only when the double distance is not positive for every candidate.
  bool refine(int m, std::uint32_t f, double t_f, const Eigen::Vector3d& o,
              const Eigen::Vector3d& d, lidar::SurfaceHit* hit, double* outside) const {
    const TriangleMesh& mesh = meshes[m];
    const MeshScene& ms = scenes[m];
    auto plane_hit = [&](std::uint32_t facet, double* t, double* out) {
      Eigen::Vector2d uv;
      if (!ms.records.empty()) {
        const FacetRecord& r = ms.records[facet];
        if (!plane_hit_from_edges(o, d, r.a_m, r.e1_m, r.e2_m, t, &uv)) return false;
      } else {
        const auto& tri = mesh.facets[facet];
        if (!intersect_triangle_plane(o, d, mesh.vertices_m[tri[0]], mesh.vertices_m[tri[1]],
                                      mesh.vertices_m[tri[2]], t, &uv))
          return false;
      }
      *out = outside_by(uv);
      return true;
    };
    double best_t = 0.0, best_out = std::numeric_limits<double>::infinity();
    std::uint32_t best = f;
    bool found = false;
    double t = 0.0, out = 0.0;
    if (plane_hit(f, &t, &out) && t > 0.0) {
      best_t = t;
      best_out = out;
      found = true;
    }
    if (!found || best_out > 0.0) {
      // The true crossing is on a facet sharing a corner with f, at about the float distance
      // (Embree's error is ~1e-7 of the coordinates; the window is far wider, and far narrower
      // than the distance to any other crossing of a corner's facets, such as the far side of
      // a small body seen through a vertex). Nearest containing facet wins; failing that, the
      // one the ray misses by the least.
      const double window = 1e-3 + 1e-5 * std::abs(t_f);
      for (std::uint32_t corner : mesh.facets[f]) {
        for (std::uint32_t k = ms.vertex_facet_begin[corner]; k < ms.vertex_facet_begin[corner + 1];
             ++k) {
          const std::uint32_t g = ms.vertex_facets[k];
          if (g == f || !plane_hit(g, &t, &out) || !(t > 0.0) || std::abs(t - t_f) > window)
            continue;
          const bool inside = out <= 0.0, best_inside = best_out <= 0.0;
          const bool better = !found || (inside && !best_inside) ||
                              (inside && best_inside && t < best_t) ||
                              (!inside && !best_inside && out < best_out);
          if (better) {
            best = g;
            best_t = t;
            best_out = out;
            found = true;
          }
        }
      }
    }
    if (!found) return false;
    *outside = best_out;
    if (!ms.records.empty()) {
      hit->normal_A = ms.records[best].unit_normal;
    } else {
      const auto& tri = mesh.facets[best];
      const Eigen::Vector3d& a = mesh.vertices_m[tri[0]];
      const Eigen::Vector3d e1 = mesh.vertices_m[tri[1]] - a, e2 = mesh.vertices_m[tri[2]] - a;
      hit->normal_A = unit_normal_from_edges(e1, e2);
    }
    hit->distance_m = best_t;
    hit->point_A = o + best_t * d;
    hit->mesh = m;
    hit->facet = best;
    return true;
  }

  /// One Embree ray from the double origin; false on a miss.
  bool embree_ray(const MeshScene& ms, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                  float tnear, std::uint32_t* facet, float* t) const {
    const Eigen::Vector3d rel = o - ms.centre_m;
    // rtcInitIntersectContext already sets RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT (it is 0):
    // Embree 3 reads the coherency flags only in its stream calls (rtcIntersect1M/NM), so none
    // are set here. The context and ray fill are a few stores.
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    context.filter = ms.prefetch;
    RTCRayHit rh;
    fill_ray(rel, d, tnear, &rh);
    rtcIntersect1(ms.scene, &context, &rh);
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return false;
    *facet = rh.hit.primID;
    *t = rh.ray.tfar;
    return true;
  }

  /// Embree's float test can let a ray aimed exactly at a vertex or along an edge slip through
  /// the facets around it (seen on icospheres even with RTC_SCENE_FLAG_ROBUST, which RayScene
  /// does not set): the ray then misses or hits a back face. In those two cases three rays turned
  /// by 1e-6 rad (about 1 mm at 1 km) around the original are traced; a front-face hit of one of
  /// them names a facet next to the true crossing, and the original ray is refined in double on
  /// that neighbourhood.
  bool recover(int m, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
               lidar::SurfaceHit* hit) const {
    const MeshScene& ms = scenes[m];
    const Eigen::Vector3d e1 = d.unitOrthogonal(), e2 = d.cross(e1);
    constexpr double kTurn = 1e-6;
    // The turn directions at 0, 120 and 240 degrees: six libm calls per recovery otherwise.
    static const std::array<Eigen::Vector2d, 3> kCosSin = [] {
      std::array<Eigen::Vector2d, 3> cs;
      for (int k = 0; k < 3; ++k) {
        const double a = 2.0 * M_PI * k / 3.0;
        cs[k] = Eigen::Vector2d(std::cos(a), std::sin(a));
      }
      return cs;
    }();
    bool found = false;
    for (int k = 0; k < 3; ++k) {
      const Eigen::Vector3d dk =
          (d + kTurn * (kCosSin[k].x() * e1 + kCosSin[k].y() * e2)).normalized();
      std::uint32_t facet;
      float t;
      if (!embree_ray(ms, o, dk, 0.0f, &facet, &t)) continue;
      lidar::SurfaceHit h;
      double out = 0.0;
      if (!refine(m, facet, t, o, d, &h, &out) || out > 1e-9 || h.normal_A.dot(d) >= 0.0) continue;
      if (!found || h.distance_m < hit->distance_m) *hit = h;
      found = true;
    }
    return found;
  }

  /// True when the ray passes so far outside the mesh's bounds (its sphere or its k-DOP) that
  /// none of the recovery's turned rays can reach a facet, so that recover() would return false:
  /// a missed ray is spared the three Embree casts (together about three raw rays). The turned
  /// rays leave the origin within 1e-6 rad of d (plus float rounding of direction and origin,
  /// ~2e-7 of the distances involved), so up to the sphere's far side they stay within 1e-4 rad
  /// x (distance to the centre + radius) + 1 cm of the ray (the 1 cm for the float vertices);
  /// the bounds are widened by that. Facets lie inside both bounds (convex hulls of their
  /// vertices).
  static bool clear_of_mesh(const MeshScene& ms, const Eigen::Vector3d& o,
                            const Eigen::Vector3d& d) {
    const double dd = d.squaredNorm();
    if (!(dd > 0.25 && dd < 4.0)) return false;  // far from unit: no shortcut, recover decides
    const Eigen::Vector3d w = ms.centre_m - o;
    const double margin_m = 1e-2 + 1e-4 * (w.norm() + ms.radius_m);
    const double along = std::max(0.0, w.dot(d) / dd);
    if ((w - along * d).norm() > ms.radius_m + margin_m) return true;
    // Slabs: the ray's parameter interval inside each widened slab, intersected with s >= 0.
    const auto& dirs = kDopDirections();
    double s_min = 0.0, s_max = std::numeric_limits<double>::infinity();
    for (int i = 0; i < 13; ++i) {
      const double at = -dirs[i].dot(w), rate = dirs[i].dot(d);
      const double lo = ms.dop_lo_m[i] - margin_m, hi = ms.dop_hi_m[i] + margin_m;
      if (rate == 0.0) {
        if (at < lo || at > hi) return true;
        continue;
      }
      double s0 = (lo - at) / rate, s1 = (hi - at) / rate;
      if (s0 > s1) std::swap(s0, s1);
      s_min = std::max(s_min, s0);
      s_max = std::min(s_max, s1);
      if (s_max < s_min) return true;
    }
    return false;
  }

  bool trace(int m, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
             lidar::SurfaceHit* hit) const {
    std::uint32_t facet = 0;
    float t = 0.0f;
    const bool embree_hit = embree_ray(scenes[m], o, d, 0.0f, &facet, &t);
    return trace_from(m, embree_hit, facet, t, o, d, hit);
  }

  /// trace() given the result of its first Embree cast (from tnear 0): the one place that turns
  /// Embree's answer into the refined hit, for single rays and for ray streams alike.
  bool trace_from(int m, bool embree_hit, std::uint32_t first_facet, float first_t,
                  const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                  lidar::SurfaceHit* hit) const {
    const MeshScene& ms = scenes[m];
    float tnear = 0.0f;
    // A float hit whose double distance is not positive (origin on the surface) is skipped by
    // tracing on from just beyond it.
    for (int attempt = 0; attempt < 4; ++attempt) {
      std::uint32_t facet = first_facet;
      float t = first_t;
      if (attempt > 0) embree_hit = embree_ray(ms, o, d, tnear, &facet, &t);
      if (!embree_hit) return attempt == 0 && !clear_of_mesh(ms, o, d) && recover(m, o, d, hit);
      double out = 0.0;
      if (refine(m, facet, t, o, d, hit, &out)) {
        if (hit->normal_A.dot(d) > 0.0) {
          // A back face first: either a vertex slip-through (recovered) or a ray that left the
          // body through this mesh, having crossed the surface elsewhere (a far-side tile in a
          // [[body.dtm]] list): then this mesh is not hit from outside, and the priority rule
          // moves on to the next mesh.
          lidar::SurfaceHit front;
          if (recover(m, o, d, &front) && front.distance_m < hit->distance_m) {
            *hit = front;
            return true;
          }
          return false;
        }
        return true;
      }
      tnear = std::nextafter(t, std::numeric_limits<float>::infinity()) * 1.000001f;
    }
    return false;
  }

  /// True when the rays form a narrow beam at the mesh: the spread of their origins plus their
  /// angular spread (chord) times the depth at which they meet it (the farthest origin's distance
  /// to the mesh's bounding sphere plus a quarter of its radius) is under half its radius. Embree's
  /// coherent stream mode then traces them as packets that share their BVH walk (several times
  /// single-ray speed on a flash frame); on incoherent rays that mode is slower than single
  /// rays, so those go through the incoherent stream (about single-ray speed). The threshold
  /// sits between a beam that gains and one that loses (docs/performance.md, ray tracing).
  static bool narrow_beam(const MeshScene& ms, const Eigen::Vector3d* o, const Eigen::Vector3d* d,
                          const std::uint32_t* index, std::size_t count) {
    const Eigen::Vector3d& o0 = o[index[0]];
    const Eigen::Vector3d& d0 = d[index[0]];
    double origin_spread2 = 0.0, chord2 = 0.0, far2 = 0.0;
    for (std::size_t j = 1; j < count; ++j) {
      origin_spread2 = std::max(origin_spread2, (o[index[j]] - o0).squaredNorm());
      chord2 = std::max(chord2, (d[index[j]] - d0).squaredNorm());
    }
    for (std::size_t j = 0; j < count; ++j)
      far2 = std::max(far2, (o[index[j]] - ms.centre_m).squaredNorm());
    const double near_m = std::max(0.0, std::sqrt(far2) - ms.radius_m) + ms.radius_m * 0.25;
    return std::sqrt(origin_spread2) + std::sqrt(chord2) * near_m < 0.5 * ms.radius_m;
  }

  /// The rays of one block (at most kStreamRays), mesh by mesh in priority order: those not yet
  /// hit go to Embree as one stream, and each stream result goes through trace_from exactly as a
  /// single ray's would.
  static constexpr std::size_t kStreamRays = 256;
  void trace_block(std::size_t n, const Eigen::Vector3d* o, const Eigen::Vector3d* d,
                   lidar::SurfaceHit* hits, char* flags) const {
    std::array<std::uint32_t, kStreamRays> pending;
    std::array<RTCRayHit, kStreamRays> stream;
    std::size_t np = n;
    for (std::size_t k = 0; k < n; ++k) {
      pending[k] = static_cast<std::uint32_t>(k);
      flags[k] = 0;
    }
    for (std::size_t m = 0; m < scenes.size() && np > 0; ++m) {
      const MeshScene& ms = scenes[m];
      for (std::size_t j = 0; j < np; ++j)
        fill_ray(o[pending[j]] - ms.centre_m, d[pending[j]], 0.0f, &stream[j]);
      RTCIntersectContext context;
      rtcInitIntersectContext(&context);
      context.flags = narrow_beam(ms, o, d, pending.data(), np)
                          ? RTC_INTERSECT_CONTEXT_FLAG_COHERENT
                          : RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT;
      rtcIntersect1M(ms.scene, &context, stream.data(), static_cast<unsigned>(np),
                     sizeof(RTCRayHit));
      std::size_t still = 0;
      for (std::size_t j = 0; j < np; ++j) {
        // The facet the refinement reads a few rays ahead, as prefetch_candidate does for single
        // rays.
        constexpr std::size_t kAhead = 4;
        if (j + kAhead < np && stream[j + kAhead].hit.geomID != RTC_INVALID_GEOMETRY_ID) {
          const std::uint32_t f = stream[j + kAhead].hit.primID;
          if (!ms.records.empty()) {
            prefetch_entry(&ms.records[f]);
          } else {
            prefetch_entry(&meshes[m].facets[f]);
          }
        }
        const std::uint32_t k = pending[j];
        const RTCRayHit& rh = stream[j];
        const bool embree_hit = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
        if (trace_from(static_cast<int>(m), embree_hit, embree_hit ? rh.hit.primID : 0u,
                       embree_hit ? rh.ray.tfar : 0.0f, o[k], d[k], &hits[k])) {
          flags[k] = 1;
        } else {
          pending[still++] = k;
        }
      }
      np = still;
    }
  }
};

namespace {

// Each mesh non-empty, with finite vertices, 32-bit vertex indices and facets that index them.
void check_meshes(const std::vector<TriangleMesh>& meshes) {
  if (meshes.empty()) throw std::invalid_argument("RayScene: no mesh");
  for (std::size_t m = 0; m < meshes.size(); ++m) {
    const TriangleMesh& mesh = meshes[m];
    const std::string name = "RayScene: mesh " + std::to_string(m) + " (" + mesh.source + ")";
    if (mesh.facets.empty() || mesh.vertices_m.empty())
      throw std::invalid_argument(name + " is empty");
    if (mesh.vertices_m.size() >= std::numeric_limits<std::uint32_t>::max())
      throw std::invalid_argument(name + " has too many vertices for 32-bit indices");
    for (const auto& v : mesh.vertices_m)
      if (!v.allFinite()) throw std::invalid_argument(name + " has a non-finite vertex");
    for (const auto& f : mesh.facets)
      for (std::uint32_t c : f)
        if (c >= mesh.vertices_m.size())
          throw std::invalid_argument(name + ": facet index " + std::to_string(c) +
                                      " out of range");
  }
}

// The mesh's bounds: the box centre, the radius about it and the 13-direction k-DOP.
void bound_mesh(const TriangleMesh& mesh, MeshScene* ms) {
  Eigen::AlignedBox3d box;
  for (const auto& v : mesh.vertices_m) box.extend(v);
  ms->centre_m = box.center();
  const auto& dop_dirs = kDopDirections();
  ms->dop_lo_m.fill(std::numeric_limits<double>::infinity());
  ms->dop_hi_m.fill(-std::numeric_limits<double>::infinity());
  for (const auto& v : mesh.vertices_m) {
    const Eigen::Vector3d rel = v - ms->centre_m;
    ms->radius_m = std::max(ms->radius_m, rel.norm());
    for (int i = 0; i < 13; ++i) {
      const double along = dop_dirs[i].dot(rel);
      ms->dop_lo_m[i] = std::min(ms->dop_lo_m[i], along);
      ms->dop_hi_m[i] = std::max(ms->dop_hi_m[i], along);
    }
  }
}

// Embree's float vertices, relative to the centre; the vertex -> facets compressed rows; the
// facet records when the mesh is small enough to copy (RaySceneOptions::facet_copy_max_facets).
void mesh_tables(const TriangleMesh& mesh, const RaySceneOptions& options, MeshScene* ms) {
  const std::size_t nv = mesh.vertices_m.size();
  ms->vertices_f.resize(3 * nv + 1);  // +1: the last vertex is read with a 16-byte load
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, nv, 1 << 16),
                    [&](const tbb::blocked_range<std::size_t>& r) {
                      for (std::size_t i = r.begin(); i < r.end(); ++i) {
                        const Eigen::Vector3d rel = mesh.vertices_m[i] - ms->centre_m;
                        for (int k = 0; k < 3; ++k)
                          ms->vertices_f[3 * i + k] = static_cast<float>(rel[k]);
                      }
                    });
  ms->vertex_facet_begin.assign(nv + 1, 0);
  for (const auto& f : mesh.facets)
    for (std::uint32_t c : f) ++ms->vertex_facet_begin[c + 1];
  for (std::size_t i = 0; i < nv; ++i) ms->vertex_facet_begin[i + 1] += ms->vertex_facet_begin[i];
  ms->vertex_facets.resize(3 * mesh.facets.size());
  std::vector<std::uint32_t> fill(ms->vertex_facet_begin.begin(), ms->vertex_facet_begin.end() - 1);
  for (std::size_t f = 0; f < mesh.facets.size(); ++f)
    for (std::uint32_t c : mesh.facets[f])
      ms->vertex_facets[fill[c]++] = static_cast<std::uint32_t>(f);
  if (mesh.facets.size() > options.facet_copy_max_facets) return;
  ms->records.resize(mesh.facets.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, mesh.facets.size(), 1 << 16),
                    [&](const tbb::blocked_range<std::size_t>& r) {
                      for (std::size_t f = r.begin(); f < r.end(); ++f) {
                        const auto& tri = mesh.facets[f];
                        FacetRecord& rec = ms->records[f];
                        rec.a_m = mesh.vertices_m[tri[0]];
                        rec.e1_m = mesh.vertices_m[tri[1]] - rec.a_m;
                        rec.e2_m = mesh.vertices_m[tri[2]] - rec.a_m;
                        rec.unit_normal = unit_normal_from_edges(rec.e1_m, rec.e2_m);
                      }
                    });
}

// The mesh's Embree scene on its shared float vertices and facet array.
void build_embree_scene(RTCDevice device, const TriangleMesh& mesh, const RaySceneOptions& options,
                        MeshScene* ms) {
  ms->scene = rtcNewScene(device);
  // No RTC_SCENE_FLAG_ROBUST: Embree's exactness is not what the answer rests on. The double
  // refinement and its neighbour search correct a float hit on the wrong facet, and a ray
  // that slips through an edge or vertex (which the robust flag did not prevent either)
  // misses or meets a back face, and is recovered. Without the flag Embree uses its fast
  // BVH8/Triangle4 kernels instead of the robust Triangle4v ones: faster rays, with the same
  // hit flags, facets and bits as with the flag on random Bennu rays (docs/performance.md).
  int flags = RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION;
  if (mesh.facets.size() > options.compact_above_facets) flags |= RTC_SCENE_FLAG_COMPACT;
  rtcSetSceneFlags(ms->scene, static_cast<RTCSceneFlags>(flags));
  // MEDIUM, not HIGH: spatial splits (HIGH; Embree 3 uses them only without the robust and
  // compact flags) build markedly slower and trace no faster on DTMs (docs/performance.md):
  // DTM facets are compact, near-equilateral triangles, which split clipping gains little on.
  rtcSetSceneBuildQuality(ms->scene, RTC_BUILD_QUALITY_MEDIUM);
  RTCGeometry geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                             ms->vertices_f.data(), 0, 3 * sizeof(float), mesh.vertices_m.size());
  // The mesh's own facet array is the index buffer (std::array<uint32_t, 3> is packed).
  static_assert(sizeof(std::array<std::uint32_t, 3>) == 3 * sizeof(std::uint32_t));
  rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, mesh.facets.data(),
                             0, 3 * sizeof(std::uint32_t), mesh.facets.size());
  // Prefetch of what the refinement reads first, at every candidate hit of a single ray (see
  // prefetch_candidate), as a context filter: ray streams are refined after Embree returns
  // the whole stream and prefetch in their own loop instead. The filter is the same with and
  // without records so that Embree runs the same code: with a filter it can report the other
  // of two tied candidates.
  if (!ms->records.empty()) {
    rtcSetGeometryUserData(geom, ms->records.data());
    ms->prefetch = prefetch_candidate<FacetRecord>;
  } else {
    rtcSetGeometryUserData(geom, const_cast<std::array<std::uint32_t, 3>*>(mesh.facets.data()));
    ms->prefetch = prefetch_candidate<std::array<std::uint32_t, 3>>;
  }
  rtcCommitGeometry(geom);
  rtcAttachGeometry(ms->scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(ms->scene);
}

}  // namespace

RayScene::RayScene(std::vector<TriangleMesh> meshes, const RaySceneOptions& options)
    : impl_(std::make_unique<Impl>()) {
  const auto errors = options.validate();
  if (!errors.empty()) throw std::invalid_argument("RaySceneOptions: " + errors.front());
  check_meshes(meshes);
  Impl& im = *impl_;
  im.options = options;
  im.meshes = std::move(meshes);
  im.device = rtcNewDevice("verbose=0");
  if (im.device == nullptr) throw std::runtime_error("RayScene: rtcNewDevice failed");
  im.scenes.resize(im.meshes.size());
  for (std::size_t m = 0; m < im.meshes.size(); ++m) {
    bound_mesh(im.meshes[m], &im.scenes[m]);
    mesh_tables(im.meshes[m], options, &im.scenes[m]);
    build_embree_scene(im.device, im.meshes[m], options, &im.scenes[m]);
    im.check_device("building the scene");
  }
}

RayScene::~RayScene() = default;

bool RayScene::intersect(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                         lidar::SurfaceHit* hit) const {
  for (std::size_t m = 0; m < impl_->meshes.size(); ++m)
    if (impl_->trace(static_cast<int>(m), origin_A, direction_A, hit)) return true;
  return false;
}

bool RayScene::intersect_facet(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                               int mesh, std::uint32_t facet, lidar::SurfaceHit* hit) const {
  if (mesh < 0 || static_cast<std::size_t>(mesh) >= impl_->meshes.size()) return false;
  const TriangleMesh& me = impl_->meshes[mesh];
  if (facet >= me.facets.size()) return false;
  const MeshScene& ms = impl_->scenes[mesh];
  double t = 0.0;
  Eigen::Vector2d uv;
  if (!ms.records.empty()) {
    const FacetRecord& r = ms.records[facet];
    if (!plane_hit_from_edges(origin_A, direction_A, r.a_m, r.e1_m, r.e2_m, &t, &uv)) return false;
    if (!(t > 0.0) || outside_by(uv) > impl_->options.facet_tolerance) return false;
    // A zero record normal is a degenerate facet: normalized() then keeps the cross product's
    // own zeros, as the indexed path does.
    hit->normal_A = r.unit_normal != Eigen::Vector3d::Zero() ? r.unit_normal
                                                             : r.e1_m.cross(r.e2_m).normalized();
  } else {
    const auto& tri = me.facets[facet];
    const Eigen::Vector3d& a = me.vertices_m[tri[0]];
    const Eigen::Vector3d& b = me.vertices_m[tri[1]];
    const Eigen::Vector3d& c = me.vertices_m[tri[2]];
    if (!intersect_triangle_plane(origin_A, direction_A, a, b, c, &t, &uv)) return false;
    if (!(t > 0.0) || outside_by(uv) > impl_->options.facet_tolerance) return false;
    const Eigen::Vector3d n = (b - a).cross(c - a);
    hit->normal_A = n.normalized();
  }
  hit->distance_m = t;
  hit->point_A = origin_A + t * direction_A;
  hit->mesh = mesh;
  hit->facet = facet;
  return true;
}

void RayScene::intersect_block(std::size_t n, const Eigen::Vector3d* origins_A,
                               const Eigen::Vector3d* directions_A, lidar::SurfaceHit* hits,
                               char* hit_flags) const {
  for (std::size_t b = 0; b < n; b += Impl::kStreamRays)
    impl_->trace_block(std::min(Impl::kStreamRays, n - b), origins_A + b, directions_A + b,
                       hits + b, hit_flags + b);
}

void RayScene::intersect_many(const std::vector<Eigen::Vector3d>& origins_A,
                              const std::vector<Eigen::Vector3d>& directions_A,
                              std::vector<lidar::SurfaceHit>* hits,
                              std::vector<char>* hit_flags) const {
  if (origins_A.size() != directions_A.size())
    throw std::invalid_argument("intersect_many: origins and directions differ in size");
  const std::size_t n = origins_A.size();
  hits->assign(n, lidar::SurfaceHit{});
  hit_flags->assign(n, 0);
  // Blocks fixed by index (not by TBB's partition), so that each stream, and with it every
  // result, is the same for any thread count.
  constexpr std::size_t kBlock = Impl::kStreamRays;
  const std::size_t blocks = (n + kBlock - 1) / kBlock;
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, blocks, 1),
                    [&](const tbb::blocked_range<std::size_t>& r) {
                      for (std::size_t b = r.begin(); b < r.end(); ++b) {
                        const std::size_t first = b * kBlock;
                        impl_->trace_block(std::min(kBlock, n - first), origins_A.data() + first,
                                           directions_A.data() + first, hits->data() + first,
                                           hit_flags->data() + first);
                      }
                    });
}

std::size_t RayScene::num_meshes() const { return impl_->meshes.size(); }

const TriangleMesh& RayScene::mesh(int index) const { return impl_->meshes.at(index); }

}  // namespace xcal::dtm
