// Synthetic Bennu-like terrain: radius as one deterministic function of direction, and the
// meshes sampled from it (docs/simulate.md describes the model and its numbers).
#include "dtm/terrain.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <random>
#include <stdexcept>
#include <unordered_map>
#include <utility>

namespace xcal::dtm {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kBoulderCell_m = 1.5;  // boulder index cell (3D grid on the reference sphere)
constexpr double kDomeExponent = 0.75;

std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

std::uint64_t lattice_hash(std::int64_t i, std::int64_t j, std::int64_t k, std::uint64_t salt) {
  std::uint64_t h = splitmix64(salt ^ static_cast<std::uint64_t>(i));
  h = splitmix64(h ^ static_cast<std::uint64_t>(j));
  return splitmix64(h ^ static_cast<std::uint64_t>(k));
}

double fade(double t) { return t * t * t * (t * (t * 6.0 - 15.0) + 10.0); }

// Perlin's improved gradient noise (2002): the 12 cube-edge gradients, quintic fade.
double gradient_noise(const Eigen::Vector3d& p, std::uint64_t salt) {
  static const double kGrad[12][3] = {{1, 1, 0}, {-1, 1, 0}, {1, -1, 0}, {-1, -1, 0},
                                      {1, 0, 1}, {-1, 0, 1}, {1, 0, -1}, {-1, 0, -1},
                                      {0, 1, 1}, {0, -1, 1}, {0, 1, -1}, {0, -1, -1}};
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const auto ix = static_cast<std::int64_t>(fx), iy = static_cast<std::int64_t>(fy),
             iz = static_cast<std::int64_t>(fz);
  const double x = p.x() - fx, y = p.y() - fy, z = p.z() - fz;
  double corner[8];
  for (int c = 0; c < 8; ++c) {
    const int dx = c & 1, dy = (c >> 1) & 1, dz = (c >> 2) & 1;
    const double* g = kGrad[lattice_hash(ix + dx, iy + dy, iz + dz, salt) % 12];
    corner[c] = g[0] * (x - dx) + g[1] * (y - dy) + g[2] * (z - dz);
  }
  const double u = fade(x), v = fade(y), w = fade(z);
  auto lerp = [](double a, double b, double t) { return a + t * (b - a); };
  const double x00 = lerp(corner[0], corner[1], u), x10 = lerp(corner[2], corner[3], u);
  const double x01 = lerp(corner[4], corner[5], u), x11 = lerp(corner[6], corner[7], u);
  return lerp(lerp(x00, x10, v), lerp(x01, x11, v), w);
}

std::uint64_t cell_key(std::int64_t i, std::int64_t j, std::int64_t k) {
  // 21 bits per axis, offset so that negative indices stay positive.
  constexpr std::int64_t kOff = 1 << 20;
  return (static_cast<std::uint64_t>(i + kOff) << 42) |
         (static_cast<std::uint64_t>(j + kOff) << 21) | static_cast<std::uint64_t>(k + kOff);
}

std::int64_t cell_of(double x) { return static_cast<std::int64_t>(std::floor(x / kBoulderCell_m)); }

// Fibonacci lattice on the sphere (near-uniform, deterministic).
Eigen::Vector3d fibonacci_dir(int i, int n) {
  const double golden = kPi * (3.0 - std::sqrt(5.0));
  const double z = 1.0 - (2.0 * i + 1.0) / n;
  const double r = std::sqrt(std::max(0.0, 1.0 - z * z));
  return {r * std::cos(golden * i), r * std::sin(golden * i), z};
}

void orient_outward(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                    std::array<std::uint32_t, 3>* f) {
  // The meshes are radial graphs over directions, so the sign of det(d_a, d_b, d_c) of the unit
  // directions is the sign of the facet's orientation seen from the origin.
  if (a.dot(b.cross(c)) < 0.0) std::swap((*f)[1], (*f)[2]);
}

}  // namespace

double hashed_normal(std::uint64_t seed, std::uint64_t index) {
  const std::uint64_t h1 = splitmix64(seed ^ splitmix64(index));
  const std::uint64_t h2 = splitmix64(h1 ^ 0xD1B54A32D192ED03ULL);
  const double u1 = (static_cast<double>(h1 >> 11) + 0.5) * 0x1.0p-53;  // (0, 1)
  const double u2 = static_cast<double>(h2 >> 11) * 0x1.0p-53;
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
}

