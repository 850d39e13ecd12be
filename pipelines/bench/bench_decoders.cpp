// Decoder throughput and memory: a 3.24 M-record OLA Level 2 file (one 5.4-minute lasing
// period at 10 kHz) and a 7200-frame 32x32 flash file (12 minutes at 10 Hz), decoded side by
// side with their peers: OLA on all threads vs one thread vs a naive record-by-record reader
// into full OlaRecord structs; flash frames deflate-compressed vs uncompressed.
// Last line: `bench decoders: ola_shots_per_s=A flash_shots_per_s=B bytes_per_shot=C ...`.
// Quote the load average with any number (the first call in a process first-touches its whole
// shot table, which a shared VM makes slow: the flash_repeat_* keys time warm memory). The
// isolated decoder's cost: flash_s and flash_isolated_s are medians of the first call in fresh
// processes (this program re-run with --cold-flash; kColdPairs pairs), in-process and isolated in
// turn, and isolation_overhead = flash_isolated_s / flash_s - 1 (wall; *_cpu the same in CPU
// seconds). Results and their history: docs/performance.md.
#include <benchmark/benchmark.h>
#include <sys/resource.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "lidar/flash_frames.hpp"
#include "lidar/ola_l2.hpp"
#include "pipelines/isolated_decode.hpp"

namespace {

namespace fs = std::filesystem;
using namespace xcal::lidar;

std::size_t ola_records() {
  // XCAL_BENCH_OLA_RECORDS shortens development runs; the stated figure is 3.24 M.
  const char* env = std::getenv("XCAL_BENCH_OLA_RECORDS");
  return env ? static_cast<std::size_t>(std::atoll(env)) : 3240000;
}
constexpr std::size_t kFlashFrames = 7200;
constexpr double kNaiveFraction = 0.1;  // the naive peer reads a tenth (its memory is large)

struct Results {
  double ola_s = 0, ola_1thread_s = 0, naive_s = 0, flash_in_bench_s = 0, flash_raw_s = 0;
  std::size_t ola_shots = 0, flash_shots = 0, naive_records = 0;
  double table_bytes_per_shot = 0, rss_bytes_per_shot = 0, flash_bytes_per_shot = 0;
  double naive_bytes_per_record = 0;
  double flash_read_s = 0, flash_raw_read_s = 0;  // read_flash_frames alone
  double flash_repeat_s = 0, flash_repeat_read_s = 0;
  std::vector<double> warm_in_process_s, warm_isolated_s;          // alternating pairs, wall
  std::vector<double> warm_in_process_cpu_s, warm_isolated_cpu_s;  // and CPU
} g;

// The isolated decoder (pipelines/isolated_decode.hpp) needs the xcal executable (XCAL_EXE,
// set by scripts/bench.sh). XCAL_BENCH_FLASH_ISOLATED=1 sends every flash benchmark through
// it (flash_in_bench_s etc. then include the child); without it, only the alternating warm pairs
// and the isolated cold runs use it.
std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : "";
}
// What `xcal run` spawns: xcal-decode-flash beside xcal, else xcal itself.
// XCAL_BENCH_DECODER names another (e.g. the xcal executable, to compare).
std::string decoder_exe() {
  if (const char* env = std::getenv("XCAL_BENCH_DECODER")) return env;
  const fs::path beside =
      fs::path(xcal_exe()).parent_path() / xcal::pipelines::kDecoderExecutableName;
  return fs::exists(beside) ? beside.string() : xcal_exe();
}
bool all_flash_isolated() {
  const char* env = std::getenv("XCAL_BENCH_FLASH_ISOLATED");
  return env != nullptr && std::string(env) == "1" && !xcal_exe().empty();
}
FlashFrames read_flash(const std::string& path, bool isolated) {
  if (!isolated) return read_flash_frames(path);
  xcal::pipelines::IsolationOptions o;
  o.executable = decoder_exe();
  return xcal::pipelines::decode_flash({path}, std::nullopt, o).frames;
}

std::string g_dir, g_ola, g_flash, g_flash_raw;

