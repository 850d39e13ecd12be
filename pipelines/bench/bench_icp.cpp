// Benchmarks of the registration against PCL's IterativeClosestPointWithNormals, each on the same
// clouds and target in the same run.
// 1. The rigid robust point-to-plane ICP: a GNC-like scan (250 k points, 1 m line-of-sight noise,
//    2 % gross outliers skewed above the surface) against a 150 m x 150 m, 10 cm target (2.25 M
//    points with normals), with a known rigid offset. Both get the same maximum correspondence
//    distance and iteration cap; PCL works in float32, so its clouds are centred on the target
//    centroid first (its traps). Also the raw nearest-neighbour query rate of both KD-trees.
// 2. The calibration ICP (range bias and boresight) of a ray-traced flash strip over the same
//    rough terrain: 150 frames of 14 x 14 pixels at 700 m (29 400 pixels, the pipeline's cap of
//    30 000), a known bias and boresight, 0.65 m line-of-sight noise and 2 % near-side returns;
//    the target is the terrain mesh voxelised at 10 cm, its voxel plane map built once. The GLS
//    (registration::fit_flash_calibration) fits the same pixels; PCL aligns the same pixels,
//    projected at the a-priori geometry, to the same target samples with the same cut (2 m) and
//    iteration cap (30). The ICP is also timed on one thread (PCL's is single-threaded), and
//    both estimators fit 48 more noise draws of the strip (RMS errors over the draws).
// Ends with `bench icp: speed_vs_pcl=R error_vs_pcl=E nn_queries_per_s=Q ... calib_icp_s=S
// calib_icp_vs_pcl=V calib_icp_bias_err_mm=B calib_icp_boresight_err_mdeg=A gls_bias_err_mm=...
// calib_icp_1thread_vs_pcl=T ... calib_icp_bias_rms_err_mm=M gls_bias_rms_err_mm=G ...`.
#include <benchmark/benchmark.h>
#include <fmt/format.h>
#include <sys/resource.h>
#include <tbb/global_control.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "dtm/ray_scene.hpp"
#include "dtm/voxel_dtm.hpp"
#include "lidar/frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/world.hpp"
#include "registration/calibration_icp.hpp"
#include "registration/flash_calibration.hpp"
#include "registration/icp.hpp"
#include "registration/voxel_plane_map.hpp"

#ifdef XCAL_HAVE_PCL
#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/icp.h>
#include <pcl/search/kdtree.h>
#endif