std::vector<std::string> TerrainOptions::validate() const {
  std::vector<std::string> p;
  auto bad = [&](const std::string& name, double v, const std::string& rule) {
    p.push_back(name + " = " + std::to_string(v) + ": " + rule);
  };
  if (!(mean_radius_m > 10.0 && mean_radius_m < 10000.0))
    bad("mean_radius_m", mean_radius_m, "must be in (10, 10000)");
  if (!(std::abs(c20) < 0.5)) bad("c20", c20, "must be in (-0.5, 0.5)");
  if (!(std::abs(c40) < 0.5)) bad("c40", c40, "must be in (-0.5, 0.5)");
  if (!(ridge_height_m >= 0.0)) bad("ridge_height_m", ridge_height_m, "must be >= 0");
  if (!(ridge_width_deg > 0.0)) bad("ridge_width_deg", ridge_width_deg, "must be > 0");
  if (irregularity_terms < 0) bad("irregularity_terms", irregularity_terms, "must be >= 0");
  if (!(irregularity_rms_m >= 0.0)) bad("irregularity_rms_m", irregularity_rms_m, "must be >= 0");
  if (!(roughness_rms_1m_m >= 0.0)) bad("roughness_rms_1m_m", roughness_rms_1m_m, "must be >= 0");
  if (!(roughness_hurst > 0.0 && roughness_hurst <= 1.5))
    bad("roughness_hurst", roughness_hurst, "must be in (0, 1.5]");
  if (!(roughness_min_wavelength_m > 0.0))
    bad("roughness_min_wavelength_m", roughness_min_wavelength_m, "must be > 0");
  if (!(roughness_max_wavelength_m >= roughness_min_wavelength_m))
    bad("roughness_max_wavelength_m", roughness_max_wavelength_m,
        "must be >= roughness_min_wavelength_m");
  if (!(boulders_above_1m >= 0.0 && boulders_above_1m <= 1e7))
    bad("boulders_above_1m", boulders_above_1m, "must be in [0, 1e7]");
  if (!(boulder_size_exponent > 0.0))
    bad("boulder_size_exponent", boulder_size_exponent, "must be > 0");
  if (!(boulder_min_diameter_m > 0.0))
    bad("boulder_min_diameter_m", boulder_min_diameter_m, "must be > 0");
  if (!(boulder_max_diameter_m >= boulder_min_diameter_m))
    bad("boulder_max_diameter_m", boulder_max_diameter_m, "must be >= boulder_min_diameter_m");
  if (!(boulder_max_diameter_m <= 0.2 * mean_radius_m))
    bad("boulder_max_diameter_m", boulder_max_diameter_m, "must be <= 0.2 mean_radius_m");
  if (!(boulder_height_ratio_min >= 0.0 && boulder_height_ratio_max >= boulder_height_ratio_min &&
        boulder_height_ratio_max <= 2.0))
    bad("boulder_height_ratio_max", boulder_height_ratio_max,
        "need 0 <= boulder_height_ratio_min <= boulder_height_ratio_max <= 2");
  for (std::size_t i = 0; i < placed_boulders.size(); ++i) {
    const Boulder& b = placed_boulders[i];
    const std::string name = "placed_boulders[" + std::to_string(i) + "]";
    if (!(b.dir_A.allFinite() && b.dir_A.norm() > 0.0))
      p.push_back(name + ".dir_A: must be a finite non-zero direction");
    if (!(b.radius_m > 0.0 && b.radius_m <= 0.1 * mean_radius_m))
      bad(name + ".radius_m", b.radius_m, "must be in (0, 0.1 mean_radius_m]");
    if (!(b.height_m >= 0.0 && b.height_m <= 4.0 * b.radius_m))
      bad(name + ".height_m", b.height_m, "must be in [0, 2 diameter]");
  }
  return p;
}

