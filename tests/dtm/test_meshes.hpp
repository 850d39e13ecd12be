// Meshes with known geometry for the DTM tests: an axis-aligned cube, an icosphere, a rough
// fractal heightfield tile, and the real shape models' paths.
#pragma once

#include <Eigen/Geometry>
#include <cmath>
#include <cstdint>
#include <map>
#include <random>
#include <string>
#include <utility>

#include "dtm/mesh.hpp"

namespace xcal::dtm::testing {

/// Cube [-h, h]^3, 8 vertices, 12 facets counter-clockwise from outside.
inline TriangleMesh make_cube(double h) {
  TriangleMesh m;
  for (int i = 0; i < 8; ++i)
    m.vertices_m.emplace_back(i & 1 ? h : -h, i & 2 ? h : -h, i & 4 ? h : -h);
  // Quads as (a, b, c, d) counter-clockwise from outside.
  const int quads[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4},
                           {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
  for (const auto& q : quads) {
    m.facets.push_back({std::uint32_t(q[0]), std::uint32_t(q[1]), std::uint32_t(q[2])});
    m.facets.push_back({std::uint32_t(q[0]), std::uint32_t(q[2]), std::uint32_t(q[3])});
  }
  return m;
}

/// Icosphere of radius r (all vertices on the sphere), 20 * 4^levels facets, outward.
inline TriangleMesh make_icosphere(int levels, double r) {
  TriangleMesh m;
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  const double raw[12][3] = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0},
                             {0, -1, t}, {0, 1, t}, {0, -1, -t}, {0, 1, -t},
                             {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
  for (const auto& v : raw) m.vertices_m.push_back(Eigen::Vector3d(v[0], v[1], v[2]).normalized());
  const int f0[20][3] = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11},
                         {1, 5, 9},  {5, 11, 4}, {11, 10, 2}, {10, 7, 6}, {7, 1, 8},
                         {3, 9, 4},  {3, 4, 2},  {3, 2, 6},   {3, 6, 8},  {3, 8, 9},
                         {4, 9, 5},  {2, 4, 11}, {6, 2, 10},  {8, 6, 7},  {9, 8, 1}};
  for (const auto& f : f0)
    m.facets.push_back({std::uint32_t(f[0]), std::uint32_t(f[1]), std::uint32_t(f[2])});
  for (int l = 0; l < levels; ++l) {
    std::map<std::pair<std::uint32_t, std::uint32_t>, std::uint32_t> mid;
    auto midpoint = [&](std::uint32_t a, std::uint32_t b) {
      const auto key = std::minmax(a, b);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      m.vertices_m.push_back((m.vertices_m[a] + m.vertices_m[b]).normalized());
      const auto id = static_cast<std::uint32_t>(m.vertices_m.size() - 1);
      mid.emplace(key, id);
      return id;
    };
    std::vector<std::array<std::uint32_t, 3>> next;
    for (const auto& f : m.facets) {
      const std::uint32_t a = midpoint(f[0], f[1]), b = midpoint(f[1], f[2]),
                          c = midpoint(f[2], f[0]);
      next.push_back({f[0], a, c});
      next.push_back({f[1], b, a});
      next.push_back({f[2], c, b});
      next.push_back({a, b, c});
    }
    m.facets = std::move(next);
  }
  for (auto& v : m.vertices_m) v *= r;
  return m;
}

/// Rough tile: (nx+1) x (ny+1) grid of `cell_m` cells in x, y, heights a fractal sum of
/// bilinear value-noise octaves (amplitude halving with the wavelength, down to one cell) plus
/// white noise, centred at `offset`. Facets face +z.
inline TriangleMesh make_rough_tile(int nx, int ny, double cell_m, double amplitude_m,
                                    std::uint32_t seed,
                                    const Eigen::Vector3d& offset = Eigen::Vector3d::Zero()) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  std::vector<double> h((nx + 1) * (ny + 1), 0.0);
  double amp = amplitude_m;
  for (int wavelength = 64; wavelength >= 1; wavelength /= 2, amp *= 0.5) {
    const int gx = nx / wavelength + 2, gy = ny / wavelength + 2;
    std::vector<double> lattice(gx * gy);
    for (auto& v : lattice) v = uni(rng);
    for (int j = 0; j <= ny; ++j) {
      for (int i = 0; i <= nx; ++i) {
        const double fx = double(i) / wavelength, fy = double(j) / wavelength;
        const int x0 = int(fx), y0 = int(fy);
        const double tx = fx - x0, ty = fy - y0;
        const double v = (1 - tx) * (1 - ty) * lattice[y0 * gx + x0] +
                         tx * (1 - ty) * lattice[y0 * gx + x0 + 1] +
                         (1 - tx) * ty * lattice[(y0 + 1) * gx + x0] +
                         tx * ty * lattice[(y0 + 1) * gx + x0 + 1];
        h[j * (nx + 1) + i] += amp * v;
      }
    }
  }
  TriangleMesh m;
  for (int j = 0; j <= ny; ++j)
    for (int i = 0; i <= nx; ++i)
      m.vertices_m.push_back(offset + Eigen::Vector3d((i - nx / 2.0) * cell_m,
                                                      (j - ny / 2.0) * cell_m,
                                                      h[j * (nx + 1) + i]));
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      const std::uint32_t a = j * (nx + 1) + i, b = a + 1, c = a + nx + 1, d = c + 1;
      m.facets.push_back({a, b, d});
      m.facets.push_back({a, d, c});
    }
  }
  return m;
}

inline std::string shared_data(const std::string& file) {
  return std::string(XCAL_SHARED_DATA_DIR) + "/" + file;
}
inline const char* kBennuOla = "bennu_g_12570mm_alt_obj_0000n00000_v014.obj";
inline const char* kBennuSpc = "bennu_g_12580mm_spc_obj_0000n00000_v020.obj";
inline const char* kApophis = "apophis_g_15618mm_rdr_obj_0000n00000_v001.obj";

inline bool file_exists(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return false;
  std::fclose(f);
  return true;
}

}  // namespace xcal::dtm::testing