namespace {

using Vec3 = Eigen::Vector3d;
namespace reg = xcal::registration;
namespace lidar = xcal::lidar;

constexpr int kMaxIterations = 30;
constexpr double kMaxCorrespondence_m = 5.0;
constexpr std::size_t kScanPoints = 250000;
constexpr double kTileHalf_m = 75.0;  // 1501 x 1501 = 2.25 M target points at 10 cm
constexpr double kScanHalf_m = 35.0;  // a 70 m footprint (6 deg at 700 m)
const Vec3 kTileOrigin_A(120.0, -80.0, 230.0);

/// Rough heightfield: sines of 6-30 m wavelength plus Gaussian boulders.
struct Terrain {
  struct Sine {
    double a, kx, ky, phase;
  };
  struct Bump {
    double x, y, h, w;
  };
  std::vector<Sine> sines;
  std::vector<Bump> bumps;
  Terrain() {
    std::mt19937 rng(2019);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double wavelengths[] = {30.0, 17.0, 11.0, 7.5, 6.0};
    const double amplitudes[] = {1.8, 0.9, 0.6, 0.35, 0.25};
    for (int k = 0; k < 5; ++k) {
      for (int rep = 0; rep < 2; ++rep) {
        const double dir = 2.0 * M_PI * u(rng), kk = 2.0 * M_PI / wavelengths[k];
        sines.push_back(
            {amplitudes[k], kk * std::cos(dir), kk * std::sin(dir), 2.0 * M_PI * u(rng)});
      }
    }
    for (int b = 0; b < 250; ++b) {
      bumps.push_back({-kTileHalf_m + 2 * kTileHalf_m * u(rng),
                       -kTileHalf_m + 2 * kTileHalf_m * u(rng), 1.0 + 2.0 * u(rng),
                       1.5 + 2.0 * u(rng)});
    }
  }
  double height(double x, double y, double* gx, double* gy) const {
    double z = 0.0, fx = 0.0, fy = 0.0;
    for (const Sine& s : sines) {
      const double arg = s.kx * x + s.ky * y + s.phase;
      z += s.a * std::sin(arg);
      fx += s.a * s.kx * std::cos(arg);
      fy += s.a * s.ky * std::cos(arg);
    }
    for (const Bump& b : bumps) {
      const double dx = x - b.x, dy = y - b.y, w2 = b.w * b.w;
      if (dx * dx + dy * dy > 25.0 * w2) continue;
      const double e = b.h * std::exp(-(dx * dx + dy * dy) / (2.0 * w2));
      z += e;
      fx -= e * dx / w2;
      fy -= e * dy / w2;
    }
    *gx = fx;
    *gy = fy;
    return z;
  }
};

struct World {
  xcal::dtm::VoxelDtm target;
  std::vector<Vec3> scan_points;  ///< scan frame
  Eigen::Isometry3d T_true = Eigen::Isometry3d::Identity();
};

World& world() {
  static World w = [] {
    World out;
    const Terrain terrain;
    const int n = static_cast<int>(std::lround(2.0 * kTileHalf_m / 0.10));
    out.target.points_A.reserve(std::size_t(n + 1) * (n + 1));
    out.target.normals_A.reserve(std::size_t(n + 1) * (n + 1));
    for (int i = 0; i <= n; ++i) {
      for (int j = 0; j <= n; ++j) {
        const double x = -kTileHalf_m + 0.1 * i, y = -kTileHalf_m + 0.1 * j;
        double gx, gy;
        const double z = terrain.height(x, y, &gx, &gy);
        out.target.points_A.push_back(kTileOrigin_A + Vec3(x, y, z));
        out.target.normals_A.push_back(Vec3(-gx, -gy, 1.0).normalized());
      }
    }
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(-kScanHalf_m, kScanHalf_m), u01(0.0, 1.0);
    std::normal_distribution<double> noise(0.0, 1.0);
    const Vec3 sensor = kTileOrigin_A + Vec3(0.0, 0.0, 700.0);
    out.T_true.linear() =
        Eigen::AngleAxisd(3.5e-3, Vec3(0.4, -0.3, 0.87).normalized()).toRotationMatrix();
    out.T_true.translation() = Vec3(0.35, -0.25, 0.30);
    const Eigen::Isometry3d T_scan_from_target = out.T_true.inverse();
    for (std::size_t k = 0; k < kScanPoints; ++k) {
      const double x = u(rng), y = u(rng);
      double gx, gy;
      const Vec3 s = kTileOrigin_A + Vec3(x, y, terrain.height(x, y, &gx, &gy));
      const Vec3 los = (s - sensor).normalized();
      double e = noise(rng);
      // 2 % gross outliers, 1-30 m off, four in five above the surface (toward the sensor).
      if (u01(rng) < 0.02) e = (u01(rng) < 0.8 ? -1.0 : 1.0) * (1.0 + 29.0 * u01(rng));
      out.scan_points.push_back(T_scan_from_target * (s + e * los));
    }
    return out;
  }();
  return w;
}

/// RMS over the scan points of |T_est p - T_true p|: rotation and translation error together.
double pose_error_m(const Eigen::Isometry3d& T_est) {
  const World& w = world();
  double sum = 0.0;
  for (const Vec3& p : w.scan_points) sum += (T_est * p - w.T_true * p).squaredNorm();
  return std::sqrt(sum / double(w.scan_points.size()));
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

/// Process CPU seconds (all threads): on a shared, loaded machine the wall clock is unreliable.
double cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

// --- The flash strip of the calibration ICP (benchmark 2) ---------------------------------------

constexpr double kT0_s = 6.2e8;  // TDB, mid-strip
constexpr int kFrames = 150;
constexpr int kPixelsPerSide = 14;
constexpr double kFramePeriod_s = 1.0;
constexpr double kPixelPitch_rad = 2.0e-3;  // 14 x 2 mrad: an 18 m wide strip at 700 m
constexpr double kAltitude_m = 700.0;
constexpr double kSpeed_m_s = 0.2;  // a 30 m long strip
constexpr double kPixelNoise_m = 0.65;
constexpr double kNearSideFraction = 0.02;  // returns 1-2.5 m short of the surface
constexpr double kTrueBias_m = 0.42;
const Eigen::Vector2d kTrueBoresight_mdeg(4.1, -2.7);
constexpr double kRadToMdeg = 180.0e3 / M_PI;
constexpr double kCalibCut_m = 2.0;  // the calibration ICP's default max_correspondence_m
constexpr double kTerrainHalf_m = 40.0;
constexpr double kMeshCell_m = 0.25;

constexpr std::uint64_t kNoiseSeed = 2026;  // the strip's own draw (the single-run keys)
constexpr int kNoiseSeeds = 48;             // the Monte Carlo over noise draws (seeds 1..48)

// The measured ranges: the true ones plus the pixel noise, a fraction of them near-side returns.
std::vector<double> noisy_ranges(const std::vector<double>& true_range_m, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, kPixelNoise_m);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::vector<double> out;
  out.reserve(true_range_m.size());
  for (double r : true_range_m) {
    double e = noise(rng);
    if (u01(rng) < kNearSideFraction) e = -(1.0 + 1.5 * u01(rng));
    out.push_back(r + e);
  }
  return out;
}

struct FlashStrip {
  lidar::World world;
  std::unique_ptr<xcal::dtm::RayScene> scene;
  xcal::dtm::VoxelDtm target;
  reg::CalibrationIcpRows rows;      ///< group = frame
  reg::FlashFitRows fit_rows;        ///< the same pixels, a-priori model results
  std::vector<double> true_range_m;  ///< the traced ranges at the truth, before the noise
  std::vector<Vec3> apriori_A;       ///< the pixels projected at the a-priori (zero) geometry
  Vec3 view_A = Vec3::Zero();        ///< mean line of sight
  double generate_s = 0.0;
};

// A body at rest with A = B = N (as tests/registration/calibration_icp_test.cpp), the spacecraft
// 700 m above the tile origin moving along +x, nadir pointing (S +z down).
lidar::World strip_world() {
  lidar::World w;
  w.body.rotation.pole_ra_deg = -90.0;
  std::vector<lidar::StateSample> body, sc;
  const Vec3 v_sc(kSpeed_m_s, 0.0, 0.0);
  const double half_s = 0.5 * kFrames * kFramePeriod_s;
  for (double dt = -2 * half_s; dt <= 2 * half_s; dt += 10.0) {
    body.push_back({kT0_s + dt, Vec3(1.2e11, -8.0e10, -3.5e10), Vec3::Zero()});
    sc.push_back({kT0_s + dt, kTileOrigin_A + Vec3(0, 0, kAltitude_m) + dt * v_sc, v_sc});
  }
  w.body.ephemeris_ssb = lidar::EphemerisTable(body);
  w.spacecraft.ephemeris_body = lidar::EphemerisTable(sc);
  Eigen::Matrix3d R_N_from_S;
  R_N_from_S << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  const Eigen::Vector4d q = lidar::wxyz_from_rotation(R_N_from_S);
  w.spacecraft.attitude = lidar::AttitudeTable({{kT0_s - 2 * half_s, q}, {kT0_s + 2 * half_s, q}});
  return w;
}

FlashStrip& flash_strip() {
  static FlashStrip s = [] {
    const auto t0 = std::chrono::steady_clock::now();
    FlashStrip out;
    out.world = strip_world();
    const Terrain terrain;
    xcal::dtm::TriangleMesh mesh;
    const int n = static_cast<int>(std::lround(2.0 * kTerrainHalf_m / kMeshCell_m));
    for (int j = 0; j <= n; ++j) {
      for (int i = 0; i <= n; ++i) {
        const double x = -kTerrainHalf_m + i * kMeshCell_m, y = -kTerrainHalf_m + j * kMeshCell_m;
        double gx, gy;
        mesh.vertices_m.push_back(kTileOrigin_A + Vec3(x, y, terrain.height(x, y, &gx, &gy)));
      }
    }
    for (int j = 0; j < n; ++j) {
      for (int i = 0; i < n; ++i) {
        const std::uint32_t a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
        mesh.facets.push_back({a, b, d});
        mesh.facets.push_back({a, d, c});
      }
    }
    std::vector<xcal::dtm::TriangleMesh> meshes{mesh};
    out.scene = std::make_unique<xcal::dtm::RayScene>(std::move(meshes));
    for (int f = 0; f < kFrames; ++f) {
      const double t = kT0_s + (f - 0.5 * (kFrames - 1)) * kFramePeriod_s;
      for (int r = 0; r < kPixelsPerSide; ++r) {
        for (int c = 0; c < kPixelsPerSide; ++c) {
          const double half = 0.5 * (kPixelsPerSide - 1);
          out.rows.t_tdb_s.push_back(t);
          out.rows.los_L.push_back(Vec3(std::tan((c - half) * kPixelPitch_rad),
                                        std::tan((r - half) * kPixelPitch_rad), 1.0)
                                       .normalized());
          out.rows.group.push_back(static_cast<std::uint32_t>(f));
        }
      }
    }
    lidar::InstrumentGeometry truth;
    truth.range_bias_m = kTrueBias_m;
    truth.boresight_rad = kTrueBoresight_mdeg / kRadToMdeg;
    lidar::ModelOptions ranges_only;
    ranges_only.compute_partials = false;
    const auto traced = lidar::compute_ranges(out.world, truth, *out.scene, out.rows.t_tdb_s,
                                              out.rows.los_L, ranges_only);
    out.true_range_m = lidar::model_ranges_m(traced);  // NaN where the ray missed (none here)
    out.rows.range_m = noisy_ranges(out.true_range_m, kNoiseSeed);
    // The GLS's rows: the same pixels with the a-priori model results (partials on).
    const lidar::InstrumentGeometry apriori;
    reg::FlashFitRows& fr = out.fit_rows;
    fr.t_tdb_s = out.rows.t_tdb_s;
    fr.los_L = out.rows.los_L;
    fr.range_m = out.rows.range_m;
    fr.frame = out.rows.group;
    fr.intensity_dn.assign(fr.t_tdb_s.size(), 500.0);
    fr.on_jump_frame.assign(fr.t_tdb_s.size(), 0);
    fr.model = lidar::compute_ranges(out.world, apriori, *out.scene, fr.t_tdb_s, fr.los_L,
                                     lidar::model_ranges_m(traced), lidar::ModelOptions{});
    // PCL's source and the target's extent: the pixels at the a-priori geometry.
    const auto projected = lidar::project_ranges(out.world, apriori, out.rows.t_tdb_s,
                                                 out.rows.los_L, out.rows.range_m);
    Eigen::AlignedBox3d box;
    for (std::size_t i = 0; i < projected.size(); ++i) {
      if (projected[i].status != lidar::ShotStatus::kValid) continue;
      out.apriori_A.push_back(projected[i].point_A);
      box.extend(projected[i].point_A);
      const double dt = out.rows.t_tdb_s[i] - kT0_s;
      const Vec3 sensor = kTileOrigin_A + Vec3(kSpeed_m_s * dt, 0.0, kAltitude_m);
      out.view_A += (projected[i].point_A - sensor).normalized();
    }
    out.view_A.normalize();
    box.min().array() -= 3.0;  // the pipeline's target_margin_m
    box.max().array() += 3.0;
    xcal::dtm::VoxelDtmOptions voxel;
    voxel.voxel_m = 0.10;
    out.target = xcal::dtm::voxelize_mesh(out.scene->mesh(0), box, voxel);
    out.generate_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return out;
  }();
  return s;
}

struct Outcome {
  double build_s = 0, align_s = 0, align_cpu_s = 0, error_m = 0, nn_per_s = 0;
  int iterations = 0;
  std::string status;
};
Outcome g_xcal, g_pcl;

void BM_XcalIcp(benchmark::State& state) {
  const World& w = world();
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    const reg::PlaneTarget target(w.target);
    g_xcal.build_s = seconds_since(t0);
    reg::IcpOptions options;
    options.max_iterations = kMaxIterations;
    options.max_correspondence_m = kMaxCorrespondence_m;
    t0 = std::chrono::steady_clock::now();
    const double c0 = cpu_s();
    const reg::IcpResult result =
        reg::align(w.scan_points, target, Eigen::Isometry3d::Identity(), options);
    g_xcal.align_s = seconds_since(t0);
    g_xcal.align_cpu_s = cpu_s() - c0;
    g_xcal.iterations = result.iterations;
    g_xcal.error_m = pose_error_m(result.T_target_from_scan);
    g_xcal.status = reg::termination_name(result.termination);
    benchmark::DoNotOptimize(result.T_target_from_scan);
    // Raw KD-tree rate: one nearest neighbour per scan point, one thread.
    t0 = std::chrono::steady_clock::now();
    std::size_t checksum = 0;
    for (const Vec3& p : w.scan_points) checksum += target.nearest(p).index;
    g_xcal.nn_per_s = double(w.scan_points.size()) / seconds_since(t0);
    benchmark::DoNotOptimize(checksum);
  }
  state.counters["align_s"] = g_xcal.align_s;
  state.counters["build_s"] = g_xcal.build_s;
  state.counters["iterations"] = g_xcal.iterations;
  state.counters["error_mm"] = 1e3 * g_xcal.error_m;
  state.counters["nn_per_s"] = g_xcal.nn_per_s;
  state.SetItemsProcessed(int64_t(state.iterations()) * int64_t(w.scan_points.size()));
}
BENCHMARK(BM_XcalIcp)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();