// One engine and its distributions for the whole construction: the normal distribution keeps
// state between draws, so the steps share these objects (the same numbers as one loop).
struct Terrain::Draws {
  explicit Draws(std::uint64_t seed) : rng(splitmix64(seed ^ 0x7E44A1ULL)) {}
  std::mt19937_64 rng;
  std::uniform_real_distribution<double> u01{0.0, 1.0};
  std::normal_distribution<double> n01{0.0, 1.0};
  double uniform() { return u01(rng); }
  Eigen::Vector3d random_dir() {
    Eigen::Vector3d v;
    do {
      v = Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
    } while (v.norm() < 1e-6);
    return v.normalized();
  }
};

Terrain::Terrain(const TerrainOptions& options) : options_(options) {
  const std::vector<std::string> problems = options.validate();
  if (!problems.empty()) {
    std::string m = "TerrainOptions:";
    for (const auto& s : problems) m += " " + s + ";";
    throw std::invalid_argument(m);
  }
  Draws draws(options.seed);
  draw_waves(&draws);
  draw_octaves(&draws);
  draw_boulders(&draws);
  index_boulders();
  offset_m_ = mean_radius_offset_m();
}

// Low-order irregularity: a cosine has RMS amplitude / sqrt(2) over the sphere (for a
// wavelength short against the sphere), so amplitudes sqrt(2 / K) * rms give the total RMS.
void Terrain::draw_waves(Draws* draws) {
  const int K = options_.irregularity_terms;
  for (int k = 0; k < K; ++k) {
    Wave w;
    const double cycles = 0.3 + 1.3 * draws->uniform();
    w.k = draws->random_dir() * (2.0 * kPi * cycles);
    w.amplitude_m =
        options_.irregularity_rms_m * std::sqrt(2.0 / K) * (0.5 + draws->uniform()) / 1.0;
    w.phase_rad = 2.0 * kPi * draws->uniform();
    waves_.push_back(w);
  }
}

// Roughness octaves, each normalised by the gradient noise's own RMS (measured once).
void Terrain::draw_octaves(Draws* draws) {
  double noise_ms = 0.0;
  {
    std::mt19937_64 r2(12345);
    std::uniform_real_distribution<double> u(0.0, 1000.0);
    const int n = 4096;
    for (int i = 0; i < n; ++i) {
      const double v = gradient_noise(Eigen::Vector3d(u(r2), u(r2), u(r2)), 99);
      noise_ms += v * v;
    }
    noise_ms /= n;
  }
  const double noise_rms = std::sqrt(noise_ms);
  for (double L = options_.roughness_max_wavelength_m;
       L >= options_.roughness_min_wavelength_m * (1.0 - 1e-9); L *= 0.5) {
    Octave o;
    o.inv_wavelength_per_m = 1.0 / L;
    o.amplitude_m = options_.roughness_rms_1m_m * std::pow(L, options_.roughness_hurst) / noise_rms;
    o.shift = Eigen::Vector3d(1000.0 * draws->uniform(), 1000.0 * draws->uniform(),
                              1000.0 * draws->uniform());
    o.salt = splitmix64(options_.seed + 0x51ED27ULL * (octaves_.size() + 1));
    octaves_.push_back(o);
  }
}

// Boulders: truncated power law by inverse CDF, largest and smallest diameters inclusive; then
// the placed ones.
void Terrain::draw_boulders(Draws* draws) {
  const double a = options_.boulder_size_exponent;
  const double n_min = std::pow(options_.boulder_min_diameter_m, -a);
  const double n_max = std::pow(options_.boulder_max_diameter_m, -a);
  const auto count =
      static_cast<std::size_t>(std::llround(options_.boulders_above_1m * (n_min - n_max)));
  boulders_.reserve(count);
  for (std::size_t b = 0; b < count; ++b) {
    Boulder bd;
    bd.dir_A = draws->random_dir();
    const double D = std::pow(n_min - draws->uniform() * (n_min - n_max), -1.0 / a);
    bd.radius_m = 0.5 * D;
    const double ratio =
        options_.boulder_height_ratio_min +
        (options_.boulder_height_ratio_max - options_.boulder_height_ratio_min) * draws->uniform();
    bd.height_m = ratio * D;
    boulders_.push_back(bd);
  }
  for (Boulder b : options_.placed_boulders) {
    b.dir_A.normalize();
    boulders_.push_back(b);
  }
}