long max_rss_kb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss;
}

/// Peak RSS since the last reset_peak_rss() (VmHWM), in kB; ru_maxrss cannot be reset.
long peak_rss_kb() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::atol(line.c_str() + 6);
  }
  return max_rss_kb();
}
long current_rss_kb() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::atol(line.c_str() + 6);
  }
  return 0;
}
/// Linux >= 4.0: writing 5 to clear_refs resets VmHWM to the current RSS.
void reset_peak_rss() { std::ofstream("/proc/self/clear_refs") << "5"; }

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void write_ola_file(const std::string& path, std::size_t n) {
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  std::vector<std::uint8_t> buffer(kOlaRecordBytes * 8192);
  std::size_t filled = 0;
  OlaRecord r;
  r.utc = "2019-189T12:00:00.000000";
  r.laser_selection = 1;
  for (std::size_t i = 0; i < n; ++i) {
    char met[32];
    std::snprintf(met, sizeof met, "1/%010zu.%05zu", 600000000 + i / 10000, i % 10000);
    r.met = met;
    r.et = 6.1555e8 + 1e-4 * static_cast<double>(i);
    r.flag_status = (i % 50 == 0) ? 2 : 0;
    r.range_mm = 700000.0 + 40000.0 * u(rng);
    r.azimuth_mrad = 87.0 * u(rng);
    r.elevation_mrad = 87.0 * u(rng);
    r.intensity_trr = 400.0 + 100.0 * u(rng);
    r.x_m = 245 * u(rng);
    r.y_m = 245 * u(rng);
    r.z_m = 245 * u(rng);
    r.scx_m = 950;
    encode_ola_record(r, buffer.data() + filled);
    filled += kOlaRecordBytes;
    if (filled == buffer.size() || i + 1 == n) {
      out.write(reinterpret_cast<const char*>(buffer.data()), static_cast<std::streamsize>(filled));
      filled = 0;
    }
  }
}

FlashFrames make_flash(std::size_t n) {
  std::mt19937 rng(2);
  std::normal_distribution<float> noise(0.0f, 0.3f);
  FlashFrames f;
  f.instrument = "GNC-1";
  const float nan = std::nanf("");
  for (std::size_t k = 0; k < n; ++k) {
    f.t_emit_tdb_s.push_back(6.2e8 + 0.1 * static_cast<double>(k));
    f.window_origin_px.push_back({48, 48});
    f.gain.push_back(3);
    f.doe_mode.push_back(2);
    for (int r = 0; r < 32; ++r) {
      for (int c = 0; c < 32; ++c) {
        const bool spot = r >= 13 && r < 19 && c >= 13 && c < 19;  // a 6x6 one-spot return
        f.range_m.push_back(spot ? 700.0f + noise(rng) : nan);
        f.intensity_dn.push_back(spot ? static_cast<std::uint16_t>(rng() % 1400) : 0);
      }
    }
  }
  return f;
}

void BM_OlaDecode(benchmark::State& state) {
  InstrumentConfig ola;
  ola.name = "OLA";
  reset_peak_rss();
  const long rss0 = current_rss_kb();
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    OlaScan scan = read_ola_scan({g_ola}, ola);
    g.ola_s = seconds_since(t0);
    g.ola_shots = scan.shots.size();
    g.table_bytes_per_shot = static_cast<double>(scan.memory_bytes()) / scan.shots.size();
    benchmark::DoNotOptimize(scan.shots.range_m.data());
  }
  g.rss_bytes_per_shot = 1024.0 * static_cast<double>(peak_rss_kb() - rss0) / g.ola_shots;
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * g.ola_shots));
  state.counters["bytes_per_shot"] = g.table_bytes_per_shot;
  state.counters["rss_bytes_per_shot"] = g.rss_bytes_per_shot;
}

void BM_OlaDecodeOneThread(benchmark::State& state) {
  tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    OlaScan scan = read_ola_scan({g_ola}, InstrumentConfig{});
    g.ola_1thread_s = seconds_since(t0);
    benchmark::DoNotOptimize(scan.shots.range_m.data());
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * g.ola_shots));
}

