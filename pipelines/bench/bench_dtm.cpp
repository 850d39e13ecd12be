// DTM ray tracing benchmark: RayScene (Embree + double refinement) against raw Embree
// rtcIntersect1 and the CGAL AABB tree on the same mesh and rays (the Bennu OLA v14 model when
// the shared data are present, else a noisy sphere of similar size; also a 2M-facet synthetic
// sphere), then the scale test: a 40-million-facet global mesh written to binary PLY, loaded,
// built and traced. XCAL_BENCH_DTM_FACETS overrides the 40 million (quick runs).
// Summary rates: the best of 7 interleaved passes of 100k rays each, on thread CPU time.
// Measured 2026-12-13 (shared 2-core machine, load average 0.9-1.3; the previous build of
// RayScene linked into this same bench for the "before" numbers):
//   bennu_v14 vs_raw_embree 0.644-0.657 before, 0.650-0.720 after issue #3 (facet records,
//   k-DOP miss shortcut); google-benchmark CPU times 272-297 ns -> 268-272 ns per RayScene
//   ray against 177-189 ns raw. The 0.70 target is reached in some runs, not reliably.
//   sphere_2m vs_raw_embree_2m 0.55-0.65 before, 0.67-0.73 after.
//   40M-facet scale (no records: above facet_copy_max_facets): load 6.3 s, build 14.9 s,
//   peak 3.92 GB (before: 6.9 s, 14.2 s, 3.92 GB).
// Two peers since issue #3's second round: vs_raw_embree (the headline) is against the peer
// above, unchanged (RTC_SCENE_FLAG_ROBUST, Embree's default build quality); the _matched keys
// are against a peer built as RayScene now builds (no robust flag, medium quality), which shows
// RayScene's own overhead. Neither peer calls xcal code.
// Measured 2026-12-13, second round (load average 2.8-3.1; old RayScene, robust and without
// the candidate prefetch, linked into this same bench for "before", alternate runs):
//   bennu_v14 vs_raw_embree 0.597-0.610 before, 0.680-0.713 after (RTC_SCENE_FLAG_ROBUST
//   dropped, candidate prefetch); vs_raw_embree_matched 0.60-0.64 after; vs_cgal 5.0-5.8
//   before, 5.7-6.4 after. sphere_2m vs_raw_embree_2m 0.67-0.71 before, 0.72-0.76 after
//   (matched 0.68-0.70). The 0.70 target is met in 3 of 4 runs (0.680 in the fourth); the
//   vs_cgal >= 10 target cannot be: raw Embree is 7.7-9x CGAL here, so RayScene would have to
//   beat raw Embree by 10-30%.
//   Not kept: RTC_BUILD_QUALITY_HIGH (no faster, 1.3-1.8x the build), context coherency
//   flags (no effect on rtcIntersect1), recovery rays as one rtcIntersect4 packet (noise).
//   40M-facet scale (compact, no records): load 6.8-9.1 s, build 14.2-22.2 s (the slower with
//   the machine slower overall: the PLY write took 6.9 s against 4.5 s), peak 3.92 GB.
//   Again at load 0.7-1.0: vs_raw_embree 0.670-0.683 before, 0.741-0.753 after (matched
//   0.66-0.68), vs_cgal 5.3-5.5 before, 5.8-6.3 after, vs_raw_embree_2m 0.70-0.71 before,
//   0.72-0.74 after; 40M: load 6.3 s, build 13.4 s, peak 3.92 GB.
#include <benchmark/benchmark.h>
#include <embree3/rtcore.h>
#include <sys/resource.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "dtm/cgal_reference.hpp"
#include "dtm/mesh_io.hpp"
#include "dtm/ray_scene.hpp"
#include "pipelines/bench/raw_embree_ray.hpp"

namespace {

using xcal::dtm::TriangleMesh;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double peak_gb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss / 1024.0 / 1024.0;  // ru_maxrss is in KiB on Linux
}