// Index: every boulder in every 3D cell that its sphere of influence (|q - b| < R on the
// reference sphere of radius mean_radius_m) touches and that meets the reference sphere.
void Terrain::index_boulders() {
  std::vector<std::pair<std::uint64_t, std::uint32_t>> entries;
  const double r_ref = options_.mean_radius_m;
  const double half_diag = 0.5 * std::sqrt(3.0) * kBoulderCell_m;
  for (std::uint32_t b = 0; b < boulders_.size(); ++b) {
    const Eigen::Vector3d c = boulders_[b].dir_A * r_ref;
    const double R = boulders_[b].radius_m;
    const std::int64_t i0 = cell_of(c.x() - R), i1 = cell_of(c.x() + R);
    const std::int64_t j0 = cell_of(c.y() - R), j1 = cell_of(c.y() + R);
    const std::int64_t k0 = cell_of(c.z() - R), k1 = cell_of(c.z() + R);
    for (std::int64_t i = i0; i <= i1; ++i)
      for (std::int64_t j = j0; j <= j1; ++j)
        for (std::int64_t k = k0; k <= k1; ++k) {
          const Eigen::Vector3d centre =
              (Eigen::Vector3d(i, j, k).array() + 0.5).matrix() * kBoulderCell_m;
          if (std::abs(centre.norm() - r_ref) > half_diag) continue;
          entries.emplace_back(cell_key(i, j, k), b);
        }
  }
  std::sort(entries.begin(), entries.end());
  cell_keys_.reserve(entries.size());
  cell_boulders_.reserve(entries.size());
  for (const auto& e : entries) {
    cell_keys_.push_back(e.first);
    cell_boulders_.push_back(e.second);
  }
}

// Mean-radius offset from a fixed Fibonacci sample (before the offset is applied).
double Terrain::mean_radius_offset_m() const {
  const int n = 20000;
  std::vector<double> r(n);
  tbb::parallel_for(tbb::blocked_range<int>(0, n), [&](const tbb::blocked_range<int>& range) {
    for (int i = range.begin(); i != range.end(); ++i) {
      const Eigen::Vector3d d = fibonacci_dir(i, n);
      const double base = raw_base_m(d);
      r[i] = base + boulder_height_m(d, base) + roughness_m(d);
    }
  });
  double sum = 0.0;
  for (double v : r) sum += v;  // sequential: the same bits whatever the thread count
  return options_.mean_radius_m - sum / n;
}

double Terrain::raw_base_m(const Eigen::Vector3d& d) const {
  const double s = std::clamp(d.z(), -1.0, 1.0);
  const double s2 = s * s;
  const double p2 = 0.5 * (3.0 * s2 - 1.0);
  const double p4 = (35.0 * s2 * s2 - 30.0 * s2 + 3.0) / 8.0;
  double r = options_.mean_radius_m * (1.0 + options_.c20 * p2 + options_.c40 * p4);
  const double lat_deg = std::asin(s) * 180.0 / kPi;
  const double x = lat_deg / options_.ridge_width_deg;
  r += options_.ridge_height_m * std::exp(-0.5 * x * x);
  for (const Wave& w : waves_) r += w.amplitude_m * std::cos(w.k.dot(d) + w.phase_rad);
  return r;
}

double Terrain::boulder_height_m(const Eigen::Vector3d& d, double /*base_m*/) const {
  const Eigen::Vector3d q = d * options_.mean_radius_m;
  const std::uint64_t key = cell_key(cell_of(q.x()), cell_of(q.y()), cell_of(q.z()));
  auto range = std::equal_range(cell_keys_.begin(), cell_keys_.end(), key);
  double h = 0.0;
  for (auto it = range.first; it != range.second; ++it) {
    const Boulder& b = boulders_[cell_boulders_[it - cell_keys_.begin()]];
    const double s2 = (q - b.dir_A * options_.mean_radius_m).squaredNorm();
    const double R2 = b.radius_m * b.radius_m;
    if (s2 >= R2) continue;
    h = std::max(h, b.height_m * std::pow(1.0 - s2 / R2, kDomeExponent));
  }
  return h;
}

double Terrain::roughness_m(const Eigen::Vector3d& d) const {
  const Eigen::Vector3d q = d * options_.mean_radius_m;
  double h = 0.0;
  for (const Octave& o : octaves_)
    h += o.amplitude_m * gradient_noise(q * o.inv_wavelength_per_m + o.shift, o.salt);
  return h;
}

