// CgalReference: CGAL AABB trees of double triangles (Simple_cartesian<double>), queried with
// AABB_tree::first_intersection along a ray; the reference RayScene is checked against.
#include "dtm/cgal_reference.hpp"

#include <CGAL/AABB_traits.h>
#include <CGAL/AABB_tree.h>
#include <CGAL/AABB_triangle_primitive.h>
#include <CGAL/Simple_cartesian.h>

#include <Eigen/Geometry>
#include <limits>
#include <stdexcept>

#include "dtm/ray_scene.hpp"

namespace xcal::dtm {
namespace {

using Kernel = CGAL::Simple_cartesian<double>;
using Point = Kernel::Point_3;
using Vector = Kernel::Vector_3;
using Ray = Kernel::Ray_3;
using Triangle = Kernel::Triangle_3;
using Iterator = std::vector<Triangle>::const_iterator;
using Primitive = CGAL::AABB_triangle_primitive<Kernel, Iterator>;
using Traits = CGAL::AABB_traits<Kernel, Primitive>;
using Tree = CGAL::AABB_tree<Traits>;

Point to_point(const Eigen::Vector3d& v) { return Point(v.x(), v.y(), v.z()); }
Eigen::Vector3d to_eigen(const Point& p) { return Eigen::Vector3d(p.x(), p.y(), p.z()); }

}  // namespace

struct CgalReference::Impl {
  std::vector<TriangleMesh> meshes;
  std::vector<std::vector<Triangle>> triangles;
  std::vector<std::unique_ptr<Tree>> trees;
};

CgalReference::CgalReference(std::vector<TriangleMesh> meshes) : impl_(std::make_unique<Impl>()) {
  if (meshes.empty()) throw std::invalid_argument("CgalReference: no mesh");
  impl_->meshes = std::move(meshes);
  for (const TriangleMesh& mesh : impl_->meshes) {
    std::vector<Triangle> tris;
    tris.reserve(mesh.facets.size());
    for (const auto& f : mesh.facets) {
      for (std::uint32_t c : f)
        if (c >= mesh.vertices_m.size())
          throw std::invalid_argument("CgalReference: facet index out of range in " + mesh.source);
      tris.emplace_back(to_point(mesh.vertices_m[f[0]]), to_point(mesh.vertices_m[f[1]]),
                        to_point(mesh.vertices_m[f[2]]));
    }
    impl_->triangles.push_back(std::move(tris));
    const auto& stored = impl_->triangles.back();
    auto tree = std::make_unique<Tree>(stored.begin(), stored.end());
    tree->build();  // explicit, so that concurrent queries do not race to build it
    impl_->trees.push_back(std::move(tree));
  }
}

CgalReference::~CgalReference() = default;

bool CgalReference::intersect(const Eigen::Vector3d& origin_A, const Eigen::Vector3d& direction_A,
                              lidar::SurfaceHit* hit) const {
  const Ray ray(to_point(origin_A), Vector(direction_A.x(), direction_A.y(), direction_A.z()));
  for (std::size_t m = 0; m < impl_->trees.size(); ++m) {
    const Tree& tree = *impl_->trees[m];
    const auto result = tree.first_intersection(ray);
    if (!result) continue;
    Eigen::Vector3d p;
    if (const Point* pt = boost::get<Point>(&result->first)) {
      p = to_eigen(*pt);
    } else if (const Kernel::Segment_3* seg = boost::get<Kernel::Segment_3>(&result->first)) {
      // Ray in the facet's plane: the nearer end of the overlap.
      const Eigen::Vector3d a = to_eigen(seg->source()), b = to_eigen(seg->target());
      p = (a - origin_A).dot(direction_A) <= (b - origin_A).dot(direction_A) ? a : b;
    } else {
      continue;
    }
    const std::uint32_t facet =
        static_cast<std::uint32_t>(result->second - impl_->triangles[m].begin());
    const TriangleMesh& mesh = impl_->meshes[m];
    const auto& tri = mesh.facets[facet];
    const Eigen::Vector3d& a = mesh.vertices_m[tri[0]];
    const Eigen::Vector3d n = (mesh.vertices_m[tri[1]] - a).cross(mesh.vertices_m[tri[2]] - a);
    // Only a front face counts as hitting a mesh (as in RayScene): a ray that reaches a back
    // face first has crossed the body's surface elsewhere.
    if (n.dot(direction_A) > 0.0) continue;
    hit->distance_m = (p - origin_A).dot(direction_A);
    hit->point_A = p;
    hit->normal_A = n.normalized();
    hit->mesh = static_cast<int>(m);
    hit->facet = facet;
    return true;
  }
  return false;
}

bool CgalReference::intersect_facet(const Eigen::Vector3d& origin_A,
                                    const Eigen::Vector3d& direction_A, int mesh,
                                    std::uint32_t facet, lidar::SurfaceHit* hit) const {
  if (mesh < 0 || static_cast<std::size_t>(mesh) >= impl_->meshes.size()) return false;
  const TriangleMesh& me = impl_->meshes[mesh];
  if (facet >= me.facets.size()) return false;
  const auto& tri = me.facets[facet];
  double t = 0.0;
  Eigen::Vector2d uv;
  if (!intersect_triangle_plane(origin_A, direction_A, me.vertices_m[tri[0]], me.vertices_m[tri[1]],
                                me.vertices_m[tri[2]], &t, &uv))
    return false;
  constexpr double kTolerance = 1e-9;
  if (!(t > 0.0) || uv.x() < -kTolerance || uv.y() < -kTolerance || uv.sum() > 1.0 + kTolerance)
    return false;
  const Eigen::Vector3d& a = me.vertices_m[tri[0]];
  hit->distance_m = t;
  hit->point_A = origin_A + t * direction_A;
  hit->normal_A = (me.vertices_m[tri[1]] - a).cross(me.vertices_m[tri[2]] - a).normalized();
  hit->mesh = mesh;
  hit->facet = facet;
  return true;
}

std::size_t CgalReference::num_meshes() const { return impl_->meshes.size(); }

const TriangleMesh& CgalReference::mesh(int index) const { return impl_->meshes.at(index); }

}  // namespace xcal::dtm