struct CalibOutcome {
  double map_s = 0, icp_s = 0, icp_cpu_s = 0, gls_s = 0;
  double icp_1thread_s = 0;  ///< the ICP with one TBB thread, best of three
  /// |estimate - truth|: the bias in mm, the boresight as the norm of the (dx, dy) error in mdeg.
  double icp_bias_err_mm = 0, icp_boresight_err_mdeg = 0, gls_bias_err_mm = 0,
         gls_boresight_err_mdeg = 0;
  double icp_bias_sigma_mm = 0, icp_boresight_sigma_mdeg = 0, gls_bias_sigma_mm = 0,
         gls_boresight_sigma_mdeg = 0;            ///< the sigma norms alike
  double projection_s = 0, projection_cpu_s = 0;  ///< one exact projection of the pixels
  int icp_iterations = 0, icp_projections = 0;
  std::string icp_status, gls_status;
  double pcl_tree_s = 0, pcl_align_s = 0, pcl_align_cpu_s = 0;
  int pcl_iterations = 0;
  std::string pcl_status;
  /// The same ICP with the L1 alone (no biweight phase) and with the pairs from the samples
  /// instead of the cells' planes: errors, time, and the largest difference of the three
  /// parameters from the default's in the default's sigmas.
  double l1_bias_err_mm = 0, l1_boresight_err_mdeg = 0, l1_s = 0;
  double samples_bias_err_mm = 0, samples_boresight_err_mdeg = 0, samples_s = 0;
  double samples_diff_sigmas = 0;
  int samples_iterations = 0;
};
CalibOutcome g_calib;

