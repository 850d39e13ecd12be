// Synthetic Bennu-like terrain for the simulator (docs/simulate.md): one deterministic function of
// direction, radius_m(unit direction, seed), from which meshes of any resolution are sampled
// (a cube-sphere global mesh, tangent-plane tiles), so that a coarse DTM, a fine truth tile and
// a noisy campaign tile all sample the same surface. A frame (the shape-model frame), metres.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "dtm/mesh.hpp"

namespace xcal::dtm {

/// A boulder: centre direction (unit, A frame), footprint radius R and dome height H.
struct Boulder {
  Eigen::Vector3d dir_A = Eigen::Vector3d::UnitZ();
  double radius_m = 0.0;
  double height_m = 0.0;
};

/// The terrain's ingredients, largest to smallest. Defaults give a Bennu-like top (polar radius
/// ~235 m, equatorial ~262 m with the ridge, mean 245 m) covered by boulders and roughness.
struct TerrainOptions {
  std::uint64_t seed = 1;
  /// Mean of radius_m over all directions (enforced by a constant offset, estimated on a fixed
  /// Fibonacci sample of 20000 directions). Must be in (10, 10000).
  double mean_radius_m = 245.0;
  /// Top shape: r0 (1 + c20 P2(sin lat) + c40 P4(sin lat)). c20 < 0 flattens the poles.
  double c20 = -0.06;
  double c40 = 0.02;
  /// Equatorial ridge: a Gaussian in latitude (height, 1-sigma width). Height >= 0, width > 0.
  double ridge_height_m = 6.0;
  double ridge_width_deg = 6.0;
  /// Low-order irregularity: sum of random plane waves on the unit sphere with spatial
  /// frequencies in [0.3, 1.6] cycles per radius (wavelengths ~150-800 m), total RMS given.
  int irregularity_terms = 24;
  double irregularity_rms_m = 4.0;
  /// Fractal roughness: octaves of 3D gradient noise with wavelengths max/2^k down to
  /// min_wavelength_m, RMS of the octave of wavelength L = roughness_rms_1m_m * (L / 1 m)^H.
  double roughness_rms_1m_m = 0.03;
  double roughness_hurst = 0.8;  ///< H in (0, 1.5]
  double roughness_max_wavelength_m = 32.0;
  double roughness_min_wavelength_m = 0.1;  ///< about twice the finest mesh spacing used
  /// Boulders: cumulative size-frequency N(>D) = boulders_above_1m * (D / 1 m)^-exponent on
  /// [min, max] diameter, uniform on the sphere; each a dome h = H (1 - (s/R)^2)^0.75 of height
  /// H = D * ratio, ratio uniform in [height_ratio_min, height_ratio_max]; overlapping boulders
  /// show the taller one (max, not sum).
  double boulders_above_1m = 40000.0;
  double boulder_size_exponent = 2.5;
  double boulder_min_diameter_m = 0.6;
  double boulder_max_diameter_m = 24.0;
  double boulder_height_ratio_min = 0.3;
  double boulder_height_ratio_max = 0.55;
  /// Boulders placed by the caller (e.g. under a simulated instrument's track), added to the
  /// drawn ones (dir_A need not be unit: it is normalised). Radius in (0, 0.1 mean_radius_m],
  /// height in [0, 2 diameter].
  std::vector<Boulder> placed_boulders;
  /// One message per broken rule, e.g. "mean_radius_m = -1: must be in (10, 10000)".
  std::vector<std::string> validate() const;
};

/// The surface radius as a function of direction. Immutable after construction (boulders drawn
/// and indexed, the mean-radius offset computed), so concurrent const calls are safe.
class Terrain {
 public:
  /// Throws std::invalid_argument when options.validate() is not empty.
  explicit Terrain(const TerrainOptions& options = {});

  /// Radius (m) of the surface along the unit direction dir_A (need not be exactly unit: it is
  /// normalised). Deterministic: the same seed and direction give the same bits.
  double radius_m(const Eigen::Vector3d& dir_A) const;
  /// radius_m(d) * d for d = normalize(dir_A).
  Eigen::Vector3d surface_point_A(const Eigen::Vector3d& dir_A) const;
  /// The smooth part only (top shape, ridge, irregularity, offset): no boulders, no roughness.
  double base_radius_m(const Eigen::Vector3d& dir_A) const;