/// Closed latitude-longitude sphere of radius ~r with smooth relief; 2 nlon (nlat - 1) facets.
TriangleMesh make_sphere(int nlat, int nlon, double r) {
  TriangleMesh m;
  m.vertices_m.reserve(static_cast<std::size_t>(nlat - 1) * nlon + 2);
  auto radius = [&](double th, double ph) {
    return r * (1.0 + 0.03 * std::sin(7 * th) * std::cos(5 * ph) +
                0.002 * std::sin(97 * th + 3) * std::sin(89 * ph));
  };
  m.vertices_m.emplace_back(0, 0, radius(0, 0));
  for (int j = 1; j < nlat; ++j) {
    const double th = M_PI * j / nlat;
    for (int i = 0; i < nlon; ++i) {
      const double ph = 2 * M_PI * i / nlon, rr = radius(th, ph);
      m.vertices_m.emplace_back(rr * std::sin(th) * std::cos(ph), rr * std::sin(th) * std::sin(ph),
                                rr * std::cos(th));
    }
  }
  m.vertices_m.emplace_back(0, 0, -radius(M_PI, 0));
  const auto ring = [&](int j, int i) {
    return static_cast<std::uint32_t>(1 + (j - 1) * nlon + (i % nlon));
  };
  const std::uint32_t south = static_cast<std::uint32_t>(m.vertices_m.size() - 1);
  m.facets.reserve(2 * static_cast<std::size_t>(nlon) * (nlat - 1));
  for (int i = 0; i < nlon; ++i) m.facets.push_back({0, ring(1, i), ring(1, i + 1)});
  for (int j = 1; j + 1 < nlat; ++j) {
    for (int i = 0; i < nlon; ++i) {
      m.facets.push_back({ring(j, i), ring(j + 1, i), ring(j + 1, i + 1)});
      m.facets.push_back({ring(j, i), ring(j + 1, i + 1), ring(j, i + 1)});
    }
  }
  for (int i = 0; i < nlon; ++i)
    m.facets.push_back({south, ring(nlat - 1, i + 1), ring(nlat - 1, i)});
  return m;
}

struct Rays {
  std::vector<Eigen::Vector3d> origins, dirs;
};

Rays make_rays(std::size_t n, double aim_m, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g;
  std::uniform_real_distribution<double> range(700.0, 1200.0), aim(0.0, aim_m);
  auto unit = [&] { return Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized(); };
  Rays r;
  for (std::size_t i = 0; i < n; ++i) {
    r.origins.push_back(range(rng) * unit());
    r.dirs.push_back((aim(rng) * unit() - r.origins.back()).normalized());
  }
  return r;
}

/// The peer: one Embree scene of the same float geometry, single rays, no refinement. Built
/// with RTC_SCENE_FLAG_ROBUST and Embree's default build quality (MEDIUM) unless told otherwise:
/// the headline peer, unchanged since issue #3 opened. The matched peer (kRaySceneFlags) is built
/// as RayScene builds its scenes, so that its ratio shows RayScene's own overhead.
constexpr RTCSceneFlags kDefaultPeerFlags = RTC_SCENE_FLAG_ROBUST;
constexpr RTCSceneFlags kRaySceneFlags = RTC_SCENE_FLAG_NONE;  // with RTC_BUILD_QUALITY_MEDIUM

class RawEmbree {
 public:
  explicit RawEmbree(const TriangleMesh& mesh, RTCSceneFlags flags = kDefaultPeerFlags,
                     bool medium_quality = false) {
    Eigen::AlignedBox3d box;
    for (const auto& v : mesh.vertices_m) box.extend(v);
    centre_ = box.center();
    vertices_.resize(3 * mesh.num_vertices() + 1);
    for (std::size_t i = 0; i < mesh.num_vertices(); ++i)
      for (int k = 0; k < 3; ++k)
        vertices_[3 * i + k] = static_cast<float>(mesh.vertices_m[i][k] - centre_[k]);
    device_ = rtcNewDevice("verbose=0");
    scene_ = rtcNewScene(device_);
    rtcSetSceneFlags(scene_, flags);
    if (medium_quality) rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_MEDIUM);
    RTCGeometry geom = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
    rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, vertices_.data(),
                               0, 12, mesh.num_vertices());
    rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, mesh.facets.data(),
                               0, 12, mesh.num_facets());
    rtcCommitGeometry(geom);
    rtcAttachGeometry(scene_, geom);
    rtcReleaseGeometry(geom);
    rtcCommitScene(scene_);
  }
  ~RawEmbree() {
    rtcReleaseScene(scene_);
    rtcReleaseDevice(device_);
  }
  bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d, float* t) const {
    unsigned geom = RTC_INVALID_GEOMETRY_ID;
    *t = xcal::pipelines::raw_embree_ray(scene_, o - centre_, d, &geom);
    return geom != RTC_INVALID_GEOMETRY_ID;
  }

 private:
  Eigen::Vector3d centre_;
  std::vector<float> vertices_;
  RTCDevice device_ = nullptr;
  RTCScene scene_ = nullptr;
};

struct Subject {
  std::string name;
  TriangleMesh mesh;
  Rays rays;
  std::unique_ptr<xcal::dtm::RayScene> scene;
  std::unique_ptr<RawEmbree> raw;
  std::unique_ptr<RawEmbree> raw_matched;  // RayScene's build settings
  std::unique_ptr<xcal::dtm::CgalReference> cgal;
};