void BM_CalibrationIcp(benchmark::State& state) {
  const FlashStrip& s = flash_strip();
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    reg::VoxelPlaneMapOptions map_options;
    map_options.view_A = s.view_A;
    const reg::VoxelPlaneMap map(s.target, map_options);
    g_calib.map_s = seconds_since(t0);
    t0 = std::chrono::steady_clock::now();
    const double c0 = cpu_s();
    const reg::CalibrationIcpResult r = reg::calibration_icp(s.world, lidar::InstrumentGeometry{},
                                                             lidar::ModelOptions{}, s.rows, map);
    g_calib.icp_s = seconds_since(t0);
    g_calib.icp_cpu_s = cpu_s() - c0;
    g_calib.icp_status = reg::calibration_icp_status_name(r.status);
    g_calib.icp_iterations = r.iterations;
    g_calib.icp_projections = r.num_projections;
    g_calib.icp_bias_err_mm = 1e3 * std::abs(r.range_bias_m - kTrueBias_m);
    g_calib.icp_boresight_err_mdeg = (r.boresight_rad * kRadToMdeg - kTrueBoresight_mdeg).norm();
    g_calib.icp_bias_sigma_mm = 1e3 * r.range_bias_sigma_m;
    g_calib.icp_boresight_sigma_mdeg = (r.boresight_sigma_rad * kRadToMdeg).norm();
    benchmark::DoNotOptimize(r.range_bias_m);
    // The variants, after the timed default.
    const auto variant = [&](const reg::CalibrationIcpOptions& options, double* bias_err_mm,
                             double* boresight_err_mdeg, double* wall_s) {
      const auto tv = std::chrono::steady_clock::now();
      reg::CalibrationIcpResult v = reg::calibration_icp(
          s.world, lidar::InstrumentGeometry{}, lidar::ModelOptions{}, s.rows, map, options);
      *wall_s = seconds_since(tv);
      *bias_err_mm = 1e3 * std::abs(v.range_bias_m - kTrueBias_m);
      *boresight_err_mdeg = (v.boresight_rad * kRadToMdeg - kTrueBoresight_mdeg).norm();
      return v;
    };
    // On one thread, as PCL's ICP runs (the result is bitwise the same at any thread count):
    // best of three, so that the ratio compares the work and not the pool's spinning workers.
    {
      const tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
      g_calib.icp_1thread_s = 1e300;
      for (int k = 0; k < 3; ++k) {
        const auto t1 = std::chrono::steady_clock::now();
        const reg::CalibrationIcpResult r1 = reg::calibration_icp(
            s.world, lidar::InstrumentGeometry{}, lidar::ModelOptions{}, s.rows, map);
        g_calib.icp_1thread_s = std::min(g_calib.icp_1thread_s, seconds_since(t1));
        benchmark::DoNotOptimize(r1.range_bias_m);
      }
    }
    reg::CalibrationIcpOptions l1_only;
    l1_only.biweight_iterations = 0;
    variant(l1_only, &g_calib.l1_bias_err_mm, &g_calib.l1_boresight_err_mdeg, &g_calib.l1_s);
    reg::CalibrationIcpOptions samples;
    samples.use_cell_planes = false;
    const reg::CalibrationIcpResult v =
        variant(samples, &g_calib.samples_bias_err_mm, &g_calib.samples_boresight_err_mdeg,
                &g_calib.samples_s);
    g_calib.samples_iterations = v.iterations;
    g_calib.samples_diff_sigmas =
        std::max({std::abs(v.range_bias_m - r.range_bias_m) / r.range_bias_sigma_m,
                  std::abs(v.boresight_rad.x() - r.boresight_rad.x()) / r.boresight_sigma_rad.x(),
                  std::abs(v.boresight_rad.y() - r.boresight_rad.y()) / r.boresight_sigma_rad.y()});
    // Where its time goes: one exact projection of every pixel (eqs. 10-11) on its own.
    const double c1 = cpu_s();
    t0 = std::chrono::steady_clock::now();
    const auto projected = lidar::project_ranges(s.world, lidar::InstrumentGeometry{},
                                                 s.rows.t_tdb_s, s.rows.los_L, s.rows.range_m);
    g_calib.projection_s = seconds_since(t0);
    g_calib.projection_cpu_s = cpu_s() - c1;
    benchmark::DoNotOptimize(projected.data());
  }
  state.counters["map_s"] = g_calib.map_s;
  state.counters["icp_s"] = g_calib.icp_s;
  state.counters["iterations"] = g_calib.icp_iterations;
  state.counters["bias_err_mm"] = g_calib.icp_bias_err_mm;
  state.counters["boresight_err_mdeg"] = g_calib.icp_boresight_err_mdeg;
}
BENCHMARK(BM_CalibrationIcp)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();

