// DTM ray tracing benchmark: RayScene (Embree + double refinement) against raw Embree
// rtcIntersect1 and the CGAL AABB tree on the same mesh and rays (the Bennu OLA v14 model when
// the shared data are present, else a noisy sphere of similar size; also a 2M-facet synthetic
// sphere), then the scale test: a 40-million-facet global mesh written to binary PLY, loaded,
// built and traced. XCAL_BENCH_DTM_FACETS overrides the 40 million (quick runs).
// Summary rates: the best of 7 interleaved passes of 100k rays each, on thread CPU time, on two
// ray sets: random (each ray from its own point 700-1200 m out, aimed within 300 m of the
// centre) and lidar (flash frames and OLA lines in acquisition order, make_lidar_rays). The
// headline is RayScene as the pipeline uses it (streams, one thread) on the lidar set, against
// raw Embree single rays and the CGAL tree on the same rays in the same order. Two raw Embree
// peers: vs_raw_embree against a fixed reference build (RTC_SCENE_FLAG_ROBUST, Embree's default
// build quality), so that the ratio stays comparable over time; the _matched keys against a peer
// built as RayScene builds (no robust flag, medium quality), which shows RayScene's own
// overhead. Neither peer calls xcal code. Results and their history: docs/performance.md.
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

/// Seeded draws of both ray sets: ranges 700-1200 m, aim points within aim_m of the centre,
/// unit vectors.
struct RayDraws {
  RayDraws(double aim_m, std::uint64_t seed) : rng(seed), aim(0.0, aim_m) {}
  double range_m() { return range(rng); }
  double aim_m() { return aim(rng); }
  Eigen::Vector3d unit() { return Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized(); }
  std::mt19937_64 rng;
  std::normal_distribution<double> g;
  std::uniform_real_distribution<double> range{700.0, 1200.0}, aim;
};

Rays make_rays(std::size_t n, double aim_m, std::uint64_t seed) {
  RayDraws draw(aim_m, seed);
  Rays r;
  for (std::size_t i = 0; i < n; ++i) {
    r.origins.push_back(draw.range_m() * draw.unit());
    r.dirs.push_back((draw.aim_m() * draw.unit() - r.origins.back()).normalized());
  }
  return r;
}

/// Rays as the pipeline casts them, in acquisition order (the "lidar" set): half from flash
/// frames (128 x 128 pixels of 0.818 mrad, the GNC LIDAR of docs/formats.md, row after row from
/// one origin), half from OLA raster lines (10 kHz shots sweeping 10 deg of elevation in 0.5 s),
/// each frame or line from a random spacecraft position 700-1200 m out, aimed within aim_m of
/// the centre.
Rays make_lidar_rays(std::size_t n, double aim_m, std::uint64_t seed) {
  RayDraws draw(aim_m, seed);
  Rays r;
  constexpr int kSide = 128;
  constexpr double kIfov = 0.818e-3, kHalfSweep = 5.0 * M_PI / 180.0;
  constexpr std::size_t kLineShots = 5000;
  for (bool frame = true; r.origins.size() < n; frame = !frame) {
    const Eigen::Vector3d o = draw.range_m() * draw.unit();
    const Eigen::Vector3d c = (draw.aim_m() * draw.unit() - o).normalized();
    const Eigen::Vector3d e1 = c.unitOrthogonal(), e2 = c.cross(e1);
    if (frame) {
      for (int row = 0; row < kSide; ++row)
        for (int col = 0; col < kSide; ++col) {
          r.origins.push_back(o);
          r.dirs.push_back(
              (c + (col - 0.5 * (kSide - 1)) * kIfov * e1 + (row - 0.5 * (kSide - 1)) * kIfov * e2)
                  .normalized());
        }
    } else {
      const double az = std::uniform_real_distribution<double>(-kHalfSweep, kHalfSweep)(draw.rng);
      for (std::size_t k = 0; k < kLineShots; ++k) {
        const double el = kHalfSweep * (2.0 * k / (kLineShots - 1) - 1.0);
        r.origins.push_back(o);
        r.dirs.push_back((c + std::tan(el) * e1 + std::tan(az) * e2).normalized());
      }
    }
  }
  r.origins.resize(n);
  r.dirs.resize(n);
  return r;
}

/// The peer: one Embree scene of the same float geometry, single rays, no refinement. Built
/// with RTC_SCENE_FLAG_ROBUST and Embree's default build quality (MEDIUM) unless told otherwise:
/// the headline peer, a fixed reference so that its ratio compares over time. The matched peer
/// (kRaySceneFlags) is built as RayScene builds its scenes, so that its ratio shows RayScene's
/// own overhead.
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
  Rays rays;   // random
  Rays lidar;  // make_lidar_rays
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
  s.lidar = make_lidar_rays(num_rays, 200.0, 8);
  s.raw = std::make_unique<RawEmbree>(mesh);
  s.raw_matched = std::make_unique<RawEmbree>(mesh, kRaySceneFlags, true);
  s.cgal = std::make_unique<xcal::dtm::CgalReference>(std::vector<TriangleMesh>{mesh});
  s.scene = std::make_unique<xcal::dtm::RayScene>(std::vector<TriangleMesh>{mesh});
  s.mesh = std::move(mesh);
  subjects().push_back(std::move(s));
}