double Terrain::base_radius_m(const Eigen::Vector3d& dir_A) const {
  return raw_base_m(dir_A.normalized()) + offset_m_;
}

double Terrain::radius_m(const Eigen::Vector3d& dir_A) const {
  const Eigen::Vector3d d = dir_A.normalized();
  const double base = raw_base_m(d);
  return base + offset_m_ + boulder_height_m(d, base) + roughness_m(d);
}

Eigen::Vector3d Terrain::surface_point_A(const Eigen::Vector3d& dir_A) const {
  const Eigen::Vector3d d = dir_A.normalized();
  return radius_m(d) * d;
}

namespace {

// Fills vertices_m[i] = terrain point along dirs[i] (+ radial noise), in parallel.
void place_vertices(const Terrain& terrain, const std::vector<Eigen::Vector3d>& dirs,
                    double noise_sd_m, std::uint64_t noise_seed, TriangleMesh* mesh) {
  mesh->vertices_m.resize(dirs.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, dirs.size(), 1024),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        const Eigen::Vector3d d = dirs[i].normalized();
                        double r = terrain.radius_m(d);
                        if (noise_sd_m > 0.0) r += noise_sd_m * hashed_normal(noise_seed, i);
                        mesh->vertices_m[i] = r * d;
                      }
                    });
}

}  // namespace

TriangleMesh make_global_mesh(const Terrain& terrain, int n, double radial_noise_sd_m,
                              std::uint64_t noise_seed) {
  if (n < 1) throw std::invalid_argument("make_global_mesh: cells_per_edge must be >= 1");
  const std::int64_t m = n + 1;
  std::unordered_map<std::uint64_t, std::uint32_t> index;
  index.reserve(static_cast<std::size_t>(6 * n * n + 2));
  std::vector<Eigen::Vector3d> dirs;
  auto coord = [n](std::int64_t t) { return std::tan((double(t) / n - 0.5) * 0.5 * kPi); };
  auto vertex = [&](std::int64_t i, std::int64_t j, std::int64_t k) {
    const std::uint64_t key = static_cast<std::uint64_t>((i * m + j) * m + k);
    auto it = index.find(key);
    if (it != index.end()) return it->second;
    const auto id = static_cast<std::uint32_t>(dirs.size());
    dirs.push_back(Eigen::Vector3d(coord(i), coord(j), coord(k)).normalized());
    index.emplace(key, id);
    return id;
  };
  TriangleMesh mesh;
  mesh.facets.reserve(static_cast<std::size_t>(12) * n * n);
  for (int axis = 0; axis < 3; ++axis) {
    for (int side = 0; side < 2; ++side) {
      const std::int64_t fixed = side == 0 ? 0 : n;
      auto lattice = [&](std::int64_t p, std::int64_t q) {
        std::int64_t l[3];
        l[axis] = fixed;
        l[(axis + 1) % 3] = p;
        l[(axis + 2) % 3] = q;
        return vertex(l[0], l[1], l[2]);
      };
      for (std::int64_t p = 0; p < n; ++p)
        for (std::int64_t q = 0; q < n; ++q) {
          const std::uint32_t v00 = lattice(p, q), v10 = lattice(p + 1, q),
                              v11 = lattice(p + 1, q + 1), v01 = lattice(p, q + 1);
          std::array<std::uint32_t, 3> f1{v00, v10, v11}, f2{v00, v11, v01};
          orient_outward(dirs[f1[0]], dirs[f1[1]], dirs[f1[2]], &f1);
          orient_outward(dirs[f2[0]], dirs[f2[1]], dirs[f2[2]], &f2);
          mesh.facets.push_back(f1);
          mesh.facets.push_back(f2);
        }
    }
  }
  place_vertices(terrain, dirs, radial_noise_sd_m, noise_seed, &mesh);
  mesh.source = "synthetic global cube-sphere n=" + std::to_string(n);
  return mesh;
}