void BM_FlashGls(benchmark::State& state) {
  const FlashStrip& s = flash_strip();
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const reg::FlashCalibrationResult fit = reg::fit_flash_calibration(
        s.world, lidar::InstrumentGeometry{}, *s.scene, lidar::ModelOptions{}, s.fit_rows);
    g_calib.gls_s = seconds_since(t0);
    g_calib.gls_status = xcal::registration::lsq_status_name(fit.fit.status);
    g_calib.gls_bias_err_mm = 1e3 * std::abs(fit.range_bias_m - kTrueBias_m);
    g_calib.gls_boresight_err_mdeg = (fit.boresight_rad * kRadToMdeg - kTrueBoresight_mdeg).norm();
    g_calib.gls_bias_sigma_mm = 1e3 * fit.range_bias_sigma_m;
    g_calib.gls_boresight_sigma_mdeg = (fit.boresight_sigma_rad * kRadToMdeg).norm();
    benchmark::DoNotOptimize(fit.range_bias_m);
  }
  state.counters["gls_s"] = g_calib.gls_s;
  state.counters["bias_err_mm"] = g_calib.gls_bias_err_mm;
  state.counters["boresight_err_mdeg"] = g_calib.gls_boresight_err_mdeg;
}
BENCHMARK(BM_FlashGls)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();

#ifdef XCAL_HAVE_PCL
/// PCL keeps the iteration count protected.
class CountingIcp
    : public pcl::IterativeClosestPointWithNormals<pcl::PointNormal, pcl::PointNormal> {
 public:
  int iterations() const { return nr_iterations_; }
};

void BM_PclIcpWithNormals(benchmark::State& state) {
  const World& w = world();
  using Cloud = pcl::PointCloud<pcl::PointNormal>;
  // float32 points: centre everything on the target centroid (in double) before converting.
  Vec3 c = Vec3::Zero();
  for (const Vec3& p : w.target.points_A) c += p;
  c /= double(w.target.points_A.size());
  Cloud::Ptr target(new Cloud), source(new Cloud);
  target->resize(w.target.size());
  for (std::size_t i = 0; i < w.target.size(); ++i) {
    const Vec3 p = w.target.points_A[i] - c;
    const Vec3& n = w.target.normals_A[i];
    pcl::PointNormal& q = (*target)[i];
    q.x = float(p.x()), q.y = float(p.y()), q.z = float(p.z());
    q.normal_x = float(n.x()), q.normal_y = float(n.y()), q.normal_z = float(n.z());
  }
  source->resize(w.scan_points.size());
  for (std::size_t i = 0; i < w.scan_points.size(); ++i) {
    const Vec3 p = w.scan_points[i] - c;
    pcl::PointNormal& q = (*source)[i];
    q.x = float(p.x()), q.y = float(p.y()), q.z = float(p.z());
    q.normal_x = 0.f, q.normal_y = 0.f, q.normal_z = 1.f;  // unused by the point-to-plane LLS
  }
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    pcl::search::KdTree<pcl::PointNormal>::Ptr tree(new pcl::search::KdTree<pcl::PointNormal>);
    tree->setInputCloud(target);
    g_pcl.build_s = seconds_since(t0);
    CountingIcp icp;
    icp.setInputSource(source);
    icp.setInputTarget(target);
    icp.setSearchMethodTarget(tree, /*force_no_recompute=*/true);
    icp.setMaxCorrespondenceDistance(kMaxCorrespondence_m);
    icp.setMaximumIterations(kMaxIterations);
    // The same stopping rule as xcal's: a step below 1e-4 m (PCL takes it squared) and 1e-6 rad.
    icp.setTransformationEpsilon(1e-8);
    icp.setTransformationRotationEpsilon(std::cos(1e-6));
    Cloud aligned;
    t0 = std::chrono::steady_clock::now();
    const double c0 = cpu_s();
    icp.align(aligned);
    g_pcl.align_s = seconds_since(t0);
    g_pcl.align_cpu_s = cpu_s() - c0;
    const Eigen::Matrix4d Tc = icp.getFinalTransformation().cast<double>();
    Eigen::Isometry3d T_centred(Tc);
    // Back to the A frame: T = Translate(c) T_centred Translate(-c).
    const Eigen::Isometry3d T_est = Eigen::Translation3d(c) * T_centred * Eigen::Translation3d(-c);
    g_pcl.error_m = pose_error_m(T_est);
    g_pcl.iterations = icp.iterations();
    g_pcl.status = icp.hasConverged() ? "converged" : "not_converged";
    t0 = std::chrono::steady_clock::now();
    std::vector<int> index(1);
    std::vector<float> d2(1);
    std::size_t checksum = 0;
    for (const pcl::PointNormal& p : *source) {
      tree->nearestKSearch(p, 1, index, d2);
      checksum += index[0];
    }
    g_pcl.nn_per_s = double(source->size()) / seconds_since(t0);
    benchmark::DoNotOptimize(checksum);
  }
  state.counters["align_s"] = g_pcl.align_s;
  state.counters["build_s"] = g_pcl.build_s;
  state.counters["iterations"] = g_pcl.iterations;
  state.counters["error_mm"] = 1e3 * g_pcl.error_m;
  state.counters["nn_per_s"] = g_pcl.nn_per_s;
  state.SetItemsProcessed(int64_t(state.iterations()) * int64_t(w.scan_points.size()));
}
BENCHMARK(BM_PclIcpWithNormals)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();