/// Subjects' ray sets by benchmark argument: 0 random, 1 lidar.
const Rays& ray_set(const Subject& s, std::int64_t which) { return which == 0 ? s.rays : s.lidar; }

template <typename F>
void run_rays(benchmark::State& state, const Subject& s, F trace) {
  std::size_t i = 0, hits = 0;
  const Rays& rays = ray_set(s, state.range(1));
  const std::size_t n = rays.origins.size();
  for (auto _ : state) {
    hits += trace(rays.origins[i], rays.dirs[i]);
    if (++i == n) i = 0;
  }
  benchmark::DoNotOptimize(hits);
  state.SetItemsProcessed(state.iterations());
  state.SetLabel(s.name + (state.range(1) == 0 ? " random" : " lidar"));
}

/// RayScene's ray streams, one thread: blocks of 256 consecutive rays per iteration.
void BM_RaySceneStreams(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  const Rays& rays = ray_set(s, state.range(1));
  constexpr std::size_t kBlock = 256;
  std::vector<xcal::lidar::SurfaceHit> hits(kBlock);
  std::vector<char> flags(kBlock);
  std::size_t i = 0;
  const std::size_t n = rays.origins.size() / kBlock * kBlock;
  for (auto _ : state) {
    s.scene->intersect_block(kBlock, &rays.origins[i], &rays.dirs[i], hits.data(), flags.data());
    benchmark::DoNotOptimize(flags.data());
    i += kBlock;
    if (i == n) i = 0;
  }
  state.SetItemsProcessed(state.iterations() * kBlock);
  state.SetLabel(s.name + (state.range(1) == 0 ? " random" : " lidar"));
}

void BM_RayScene(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  xcal::lidar::SurfaceHit hit;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.scene->intersect(o, d, &hit); });
}
void BM_RawEmbree(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  float t;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.raw->intersect(o, d, &t); });
}
void BM_RawEmbreeMatched(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  float t;
  run_rays(state, s,
           [&](const auto& o, const auto& d) { return s.raw_matched->intersect(o, d, &t); });
}
void BM_CgalAabbTree(benchmark::State& state) {
  const Subject& s = subjects()[state.range(0)];
  xcal::lidar::SurfaceHit hit;
  run_rays(state, s, [&](const auto& o, const auto& d) { return s.cgal->intersect(o, d, &hit); });
}

double thread_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/// Single-thread rays per CPU second over all of a subject's rays (one pass). CPU time, not
/// wall time: on the shared machine a pass is preempted several times.
template <typename F>
double rate(const Rays& rays, F trace) {
  const double t0 = thread_cpu_s();
  std::size_t hits = 0;
  for (std::size_t i = 0; i < rays.origins.size(); ++i)
    hits += trace(rays.origins[i], rays.dirs[i]);
  benchmark::DoNotOptimize(hits);
  return rays.origins.size() / (thread_cpu_s() - t0);
}

/// RayScene's streams over all the rays (intersect_block on this thread, as each TBB task of
/// intersect_many and of the model runs it).
double stream_rate(const Subject& s, const Rays& rays) {
  const std::size_t n = rays.origins.size();
  std::vector<xcal::lidar::SurfaceHit> hits(n);
  std::vector<char> flags(n);
  const double t0 = thread_cpu_s();
  s.scene->intersect_block(n, rays.origins.data(), rays.dirs.data(), hits.data(), flags.data());
  benchmark::DoNotOptimize(flags.data());
  return n / (thread_cpu_s() - t0);
}