// Peer: the obvious reader, one 186-byte read per record into a vector of full records.
void BM_OlaNaiveRecordByRecord(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(kNaiveFraction * g.ola_shots);
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    std::ifstream in(g_ola, std::ios::binary);
    std::vector<OlaRecord> records;
    std::uint8_t rec[kOlaRecordBytes];
    while (records.size() < n && in.read(reinterpret_cast<char*>(rec), kOlaRecordBytes)) {
      records.push_back(decode_ola_record(rec));
    }
    g.naive_s = seconds_since(t0);
    g.naive_records = records.size();
    // sizeof plus the two heap strings (met 18 and utc 24 characters exceed the SSO buffer).
    g.naive_bytes_per_record = sizeof(OlaRecord) + 2 * 32.0;
    benchmark::DoNotOptimize(records.data());
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * n));
  state.counters["bytes_per_record"] = g.naive_bytes_per_record;
}

// CPU seconds of this process and of its ended children (the decoder), user + system: on a
// loaded machine the wall time mostly measures the other users.
double cpu_of(int who) {
  rusage u{};
  getrusage(who, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}
double cpu_s() { return cpu_of(RUSAGE_SELF) + cpu_of(RUSAGE_CHILDREN); }

void flash_decode(benchmark::State& state, const std::string& path, double& seconds,
                  double& read_seconds, bool isolated = all_flash_isolated()) {
  InstrumentConfig gnc;
  gnc.name = "GNC-1";
  gnc.kind = InstrumentKind::kFlash;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const double self0 = cpu_of(RUSAGE_SELF), child0 = cpu_of(RUSAGE_CHILDREN);
    const FlashFrames frames = read_flash(path, isolated);
    const double read_s = seconds_since(t0);
    state.counters["read_self_cpu_s"] = cpu_of(RUSAGE_SELF) - self0;
    state.counters["read_child_cpu_s"] = cpu_of(RUSAGE_CHILDREN) - child0;
    const ShotTable shots = flash_to_shots(frames, gnc);
    seconds = seconds_since(t0);
    state.counters["read_s"] = read_s;
    state.counters["to_shots_s"] = seconds - read_s;
    read_seconds = read_s;
    g.flash_shots = shots.size();
    g.flash_bytes_per_shot = static_cast<double>(shots.memory_bytes()) / shots.size();
    benchmark::DoNotOptimize(shots.range_m.data());
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * g.flash_shots));
}
void BM_FlashDeflate4(benchmark::State& state) {
  flash_decode(state, g_flash, g.flash_in_bench_s, g.flash_read_s);
}
// The same file again: the first call pays for memory this process never touched (on a VM that
// can dominate, see lidar::advise_huge_pages); a repeat measures the decoder on warm memory.
void BM_FlashDeflate4Repeat(benchmark::State& state) {
  flash_decode(state, g_flash, g.flash_repeat_s, g.flash_repeat_read_s);
}
void BM_FlashUncompressed(benchmark::State& state) {
  flash_decode(state, g_flash_raw, g.flash_raw_s, g.flash_raw_read_s);
}
// Warm memory, in-process and isolated in turn (the load of a shared machine drifts; pairs
// see about the same): the cost of the child process, its start and the memory file.
void BM_FlashWarmPair(benchmark::State& state) {
  const bool isolated = state.range(0) == 1;
  double s = 0, read_s = 0;
  const double cpu0 = cpu_s();
  flash_decode(state, g_flash, s, read_s, isolated);
  const double cpu = cpu_s() - cpu0;
  state.counters["cpu_s"] = cpu;
  (isolated ? g.warm_isolated_s : g.warm_in_process_s).push_back(s);
  (isolated ? g.warm_isolated_cpu_s : g.warm_in_process_cpu_s).push_back(cpu);
}
double median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// One cold decode (read + flash_to_shots), the first call of this fresh process: prints
// `cold wall_s=W cpu_s=C` (CPU of this process and its ended children: the decoder).
int cold_flash_main(const std::string& mode, const std::string& path) {
  InstrumentConfig gnc;
  gnc.name = "GNC-1";
  gnc.kind = InstrumentKind::kFlash;
  const double cpu0 = cpu_s();
  const auto t0 = std::chrono::steady_clock::now();
  const FlashFrames frames = read_flash(path, mode == "isolated");
  const ShotTable shots = flash_to_shots(frames, gnc);
  const double wall = seconds_since(t0);
  std::printf("cold wall_s=%.6f cpu_s=%.6f shots=%zu\n", wall, cpu_s() - cpu0, shots.size());
  return 0;
}