std::vector<std::string> TileSpec::validate() const {
  std::vector<std::string> p;
  if (!(std::abs(centre_dir_A.norm() - 1.0) < 1e-9)) p.push_back("centre_dir_A: must be unit");
  if (!(std::abs(axis_u_A.norm() - 1.0) < 1e-9)) p.push_back("axis_u_A: must be unit");
  if (!(std::abs(axis_u_A.dot(centre_dir_A)) < 1e-9))
    p.push_back("axis_u_A: must be orthogonal to centre_dir_A");
  if (!(plane_radius_m > 0.0))
    p.push_back("plane_radius_m = " + std::to_string(plane_radius_m) + ": must be > 0");
  if (!(spacing_m > 0.0)) p.push_back("spacing_m = " + std::to_string(spacing_m) + ": must be > 0");
  if (!(half_u_m > 0.0 && half_v_m > 0.0)) p.push_back("half_u_m, half_v_m: must be > 0");
  if (!(half_u_m < 2.0 * plane_radius_m && half_v_m < 2.0 * plane_radius_m))
    p.push_back("half_u_m, half_v_m: must be < 2 plane_radius_m (gnomonic tile)");
  if (!(shift_u_m >= 0.0 && shift_u_m < spacing_m && shift_v_m >= 0.0 && shift_v_m < spacing_m))
    p.push_back("shift_u_m, shift_v_m: must be in [0, spacing_m)");
  if (p.empty() && num_vertices() > 200'000'000ULL) p.push_back("tile has more than 2e8 vertices");
  return p;
}

namespace {
// Grid coordinates covering [-half, half] with the shift applied.
std::vector<double> axis_coords(double half, double spacing, double shift) {
  std::vector<double> x;
  double x0 = -half + shift;
  if (shift > 0.0) x0 -= spacing;
  const auto n = static_cast<std::size_t>(std::ceil((half - x0) / spacing - 1e-9)) + 1;
  x.reserve(n);
  for (std::size_t i = 0; i < n; ++i) x.push_back(x0 + spacing * static_cast<double>(i));
  return x;
}
}  // namespace

std::size_t TileSpec::num_vertices() const {
  if (!(spacing_m > 0.0) || !(half_u_m > 0.0) || !(half_v_m > 0.0)) return 0;
  const double nu = std::ceil(2.0 * half_u_m / spacing_m) + 2.0;
  const double nv = std::ceil(2.0 * half_v_m / spacing_m) + 2.0;
  return static_cast<std::size_t>(std::min(nu * nv, 1e18));
}

Eigen::Vector2d tile_coordinates(const TileSpec& tile, const Eigen::Vector3d& point_A) {
  const Eigen::Vector3d d = point_A.normalized();
  const Eigen::Vector3d& c = tile.centre_dir_A;
  const Eigen::Vector3d ev = c.cross(tile.axis_u_A);
  const Eigen::Vector3d t = tile.plane_radius_m / d.dot(c) * d - tile.plane_radius_m * c;
  return {t.dot(tile.axis_u_A), t.dot(ev)};
}

