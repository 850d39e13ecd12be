// The whole pipeline, end to end: `xcal run` on the paper's Orbital B campaign (`xcal simulate
// --preset orbital-b`, five 12-minute periods of GNC-1 and of GNC-2 with their full-rate OLA
// scans) and, for comparison, on the quick preset. Each run is a child process (the real
// executable, as a user runs it): wall time, the child's peak memory (wait4 ru_maxrss, the
// largest of xcal and any helper it waited for) and report.json's "stages_s".
// Target: orbital-b under 120 s and 8 GB (the last line says met or missed).
// The campaigns are simulated once into a cache, $XCAL_BENCH_CACHE (default BUILD/bench-cache),
// and reused while CACHE/NAME/campaign.toml exists (simulated into NAME.partial, then renamed).
// The executable: $XCAL_EXE, else BUILD/pipelines/xcal (BUILD: two folders above this program).
// Other settings: XCAL_BENCH_SEED (1), XCAL_BENCH_THREADS (xcal's default: all cores),
// XCAL_BENCH_NO_FIGURES=1 (pass --no-figures), XCAL_BENCH_SIM_TIMEOUT_S (3600),
// XCAL_BENCH_RUN_TIMEOUT_S (1800), XCAL_BENCH_SKIP_ORBITAL_B=1 (quick only),
// XCAL_BENCH_SKIP_LIMB_CROSSING=1 (no limb-crossing run). quick is also run with --threads 1
// and 2 (threads_1_s, threads_2_s: the thread scaling).
// The floor, in the same run (pipelines/bench/raw_campaign_pass.hpp): per campaign the time to
// read and decode its files and one raw Embree pass (rtcIntersect1M streams, all threads) over
// every shot with a return; orbital_b_vs_raw_pass is the whole `xcal run` (report.html
// included) over that pass, pipeline_vs_raw_pass the run without the figures (report.json's
// total_before_report), quick_vs_raw_pass and quick_pipeline_vs_raw_pass the same on quick.
// quick_outputs_mb_s, orbital_b_outputs_mb_s: the bytes of the run's per-scan tables and clouds
// over its "outputs" stage (the writing only; summed over scans that run concurrently, so a
// lower bound on the rate); outputs_mb_s is orbital-b's when it ran, else quick's.
// A simulation or run that fails or times out is said so; no number is made up for it.
// Last line: `bench run: orbital_b_s=S peak_gb=G quick_s=Q ...`.
// Results and their history: docs/performance.md.
#include <benchmark/benchmark.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "pipelines/bench/raw_campaign_pass.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

double env_double(const char* name, double fallback) {
  const char* v = std::getenv(name);
  return v && *v ? std::atof(v) : fallback;
}

bool env_flag(const char* name) {
  const char* v = std::getenv(name);
  return v && *v && std::string(v) != "0";
}

// The build folder: this program is BUILD/pipelines/bench/xcal_bench_run.
fs::path build_dir() {
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec) return fs::current_path();
  return self.parent_path().parent_path().parent_path();
}

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env && *env ? env : (build_dir() / "pipelines" / "xcal").string();
}

fs::path cache_dir() {
  const char* env = std::getenv("XCAL_BENCH_CACHE");
  return env && *env ? fs::path(env) : build_dir() / "bench-cache";
}

double load_avg_1min() {
  double load = 0.0;
  std::ifstream("/proc/loadavg") >> load;
  return load;
}

/// One child process: its exit, wall time and peak resident memory.
struct ChildRun {
  bool started = false;
  bool timed_out = false;
  int exit_status = -1;  ///< -1 when killed by a signal (see signal)
  int signal = 0;
  double wall_s = 0.0;
  double peak_gb = 0.0;  ///< wait4 ru_maxrss (kB) / 1e6
  std::string log_path;  ///< stdout and stderr
  bool ok() const { return started && !timed_out && exit_status == 0; }
  std::string what() const {
    if (!started) return "could not start";
    if (timed_out) return "timed out after " + std::to_string(wall_s) + " s (killed)";
    if (signal) return "killed by signal " + std::to_string(signal);
    return "exit status " + std::to_string(exit_status);
  }
};