struct Cold {
  double wall_s = 0, cpu_s = 0;
};
// Cold pairs measured: single decodes of this VM scatter by 2x now and then (another guest, the
// host), on either side; 21 pairs keep a few such from moving the medians (9 did not).
constexpr int kColdPairs = 21;
// The cold decode of `path` in a fresh copy of this program.
Cold cold_flash(const std::string& mode, const std::string& path) {
  const std::string command =
      "/proc/" + std::to_string(::getpid()) + "/exe --cold-flash " + mode + " '" + path + "'";
  Cold c;
  FILE* p = ::popen(command.c_str(), "r");
  if (!p) return c;
  char line[256];
  while (std::fgets(line, sizeof line, p)) {
    std::sscanf(line, "cold wall_s=%lf cpu_s=%lf", &c.wall_s, &c.cpu_s);
  }
  ::pclose(p);
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 4 && std::string(argv[1]) == "--cold-flash") return cold_flash_main(argv[2], argv[3]);
  g_dir =
      (fs::temp_directory_path() / ("xcal_bench_decoders_" + std::to_string(::getpid()))).string();
  fs::create_directories(g_dir);
  g_ola = g_dir + "/ola.dat";
  g_flash = g_dir + "/gnc.h5";
  g_flash_raw = g_dir + "/gnc_raw.h5";
  auto t0 = std::chrono::steady_clock::now();
  write_ola_file(g_ola, ola_records());
  std::printf("setup: wrote %zu OLA records (%.0f MB) in %.2f s\n", ola_records(),
              ola_records() * 186e-6, seconds_since(t0));
  t0 = std::chrono::steady_clock::now();
  {
    const FlashFrames frames = make_flash(kFlashFrames);
    write_flash_frames(g_flash, frames, 4);
    write_flash_frames(g_flash_raw, frames, 0);
  }
  std::printf("setup: wrote %zu flash frames (%.1f MB deflated, %.1f MB raw) in %.2f s\n",
              kFlashFrames, fs::file_size(g_flash) * 1e-6, fs::file_size(g_flash_raw) * 1e-6,
              seconds_since(t0));

  // Order matters: the OLA decoder's peak-RSS delta is measured before anything larger runs.
  benchmark::RegisterBenchmark("ola/read_ola_scan", BM_OlaDecode)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("ola/read_ola_scan_1thread", BM_OlaDecodeOneThread)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("ola/naive_record_by_record_10pct", BM_OlaNaiveRecordByRecord)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("flash/read+shots_deflate4", BM_FlashDeflate4)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("flash/read+shots_deflate4_repeat", BM_FlashDeflate4Repeat)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("flash/read+shots_uncompressed", BM_FlashUncompressed)
      ->Iterations(1)
      ->Unit(benchmark::kMillisecond);
  if (!xcal_exe().empty()) {
    for (int pair = 0; pair < 5; ++pair) {
      for (const int isolated : {0, 1}) {
        benchmark::RegisterBenchmark(
            isolated ? "flash/read+shots_deflate4_warm_isolated" : "flash/read+shots_deflate4_warm",
            BM_FlashWarmPair)
            ->Arg(isolated)
            ->Iterations(1)
            ->Unit(benchmark::kMillisecond);
      }
    }
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  // Cold pairs, in-process and isolated in turn (the load of a shared machine drifts; a pair
  // sees about the same), each in a fresh process: the cost `xcal run` sees for a scan.
  std::vector<double> cold_s, cold_isolated_s, cold_cpu_s, cold_isolated_cpu_s;
  const int pairs = xcal_exe().empty() ? 0 : kColdPairs;
  for (int pair = 0; pair < pairs; ++pair) {
    const Cold a = cold_flash("in-process", g_flash);
    const Cold b = cold_flash("isolated", g_flash);
    std::printf("cold pair %d: in-process %.3f s (CPU %.3f s), isolated %.3f s (CPU %.3f s)\n",
                pair, a.wall_s, a.cpu_s, b.wall_s, b.cpu_s);
    cold_s.push_back(a.wall_s);
    cold_cpu_s.push_back(a.cpu_s);
    cold_isolated_s.push_back(b.wall_s);
    cold_isolated_cpu_s.push_back(b.cpu_s);
  }
  const double flash_s = median(cold_s), flash_isolated_s = median(cold_isolated_s);
  const double flash_cpu_s = median(cold_cpu_s), flash_isolated_cpu_s = median(cold_isolated_cpu_s);
  fs::remove_all(g_dir);

  // Wall-clock rates: on a shared, loaded machine they understate the decoders; the load
  // average is printed so that a reader can tell.
  double load_1min = 0.0;
  std::ifstream("/proc/loadavg") >> load_1min;
  const double ola_rate = g.ola_shots / g.ola_s;
  const double flash_rate = g.flash_shots / flash_s;
  std::printf(
      "bench decoders: ola_shots_per_s=%.3g flash_shots_per_s=%.3g bytes_per_shot=%.1f "
      "ola_s=%.3f ola_1thread_s=%.3f ola_parallel_speedup=%.2f naive_shots_per_s=%.3g "
      "xcal_over_naive=%.1f naive_bytes_per_record=%.0f rss_bytes_per_shot=%.1f flash_s=%.3f "
      "flash_isolated_s=%.3f isolation_overhead=%.3f flash_cpu_s=%.3f flash_isolated_cpu_s=%.3f "
      "isolation_overhead_cpu=%.3f flash_in_bench_s=%.3f "
      "flash_read_s=%.3f flash_to_shots_ns_per_shot=%.0f flash_repeat_s=%.3f "
      "flash_repeat_to_shots_ns_per_shot=%.0f flash_bytes_per_shot=%.1f flash_uncompressed_s=%.3f "
      "peak_rss_mb=%.0f load_avg_1min=%.1f flash_isolated=%d flash_warm_s=%.3f "
      "flash_warm_isolated_s=%.3f warm_isolation_overhead=%.3f flash_warm_cpu_s=%.3f "
      "flash_warm_isolated_cpu_s=%.3f warm_isolation_overhead_cpu=%.3f decoder=%s\n",
      ola_rate, flash_rate, g.table_bytes_per_shot, g.ola_s, g.ola_1thread_s,
      g.ola_1thread_s / g.ola_s, g.naive_records / g.naive_s,
      ola_rate / (g.naive_records / g.naive_s), g.naive_bytes_per_record, g.rss_bytes_per_shot,
      flash_s, flash_isolated_s, flash_isolated_s / flash_s - 1.0, flash_cpu_s,
      flash_isolated_cpu_s, flash_isolated_cpu_s / flash_cpu_s - 1.0, g.flash_in_bench_s,
      g.flash_read_s, 1e9 * (g.flash_in_bench_s - g.flash_read_s) / g.flash_shots, g.flash_repeat_s,
      1e9 * (g.flash_repeat_s - g.flash_repeat_read_s) / g.flash_shots, g.flash_bytes_per_shot,
      g.flash_raw_s, max_rss_kb() / 1024.0, load_1min, all_flash_isolated() ? 1 : 0,
      median(g.warm_in_process_s), median(g.warm_isolated_s),
      median(g.warm_isolated_s) / median(g.warm_in_process_s) - 1.0,
      median(g.warm_in_process_cpu_s), median(g.warm_isolated_cpu_s),
      median(g.warm_isolated_cpu_s) / median(g.warm_in_process_cpu_s) - 1.0,
      fs::path(decoder_exe()).filename().c_str());
  return 0;
}