TileSpec fit_tile(const std::vector<Eigen::Vector3d>& points_A, double margin_m, double spacing_m,
                  const std::string& name) {
  if (points_A.empty()) throw std::invalid_argument("fit_tile: no points");
  if (!(spacing_m > 0.0)) throw std::invalid_argument("fit_tile: spacing_m must be > 0");
  TileSpec tile;
  tile.name = name;
  tile.spacing_m = spacing_m;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double rsum = 0.0;
  for (const auto& p : points_A) {
    sum += p.normalized();
    rsum += p.norm();
  }
  tile.plane_radius_m = rsum / static_cast<double>(points_A.size());
  tile.centre_dir_A = sum.normalized();
  const Eigen::Vector3d& c0 = tile.centre_dir_A;
  Eigen::Vector3d e1 =
      (std::abs(c0.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY());
  e1 = (e1 - e1.dot(c0) * c0).normalized();
  tile.axis_u_A = e1;
  // Principal axes of the gnomonic coordinates.
  Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  std::vector<Eigen::Vector2d> xy;
  xy.reserve(points_A.size());
  for (const auto& p : points_A) xy.push_back(tile_coordinates(tile, p));
  for (const auto& v : xy) mean += v;
  mean /= static_cast<double>(xy.size());
  for (const auto& v : xy) cov += (v - mean) * (v - mean).transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(cov);
  const Eigen::Vector2d major = eig.eigenvectors().col(1);
  const Eigen::Vector3d e2 = c0.cross(e1);
  tile.axis_u_A = (major.x() * e1 + major.y() * e2).normalized();
  // Re-centre on the bounding box twice (the gnomonic map is not linear).
  for (int pass = 0; pass < 2; ++pass) {
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = Eigen::Vector2d::Constant(-1e300);
    for (const auto& p : points_A) {
      const Eigen::Vector2d v = tile_coordinates(tile, p);
      lo = lo.cwiseMin(v);
      hi = hi.cwiseMax(v);
    }
    const Eigen::Vector2d mid = 0.5 * (lo + hi);
    const Eigen::Vector3d ev = tile.centre_dir_A.cross(tile.axis_u_A);
    const Eigen::Vector3d centre =
        tile.plane_radius_m * tile.centre_dir_A + mid.x() * tile.axis_u_A + mid.y() * ev;
    tile.centre_dir_A = centre.normalized();
    Eigen::Vector3d u = tile.axis_u_A - tile.axis_u_A.dot(tile.centre_dir_A) * tile.centre_dir_A;
    tile.axis_u_A = u.normalized();
    tile.half_u_m = 0.5 * (hi.x() - lo.x()) + margin_m;
    tile.half_v_m = 0.5 * (hi.y() - lo.y()) + margin_m;
  }
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = Eigen::Vector2d::Constant(-1e300);
  for (const auto& p : points_A) {
    const Eigen::Vector2d v = tile_coordinates(tile, p);
    lo = lo.cwiseMin(v);
    hi = hi.cwiseMax(v);
  }
  tile.half_u_m = std::max(std::abs(lo.x()), std::abs(hi.x())) + margin_m;
  tile.half_v_m = std::max(std::abs(lo.y()), std::abs(hi.y())) + margin_m;
  tile.half_u_m = std::max(tile.half_u_m, spacing_m);
  tile.half_v_m = std::max(tile.half_v_m, spacing_m);
  return tile;
}

TriangleMesh make_tile_mesh(const Terrain& terrain, const TileSpec& tile, double radial_noise_sd_m,
                            std::uint64_t noise_seed) {
  const std::vector<std::string> problems = tile.validate();
  if (!problems.empty()) {
    std::string m = "TileSpec " + tile.name + ":";
    for (const auto& s : problems) m += " " + s + ";";
    throw std::invalid_argument(m);
  }
  const std::vector<double> xs = axis_coords(tile.half_u_m, tile.spacing_m, tile.shift_u_m);
  const std::vector<double> ys = axis_coords(tile.half_v_m, tile.spacing_m, tile.shift_v_m);
  const std::size_t nu = xs.size(), nv = ys.size();
  const Eigen::Vector3d c = tile.centre_dir_A, eu = tile.axis_u_A, ev = c.cross(eu);
  std::vector<Eigen::Vector3d> dirs(nu * nv);
  for (std::size_t j = 0; j < nv; ++j)
    for (std::size_t i = 0; i < nu; ++i)
      dirs[j * nu + i] = (tile.plane_radius_m * c + xs[i] * eu + ys[j] * ev).normalized();
  TriangleMesh mesh;
  mesh.facets.reserve(2 * (nu - 1) * (nv - 1));
  for (std::size_t j = 0; j + 1 < nv; ++j)
    for (std::size_t i = 0; i + 1 < nu; ++i) {
      const auto v00 = static_cast<std::uint32_t>(j * nu + i);
      const auto v10 = v00 + 1;
      const auto v01 = static_cast<std::uint32_t>(v00 + nu);
      const auto v11 = v01 + 1;
      std::array<std::uint32_t, 3> f1{v00, v10, v11}, f2{v00, v11, v01};
      orient_outward(dirs[f1[0]], dirs[f1[1]], dirs[f1[2]], &f1);
      orient_outward(dirs[f2[0]], dirs[f2[1]], dirs[f2[2]], &f2);
      mesh.facets.push_back(f1);
      mesh.facets.push_back(f2);
    }
  place_vertices(terrain, dirs, radial_noise_sd_m, noise_seed, &mesh);
  mesh.source = "synthetic tile " + tile.name;
  return mesh;
}

}  // namespace xcal::dtm
