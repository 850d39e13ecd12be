// Benchmark of the measurement models against their ray tracer: raw Embree rtcIntersect1 on the
// same mesh and the same rays (each shot's first ray), dtm::RayScene::intersect (Embree plus the
// double refinement), the ray-traced model compute_range (two light-time legs, aberration, ~1
// cast per shot) one shot at a time and as the batch compute_ranges (one thread, and all
// threads), and the projection model project_range. Single-thread rates are compared: the
// batch's shots per second over raw Embree's rays per second must stay >= 0.5.
// The subject: a synthetic rough terrain tile (0.3 m facets, ~318k facets, boulders and
// roughness) under an OLA-like +-4 deg raster from 700 m, with Bennu's SSB motion (28 km/s) and
// rotation, at realistic magnitudes (SSB 1.5e11 m, ET 6.2e8 s).
// Last line: `bench models: vs_raw_embree=R casts_per_shot=C shots_per_s=S ...`, ending with the
// batch without partials (ModelOptions::compute_partials = false).
// The headline vs_raw_embree is the best of 25 interleaved passes on thread CPU time (every
// runner starts from the caches the others left, as a long scan over a large DTM does); the
// separate google-benchmark loops run warm and give the gbench_* ratios. Peers: a fixed
// reference build (robust, medium) and a matched one (RayScene's flags, the _matched keys).
// Results and their history: docs/performance.md; the model itself: docs/models.md.
#include <benchmark/benchmark.h>
#include <embree3/rtcore.h>
#include <sys/resource.h>
#include <tbb/global_control.h>
#include <tbb/info.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <limits>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "dtm/mesh.hpp"
#include "dtm/ray_scene.hpp"
#include "lidar/frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/time.hpp"
#include "pipelines/bench/raw_embree_ray.hpp"