/// PCL's point-to-plane ICP on the flash strip: the pixels at the a-priori geometry against the
/// calibration ICP's target samples, the same cut and iteration cap.
void BM_PclCalibStrip(benchmark::State& state) {
  const FlashStrip& s = flash_strip();
  using Cloud = pcl::PointCloud<pcl::PointNormal>;
  Vec3 c = Vec3::Zero();
  for (const Vec3& p : s.target.points_A) c += p;
  c /= double(s.target.points_A.size());
  Cloud::Ptr target(new Cloud), source(new Cloud);
  target->resize(s.target.size());
  for (std::size_t i = 0; i < s.target.size(); ++i) {
    const Vec3 p = s.target.points_A[i] - c;
    const Vec3& n = s.target.normals_A[i];
    pcl::PointNormal& q = (*target)[i];
    q.x = float(p.x()), q.y = float(p.y()), q.z = float(p.z());
    q.normal_x = float(n.x()), q.normal_y = float(n.y()), q.normal_z = float(n.z());
  }
  source->resize(s.apriori_A.size());
  for (std::size_t i = 0; i < s.apriori_A.size(); ++i) {
    const Vec3 p = s.apriori_A[i] - c;
    pcl::PointNormal& q = (*source)[i];
    q.x = float(p.x()), q.y = float(p.y()), q.z = float(p.z());
    q.normal_x = 0.f, q.normal_y = 0.f, q.normal_z = 1.f;
  }
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    pcl::search::KdTree<pcl::PointNormal>::Ptr tree(new pcl::search::KdTree<pcl::PointNormal>);
    tree->setInputCloud(target);
    g_calib.pcl_tree_s = seconds_since(t0);
    CountingIcp icp;
    icp.setInputSource(source);
    icp.setInputTarget(target);
    icp.setSearchMethodTarget(tree, /*force_no_recompute=*/true);
    icp.setMaxCorrespondenceDistance(kCalibCut_m);
    icp.setMaximumIterations(kMaxIterations);
    icp.setTransformationEpsilon(1e-8);
    icp.setTransformationRotationEpsilon(std::cos(1e-6));
    Cloud aligned;
    t0 = std::chrono::steady_clock::now();
    const double c0 = cpu_s();
    icp.align(aligned);
    g_calib.pcl_align_s = seconds_since(t0);
    g_calib.pcl_align_cpu_s = cpu_s() - c0;
    g_calib.pcl_iterations = icp.iterations();
    g_calib.pcl_status = icp.hasConverged() ? "converged" : "not_converged";
  }
  state.counters["tree_s"] = g_calib.pcl_tree_s;
  state.counters["align_s"] = g_calib.pcl_align_s;
  state.counters["iterations"] = g_calib.pcl_iterations;
}
BENCHMARK(BM_PclCalibStrip)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();
#endif

/// The calibration ICP and the GLS over kNoiseSeeds noise draws on the same strip and target:
/// one draw's error says little at a sigma of a few mm, the RMS over draws does.
struct NoiseMonteCarlo {
  int seeds = 0;
  double icp_bias_rms_mm = 0, gls_bias_rms_mm = 0, icp_bias_mean_mm = 0, gls_bias_mean_mm = 0;
  double icp_boresight_rms_mdeg = 0, gls_boresight_rms_mdeg = 0;  ///< per axis
  double icp_bias_rms_z = 0, gls_bias_rms_z = 0, icp_boresight_rms_z = 0, gls_boresight_rms_z = 0;
  double seconds = 0;
};

NoiseMonteCarlo noise_monte_carlo() {
  const FlashStrip& s = flash_strip();
  const auto t0 = std::chrono::steady_clock::now();
  reg::VoxelPlaneMapOptions map_options;
  map_options.view_A = s.view_A;
  const reg::VoxelPlaneMap map(s.target, map_options);
  NoiseMonteCarlo mc;
  const Eigen::Vector2d truth_rad = kTrueBoresight_mdeg / kRadToMdeg;
  auto add = [](double e, double sigma, double* sum_e2, double* sum_z2) {
    *sum_e2 += e * e;
    *sum_z2 += (e / sigma) * (e / sigma);
  };
  double ib2 = 0, gb2 = 0, io2 = 0, go2 = 0, ibz = 0, gbz = 0, ioz = 0, goz = 0;
  for (int seed = 1; seed <= kNoiseSeeds; ++seed) {
    reg::CalibrationIcpRows rows = s.rows;
    rows.range_m = noisy_ranges(s.true_range_m, static_cast<std::uint64_t>(seed));
    reg::FlashFitRows fit_rows = s.fit_rows;
    fit_rows.range_m = rows.range_m;
    const reg::CalibrationIcpResult icp = reg::calibration_icp(s.world, lidar::InstrumentGeometry{},
                                                               lidar::ModelOptions{}, rows, map);
    const reg::FlashCalibrationResult gls = reg::fit_flash_calibration(
        s.world, lidar::InstrumentGeometry{}, *s.scene, lidar::ModelOptions{}, fit_rows);
    const double icp_e = icp.range_bias_m - kTrueBias_m, gls_e = gls.range_bias_m - kTrueBias_m;
    add(icp_e, icp.range_bias_sigma_m, &ib2, &ibz);
    add(gls_e, gls.range_bias_sigma_m, &gb2, &gbz);
    mc.icp_bias_mean_mm += 1e3 * icp_e;
    mc.gls_bias_mean_mm += 1e3 * gls_e;
    for (int k = 0; k < 2; ++k) {
      add(icp.boresight_rad[k] - truth_rad[k], icp.boresight_sigma_rad[k], &io2, &ioz);
      add(gls.boresight_rad[k] - truth_rad[k], gls.boresight_sigma_rad[k], &go2, &goz);
    }
    ++mc.seeds;
  }
  const double n = mc.seeds;
  mc.icp_bias_rms_mm = 1e3 * std::sqrt(ib2 / n);
  mc.gls_bias_rms_mm = 1e3 * std::sqrt(gb2 / n);
  mc.icp_bias_mean_mm /= n;
  mc.gls_bias_mean_mm /= n;
  mc.icp_boresight_rms_mdeg = kRadToMdeg * std::sqrt(io2 / (2 * n));
  mc.gls_boresight_rms_mdeg = kRadToMdeg * std::sqrt(go2 / (2 * n));
  mc.icp_bias_rms_z = std::sqrt(ibz / n);
  mc.gls_bias_rms_z = std::sqrt(gbz / n);
  mc.icp_boresight_rms_z = std::sqrt(ioz / (2 * n));
  mc.gls_boresight_rms_z = std::sqrt(goz / (2 * n));
  mc.seconds = seconds_since(t0);
  return mc;
}