/// The best of `rounds` passes of each tracer, the passes interleaved (a, b, a, b, ...), for the
/// summary line. One pass of 100k rays lasts 20-100 ms: on the shared machine a single pass of
/// each gave ratios from 0.59 to 0.91 for the same code (another job's burst lands on one tracer
/// only); interleaving exposes both to the same load and the best pass is the least disturbed.
/// CGAL takes ~10x as long per pass and gets fewer rounds.
struct BestRates {
  double scene = 0.0, streams = 0.0, raw = 0.0, raw_matched = 0.0, cgal = 0.0;
};
BestRates best_rates(const Subject& s, const Rays& rays, int rounds, bool with_cgal) {
  BestRates best;
  xcal::lidar::SurfaceHit hit;
  float t;
  for (int r = 0; r < rounds; ++r) {
    best.scene = std::max(best.scene, rate(rays, [&](const auto& o, const auto& d) {
                            return s.scene->intersect(o, d, &hit);
                          }));
    best.streams = std::max(best.streams, stream_rate(s, rays));
    best.raw = std::max(best.raw, rate(rays, [&](const auto& o, const auto& d) {
                          return s.raw->intersect(o, d, &t);
                        }));
    best.raw_matched = std::max(best.raw_matched, rate(rays, [&](const auto& o, const auto& d) {
                                  return s.raw_matched->intersect(o, d, &t);
                                }));
    if (with_cgal && r < 2)
      best.cgal = std::max(best.cgal, rate(rays, [&](const auto& o, const auto& d) {
                             return s.cgal->intersect(o, d, &hit);
                           }));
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
    for (int set = 0; set < 2; ++set) {
      benchmark::RegisterBenchmark("RayScene", BM_RayScene)->Args({k, set});
      benchmark::RegisterBenchmark("RaySceneStreams", BM_RaySceneStreams)->Args({k, set});
      benchmark::RegisterBenchmark("RawEmbree", BM_RawEmbree)->Args({k, set});
      benchmark::RegisterBenchmark("RawEmbreeMatched", BM_RawEmbreeMatched)->Args({k, set});
      benchmark::RegisterBenchmark("CgalAabbTree", BM_CgalAabbTree)->Args({k, set});
    }
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();

  // Summary ratios, same rays, one thread each: the main subject on both ray sets, the 2M
  // sphere on both (its CGAL tree is not timed: ~1 s per pass).
  constexpr int kRounds = 7;
  const Subject& s = subjects()[0];
  const BestRates lidar = best_rates(s, s.lidar, kRounds, true);
  const BestRates random = best_rates(s, s.rays, kRounds, true);
  const Subject& big = subjects()[1];
  const BestRates b = best_rates(big, big.rays, kRounds, false);
  const BestRates bl = best_rates(big, big.lidar, kRounds, false);
  for (const auto& [set, r] : {std::pair<const char*, const BestRates&>{"lidar", lidar},
                               std::pair<const char*, const BestRates&>{"random", random}})
    std::printf(
        "%s %s rays: RayScene streams %.0f rays/s, single %.0f, raw Embree %.0f (matched %.0f), "
        "CGAL %.0f\n",
        s.name.c_str(), set, r.streams, r.scene, r.raw, r.raw_matched, r.cgal);
  std::printf(
      "%s random rays: RayScene streams %.0f rays/s, single %.0f, raw Embree %.0f "
      "(matched %.0f)\n",
      big.name.c_str(), b.streams, b.scene, b.raw, b.raw_matched);
  std::printf(
      "%s lidar rays: RayScene streams %.0f rays/s, single %.0f, raw Embree %.0f (matched "
      "%.0f)\n",
      big.name.c_str(), bl.streams, bl.scene, bl.raw, bl.raw_matched);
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
  xcal::lidar::SurfaceHit hit;
  for (std::size_t i = 0; i < rays.origins.size(); ++i)
    hits += scene.intersect(rays.origins[i], rays.dirs[i], &hit);
  const double trace_rate = rays.origins.size() / seconds_since(t0);
  std::printf("scale: %zu facets, load %.1f s, build %.1f s, %zu/%zu rays hit, %.0f rays/s\n",
              num_facets, load_s, build_s, hits, rays.origins.size(), trace_rate);
  // The headline (vs_raw_embree, vs_cgal): RayScene as the pipeline uses it (streams) on the
  // rays the pipeline casts (lidar), against raw Embree single rays and the CGAL tree on the
  // same rays. Then RayScene's single rays on the same set (single_*), both paths on random
  // incoherent rays (random_*), the 2M sphere (_2m), and the peer built with RayScene's own
  // settings (_matched). Raw Embree is the default peer (robust flag, default build quality).
  std::printf(
      "bench dtm: vs_raw_embree=%.3f vs_cgal=%.1f rays_per_s=%.0f raw_embree_rays_per_s=%.0f "
      "cgal_rays_per_s=%.0f single_vs_raw_embree=%.3f single_vs_cgal=%.1f "
      "random_vs_raw_embree=%.3f random_vs_cgal=%.1f random_single_vs_raw_embree=%.3f "
      "random_single_vs_cgal=%.1f random_rays_per_s=%.0f random_raw_embree_rays_per_s=%.0f "
      "random_cgal_rays_per_s=%.0f vs_raw_embree_matched=%.3f "
      "random_single_vs_raw_embree_matched=%.3f "
      "vs_raw_embree_2m=%.3f single_vs_raw_embree_2m=%.3f random_vs_raw_embree_2m=%.3f "
      "random_single_vs_raw_embree_2m=%.3f facets_scale=%zu "
      "load_40m_s=%.2f build_40m_s=%.2f peak_gb=%.2f\n",
      lidar.streams / lidar.raw, lidar.streams / lidar.cgal, lidar.streams, lidar.raw, lidar.cgal,
      lidar.scene / lidar.raw, lidar.scene / lidar.cgal, random.streams / random.raw,
      random.streams / random.cgal, random.scene / random.raw, random.scene / random.cgal,
      random.streams, random.raw, random.cgal, lidar.streams / lidar.raw_matched,
      random.scene / random.raw_matched, bl.streams / bl.raw, bl.scene / bl.raw, b.streams / b.raw,
      b.scene / b.raw, num_facets, load_s, build_s, peak_gb());
  return 0;
}
