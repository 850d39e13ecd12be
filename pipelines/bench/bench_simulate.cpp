// Benchmark of `xcal simulate`: the terrain kernel (radius evaluations, tile meshing) and the two
// presets end to end (wall time, size on disk, peak memory), side by side in one run. Ends with
// `bench simulate: quick_s=A quick_mb=B orbital_b_s=C orbital_b_mb=D ... limb_quick_s=E
// limb_quick_mb=F limb_crossing_s=G limb_crossing_mb=H ...`.
// XCAL_BENCH_SIMULATE_SKIP_ORBITAL_B=1 skips the orbital-b preset (minutes, ~7 GB on disk);
// XCAL_BENCH_SIMULATE_SKIP_LIMB_CROSSING=1 the limb-crossing preset (minutes, ~0.2 GB).
#include <benchmark/benchmark.h>
#include <sys/resource.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>

#include "dtm/terrain.hpp"
#include "pipelines/simulate.hpp"

namespace {

namespace fs = std::filesystem;

struct PresetResult {
  double seconds = std::nan("");
  double megabytes = std::nan("");
  std::size_t ola_shots = 0, frames = 0;
};
PresetResult g_quick, g_orbital_b, g_limb_quick, g_limb_crossing;

double peak_rss_mb() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss / 1024.0;
}

void BM_TerrainRadius(benchmark::State& state) {
  const xcal::dtm::Terrain terrain;
  std::mt19937_64 g(1);
  std::normal_distribution<double> n;
  std::vector<Eigen::Vector3d> dirs(4096);
  for (auto& d : dirs) d = Eigen::Vector3d(n(g), n(g), n(g)).normalized();
  std::size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(terrain.radius_m(dirs[i++ & 4095]));
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TerrainRadius);

void BM_TileMesh(benchmark::State& state) {
  const xcal::dtm::Terrain terrain;
  xcal::dtm::TileSpec tile;
  tile.centre_dir_A = Eigen::Vector3d(1, 0.2, 0.1).normalized();
  tile.axis_u_A = tile.centre_dir_A.cross(Eigen::Vector3d::UnitZ()).normalized();
  tile.plane_radius_m = 250.0;
  tile.half_u_m = tile.half_v_m = static_cast<double>(state.range(0));
  tile.spacing_m = 0.05;
  std::size_t vertices = 0;
  for (auto _ : state) {
    const auto mesh = xcal::dtm::make_tile_mesh(terrain, tile);
    vertices += mesh.num_vertices();
    benchmark::DoNotOptimize(mesh.vertices_m.data());
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(vertices));
}
BENCHMARK(BM_TileMesh)->Arg(10)->Unit(benchmark::kMillisecond);

void run_preset(benchmark::State& state, const std::string& preset, PresetResult* out) {
  const std::string dir = (fs::temp_directory_path() /
                           ("xcal_bench_simulate_" + preset + "_" + std::to_string(getpid())))
                              .string();
  for (auto _ : state) {
    fs::remove_all(dir);
    xcal::pipelines::SimulateOptions options;
    options.preset = preset;
    options.seed = 1;
    options.out_dir = dir;
    options.progress = false;
    const auto summary = xcal::pipelines::simulate_campaign(options);
    out->seconds = summary.seconds;
    out->megabytes = summary.bytes_written / 1e6;
    out->ola_shots = summary.ola_shots;
    out->frames = summary.flash_frames;
    state.counters["MB"] = out->megabytes;
    state.counters["ola_shots"] = static_cast<double>(summary.ola_shots);
    state.counters["gnc_frames"] = static_cast<double>(summary.flash_frames);
  }
  fs::remove_all(dir);
}

void BM_SimulateQuick(benchmark::State& state) { run_preset(state, "quick", &g_quick); }
BENCHMARK(BM_SimulateQuick)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

void BM_SimulateOrbitalB(benchmark::State& state) {
  const char* skip = std::getenv("XCAL_BENCH_SIMULATE_SKIP_ORBITAL_B");
  if (skip && std::string(skip) == "1") {
    state.SkipWithError("skipped (XCAL_BENCH_SIMULATE_SKIP_ORBITAL_B=1)");
    for (auto _ : state) {
    }
    return;
  }
  run_preset(state, "orbital-b", &g_orbital_b);
}
BENCHMARK(BM_SimulateOrbitalB)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

void BM_SimulateLimbQuick(benchmark::State& state) {
  run_preset(state, "limb-quick", &g_limb_quick);
}
BENCHMARK(BM_SimulateLimbQuick)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

void BM_SimulateLimbCrossing(benchmark::State& state) {
  const char* skip = std::getenv("XCAL_BENCH_SIMULATE_SKIP_LIMB_CROSSING");
  if (skip && std::string(skip) == "1") {
    state.SkipWithError("skipped (XCAL_BENCH_SIMULATE_SKIP_LIMB_CROSSING=1)");
    for (auto _ : state) {
    }
    return;
  }
  run_preset(state, "limb-crossing", &g_limb_crossing);
}
BENCHMARK(BM_SimulateLimbCrossing)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  const double ola_rate =
      g_orbital_b.seconds > 0 ? g_orbital_b.ola_shots / g_orbital_b.seconds : std::nan("");
  std::printf(
      "bench simulate: quick_s=%.2f quick_mb=%.1f orbital_b_s=%.1f orbital_b_mb=%.0f "
      "orbital_b_ola_shots=%zu orbital_b_shots_per_s=%.0f limb_quick_s=%.2f limb_quick_mb=%.1f "
      "limb_crossing_s=%.1f limb_crossing_mb=%.0f peak_rss_mb=%.0f\n",
      g_quick.seconds, g_quick.megabytes, g_orbital_b.seconds, g_orbital_b.megabytes,
      g_orbital_b.ola_shots, ola_rate, g_limb_quick.seconds, g_limb_quick.megabytes,
      g_limb_crossing.seconds, g_limb_crossing.megabytes, peak_rss_mb());
  return 0;
}
