// Mesh checks (edge census by sorting undirected edge keys; signed volume by the divergence
// theorem about the centroid) and exact-position welding with an open-addressing hash table.
#include "dtm/mesh_checks.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>
#include <tbb/parallel_sort.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cstring>
#include <sstream>

namespace xcal::dtm {
namespace {

/// Bit pattern of a coordinate with -0 folded onto +0, so both weld.
std::uint64_t bits_of(double x) {
  x += 0.0;
  std::uint64_t b;
  std::memcpy(&b, &x, sizeof b);
  return b;
}

std::uint64_t hash_position(const Eigen::Vector3d& p) {
  // splitmix64-style mixing of the three bit patterns.
  std::uint64_t h = 0x9E3779B97F4A7C15ull;
  for (int k = 0; k < 3; ++k) {
    std::uint64_t z = bits_of(p[k]) + 0x9E3779B97F4A7C15ull * (k + 1) + h;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    h = z ^ (z >> 31);
  }
  return h;
}

bool same_position(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return bits_of(a.x()) == bits_of(b.x()) && bits_of(a.y()) == bits_of(b.y()) &&
         bits_of(a.z()) == bits_of(b.z());
}

}  // namespace

std::size_t weld_vertices(TriangleMesh* mesh) {
  const std::size_t n = mesh->vertices_m.size();
  if (n == 0) return 0;
  std::size_t capacity = 16;
  while (capacity < 2 * n) capacity <<= 1;
  constexpr std::uint32_t kEmpty = 0xFFFFFFFFu;
  std::vector<std::uint32_t> table(capacity, kEmpty);
  std::vector<std::uint32_t> remap(n);
  std::vector<Eigen::Vector3d>& v = mesh->vertices_m;
  std::size_t kept = 0;
  for (std::size_t i = 0; i < n; ++i) {
    std::size_t slot = hash_position(v[i]) & (capacity - 1);
    for (;;) {
      const std::uint32_t s = table[slot];
      if (s == kEmpty) {
        table[slot] = static_cast<std::uint32_t>(kept);
        v[kept] = v[i];  // kept <= i: compacts in place, first occurrence order
        remap[i] = static_cast<std::uint32_t>(kept++);
        break;
      }
      if (same_position(v[s], v[i])) {
        remap[i] = s;
        break;
      }
      slot = (slot + 1) & (capacity - 1);
    }
  }
  const std::size_t removed = n - kept;
  if (removed == 0) return 0;
  v.resize(kept);
  v.shrink_to_fit();
  std::size_t out = 0;
  for (std::size_t f = 0; f < mesh->facets.size(); ++f) {
    std::array<std::uint32_t, 3> t = mesh->facets[f];
    for (auto& c : t) c = remap[c];
    if (t[0] == t[1] || t[1] == t[2] || t[0] == t[2]) {
      ++mesh->dropped_facets;
      continue;
    }
    mesh->facets[out++] = t;
  }
  mesh->facets.resize(out);
  mesh->welded_vertices += removed;
  return removed;
}

MeshReport check_mesh(const TriangleMesh& mesh) {
  MeshReport r;
  r.welded_vertices = mesh.welded_vertices;
  r.dropped_facets = mesh.dropped_facets;
  const std::size_t nf = mesh.facets.size();
  const auto& v = mesh.vertices_m;

  // Undirected edge key (min << 32 | max) with the direction in the lowest bit of a second word.
  struct Edge {
    std::uint64_t key;
    std::uint32_t forward;  // 1 when traversed min -> max
  };
  std::vector<Edge> edges;
  edges.reserve(3 * nf);
  std::vector<char> referenced(v.size(), 0);
  for (const auto& f : mesh.facets) {
    for (int k = 0; k < 3; ++k) {
      const std::uint32_t a = f[k], b = f[(k + 1) % 3];
      referenced[a] = 1;
      const std::uint32_t lo = std::min(a, b), hi = std::max(a, b);
      edges.push_back({(std::uint64_t{lo} << 32) | hi, a < b ? 1u : 0u});
    }
  }
  tbb::parallel_sort(edges.begin(), edges.end(), [](const Edge& x, const Edge& y) {
    return x.key < y.key || (x.key == y.key && x.forward < y.forward);
  });
  for (std::size_t i = 0; i < edges.size();) {
    std::size_t j = i;
    std::uint32_t forward = 0;
    while (j < edges.size() && edges[j].key == edges[i].key) forward += edges[j++].forward;
    const std::size_t uses = j - i;
    if (uses == 1)
      ++r.boundary_edges;
    else if (uses > 2)
      ++r.non_manifold_edges;
    else if (forward != 1)
      ++r.misoriented_edges;
    i = j;
  }
  for (char c : referenced) r.unreferenced_vertices += c ? 0 : 1;

  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& p : v) centroid += p;
  if (!v.empty()) centroid /= static_cast<double>(v.size());
  // Deterministic: fixed blocks, sums combined in block order by parallel_deterministic_reduce.
  using Sums = std::pair<double, double>;
  const Sums sums = tbb::parallel_deterministic_reduce(
      tbb::blocked_range<std::size_t>(0, nf, 4096), Sums{0.0, 0.0},
      [&](const tbb::blocked_range<std::size_t>& range, Sums s) {
        for (std::size_t i = range.begin(); i < range.end(); ++i) {
          const auto& f = mesh.facets[i];
          const Eigen::Vector3d a = v[f[0]] - centroid, b = v[f[1]] - centroid,
                                c = v[f[2]] - centroid;
          s.first += a.dot(b.cross(c)) / 6.0;
          s.second += 0.5 * (b - a).cross(c - a).norm();
        }
        return s;
      },
      [](Sums x, const Sums& y) {
        return Sums{x.first + y.first, x.second + y.second};
      });
  r.volume_m3 = sums.first;
  r.area_m2 = sums.second;
  r.closed = nf > 0 && r.boundary_edges == 0 && r.non_manifold_edges == 0;
  r.outward = r.closed && r.misoriented_edges == 0 && r.volume_m3 > 0.0;

  std::ostringstream msg;
  msg << (r.closed ? "closed" : "open") << ", "
      << (r.outward ? "outward" : (r.misoriented_edges ? "inconsistently oriented" : "not outward"))
      << ", " << nf << " facets, " << v.size() << " vertices";
  if (r.boundary_edges) msg << ", " << r.boundary_edges << " boundary edges";
  if (r.non_manifold_edges) msg << ", " << r.non_manifold_edges << " non-manifold edges";
  if (r.misoriented_edges) msg << ", " << r.misoriented_edges << " misoriented edges";
  if (r.welded_vertices) msg << ", " << r.welded_vertices << " vertices welded";
  if (r.dropped_facets) msg << ", " << r.dropped_facets << " degenerate facets dropped";
  r.message = msg.str();
  return r;
}

}  // namespace xcal::dtm