/// Runs argv (argv[0] the executable) with stdout+stderr into log_path; kills it (SIGKILL to
/// its process group) after timeout_s.
ChildRun run_child(const std::vector<std::string>& argv, const std::string& log_path,
                   double timeout_s) {
  ChildRun r;
  r.log_path = log_path;
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  const auto t0 = Clock::now();
  const pid_t pid = ::fork();
  if (pid < 0) return r;
  if (pid == 0) {
    ::setpgid(0, 0);
    const int fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      ::dup2(fd, 1);
      ::dup2(fd, 2);
      ::close(fd);
    }
    ::execv(args[0], args.data());
    std::perror("execv");
    ::_exit(127);
  }
  r.started = true;
  int status = 0;
  rusage ru{};
  for (;;) {
    const pid_t w = ::wait4(pid, &status, WNOHANG, &ru);
    if (w == pid) break;
    if (w < 0) {
      r.started = false;
      return r;
    }
    const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
    if (!r.timed_out && elapsed > timeout_s) {
      r.timed_out = true;
      ::kill(-pid, SIGKILL);
      ::kill(pid, SIGKILL);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  r.wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  r.peak_gb = static_cast<double>(ru.ru_maxrss) / 1e6;  // kB -> GB
  if (WIFEXITED(status)) r.exit_status = WEXITSTATUS(status);
  if (WIFSIGNALED(status)) r.signal = WTERMSIG(status);
  return r;
}

std::string tail_of(const std::string& path, std::size_t lines) {
  std::ifstream in(path);
  std::vector<std::string> all;
  std::string line;
  while (std::getline(in, line)) all.push_back(line);
  std::string s;
  for (std::size_t i = all.size() > lines ? all.size() - lines : 0; i < all.size(); ++i) {
    s += "    | " + all[i] + "\n";
  }
  return s;
}

std::uintmax_t folder_bytes(const fs::path& dir) {
  std::uintmax_t n = 0;
  std::error_code ec;
  for (const auto& e : fs::recursive_directory_iterator(dir, ec)) {
    if (e.is_regular_file(ec)) n += e.file_size(ec);
  }
  return n;
}

/// A preset's campaign, simulated into the cache when missing.
struct Campaign {
  std::string preset;
  fs::path toml;
  bool ok = false;
  bool reused = false;
  std::string message;  ///< why it is missing
  double simulate_s = 0.0;
};

Campaign ensure_campaign(const std::string& preset) {
  Campaign c;
  c.preset = preset;
  const fs::path dir = cache_dir() / preset;
  c.toml = dir / "campaign.toml";
  std::error_code ec;
  if (fs::exists(c.toml, ec)) {
    c.ok = c.reused = true;
    std::printf("setup: %s: reusing %s (%.2f GB)\n", preset.c_str(), c.toml.c_str(),
                folder_bytes(dir) / 1e9);
    return c;
  }
  const fs::path partial = cache_dir() / (preset + ".partial");
  fs::remove_all(partial, ec);
  fs::create_directories(cache_dir(), ec);
  const std::string seed = std::to_string(static_cast<long long>(env_double("XCAL_BENCH_SEED", 1)));
  const double timeout_s = env_double("XCAL_BENCH_SIM_TIMEOUT_S", 3600);
  std::printf("setup: %s: simulating into %s (seed %s, limit %.0f s) ...\n", preset.c_str(),
              dir.c_str(), seed.c_str(), timeout_s);
  std::fflush(stdout);
  const ChildRun sim = run_child(
      {xcal_exe(), "simulate", "--preset", preset, "--seed", seed, "--out", partial.string()},
      (cache_dir() / (preset + ".simulate.log")).string(), timeout_s);
  c.simulate_s = sim.wall_s;
  if (!sim.ok() || !fs::exists(partial / "campaign.toml", ec)) {
    c.message = "xcal simulate --preset " + preset + " failed: " + sim.what() + " after " +
                std::to_string(sim.wall_s) + " s (log " + sim.log_path + ")";
    std::printf("setup: %s\n%s", c.message.c_str(), tail_of(sim.log_path, 10).c_str());
    fs::remove_all(partial, ec);
    return c;
  }
  fs::rename(partial, dir, ec);
  if (ec) {
    c.message = "cannot rename " + partial.string() + " to " + dir.string() + ": " + ec.message();
    std::printf("setup: %s\n", c.message.c_str());
    return c;
  }
  c.ok = true;
  std::printf("setup: %s: simulated in %.1f s (peak %.2f GB, %.2f GB written)\n", preset.c_str(),
              sim.wall_s, sim.peak_gb, folder_bytes(dir) / 1e9);
  return c;
}

/// One `xcal run` and what its report says.
struct RunResult {
  bool attempted = false;
  bool ok = false;      ///< exit 0 and report.json read
  std::string message;  ///< why not
  ChildRun child;
  fs::path out;  ///< the run's output folder
  std::vector<std::pair<std::string, double>> stages_s;
  int scans = 0, scans_ok = 0;
  std::vector<std::string> failed;  ///< "ID: reason"
};

std::map<std::string, RunResult> g_results;
std::map<std::string, Campaign> g_campaigns;

// `threads`: xcal's --threads for this run (empty: XCAL_BENCH_THREADS, else xcal's default).
RunResult run_xcal(const Campaign& c, const std::string& threads = "") {
  RunResult r;
  r.attempted = true;
  if (!c.ok) {
    r.message = c.message;
    return r;
  }
  const std::string name = c.preset + (threads.empty() ? "" : "-threads-" + threads);
  const fs::path out = cache_dir() / "runs" / name;
  r.out = out;
  std::error_code ec;
  fs::remove_all(out, ec);
  fs::create_directories(out.parent_path(), ec);
  std::vector<std::string> argv{xcal_exe(), "run", c.toml.string(), "--out", out.string()};
  const char* env_threads = std::getenv("XCAL_BENCH_THREADS");
  const std::string t = !threads.empty() ? threads : (env_threads ? env_threads : "");
  if (!t.empty()) {
    argv.push_back("--threads");
    argv.push_back(t);
  }
  if (env_flag("XCAL_BENCH_NO_FIGURES")) argv.push_back("--no-figures");
  r.child = run_child(argv, (cache_dir() / "runs" / (name + ".log")).string(),
                      env_double("XCAL_BENCH_RUN_TIMEOUT_S", 1800));
  if (!r.child.ok()) {
    r.message = "xcal run on " + c.preset + ": " + r.child.what() + " (log " + r.child.log_path +
                ")\n" + tail_of(r.child.log_path, 10);
    return r;
  }
  std::ifstream in(out / "report.json");
  const json report = json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (report.is_discarded() || !report.is_object()) {
    r.message = "xcal run on " + c.preset + ": no readable " + (out / "report.json").string();
    return r;
  }
  if (report.contains("stages_s") && report["stages_s"].is_object()) {
    for (const auto& [k, v] : report["stages_s"].items()) {
      if (v.is_number()) r.stages_s.emplace_back(k, v.get<double>());
    }
  }
  if (report.contains("scans") && report["scans"].is_array()) {
    for (const auto& s : report["scans"]) {
      ++r.scans;
      if (s.value("status", "") == "ok") {
        ++r.scans_ok;
      } else {
        r.failed.push_back(s.value("id", "?") + ": " +
                           (s.contains("reason") && s["reason"].is_string()
                                ? s["reason"].get<std::string>()
                                : std::string("(no reason)")));
      }
    }
  }
  r.ok = true;
  return r;
}

// The run of `preset` stored as g_results[key]; `threads` as run_xcal's.
void BM_XcalRunThreads(benchmark::State& state, std::string preset, std::string threads,
                       std::string key) {
  for (auto _ : state) {
    RunResult r = run_xcal(g_campaigns[preset], threads);
    g_results[key] = r;
    if (!r.ok) {
      state.SkipWithError(r.message.c_str());
      break;
    }
    state.SetIterationTime(r.child.wall_s);
  }
}

void BM_XcalRun(benchmark::State& state, std::string preset) {
  for (auto _ : state) {
    RunResult r = run_xcal(g_campaigns[preset]);
    if (!r.ok) {
      g_results[preset] = r;
      state.SkipWithError(r.message.c_str());
      break;
    }
    state.SetIterationTime(r.child.wall_s);
    state.counters["peak_gb"] = r.child.peak_gb;
    state.counters["scans_ok"] = r.scans_ok;
    state.counters["scans"] = r.scans;
    g_results[preset] = r;
  }
}

double stage_s(const RunResult& r, const std::string& stage) {
  for (const auto& [name, s] : r.stages_s) {
    if (name == stage) return s;
  }
  return 0.0;
}

// Bytes of the per-scan tables and clouds (CSV, PLY) under OUT/scans.
std::uintmax_t table_bytes(const fs::path& out) {
  std::uintmax_t n = 0;
  std::error_code ec;
  for (const auto& e : fs::recursive_directory_iterator(out / "scans", ec)) {
    const auto ext = e.path().extension();
    if (e.is_regular_file(ec) && (ext == ".csv" || ext == ".ply")) n += e.file_size(ec);
  }
  return n;
}

std::map<std::string, xcal::pipelines::RawCampaignPass> g_raw;

// The raw pass of a preset's campaign (after its runs, so that both read warm files).
void measure_raw_pass(const std::string& preset) {
  const Campaign& c = g_campaigns[preset];
  if (!c.ok) return;
  std::printf("raw pass: %s ...\n", preset.c_str());
  std::fflush(stdout);
  const auto p = xcal::pipelines::raw_campaign_pass(c.toml.string());
  g_raw[preset] = p;
  if (!p.ok) {
    std::printf("raw pass: %s: NOT MEASURED: %s\n", preset.c_str(), p.message.c_str());
    return;
  }
  std::printf(
      "raw pass: %s: %zu shots, %zu rays (%zu hits), read+decode %.2f s, trace %.2f s "
      "(%.1f M rays/s), scene build %.2f s\n",
      preset.c_str(), p.shots, p.rays, p.hits, p.read_decode_s, p.trace_s,
      p.trace_s > 0 ? p.rays / p.trace_s / 1e6 : 0.0, p.scene_build_s);
}

// key=value of a ratio of run seconds over the raw pass, "none" when either is missing.
std::string ratio_key(const std::string& key, const std::string& preset, bool pipeline_only) {
  const auto r = g_results.find(preset);
  const auto p = g_raw.find(preset);
  std::string v = "none";
  if (r != g_results.end() && r->second.ok && p != g_raw.end() && p->second.ok &&
      p->second.trace_s > 0) {
    const double run_s =
        pipeline_only ? stage_s(r->second, "total_before_report") : r->second.child.wall_s;
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.1f", run_s / p->second.trace_s);
    if (run_s > 0) v = buf;
  }
  return " " + key + "=" + v;
}

void print_stages(const std::string& preset) {
  const auto it = g_results.find(preset);
  if (it == g_results.end() || !it->second.attempted) return;
  const RunResult& r = it->second;
  if (!r.ok) {
    std::printf("%s: NOT MEASURED: %s\n", preset.c_str(), r.message.c_str());
    return;
  }
  std::printf("%s: wall %.1f s, peak %.2f GB, %d of %d scans ok\n", preset.c_str(), r.child.wall_s,
              r.child.peak_gb, r.scans_ok, r.scans);
  std::vector<std::pair<std::string, double>> stages = r.stages_s;
  std::sort(stages.begin(), stages.end(),
            [](const auto& a, const auto& b) { return a.second > b.second; });
  for (const auto& [name, s] : stages) {
    std::printf("  stage %-22s %8.2f s\n", name.c_str(), s);
  }
  for (const auto& f : r.failed) std::printf("  failed scan %s\n", f.c_str());
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  std::printf("xcal: %s\ncache: %s\nload average (1 min) at start: %.1f\n", xcal_exe().c_str(),
              cache_dir().c_str(), load_avg_1min());
  if (::access(xcal_exe().c_str(), X_OK) != 0) {
    std::printf(
        "bench run: orbital_b_s=none peak_gb=none quick_s=none "
        "error=\"no executable %s (set XCAL_EXE)\"\n",
        xcal_exe().c_str());
    return 1;
  }
  const bool want_orbital = !env_flag("XCAL_BENCH_SKIP_ORBITAL_B");
  const bool want_limb = !env_flag("XCAL_BENCH_SKIP_LIMB_CROSSING");
  g_campaigns["quick"] = ensure_campaign("quick");
  if (want_orbital) g_campaigns["orbital-b"] = ensure_campaign("orbital-b");
  if (want_limb) g_campaigns["limb-crossing"] = ensure_campaign("limb-crossing");

  benchmark::RegisterBenchmark("xcal_run/quick", BM_XcalRun, std::string("quick"))
      ->Iterations(1)
      ->UseManualTime()
      ->Unit(benchmark::kSecond);
  if (want_orbital) {
    benchmark::RegisterBenchmark("xcal_run/orbital-b", BM_XcalRun, std::string("orbital-b"))
        ->Iterations(1)
        ->UseManualTime()
        ->Unit(benchmark::kSecond);
  }
  // Thread scaling on quick (its results are bitwise the same at any thread count: tested).
  for (const std::string t : {"1", "2"}) {
    benchmark::RegisterBenchmark(("xcal_run/quick/threads:" + t).c_str(), BM_XcalRunThreads,
                                 std::string("quick"), t, "quick-threads-" + t)
        ->Iterations(1)
        ->UseManualTime()
        ->Unit(benchmark::kSecond);
  }
  if (want_limb) {
    benchmark::RegisterBenchmark("xcal_run/limb-crossing", BM_XcalRun, std::string("limb-crossing"))
        ->Iterations(1)
        ->UseManualTime()
        ->Unit(benchmark::kSecond);
  }
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();

  print_stages("quick");
  print_stages("orbital-b");
  print_stages("limb-crossing");
  measure_raw_pass("quick");
  if (want_orbital) measure_raw_pass("orbital-b");

  // The last line: numbers only for what was measured.
  auto number = [](const std::string& preset, bool time) -> std::string {
    const auto it = g_results.find(preset);
    if (it == g_results.end() || !it->second.ok) return "none";
    char buf[64];
    std::snprintf(buf, sizeof buf, time ? "%.1f" : "%.2f",
                  time ? it->second.child.wall_s : it->second.child.peak_gb);
    return buf;
  };
  std::string note;
  const auto ob = g_results.find("orbital-b");
  if (!want_orbital) {
    note = " note=\"orbital-b skipped (XCAL_BENCH_SKIP_ORBITAL_B)\"";
  } else if (ob == g_results.end() || !ob->second.ok) {
    std::string why = ob == g_results.end() ? std::string("not run") : ob->second.message;
    why = why.substr(0, why.find('\n'));
    std::replace(why.begin(), why.end(), '"', '\'');
    note = " note=\"orbital-b not measured: " + why + "\"";
  } else {
    const bool met = ob->second.child.wall_s < 120.0 && ob->second.child.peak_gb < 8.0;
    note = std::string(" targets_120s_8gb=") + (met ? "met" : "missed");
    note += " orbital_b_scans_ok=" + std::to_string(ob->second.scans_ok) + "/" +
            std::to_string(ob->second.scans);
  }
  const auto& ocamp = g_campaigns["orbital-b"];
  if (want_orbital && ocamp.ok && !ocamp.reused) {
    char buf[64];
    std::snprintf(buf, sizeof buf, " orbital_b_simulate_s=%.1f", ocamp.simulate_s);
    note += buf;
  }
  // The floor and the ratios over it (issue 19: orbital_b_vs_raw_pass <= 4).
  note += ratio_key("orbital_b_vs_raw_pass", "orbital-b", false);
  note += ratio_key("pipeline_vs_raw_pass", "orbital-b", true);
  note += ratio_key("quick_vs_raw_pass", "quick", false);
  note += ratio_key("quick_pipeline_vs_raw_pass", "quick", true);
  for (const std::string preset : {"quick", "orbital-b"}) {
    const auto p = g_raw.find(preset);
    if (p == g_raw.end() || !p->second.ok) continue;
    const std::string k = preset == "quick" ? "quick" : "orbital_b";
    char buf[160];
    std::snprintf(buf, sizeof buf, " %s_raw_pass_s=%.2f %s_read_decode_s=%.2f %s_rays=%zu",
                  k.c_str(), p->second.trace_s, k.c_str(), p->second.read_decode_s, k.c_str(),
                  p->second.rays);
    note += buf;
  }
  // The tables' write rate: outputs_mb_s is orbital-b's when it ran, else quick's.
  std::string outputs_rate;
  for (const std::string preset : {"quick", "orbital-b"}) {
    const auto r = g_results.find(preset);
    if (r == g_results.end() || !r->second.ok) continue;
    const double out_s = stage_s(r->second, "outputs");
    const double mb = table_bytes(r->second.out) / 1e6;
    const std::string k = preset == "quick" ? "quick" : "orbital_b";
    char buf[128];
    std::snprintf(buf, sizeof buf, " %s_outputs_mb=%.1f %s_outputs_mb_s=%.0f", k.c_str(), mb,
                  k.c_str(), out_s > 0 ? mb / out_s : 0.0);
    note += buf;
    std::snprintf(buf, sizeof buf, "%.0f", out_s > 0 ? mb / out_s : 0.0);
    outputs_rate = buf;
  }
  if (!outputs_rate.empty()) note += " outputs_mb_s=" + outputs_rate;
  // The limb-crossing checkout's bar: 60 s (docs/performance.md, "Limb-crossing runs").
  std::printf(
      "bench run: orbital_b_s=%s peak_gb=%s quick_s=%s quick_peak_gb=%s "
      "limb_crossing_s=%s limb_crossing_peak_gb=%s threads_1_s=%s threads_2_s=%s "
      "load_avg_1min=%.1f%s\n",
      number("orbital-b", true).c_str(), number("orbital-b", false).c_str(),
      number("quick", true).c_str(), number("quick", false).c_str(),
      number("limb-crossing", true).c_str(), number("limb-crossing", false).c_str(),
      number("quick-threads-1", true).c_str(), number("quick-threads-2", true).c_str(),
      load_avg_1min(), note.c_str());
  const bool all_ok = g_results.count("quick") && g_results["quick"].ok &&
                      (!want_orbital || (ob != g_results.end() && ob->second.ok));
  return all_ok ? 0 : 1;
}