std::vector<Subject>& subjects() {
  static std::vector<Subject> s;
  return s;
}

void add_subject(const std::string& name, TriangleMesh mesh, std::size_t num_rays) {
  Subject s;
  s.name = name;
  s.rays = make_rays(num_rays, 300.0, 7);
  s.raw = std::make_unique<RawEmbree>(mesh);
  s.raw_matched = std::make_unique<RawEmbree>(mesh, kRaySceneFlags, true);
  s.cgal = std::make_unique<xcal::dtm::CgalReference>(std::vector<TriangleMesh>{mesh});
  s.scene = std::make_unique<xcal::dtm::RayScene>(std::vector<TriangleMesh>{mesh});
  s.mesh = std::move(mesh);
  subjects().push_back(std::move(s));
}

template <typename F>
void run_rays(benchmark::State& state, const Subject& s, F trace) {
  std::size_t i = 0, hits = 0;
  const std::size_t n = s.rays.origins.size();
  for (auto _ : state) {
    hits += trace(s.rays.origins[i], s.rays.dirs[i]);
    if (++i == n) i = 0;
  }
  benchmark::DoNotOptimize(hits);
  state.SetItemsProcessed(state.iterations());
}

void BM_RayScene(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  xcal::lidar::SurfaceHit hit;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.scene->intersect(o, d, &hit); });
  state.SetLabel(s.name);
}
void BM_RawEmbree(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  float t;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.raw->intersect(o, d, &t); });
  state.SetLabel(s.name);
}
void BM_RawEmbreeMatched(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  float t;
  run_rays(state, s,
           [&](const auto& o, const auto& d) { return s.raw_matched->intersect(o, d, &t); });
  state.SetLabel(s.name);
}
void BM_CgalAabbTree(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  xcal::lidar::SurfaceHit hit;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.cgal->intersect(o, d, &hit); });
  state.SetLabel(s.name);
}

double thread_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/// Single-thread rays per CPU second over all of a subject's rays (one pass). CPU time, not
/// wall time: on the shared machine a pass is preempted several times.
template <typename F>
double rate(const Subject& s, F trace) {
  const double t0 = thread_cpu_s();
  std::size_t hits = 0;
  for (std::size_t i = 0; i < s.rays.origins.size(); ++i)
    hits += trace(s.rays.origins[i], s.rays.dirs[i]);
  benchmark::DoNotOptimize(hits);
  return s.rays.origins.size() / (thread_cpu_s() - t0);
}