std::string monte_carlo_summary(const NoiseMonteCarlo& mc) {
  std::printf(
      "noise Monte Carlo (%d draws, %.1f s): bias RMS error ICP %.2f mm (mean %+.2f, RMS z %.2f), "
      "GLS %.2f mm (mean %+.2f, RMS z %.2f); boresight RMS error per axis ICP %.3f mdeg (RMS z "
      "%.2f), GLS %.3f mdeg (RMS z %.2f)\n",
      mc.seeds, mc.seconds, mc.icp_bias_rms_mm, mc.icp_bias_mean_mm, mc.icp_bias_rms_z,
      mc.gls_bias_rms_mm, mc.gls_bias_mean_mm, mc.gls_bias_rms_z, mc.icp_boresight_rms_mdeg,
      mc.icp_boresight_rms_z, mc.gls_boresight_rms_mdeg, mc.gls_boresight_rms_z);
  return fmt::format(
      " mc_seeds={} calib_icp_bias_rms_err_mm={:.2f} gls_bias_rms_err_mm={:.2f}"
      " calib_icp_bias_mean_err_mm={:.2f} gls_bias_mean_err_mm={:.2f}"
      " calib_icp_boresight_rms_err_mdeg={:.3f} gls_boresight_rms_err_mdeg={:.3f}"
      " calib_icp_bias_rms_z={:.2f} gls_bias_rms_z={:.2f} calib_icp_boresight_rms_z={:.2f}"
      " gls_boresight_rms_z={:.2f}",
      mc.seeds, mc.icp_bias_rms_mm, mc.gls_bias_rms_mm, mc.icp_bias_mean_mm, mc.gls_bias_mean_mm,
      mc.icp_boresight_rms_mdeg, mc.gls_boresight_rms_mdeg, mc.icp_bias_rms_z, mc.gls_bias_rms_z,
      mc.icp_boresight_rms_z, mc.gls_boresight_rms_z);
}