namespace {

using namespace xcal;

constexpr double kT0_s = 6.2e8;
constexpr double kBodyRadius_m = 245.0;
constexpr double kSpacing_m = 0.3;
constexpr int kGrid = 400;  // vertices per side: 2 * 399^2 = 318402 facets, 120 m x 120 m
constexpr int kShots = 20000;
constexpr double kOrbitRadius_m = kBodyRadius_m + 700.0;

// Deterministic hash noise in [-1, 1].
double hash_noise(int i, int j) {
  std::uint64_t x = static_cast<std::uint64_t>(i) * 0x9E3779B97F4A7C15ull ^
                    static_cast<std::uint64_t>(j) * 0xC2B2AE3D27D4EB4Full;
  x ^= x >> 31;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 29;
  return static_cast<double>(x >> 11) / static_cast<double>(1ull << 52) - 1.0;
}

// A tile on the sphere of radius 245 m around direction n_A: curvature, swells, boulders and
// per-vertex roughness.
dtm::TriangleMesh terrain_tile(const Eigen::Vector3d& n_A) {
  const Eigen::Vector3d e1 = n_A.unitOrthogonal();
  const Eigen::Vector3d e2 = n_A.cross(e1);
  struct Bump {
    double x, y, r, h;
  };
  std::vector<Bump> boulders;
  for (int k = 0; k < 300; ++k) {
    boulders.push_back({55.0 * hash_noise(k, 1), 55.0 * hash_noise(k, 2),
                        0.6 + 2.0 * std::abs(hash_noise(k, 3)),
                        0.5 + 2.5 * std::abs(hash_noise(k, 4))});
  }
  dtm::TriangleMesh mesh;
  mesh.source = "synthetic tile";
  mesh.vertices_m.reserve(kGrid * kGrid);
  const double half = 0.5 * (kGrid - 1) * kSpacing_m;
  for (int i = 0; i < kGrid; ++i) {
    for (int j = 0; j < kGrid; ++j) {
      const double x = i * kSpacing_m - half, y = j * kSpacing_m - half;
      double h = 0.8 * std::sin(0.11 * x + 0.7) * std::cos(0.09 * y) +
                 0.25 * std::sin(0.9 * x + 1.3 * y) + 0.04 * hash_noise(i, j);
      for (const Bump& b : boulders) {
        const double s2 = ((x - b.x) * (x - b.x) + (y - b.y) * (y - b.y)) / (b.r * b.r);
        if (s2 < 1.0) h = std::max(h, b.h * std::pow(1.0 - s2, 0.75));
      }
      const double drop = (x * x + y * y) / (2.0 * kBodyRadius_m);
      mesh.vertices_m.push_back((kBodyRadius_m + h - drop) * n_A + x * e1 + y * e2);
    }
  }
  for (int i = 0; i + 1 < kGrid; ++i) {
    for (int j = 0; j + 1 < kGrid; ++j) {
      const auto v = [](int a, int b) { return static_cast<std::uint32_t>(a * kGrid + b); };
      // Counter-clockwise seen from outside (+n_A): e1 x e2 = n_A.
      mesh.facets.push_back({v(i, j), v(i + 1, j), v(i + 1, j + 1)});
      mesh.facets.push_back({v(i, j), v(i + 1, j + 1), v(i, j + 1)});
    }
  }
  return mesh;
}

struct Setup {
  lidar::World world;
  lidar::InstrumentGeometry instrument;
  std::vector<double> t_e;
  std::vector<Eigen::Vector3d> los_L;
  std::vector<Eigen::Vector3d> ray_origin_A, ray_direction_A;  // each shot's first ray
  std::vector<double> model_range_m;
  // "Measured" ranges: the model's plus OLA-like noise (2 cm, seeded), the guesses with which
  // the pipeline's compute_ranges traces each chunk as one ray stream.
  std::vector<double> measured_range_m;
  double streams_casts_per_shot = 0.0;
  std::unique_ptr<dtm::RayScene> scene;
  RTCDevice device = nullptr;
  RTCScene raw = nullptr;          // the headline peer: robust flag, medium build (unchanged)
  RTCScene raw_matched = nullptr;  // built as RayScene builds (no robust flag, medium build)
  Eigen::Vector3d centre_A = Eigen::Vector3d::Zero();  // raw Embree geometry is relative to it
  std::size_t facets = 0;
  double casts_per_shot = 0.0, iterations_per_shot = 0.0, valid_fraction = 0.0;
  double single_casts_per_shot = 0.0;
};

Setup* g_setup = nullptr;

// The world: Bennu's rotation and shape frame, the spacecraft above the tile centre.
void build_world(Setup* s, const Eigen::Vector3d& n_A) {
  lidar::BodyRotationModel rotation;
  rotation.pole_ra_deg = 86.6388;
  rotation.pole_dec_deg = -65.1086;
  rotation.pm_w0_deg = 89.6456;
  rotation.pm_rate_deg_day = 2010.489449;
  const Eigen::Matrix3d T_A_from_B = lidar::T_A_from_B(Eigen::Vector3d(0.0, 24.7, -5.2));
  const Eigen::Matrix3d T_N_from_A = (T_A_from_B * lidar::T_B_from_N(rotation, kT0_s)).transpose();
  // Spacecraft above the tile centre at t0, drifting at orbital speed (~0.06 m/s).
  const Eigen::Vector3d sc_N = kOrbitRadius_m * (T_N_from_A * n_A);
  const Eigen::Vector3d sc_v = 0.06 * sc_N.unitOrthogonal();
  const Eigen::Vector3d body_p0(1.2e11, -8.0e10, -3.5e10), body_v(-1.5e4, 2.2e4, 8.0e3);
  std::vector<lidar::StateSample> body, sc;
  for (double dt : {-60.0, 0.0, 60.0}) {
    body.push_back({kT0_s + dt, body_p0 + dt * body_v, body_v});
    sc.push_back({kT0_s + dt, sc_N + dt * sc_v, sc_v});
  }
  const Eigen::Vector3d z = -sc_N.normalized(), x = z.unitOrthogonal();
  Eigen::Matrix3d R_N_from_S;
  R_N_from_S << x, z.cross(x), z;
  const Eigen::Vector4d q = lidar::wxyz_from_rotation(R_N_from_S);
  s->world.body.ephemeris_ssb = lidar::EphemerisTable(body);
  s->world.body.rotation = rotation;
  s->world.body.T_A_from_B = T_A_from_B;
  s->world.spacecraft.ephemeris_body = lidar::EphemerisTable(sc);
  s->world.spacecraft.attitude = lidar::AttitudeTable({{kT0_s - 60.0, q}, {kT0_s + 60.0, q}});
  s->instrument.lever_arm_S_m = Eigen::Vector3d(-0.60, 0.30, 1.50);
  s->instrument.boresight_rad = Eigen::Vector2d(1e-4, -2e-4);
}

// OLA-like raster, +-4 deg, 10 kHz, and each shot's first ray (body posed at t_e), as the
// model's first cast sees it.
void build_shots(Setup* s) {
  const lidar::BodyRotationModel& rotation = s->world.body.rotation;
  const Eigen::Matrix3d& T_A_from_B = s->world.body.T_A_from_B;
  for (int i = 0; i < kShots; ++i) {
    const double az = 0.07 * std::sin(0.0031 * i), el = 0.07 * (2.0 * ((i % 200) / 199.0) - 1.0);
    s->t_e.push_back(kT0_s + 1e-4 * i);
    s->los_L.push_back(lidar::scanning_los_L(az, el));
  }
  for (int i = 0; i < kShots; ++i) {
    const double t = s->t_e[i];
    const Eigen::Matrix3d R_NS = s->world.spacecraft.attitude.R_N_from_S(t);
    const Eigen::Vector3d r_L =
        s->world.spacecraft.ephemeris_body.state(t).position_m + R_NS * s->instrument.lever_arm_S_m;
    const Eigen::Vector3d V_L = s->world.body.ephemeris_ssb.state(t).velocity_m_s +
                                s->world.spacecraft.ephemeris_body.state(t).velocity_m_s;
    const Eigen::Vector3d los = lidar::apply_boresight(s->los_L[i], s->instrument.boresight_rad.x(),
                                                       s->instrument.boresight_rad.y());
    const Eigen::Vector3d u = lidar::aberrate(R_NS * s->instrument.R_S_from_L * los, V_L,
                                              lidar::Aberration::kRelativistic);
    const Eigen::Matrix3d T_A_N = T_A_from_B * lidar::T_B_from_N(rotation, t);
    s->ray_origin_A.push_back(T_A_N * r_L);
    s->ray_direction_A.push_back(T_A_N * u);
  }
}

// A raw Embree scene of the mesh, geometry relative to `centre`, medium build quality.
RTCScene raw_scene(RTCDevice device, const dtm::TriangleMesh& mesh, const Eigen::Vector3d& centre,
                   RTCSceneFlags flags) {
  RTCScene scene = rtcNewScene(device);
  rtcSetSceneFlags(scene, flags);
  rtcSetSceneBuildQuality(scene, RTC_BUILD_QUALITY_MEDIUM);
  pipelines::attach_raw_mesh(device, scene, mesh, centre);
  rtcCommitScene(scene);
  return scene;
}

// The raw peers: Embree scenes of the same mesh, geometry relative to the same centre (the
// bounding-box centre). The headline peer is a fixed reference (robust, medium build), so that
// its ratio compares over time; the matched peer has RayScene's flags (no robust flag).
void build_scenes(Setup* s, const Eigen::Vector3d& n_A) {
  dtm::TriangleMesh mesh = terrain_tile(n_A);
  s->facets = mesh.facets.size();
  Eigen::AlignedBox3d box;
  for (const auto& v : mesh.vertices_m) box.extend(v);
  const Eigen::Vector3d centre = box.center();
  s->device = rtcNewDevice("verbose=0");
  s->raw = raw_scene(s->device, mesh, centre, RTC_SCENE_FLAG_ROBUST);
  s->raw_matched = raw_scene(s->device, mesh, centre, RTC_SCENE_FLAG_NONE);
  s->centre_A = centre;
  std::vector<dtm::TriangleMesh> meshes;
  meshes.push_back(std::move(mesh));
  s->scene = std::make_unique<dtm::RayScene>(std::move(meshes));
}

// One batch pass: the ranges for the projection peer and the per-shot statistics.
void model_statistics(Setup* s) {
  const auto results = lidar::compute_ranges(s->world, s->instrument, *s->scene, s->t_e, s->los_L);
  long casts = 0, iterations = 0, valid = 0;
  for (const auto& r : results) {
    s->model_range_m.push_back(r.range_m);
    if (r.status != lidar::ShotStatus::kValid) continue;
    ++valid;
    casts += r.casts;
    iterations += r.iterations;
  }
  s->casts_per_shot = valid ? static_cast<double>(casts) / valid : NAN;
  s->iterations_per_shot = valid ? static_cast<double>(iterations) / valid : NAN;
  s->valid_fraction = static_cast<double>(valid) / kShots;
  {
    std::mt19937_64 rng(4);
    std::normal_distribution<double> noise(0.0, 0.02);
    for (double r : s->model_range_m) s->measured_range_m.push_back(r + noise(rng));
    const auto streamed = lidar::compute_ranges(s->world, s->instrument, *s->scene, s->t_e,
                                                s->los_L, s->measured_range_m);
    long c = 0;
    for (const auto& r : streamed)
      if (r.status == lidar::ShotStatus::kValid) c += r.casts;
    s->streams_casts_per_shot = valid ? static_cast<double>(c) / valid : NAN;
  }
  // Casts per shot of single, unhinted shots (every shot starts from its own first guess).
  long single_casts = 0;
  for (int i = 0; i < kShots; i += 10) {
    const auto r = lidar::compute_range(s->world, s->instrument, *s->scene, s->t_e[i], s->los_L[i]);
    if (r.status == lidar::ShotStatus::kValid) single_casts += r.casts;
  }
  s->single_casts_per_shot = static_cast<double>(single_casts) / (valid / 10.0);
}

void build_setup(Setup* s) {
  const Eigen::Vector3d n_A = Eigen::Vector3d(0.3, -0.5, 0.81).normalized();
  build_world(s, n_A);
  build_shots(s);
  build_scenes(s, n_A);
  model_statistics(s);
}

// One raw rtcIntersect1 of shot i's first ray on `scene`; the ray's tfar (infinite on a miss).
float raw_ray(const Setup& s, RTCScene scene, std::size_t i) {
  return pipelines::raw_embree_ray(scene, s.ray_origin_A[i] - s.centre_A, s.ray_direction_A[i]);
}

// Raw rtcIntersect1 rays of the shots, cycling, on one of the setup's raw scenes.
void raw_rays(benchmark::State& state, RTCScene Setup::*scene) {
  const Setup& s = *g_setup;
  std::size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(raw_ray(s, s.*scene, i));
    if (++i == s.t_e.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}
void BM_RawEmbreeIntersect1Matched(benchmark::State& state) {
  raw_rays(state, &Setup::raw_matched);
}
void BM_RawEmbreeIntersect1(benchmark::State& state) { raw_rays(state, &Setup::raw); }

void BM_RaySceneIntersect(benchmark::State& state) {
  const Setup& s = *g_setup;
  std::size_t i = 0;
  lidar::SurfaceHit hit;
  for (auto _ : state) {
    benchmark::DoNotOptimize(s.scene->intersect(s.ray_origin_A[i], s.ray_direction_A[i], &hit));
    benchmark::DoNotOptimize(hit.distance_m);
    if (++i == s.t_e.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}

void BM_ComputeRange(benchmark::State& state) {
  const Setup& s = *g_setup;
  std::size_t i = 0;
  for (auto _ : state) {
    const lidar::RangeResult r =
        lidar::compute_range(s.world, s.instrument, *s.scene, s.t_e[i], s.los_L[i]);
    benchmark::DoNotOptimize(r.range_m);
    if (++i == s.t_e.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}

void BM_ProjectRange(benchmark::State& state) {
  const Setup& s = *g_setup;
  std::size_t i = 0;
  for (auto _ : state) {
    const lidar::ProjectionResult p =
        lidar::project_range(s.world, s.instrument, s.t_e[i], s.los_L[i], s.model_range_m[i]);
    benchmark::DoNotOptimize(p.point_A);
    if (++i == s.t_e.size()) i = 0;
  }
  state.SetItemsProcessed(state.iterations());
}

// The production path: the batch (each shot starts from its predecessor's light time), on one
// thread so that it compares with the single-thread peers.
void BM_ComputeRangesOneThread(benchmark::State& state) {
  const Setup& s = *g_setup;
  tbb::task_arena one(1);
  for (auto _ : state) {
    one.execute([&] {
      auto results = lidar::compute_ranges(s.world, s.instrument, *s.scene, s.t_e, s.los_L);
      benchmark::DoNotOptimize(results.data());
    });
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(s.t_e.size()));
}

// The same batch without the boresight partials (ModelOptions::compute_partials = false), for
// callers that need only the ranges (simulation, residuals without an estimator step).
void BM_ComputeRangesOneThreadNoPartials(benchmark::State& state) {
  const Setup& s = *g_setup;
  lidar::ModelOptions options;
  options.compute_partials = false;
  tbb::task_arena one(1);
  for (auto _ : state) {
    one.execute([&] {
      auto results =
          lidar::compute_ranges(s.world, s.instrument, *s.scene, s.t_e, s.los_L, options);
      benchmark::DoNotOptimize(results.data());
    });
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(s.t_e.size()));
}

void BM_ComputeRangesAllThreads(benchmark::State& state) {
  const Setup& s = *g_setup;
  for (auto _ : state) {
    auto results = lidar::compute_ranges(s.world, s.instrument, *s.scene, s.t_e, s.los_L);
    benchmark::DoNotOptimize(results.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(s.t_e.size()));
}

BENCHMARK(BM_RawEmbreeIntersect1);
BENCHMARK(BM_RawEmbreeIntersect1Matched);
BENCHMARK(BM_RaySceneIntersect);
BENCHMARK(BM_ComputeRange);
BENCHMARK(BM_ComputeRangesOneThread)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ComputeRangesOneThreadNoPartials)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ComputeRangesAllThreads)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_ProjectRange);

// Keeps each run's items_per_second for the summary line.
class CapturingReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      const auto it = run.counters.find("items_per_second");
      if (it != run.counters.end()) rate[run.benchmark_name()] = it->second.value;
    }
  }
  std::map<std::string, double> rate;
};

double thread_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

// Items per thread-CPU second of one call of f (which handles `items` items).
template <typename F>
double pass_rate(std::size_t items, F f) {
  const double t0 = thread_cpu_s();
  f();
  return items / (thread_cpu_s() - t0);
}

// The summary rates: the best of `rounds` interleaved passes of each tracer over all shots (one
// thread, thread CPU time), as in bench_dtm: on the shared machine the separate google-benchmark
// runs above saw raw Embree move by 40% from run to run, and a burst of another job lands on one
// runner only; interleaving exposes all to the same load and the best pass is the least
// disturbed.
struct Interleaved {
  double raw = 0.0, raw_matched = 0.0, scene = 0.0, model = 0.0, model_no_partials = 0.0,
         model_streams = 0.0;
};

Interleaved interleaved_rates(const Setup& s, int rounds) {
  Interleaved best;
  const std::size_t n = s.t_e.size();
  lidar::ModelOptions no_partials;
  no_partials.compute_partials = false;
  tbb::task_arena one(1);  // the calling thread runs the batch: its CPU time is the batch's
  for (int r = 0; r < rounds; ++r) {
    float sink = 0.0f;
    best.raw = std::max(best.raw, pass_rate(n, [&] {
                          for (std::size_t i = 0; i < n; ++i) sink += raw_ray(s, s.raw, i);
                        }));
    best.raw_matched = std::max(best.raw_matched, pass_rate(n, [&] {
                                  for (std::size_t i = 0; i < n; ++i)
                                    sink += raw_ray(s, s.raw_matched, i);
                                }));
    best.scene = std::max(best.scene, pass_rate(n, [&] {
                            lidar::SurfaceHit hit;
                            for (std::size_t i = 0; i < n; ++i) {
                              if (s.scene->intersect(s.ray_origin_A[i], s.ray_direction_A[i], &hit))
                                sink += 1.0f;
                            }
                          }));
    best.model = std::max(best.model, pass_rate(n, [&] {
                            one.execute([&] {
                              auto results = lidar::compute_ranges(s.world, s.instrument, *s.scene,
                                                                   s.t_e, s.los_L);
                              benchmark::DoNotOptimize(results.data());
                            });
                          }));
    best.model_streams = std::max(best.model_streams, pass_rate(n, [&] {
                                    one.execute([&] {
                                      auto results =
                                          lidar::compute_ranges(s.world, s.instrument, *s.scene,
                                                                s.t_e, s.los_L, s.measured_range_m);
                                      benchmark::DoNotOptimize(results.data());
                                    });
                                  }));
    best.model_no_partials = std::max(best.model_no_partials, pass_rate(n, [&] {
                                        one.execute([&] {
                                          auto results =
                                              lidar::compute_ranges(s.world, s.instrument, *s.scene,
                                                                    s.t_e, s.los_L, no_partials);
                                          benchmark::DoNotOptimize(results.data());
                                        });
                                      }));
    benchmark::DoNotOptimize(sink);
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  Setup setup;
  build_setup(&setup);
  g_setup = &setup;
  CapturingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  const double raw = reporter.rate["BM_RawEmbreeIntersect1"];
  const double raw_matched = reporter.rate["BM_RawEmbreeIntersect1Matched"];
  const double scene = reporter.rate["BM_RaySceneIntersect"];
  const double single = reporter.rate["BM_ComputeRange"];
  const double model = reporter.rate["BM_ComputeRangesOneThread"];
  const double model_no_partials = reporter.rate["BM_ComputeRangesOneThreadNoPartials"];
  const double batch = reporter.rate["BM_ComputeRangesAllThreads/real_time"];
  const double projection = reporter.rate["BM_ProjectRange"];
  const Interleaved best = interleaved_rates(setup, 25);
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  rtcReleaseScene(setup.raw);
  rtcReleaseScene(setup.raw_matched);
  rtcReleaseDevice(setup.device);
  auto ratio = [](double a, double b) { return b > 0 ? a / b : NAN; };
  // vs_raw_embree (the headline): the model's shots per second (batch, one thread) over raw
  // rtcIntersect1 rays per second (one thread) of the headline peer (robust flag, medium build),
  // same mesh, same rays, from the best of 25 interleaved passes (interleaved_rates), the method
  // bench_dtm's headline uses: each runner sees the same machine at the same time, where the
  // separate warm google-benchmark loops saw raw Embree alone move between 2.0 and 3.7 M rays/s
  // from run to run. The google-benchmark ratios stay as gbench_*; *_matched are over the peer
  // built as RayScene builds.
  std::printf(
      "bench models: vs_raw_embree=%.3f casts_per_shot=%.3f shots_per_s=%.0f "
      "iterations_per_shot=%.2f raw_embree_rays_per_s=%.0f rayscene_rays_per_s=%.0f "
      "interleaved_shots_per_s=%.0f interleaved_raw_embree_rays_per_s=%.0f "
      "vs_raw_embree_matched=%.3f rayscene_vs_raw_embree=%.3f no_partials_vs_raw_embree=%.3f "
      "gbench_vs_raw_embree=%.3f gbench_vs_raw_embree_matched=%.3f gbench_vs_rayscene=%.3f "
      "gbench_rayscene_vs_raw_embree=%.3f gbench_no_partials_vs_raw_embree=%.3f "
      "single_shot_per_s=%.0f single_shot_vs_raw_embree=%.3f single_shot_casts=%.3f "
      "batch_all_threads_shots_per_s=%.0f threads=%d projections_per_s=%.0f valid_fraction=%.4f "
      "facets=%zu peak_rss_mb=%.1f raw_embree_matched_rays_per_s=%.0f "
      "no_partials_shots_per_s=%.0f streams_vs_raw_embree=%.3f streams_shots_per_s=%.0f "
      "streams_casts_per_shot=%.4f\n",
      ratio(best.model, best.raw), setup.casts_per_shot, model, setup.iterations_per_shot, raw,
      scene, best.model, best.raw, ratio(best.model, best.raw_matched), ratio(best.scene, best.raw),
      ratio(best.model_no_partials, best.raw), ratio(model, raw), ratio(model, raw_matched),
      ratio(model, scene), ratio(scene, raw), ratio(model_no_partials, raw), single,
      ratio(single, raw), setup.single_casts_per_shot, batch, tbb::info::default_concurrency(),
      projection, setup.valid_fraction, setup.facets, usage.ru_maxrss / 1024.0, raw_matched,
      model_no_partials, ratio(best.model_streams, best.raw), best.model_streams,
      setup.streams_casts_per_shot);
  return 0;
}