  const TerrainOptions& options() const { return options_; }
  const std::vector<Boulder>& boulders() const { return boulders_; }

 private:
  // The construction's steps, in the order they draw from the generator.
  struct Draws;  // the seeded engine and its distributions (terrain.cpp)
  void draw_waves(Draws* draws);
  void draw_octaves(Draws* draws);
  void draw_boulders(Draws* draws);
  void index_boulders();
  double mean_radius_offset_m() const;

  double raw_base_m(const Eigen::Vector3d& d) const;
  double boulder_height_m(const Eigen::Vector3d& d, double base_m) const;
  double roughness_m(const Eigen::Vector3d& d) const;

  TerrainOptions options_;
  double offset_m_ = 0.0;
  struct Wave {
    Eigen::Vector3d k;  // rad per unit radius
    double amplitude_m;
    double phase_rad;
  };
  std::vector<Wave> waves_;
  struct Octave {
    double inv_wavelength_per_m;
    double amplitude_m;
    Eigen::Vector3d shift;
    std::uint64_t salt;
  };
  std::vector<Octave> octaves_;
  std::vector<Boulder> boulders_;
  // Boulder index: sorted keys of 3D cells (1.5 m) on the reference sphere, one entry per
  // (cell, boulder) pair, so a lookup is one binary search and the result is deterministic.
  std::vector<std::uint64_t> cell_keys_;
  std::vector<std::uint32_t> cell_boulders_;
};

/// Closed, outward cube-sphere mesh: each cube face an n x n grid (equi-angular), vertices at
/// terrain.surface_point_A of the grid directions, facets counter-clockwise from outside.
/// 6 n^2 + 2 vertices, 12 n^2 facets; facet size ~ (pi/2) r / n. With radial_noise_sd_m > 0
/// every vertex is moved radially by a Gaussian draw (seeded by noise_seed and the vertex
/// index, independent of the thread count). Throws std::invalid_argument for n < 1.
TriangleMesh make_global_mesh(const Terrain& terrain, int cells_per_edge,
                              double radial_noise_sd_m = 0.0, std::uint64_t noise_seed = 0);

/// A tangent-plane tile: grid points p = plane_radius_m c + x e_u + y e_v with x in
/// [-half_u_m, half_u_m], y in [-half_v_m, half_v_m] at spacing_m (counts rounded up so the
/// extents are covered), projected radially onto the terrain.
struct TileSpec {
  std::string name;
  Eigen::Vector3d centre_dir_A = Eigen::Vector3d::UnitX();  ///< unit c
  Eigen::Vector3d axis_u_A = Eigen::Vector3d::UnitY();      ///< unit, orthogonal to c
  double plane_radius_m = 245.0;
  double half_u_m = 10.0;
  double half_v_m = 10.0;
  double spacing_m = 0.2;
  /// Grid shift (m) along e_u and e_v, in [0, spacing): lets two tiles over the same region
  /// sample different points.
  double shift_u_m = 0.0;
  double shift_v_m = 0.0;
  std::vector<std::string> validate() const;
  std::size_t num_vertices() const;
};

/// The smallest tile (in the tangent plane at the points' mean direction, axes along the
/// principal directions of the points' gnomonic coordinates) covering points_A plus margin_m.
/// Throws std::invalid_argument for an empty list or a non-positive spacing.
TileSpec fit_tile(const std::vector<Eigen::Vector3d>& points_A, double margin_m, double spacing_m,
                  const std::string& name = "tile");

/// Gnomonic coordinates (x, y) of a point in a tile's tangent plane (inverse of the grid map).
Eigen::Vector2d tile_coordinates(const TileSpec& tile, const Eigen::Vector3d& point_A);

/// Mesh of a tile (outward facets). radial_noise_sd_m as in make_global_mesh.
/// Throws std::invalid_argument when tile.validate() is not empty.
TriangleMesh make_tile_mesh(const Terrain& terrain, const TileSpec& tile,
                            double radial_noise_sd_m = 0.0, std::uint64_t noise_seed = 0);

/// Deterministic standard normal draw from (seed, index): splitmix64 + Box-Muller. Used for the
/// DTM error so that a vertex's draw does not depend on which thread computes it.
double hashed_normal(std::uint64_t seed, std::uint64_t index);

}  // namespace xcal::dtm
