// Benchmark of the robust point-to-plane ICP against PCL's IterativeClosestPointWithNormals on
// the same clouds: a GNC-like scan (250 k points, 1 m line-of-sight noise, 2 % gross outliers
// skewed above the surface) against a 150 m x 150 m, 10 cm target (2.25 M points with normals),
// with a known rigid offset. Both get the same maximum correspondence distance and iteration
// cap; PCL works in float32, so its clouds are centred on the target centroid first (its
// traps). Also the raw nearest-neighbour query rate of both KD-trees. Ends with
// `bench icp: speed_vs_pcl=R error_vs_pcl=E nn_queries_per_s=Q`.
#include <benchmark/benchmark.h>
#include <fmt/format.h>
#include <sys/resource.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "registration/icp.hpp"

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
#endif

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  const auto t0 = std::chrono::steady_clock::now();
  world();
  std::printf("clouds: target %zu points with normals, scan %zu points (%.1f s to generate)\n",
              world().target.size(), world().scan_points.size(), seconds_since(t0));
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
  std::printf(
      "align time ratio pcl/xcal %.2f (with tree builds %.2f, CPU %.2f); error xcal/pcl %.3f\n",
      speed, speed_total, cpu_ratio, error_ratio);
  std::printf(
      "bench icp: speed_vs_pcl=%.2f speed_with_build_vs_pcl=%.2f error_vs_pcl=%.3f "
      "nn_queries_per_s=%.0f xcal_align_s=%.3f pcl_align_s=%.3f xcal_error_mm=%.2f "
      "pcl_error_mm=%.2f peak_rss_mb=%.0f\n",
      speed, speed_total, error_ratio, g_xcal.nn_per_s, g_xcal.align_s, g_pcl.align_s,
      1e3 * g_xcal.error_m, 1e3 * g_pcl.error_m, peak_mb);
#else
  std::printf(
      "bench icp: speed_vs_pcl=nan error_vs_pcl=nan nn_queries_per_s=%.0f "
      "xcal_align_s=%.3f xcal_error_mm=%.2f peak_rss_mb=%.0f (PCL not found)\n",
      g_xcal.nn_per_s, g_xcal.align_s, 1e3 * g_xcal.error_m, peak_mb);
#endif
  return 0;
}