/// The best of `rounds` passes of each tracer, the passes interleaved (a, b, a, b, ...), for the
/// summary line. One pass of 100k rays lasts 20-100 ms: on the shared machine a single pass of
/// each gave ratios from 0.59 to 0.91 for the same code (another job's burst lands on one tracer
/// only); interleaving exposes both to the same load and the best pass is the least disturbed.
struct BestRates {
  double scene = 0.0, raw = 0.0, raw_matched = 0.0;
};
template <typename A, typename B, typename C>
BestRates best_rates(const Subject& s, int rounds, A trace_scene, B trace_raw, C trace_matched) {
  BestRates best;
  for (int r = 0; r < rounds; ++r) {
    best.scene = std::max(best.scene, rate(s, trace_scene));
    best.raw = std::max(best.raw, rate(s, trace_raw));
    best.raw_matched = std::max(best.raw_matched, rate(s, trace_matched));
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  const char* src = std::getenv("XCAL_SOURCE_DIR");
  const std::string bennu =
      std::string(src ? src : ".") + "/../shared/data/bennu_g_12570mm_alt_obj_0000n00000_v014.obj";
  std::string main_name = "bennu_v14";
  TriangleMesh main_mesh;
  if (std::filesystem::exists(bennu)) {
    main_mesh = xcal::dtm::read_mesh(bennu, 1000.0);
  } else {
    main_name = "sphere_12k";
    main_mesh = make_sphere(64, 97, 245.0);
  }
  add_subject(main_name, std::move(main_mesh), 100000);
  add_subject("sphere_2m", make_sphere(1000, 1000, 245.0), 100000);

  for (int k = 0; k < 2; ++k) {
    benchmark::RegisterBenchmark("RayScene", BM_RayScene)->Arg(k);
    benchmark::RegisterBenchmark("RawEmbree", BM_RawEmbree)->Arg(k);
    benchmark::RegisterBenchmark("RawEmbreeMatched", BM_RawEmbreeMatched)->Arg(k);
    benchmark::RegisterBenchmark("CgalAabbTree", BM_CgalAabbTree)->Arg(k);
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();

  // Summary ratios on the main subject, same rays, one thread each.
  const Subject& s = subjects()[0];
  xcal::lidar::SurfaceHit hit;
  float t;
  constexpr int kRounds = 7;
  const BestRates r = best_rates(
      s, kRounds, [&](const auto& o, const auto& d) { return s.scene->intersect(o, d, &hit); },
      [&](const auto& o, const auto& d) { return s.raw->intersect(o, d, &t); },
      [&](const auto& o, const auto& d) { return s.raw_matched->intersect(o, d, &t); });
  double r_cgal = 0.0;
  for (int r = 0; r < 2; ++r)
    r_cgal = std::max(r_cgal, rate(s, [&](const auto& o, const auto& d) {
                        return s.cgal->intersect(o, d, &hit);
                      }));
  const Subject& big = subjects()[1];
  const BestRates b = best_rates(
      big, kRounds, [&](const auto& o, const auto& d) { return big.scene->intersect(o, d, &hit); },
      [&](const auto& o, const auto& d) { return big.raw->intersect(o, d, &t); },
      [&](const auto& o, const auto& d) { return big.raw_matched->intersect(o, d, &t); });
  std::printf("%s: RayScene %.0f rays/s, raw Embree %.0f (matched %.0f), CGAL %.0f\n",
              s.name.c_str(), r.scene, r.raw, r.raw_matched, r_cgal);
  std::printf("%s: RayScene %.0f rays/s, raw Embree %.0f (matched %.0f)\n", big.name.c_str(),
              b.scene, b.raw, b.raw_matched);
  subjects().clear();

  // Scale: a global mesh of ~40 million facets through binary PLY.
  const char* env = std::getenv("XCAL_BENCH_DTM_FACETS");
  const double facets = env ? std::atof(env) : 40e6;
  const int nlat = std::max(8, static_cast<int>(std::sqrt(facets / 2.0 / 1.25)));
  const int nlon = std::max(8, static_cast<int>(facets / 2.0 / (nlat - 1)));
  const auto dir =
      std::filesystem::temp_directory_path() / ("xcal_bench_dtm_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string ply = (dir / "global.ply").string();
  std::size_t num_facets = 0;
  {
    const auto t0 = Clock::now();
    const TriangleMesh big_mesh = make_sphere(nlat, nlon, 245.0);
    num_facets = big_mesh.num_facets();
    xcal::dtm::write_ply(ply, big_mesh);
    std::printf("scale: generated and wrote %zu facets (%.2f GB) in %.1f s\n", num_facets,
                std::filesystem::file_size(ply) / 1e9, seconds_since(t0));
  }
  auto t0 = Clock::now();
  TriangleMesh loaded = xcal::dtm::read_mesh(ply, 1.0);
  const double load_s = seconds_since(t0);
  std::filesystem::remove_all(dir);
  t0 = Clock::now();
  const xcal::dtm::RayScene scene(std::vector<TriangleMesh>{std::move(loaded)});
  const double build_s = seconds_since(t0);
  const Rays rays = make_rays(20000, 200.0, 99);
  std::size_t hits = 0;
  t0 = Clock::now();
  for (std::size_t i = 0; i < rays.origins.size(); ++i)
    hits += scene.intersect(rays.origins[i], rays.dirs[i], &hit);
  const double trace_rate = rays.origins.size() / seconds_since(t0);
  std::printf("scale: %zu facets, load %.1f s, build %.1f s, %zu/%zu rays hit, %.0f rays/s\n",
              num_facets, load_s, build_s, hits, rays.origins.size(), trace_rate);
  // vs_raw_embree and vs_raw_embree_2m: against the default peer (robust flag, default build
  // quality); the _matched keys: against the peer built with RayScene's own settings.
  std::printf(
      "bench dtm: vs_raw_embree=%.3f vs_cgal=%.1f rays_per_s=%.0f raw_embree_rays_per_s=%.0f "
      "cgal_rays_per_s=%.0f vs_raw_embree_2m=%.3f vs_raw_embree_matched=%.3f "
      "raw_embree_matched_rays_per_s=%.0f vs_raw_embree_2m_matched=%.3f facets_scale=%zu "
      "load_40m_s=%.2f build_40m_s=%.2f peak_gb=%.2f\n",
      r.scene / r.raw, r.scene / r_cgal, r.scene, r.raw, r_cgal, b.scene / b.raw,
      r.scene / r.raw_matched, r.raw_matched, b.scene / b.raw_matched, num_facets, load_s, build_s,
      peak_gb());
  return 0;
}
