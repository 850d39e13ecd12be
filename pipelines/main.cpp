// The xcal executable: `xcal simulate` writes a campaign with its truth (docs/simulate.md);
// `xcal run` calibrates a campaign (docs/formats.md). Exit status: 0 done, 2 bad input (the
// message names the file and the line, record or dataset), 1 internal failure. The hidden
// `xcal decode-flash` is the isolated flash decoder that `xcal run` spawns (isolated_decode.hpp).
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <map>
#include <string>
#include <vector>

#include "lidar/errors.hpp"
#include "pipelines/cli_checks.hpp"
#include "pipelines/isolated_decode.hpp"
#include "pipelines/run.hpp"
#include "pipelines/simulate.hpp"
#include "pipelines/validate.hpp"

namespace {

// glibc's allocator, tuned for a pipeline that allocates and frees tables of hundreds of MB per
// scan: transparent huge pages for the heap (hugetlb=1: glibc then madvises what it maps), no
// mmap per large block (mmap_max=0) and no trimming, so the next scan reuses the memory the last
// one freed instead of faulting fresh pages in (the page faults it saves: docs/performance.md,
// xcal run). Tunables are read only at process start, hence the re-exec; XCAL_MALLOC_TUNED (set by
// the re-exec, or by a user who wants the defaults) or a GLIBC_TUNABLES of the user's own skips
// it. Neither changes a result: only where memory comes from.
constexpr const char* kMallocTunables =
    "glibc.malloc.hugetlb=1:glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=1099511627776:"
    "glibc.malloc.top_pad=67108864";

void tune_allocator(char** argv) {
  if (std::getenv("XCAL_MALLOC_TUNED") != nullptr) {
    // The tuned process: children (scripts/report.py) get the default allocator back.
    if (const char* t = std::getenv("GLIBC_TUNABLES"); t && std::string(t) == kMallocTunables)
      ::unsetenv("GLIBC_TUNABLES");
    return;
  }
  if (std::getenv("GLIBC_TUNABLES") != nullptr) return;
  ::setenv("XCAL_MALLOC_TUNED", "1", 1);
  ::setenv("GLIBC_TUNABLES", kMallocTunables, 1);
  ::execv("/proc/self/exe", argv);
  ::unsetenv("GLIBC_TUNABLES");  // no /proc or no exec: run untuned, same results
}

#ifdef XCAL_DECODER_FAULT_INJECTION
// Test builds only (the xcal_decoder_faults executable of tests/CMakeLists.txt; the shipped
// xcal has none of this): XCAL_DECODER_FAULT=KIND:NEEDLE makes the decoder child of a frames
// (or telemetry) file whose path contains NEEDLE fail the way KIND says, after it set its limits
// and before it reads the file (`linger`: after its output).
void inject_decoder_fault(int out_fd, const std::vector<std::string>& paths) {
  const char* spec = std::getenv("XCAL_DECODER_FAULT");
  if (spec == nullptr) return;
  const std::string s = spec;
  const auto colon = s.find(':');
  const std::string kind = s.substr(0, colon);
  const std::string needle = colon == std::string::npos ? "" : s.substr(colon + 1);
  bool named = false;
  for (const auto& p : paths) named |= p.find(needle) != std::string::npos;
  if (!named) return;
  if (kind == "segv") {
    // A real invalid access (the address is not a constant the compiler could turn into a trap).
    volatile std::uintptr_t address = 16;
    *reinterpret_cast<volatile int*>(address) = 1;
  } else if (kind == "abort") {
    std::abort();
  } else if (kind == "hang") {
    for (;;) ::pause();
  } else if (kind == "linger") {
    // Decodes and writes its output as usual, then never ends (a hang in a library's exit
    // handler): the parent has the output but must still kill the child at the time limit.
    std::atexit([] {
      for (;;) ::pause();
    });
  } else if (kind == "alloc") {
    // Without bound, untouched (address space, which RLIMIT_AS counts, not resident memory):
    // ends in std::bad_alloc under the limit, as a runaway allocation in libhdf5 would.
    for (;;) {
      char* volatile block = new char[std::size_t{64} << 20];
      (void)block;
    }
  } else if (kind == "garbage") {
    const char junk[] = "not the decoder framing";
    if (::write(out_fd, junk, sizeof junk) < 0) std::_Exit(5);
    std::_Exit(0);
  }
}
#endif

int report_options(const std::vector<std::string>& errors) {
  for (const auto& e : errors) std::fprintf(stderr, "xcal: %s\n", e.c_str());
  return 2;
}

// `xcal run`'s options as the command line fills them.
struct RunCommand {
  xcal::pipelines::RunOptions run;
  bool force = false;
  std::size_t decoder_memory_mb = 0;
};

CLI::App* add_run_command(CLI::App& app, RunCommand* c) {
  xcal::pipelines::RunOptions& run = c->run;
#ifdef XCAL_DECODER_FAULT_INJECTION
  run.decoder.executable = "/proc/self/exe";  // this test build's own child, which obeys
#endif
  auto* run_cmd = app.add_subcommand("run", "calibrate a campaign");
  run_cmd->add_option("campaign", run.campaign_path, "campaign.toml")->required();
  run_cmd->add_option("--out", run.out_dir, "output folder (created)")->required();
  run_cmd->add_option("--threads", run.threads, "worker threads (0: all cores)")
      ->check(CLI::Range(0, 4096))
      ->capture_default_str();
  run_cmd->add_option("--write-calibrated", run.write_calibrated_path,
                      "write a campaign.toml whose flash a-priori bias and boresight are this "
                      "run's estimates (sigmas as comments)");
  run_cmd->add_flag("--force", c->force,
                    "replace an --out folder that holds a previous run (its contents are removed)");
  run_cmd->add_option("--truth", run.truth_path,
                      "truth.json of a simulated campaign, compared in the report");
  static const std::map<std::string, xcal::registration::ClockTerms> kClockTerms = {
      {"none", xcal::registration::ClockTerms::kNone},
      {"linear", xcal::registration::ClockTerms::kLinear},
      {"quadratic", xcal::registration::ClockTerms::kQuadratic}};
  run_cmd
      ->add_option("--estimate-clock", run.settings.flash.calibration.clock,
                   "flash clock-drift terms to estimate with bias and boresight: none | linear "
                   "(b) | quadratic (a and b)")
      ->transform(CLI::CheckedTransformer(kClockTerms, CLI::ignore_case))
      ->default_str("none");
  run_cmd->add_flag(
      "--quiet", [&run](std::int64_t) { run.progress = false; },
      "no progress bar or stage lines on the terminal (never shown when stderr is not one)");
  run_cmd->add_flag(
      "--no-figures", [&run](std::int64_t) { run.figures = false; },
      "skip the matplotlib figures (report.html has tables only)");
  static const std::map<std::string, xcal::pipelines::TableSet> kTableSets = {
      {"all", xcal::pipelines::TableSet::kAll}, {"summary", xcal::pipelines::TableSet::kSummary}};
  run_cmd
      ->add_option("--tables", run.settings.outputs.tables,
                   "per-scan tables: all (every table in full, clouds as PLY) | summary (each "
                   "CSV cut to the rows the figures read, no PLY; docs/formats.md)")
      ->transform(CLI::CheckedTransformer(kTableSets, CLI::ignore_case))
      ->default_str("all");
  c->decoder_memory_mb = run.decoder.memory_limit_bytes >> 20;
  run_cmd
      ->add_option("--decoder-memory-mb", c->decoder_memory_mb,
                   "memory limit (address space) of the flash decoder process, MiB; 0: none")
      ->capture_default_str();
  run_cmd
      ->add_option("--decoder-timeout-s", run.decoder.time_limit_s,
                   "wall-clock limit of one flash decode, s (the decoder is then killed)")
      ->capture_default_str();
  run_cmd->add_flag(
      "--no-isolation", [&run](std::int64_t) { run.decoder.enabled = false; },
      "decode flash files in the xcal process itself (debugging; a crash there ends the run)");
  return run_cmd;
}

int run_command(RunCommand& c) {
  xcal::pipelines::RunOptions& run = c.run;
  if (auto errors = xcal::pipelines::check_run_paths(
          {run.campaign_path, run.out_dir, run.truth_path, run.write_calibrated_path, c.force});
      !errors.empty()) {
    return report_options(errors);
  }
  if (auto errors = run.validate(); !errors.empty()) return report_options(errors);
  if (c.force) xcal::pipelines::clear_previous_run(run.out_dir);
  const auto summary = xcal::pipelines::run_campaign(run);
  std::printf("%s", summary.summary_table.c_str());
  for (const auto& w : summary.warnings) std::fprintf(stderr, "xcal: warning: %s\n", w.c_str());
  for (const auto& e : summary.errors) std::fprintf(stderr, "xcal: error: %s\n", e.c_str());
  std::printf("%s\n", summary.report_html.c_str());
  return summary.exit_status;
}

int validate_command(const xcal::pipelines::ValidateOptions& validate) {
  if (auto errors = xcal::pipelines::check_campaign_path(validate.campaign_path); !errors.empty()) {
    return report_options(errors);
  }
  const auto summary = xcal::pipelines::validate_campaign(validate);
  std::printf("%s", summary.text().c_str());
  return summary.exit_status;
}

int report_command(const std::string& out) {
  const auto summary = xcal::pipelines::render_report(out, true);
  for (const auto& w : summary.warnings) std::fprintf(stderr, "xcal: warning: %s\n", w.c_str());
  std::printf("%s\n", summary.report_html.c_str());
  return summary.warnings.empty() ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  // The flash decoder child: not a user's command (not in --help), spawned by `xcal run`.
  if (argc >= 2 && std::strcmp(argv[1], "decode-flash") == 0) {
#ifdef XCAL_DECODER_FAULT_INJECTION
    return xcal::pipelines::flash_decoder_main(argc, argv, inject_decoder_fault);
#else
    return xcal::pipelines::flash_decoder_main(argc, argv);
#endif
  }
  tune_allocator(argv);
  CLI::App app{"xcal: cross-calibration of spacecraft LIDARs around small bodies"};
  app.set_version_flag("--version", std::string("xcal ") + XCAL_VERSION);
  app.require_subcommand(1);

  xcal::pipelines::SimulateOptions sim;
  sim.progress = ::isatty(2);
  auto* simulate = app.add_subcommand("simulate", "write a simulated campaign and its truth");
  simulate
      ->add_option("--preset", sim.preset, "quick | orbital-b | hard | limb-quick | limb-crossing")
      ->capture_default_str();
  simulate->add_option("--seed", sim.seed, "random seed")->capture_default_str();
  simulate->add_option("--out", sim.out_dir, "output folder (created)")->required();
  simulate->add_flag(
      "--quiet", [&sim](std::int64_t) { sim.progress = false; }, "no progress on the terminal");
  simulate->add_flag("--spice", sim.spice,
                     "write the geometry as SPICE kernels (OUT/kernels) instead of tables");

  RunCommand run;
  add_run_command(app, &run);

  xcal::pipelines::ValidateOptions validate;
  auto* validate_cmd = app.add_subcommand(
      "validate", "check everything a run would read (files, datasets, coverage), no tracing");
  validate_cmd->add_option("campaign", validate.campaign_path, "campaign.toml")->required();

  std::string report_out;
  auto* report_cmd =
      app.add_subcommand("report", "render OUT/report.html again from a run's report.json");
  report_cmd->add_option("out", report_out, "the output folder of an xcal run")->required();

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? 0 : 2;
  }

  try {
    if (*simulate) {
      if (auto errors = sim.validate(); !errors.empty()) return report_options(errors);
      const auto summary = xcal::pipelines::simulate_campaign(sim);
      std::printf("%s\n", summary.campaign_path.c_str());
      return 0;
    }
    if (run.decoder_memory_mb > (SIZE_MAX >> 20)) {
      return report_options(
          {"--decoder-memory-mb " + std::to_string(run.decoder_memory_mb) + ": too large"});
    }
    run.run.decoder.memory_limit_bytes = run.decoder_memory_mb << 20;
    if (*validate_cmd) return validate_command(validate);
    if (*report_cmd) return report_command(report_out);
    return run_command(run);
  } catch (const xcal::lidar::InputError& e) {
    std::fprintf(stderr, "xcal: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "xcal: internal failure: %s\n", e.what());
    return 1;
  }
}