/// The calibration part of the summary: a table and the keys (appended to the bench line).
std::string calibration_summary(double pcl_align_s, double pcl_align_cpu_s) {
  const CalibOutcome& g = g_calib;
  // The ICP's CPU time without its exact projections (estimated: their count times one
  // projection's CPU time): the pairing and the solves, what PCL's time is made of.
  const double rest_cpu_s = std::max(1e-6, g.icp_cpu_s - g.icp_projections * g.projection_cpu_s);
  std::printf(
      "flash strip: %zu pixels, target %zu samples (%.1f s to generate); map build %.3f s\n",
      flash_strip().rows.range_m.size(), flash_strip().target.size(), flash_strip().generate_s,
      g.map_s);
  std::printf("%-10s %8s %8s %6s %12s %10s %16s %14s %s\n", "", "wall_s", "cpu_s", "iter",
              "bias_err_mm", "sigma_mm", "boresight_mdeg", "sigma_mdeg", "status");
  std::printf("%-10s %8.3f %8.3f %6d %12.2f %10.2f %16.3f %14.3f %s (%d projections)\n",
              "calib_icp", g.icp_s, g.icp_cpu_s, g.icp_iterations, g.icp_bias_err_mm,
              g.icp_bias_sigma_mm, g.icp_boresight_err_mdeg, g.icp_boresight_sigma_mdeg,
              g.icp_status.c_str(), g.icp_projections);
  std::printf("%-10s %8.3f %8s %6s (the same on one thread, best of 3)\n", "calib_1thr",
              g.icp_1thread_s, "", "");
  std::printf("%-10s %8.3f %8s %6s %12.2f %10s %16.3f %14s (L1 alone, no biweight phase)\n",
              "calib_l1", g.l1_s, "", "", g.l1_bias_err_mm, "", g.l1_boresight_err_mdeg, "");
  std::printf(
      "%-10s %8.3f %8s %6d %12.2f %10s %16.3f %14s (pairs from the samples, not the cell "
      "planes: %.2f sigma from calib_icp)\n",
      "calib_smp", g.samples_s, "", g.samples_iterations, g.samples_bias_err_mm, "",
      g.samples_boresight_err_mdeg, "", g.samples_diff_sigmas);
  std::printf("%-10s %8.3f %8.3f %6s (one exact projection of every pixel)\n", "projection",
              g.projection_s, g.projection_cpu_s, "");
  std::printf("%-10s %8.3f %8s %6s %12.2f %10.2f %16.3f %14.3f %s\n", "gls", g.gls_s, "", "",
              g.gls_bias_err_mm, g.gls_bias_sigma_mm, g.gls_boresight_err_mdeg,
              g.gls_boresight_sigma_mdeg, g.gls_status.c_str());
  std::printf("%-10s %8.3f %8.3f %6d %12s %10s %16s %14s %s (tree %.3f s)\n", "pcl", pcl_align_s,
              pcl_align_cpu_s, g.pcl_iterations, "", "", "", "", g.pcl_status.c_str(),
              g.pcl_tree_s);
  return fmt::format(
      " calib_icp_s={:.3f} calib_icp_cpu_s={:.3f} calib_icp_vs_pcl={:.2f} "
      "calib_icp_cpu_vs_pcl={:.2f}"
      " calib_map_build_s={:.3f} calib_icp_bias_err_mm={:.2f} calib_icp_boresight_err_mdeg={:.3f}"
      " gls_bias_err_mm={:.2f} gls_boresight_err_mdeg={:.3f} calib_icp_bias_sigma_mm={:.2f}"
      " gls_bias_sigma_mm={:.2f} calib_icp_iterations={} calib_icp_projections={}"
      " calib_projection_cpu_s={:.3f} calib_icp_without_projections_cpu_s={:.3f}"
      " calib_icp_without_projections_cpu_vs_pcl={:.2f} pcl_calib_align_s={:.3f}"
      " pcl_calib_align_cpu_s={:.3f} calib_icp_with_map_vs_pcl={:.2f}"
      " calib_icp_l1_bias_err_mm={:.2f} calib_icp_l1_boresight_err_mdeg={:.3f}"
      " calib_icp_samples_s={:.3f} calib_icp_samples_bias_err_mm={:.2f}"
      " calib_icp_samples_boresight_err_mdeg={:.3f} calib_icp_samples_diff_sigmas={:.3f}"
      " calib_icp_1thread_s={:.3f} calib_icp_1thread_vs_pcl={:.2f}",
      g.icp_s, g.icp_cpu_s, pcl_align_s / g.icp_s, pcl_align_cpu_s / g.icp_cpu_s, g.map_s,
      g.icp_bias_err_mm, g.icp_boresight_err_mdeg, g.gls_bias_err_mm, g.gls_boresight_err_mdeg,
      g.icp_bias_sigma_mm, g.gls_bias_sigma_mm, g.icp_iterations, g.icp_projections,
      g.projection_cpu_s, rest_cpu_s, pcl_align_cpu_s / rest_cpu_s, pcl_align_s, pcl_align_cpu_s,
      pcl_align_s / (g.icp_s + g.map_s), g.l1_bias_err_mm, g.l1_boresight_err_mdeg, g.samples_s,
      g.samples_bias_err_mm, g.samples_boresight_err_mdeg, g.samples_diff_sigmas, g.icp_1thread_s,
      pcl_align_cpu_s / g.icp_1thread_s);
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  const auto t0 = std::chrono::steady_clock::now();
  world();
  std::printf("clouds: target %zu points with normals, scan %zu points (%.1f s to generate)\n",
              world().target.size(), world().scan_points.size(), seconds_since(t0));
  flash_strip();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  const double peak_mb = double(usage.ru_maxrss) / 1024.0;
  std::printf("%-8s %10s %10s %12s %6s %10s %12s %s\n", "", "build_s", "align_s", "align_cpu_s",
              "iter", "error_mm", "nn_per_s", "status");
  std::printf("%-8s %10.3f %10.3f %12.3f %6d %10.2f %12.0f %s\n", "xcal", g_xcal.build_s,
              g_xcal.align_s, g_xcal.align_cpu_s, g_xcal.iterations, 1e3 * g_xcal.error_m,
              g_xcal.nn_per_s, g_xcal.status.c_str());
#ifdef XCAL_HAVE_PCL
  std::printf("%-8s %10.3f %10.3f %12.3f %6d %10.2f %12.0f %s\n", "pcl", g_pcl.build_s,
              g_pcl.align_s, g_pcl.align_cpu_s, g_pcl.iterations, 1e3 * g_pcl.error_m,
              g_pcl.nn_per_s, g_pcl.status.c_str());
  const double speed = g_pcl.align_s / g_xcal.align_s;
  const double speed_total = (g_pcl.build_s + g_pcl.align_s) / (g_xcal.build_s + g_xcal.align_s);
  const double error_ratio = g_xcal.error_m / g_pcl.error_m;
  const double cpu_ratio = g_pcl.align_cpu_s / g_xcal.align_cpu_s;
  const std::string calib = calibration_summary(g_calib.pcl_align_s, g_calib.pcl_align_cpu_s) +
                            monte_carlo_summary(noise_monte_carlo());
  std::printf(
      "align time ratio pcl/xcal %.2f (with tree builds %.2f, CPU %.2f); error xcal/pcl %.3f\n",
      speed, speed_total, cpu_ratio, error_ratio);
  std::printf(
      "bench icp: speed_vs_pcl=%.2f speed_with_build_vs_pcl=%.2f error_vs_pcl=%.3f "
      "nn_queries_per_s=%.0f xcal_align_s=%.3f pcl_align_s=%.3f xcal_error_mm=%.2f "
      "pcl_error_mm=%.2f peak_rss_mb=%.0f%s\n",
      speed, speed_total, error_ratio, g_xcal.nn_per_s, g_xcal.align_s, g_pcl.align_s,
      1e3 * g_xcal.error_m, 1e3 * g_pcl.error_m, peak_mb, calib.c_str());
#else
  std::printf(
      "bench icp: speed_vs_pcl=nan error_vs_pcl=nan nn_queries_per_s=%.0f "
      "xcal_align_s=%.3f xcal_error_mm=%.2f peak_rss_mb=%.0f%s (PCL not found)\n",
      g_xcal.nn_per_s, g_xcal.align_s, 1e3 * g_xcal.error_m, peak_mb,
      (calibration_summary(std::nan(""), std::nan("")) + monte_carlo_summary(noise_monte_carlo()))
          .c_str());
#endif
  return 0;
}
