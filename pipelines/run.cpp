// `xcal run` orchestrated (docs/pipeline.md): the order of work, and why.
//  1. The campaign, the ephemerides and the DTMs: without them nothing can be calibrated.
//  2. Every OLA scan first (ola_scan.cpp): OLA is the reference. Its residuals measure the
//     trajectory error at its epoch; its projected cloud joins the flash scans' targets.
//  3. Every flash scan (flash_scan.cpp), against the OLA anchors and clouds.
//  4. Per instrument the combination over its scans, report.json (report_json.cpp), the
//     terminal summary (brief_report.cpp), then report.html (scripts/report.py).
// Within a pass the scans are independent and run concurrently; each writes its own outcome,
// merged in the campaign's scan order, so nothing depends on which finished first or on the
// thread count.
#include "pipelines/run.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>

#include "dtm/mesh_io.hpp"
#include "dtm/ray_scene.hpp"
#include "lidar/errors.hpp"
#include "lidar/io_util.hpp"
#include "pipelines/brief_report.hpp"
#include "pipelines/calibration_product.hpp"
#include "pipelines/flash_scan.hpp"
#include "pipelines/limb_scan.hpp"
#include "pipelines/ola_scan.hpp"
#include "pipelines/report_json.hpp"
#include "pipelines/run_context.hpp"
#include "pipelines/scan_outputs.hpp"

#ifndef XCAL_SCRIPTS_DIR
#define XCAL_SCRIPTS_DIR "scripts"
#endif

namespace xcal::pipelines {
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// The campaign and what every scan reads: the world and the DTM scene.
struct Inputs {
  lidar::Campaign campaign;
  lidar::World world;
  std::unique_ptr<dtm::RayScene> scene;
};

Inputs load_inputs(const RunOptions& options, const Progress& progress, StageTimes* times) {
  Inputs in;
  auto t0 = Clock::now();
  in.campaign = lidar::load_campaign(options.campaign_path);
  in.world = lidar::load_world(in.campaign);
  times->add("campaign", seconds_since(t0));
  t0 = Clock::now();
  std::vector<dtm::TriangleMesh> meshes;
  for (const auto& d : in.campaign.body.dtms) {
    progress.say("reading " + d.path);
    meshes.push_back(dtm::read_mesh(d.path, d.units_to_m));
  }
  in.scene = std::make_unique<dtm::RayScene>(std::move(meshes));
  times->add("dtm", seconds_since(t0));
  return in;
}

// A JSON file (the truth of a simulated campaign, read before any work so that a bad path fails
// at once; a previous run's report.json); null for an empty path.
json read_truth(const std::string& path) {
  if (path.empty()) return nullptr;
  std::ifstream in(path);
  if (!in) throw lidar::InputError(path, "", "cannot open the file");
  try {
    return json::parse(in);
  } catch (const std::exception& e) {
    throw lidar::InputError(path, "", std::string("not JSON: ") + e.what());
  }
}

// What one scan leaves for the report and for the scans after it.
struct ScanOutcome {
  json entry;  // report.json's scan entry
  ScanEstimate estimate;
  std::vector<registration::TrajectoryAnchor> anchors;
  std::vector<OlaCloud> clouds;
  std::vector<std::string> warnings, errors;
  int exit_status = 0;
};

// A scan whose file could not be read or that threw: the failed form of its kind's result.
template <typename Result>
Result failed_result(const lidar::ScanConfig& scan, bool flash, const std::string& reason) {
  Result r;
  r.header = scan_header(scan.id, scan.instrument, flash);
  r.header.reason = reason;
  return r;
}

template <typename Result>
void package(const RunContext& ctx, const Result& r, bool tabulated, ScanOutcome* out) {
  const json tables = tabulated ? write_scan_outputs(ctx, r) : json(nullptr);
  out->entry = scan_json(r, tables);
  out->estimate = scan_estimate(r);
}

void process_ola(const RunContext& ctx, const lidar::ScanConfig& scan,
                 const lidar::InstrumentConfig& inst, ScanOutcome* out) {
  OlaScanResult r = process_ola_scan(ctx, scan, inst, &out->warnings);
  package(ctx, r, r.header.ok, out);
  if (r.trajectory && r.trajectory->ok()) out->anchors.push_back(r.trajectory->anchor);
  if (r.header.ok) out->clouds.push_back(std::move(r.cloud));
}

void process_flash(const RunContext& ctx, const lidar::ScanConfig& scan,
                   const lidar::InstrumentConfig& inst,
                   const std::vector<registration::TrajectoryAnchor>& anchors,
                   const std::vector<OlaCloud>& clouds, ScanOutcome* out) {
  const FlashScanResult r = process_flash_scan(ctx, scan, inst, anchors, clouds, &out->warnings);
  package(ctx, r, r.calibration.has_value(), out);
}

// One scan, its bad input or internal failure caught: the run goes on without it.
void process_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                  const std::vector<registration::TrajectoryAnchor>& anchors,
                  const std::vector<OlaCloud>& clouds,
                  const std::map<std::string, InstrumentCalibration>& calibrations,
                  ScanOutcome* out) {
  const auto& inst = ctx.campaign->instrument(scan.instrument);
  const bool flash = inst.kind == lidar::InstrumentKind::kFlash;
  std::string reason;
  try {
    if (scan.activity == lidar::ScanActivity::kLimbCrossing) {
      if (!flash) {
        throw lidar::UnsupportedInput(
            "activity \"limb-crossing\" of a scanning LIDAR: the limb-crossing checkout is "
            "analysed for flash LIDARs (docs/formats.md)");
      }
      const auto it = calibrations.find(scan.instrument);
      const FlashScanResult r = process_limb_scan(
          ctx, scan, inst, it == calibrations.end() ? InstrumentCalibration{} : it->second,
          &out->warnings);
      package(ctx, r, r.limb.has_value(), out);
      return;
    }
    if (flash) {
      process_flash(ctx, scan, inst, anchors, clouds, out);
    } else {
      process_ola(ctx, scan, inst, out);
    }
    return;
  } catch (const lidar::UnsupportedInput& e) {
    // Valid input this version cannot analyse: the scan is reported as not analysed, the exit
    // status is not that of bad input.
    out->warnings.push_back(scan.id + ": not analysed: " + e.what());
    reason = std::string("not analysed: ") + e.what();
  } catch (const lidar::InputError& e) {
    out->errors.push_back(e.what());
    out->exit_status = 2;
    reason = std::string("bad input: ") + e.what();
  } catch (const std::exception& e) {
    out->errors.push_back(scan.id + ": internal failure: " + e.what());
    out->exit_status = 1;
    reason = std::string("internal failure: ") + e.what();
  }
  if (flash) {
    package(ctx, failed_result<FlashScanResult>(scan, true, reason), false, out);
  } else {
    package(ctx, failed_result<OlaScanResult>(scan, false, reason), false, out);
  }
}

enum class Pass { kOla, kFlash, kLimb };

Pass pass_of(const lidar::Campaign& campaign, const lidar::ScanConfig& scan) {
  if (campaign.instrument(scan.instrument).kind != lidar::InstrumentKind::kFlash) {
    return Pass::kOla;
  }
  return scan.activity == lidar::ScanActivity::kLimbCrossing ? Pass::kLimb : Pass::kFlash;
}

const char* pass_name(Pass pass) {
  switch (pass) {
    case Pass::kOla:
      return "OLA";
    case Pass::kFlash:
      return "flash";
    case Pass::kLimb:
      return "limb-crossing";
  }
  return "";
}

// Each flash instrument's combined cross-calibration so far (report.json's `instruments`
// combination of the scans done), for the limb-crossing scans.
std::map<std::string, InstrumentCalibration> instrument_calibrations(
    const lidar::Campaign& campaign, const std::vector<ScanOutcome>& outcomes) {
  std::vector<ScanEstimate> estimates;
  for (const auto& o : outcomes) estimates.push_back(o.estimate);
  std::map<std::string, InstrumentCalibration> out;
  auto number = [](const json& v) {
    return v.is_number() ? v.get<double>() : std::numeric_limits<double>::quiet_NaN();
  };
  for (const json& ji : instruments_json(campaign, estimates)) {
    if (ji.value("kind", "") != "flash") continue;
    InstrumentCalibration c;
    c.range_bias_m = number(ji["range_bias_m"]);
    for (int k = 0; k < 2; ++k) {
      c.boresight_mdeg(k) = number(ji["boresight_mdeg"][k]);
      c.boresight_sigma_mdeg(k) = number(ji["boresight_sigma_mdeg"][k]);
    }
    out[ji["name"].get<std::string>()] = c;
  }
  return out;
}

// Every scan: OLA first (reference, trajectory), then the flash scans, which use every OLA
// scan's cloud and trajectory correction. Each scan is an isolated task, so that a thread
// waiting inside one scan's parallel loops does not start another scan (at most one scan per
// thread in memory).
std::vector<ScanOutcome> run_scans(const RunContext& ctx, RunSummary* summary) {
  const lidar::Campaign& campaign = *ctx.campaign;
  std::vector<ScanOutcome> outcomes(campaign.scans.size());
  // The bar's weight of a scan: the bytes of its input files (the work grows with its shots).
  std::vector<double> weights(campaign.scans.size(), 0.0);
  for (std::size_t s = 0; s < campaign.scans.size(); ++s) {
    const lidar::ScanConfig& scan = campaign.scans[s];
    for (const auto* list : {&scan.l2_paths, &scan.frames_paths}) {
      for (const std::string& f : *list) {
        std::error_code ec;
        const auto n = fs::file_size(f, ec);
        weights[s] += ec ? 0.0 : static_cast<double>(n);
      }
    }
  }
  std::vector<registration::TrajectoryAnchor> anchors;
  std::vector<OlaCloud> clouds;
  std::map<std::string, InstrumentCalibration> calibrations;
  // Passes: OLA (the reference and the trajectory), the flash cross-calibration scans (they use
  // every OLA scan), then the limb-crossing scans (their residuals lose the cross-calibration's
  // bias, their boresight is set beside it).
  for (const Pass pass : {Pass::kOla, Pass::kFlash, Pass::kLimb}) {
    std::vector<std::size_t> todo;
    for (std::size_t s = 0; s < campaign.scans.size(); ++s) {
      if (pass_of(campaign, campaign.scans[s]) == pass) todo.push_back(s);
    }
    if (todo.empty()) continue;
    if (pass == Pass::kLimb) calibrations = instrument_calibrations(campaign, outcomes);
    // One bar per pass: within a kind, the work per input byte is about the same.
    double total = 0.0;
    for (std::size_t s : todo) total += weights[s];
    ctx.progress.start(fmt::format("{} {} scans", todo.size(), pass_name(pass)), total);
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, todo.size(), 1),
        [&](const tbb::blocked_range<std::size_t>& range) {
          for (std::size_t i = range.begin(); i != range.end(); ++i) {
            const std::size_t s = todo[i];
            tbb::this_task_arena::isolate([&] {
              process_scan(ctx, campaign.scans[s], anchors, clouds, calibrations, &outcomes[s]);
            });
            ctx.progress.advance(weights[s], campaign.scans[s].id + " done");
          }
        },
        tbb::simple_partitioner());
    ctx.progress.finish();
    for (std::size_t s : todo) {
      ScanOutcome& out = outcomes[s];
      for (auto& a : out.anchors) anchors.push_back(std::move(a));
      for (auto& c : out.clouds) clouds.push_back(std::move(c));
      for (auto& w : out.warnings) summary->warnings.push_back(std::move(w));
      for (auto& e : out.errors) summary->errors.push_back(std::move(e));
      if (out.exit_status == 2) summary->exit_status = 2;
      if (out.exit_status == 1 && summary->exit_status == 0) summary->exit_status = 1;
      out.clouds.clear();
    }
    std::sort(anchors.begin(), anchors.end(),
              [](const auto& a, const auto& b) { return a.t_mid_s < b.t_mid_s; });
  }
  return outcomes;
}

json build_report(const RunOptions& options, const RunContext& ctx,
                  const std::vector<ScanOutcome>& outcomes, const RunSummary& summary,
                  const json& truth) {
  json report;
  report["format"] = "xcal-report";
  report["version"] = 1;
  report["xcal_version"] = XCAL_VERSION;
  report["campaign"] = ctx.campaign->name;
  report["campaign_path"] = fs::absolute(options.campaign_path).string();
  report["body"] = ctx.campaign->body.name;
  report["scans"] = json::array();
  std::vector<ScanEstimate> estimates;
  for (const auto& o : outcomes) {
    report["scans"].push_back(o.entry);
    estimates.push_back(o.estimate);
  }
  report["instruments"] = instruments_json(*ctx.campaign, estimates);
  report["warnings"] = summary.warnings;
  report["errors"] = summary.errors;
  report["model"] = {{"aberration", "relativistic"}, {"tolerance_s", ctx.model.tolerance_s}};
  // Which tables were written (each scan's "tables" names its files).
  const OutputSettings& outputs = options.settings.outputs;
  report["tables"] = {{"set", outputs.tables == TableSet::kSummary ? "summary" : "all"},
                      {"summary_max_rows", outputs.summary_max_rows}};
  if (!truth.is_null()) {
    report["truth_comparison"] =
        truth_comparison_json(truth, report["instruments"], report["scans"]);
  }
  return report;
}

std::string html_escape(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '<':
        o += "&lt;";
        break;
      case '>':
        o += "&gt;";
        break;
      case '&':
        o += "&amp;";
        break;
      default:
        o += c;
    }
  }
  return o;
}

// When the figures cannot be made (no Python with matplotlib), report.html still exists: the
// summary as tables, and a line saying why the figures are missing.
void write_fallback_html(const std::string& path, const json& report, const std::string& why) {
  lidar::write_file_atomically(path, [&](std::ostream& o) {
    o << "<!DOCTYPE html><html><head><meta charset='utf-8'><title>xcal report "
      << html_escape(report.value("campaign", "")) << "</title></head><body>";
    o << "<h1>xcal calibration report: " << html_escape(report.value("campaign", "")) << "</h1>";
    o << "<p><b>Figures missing:</b> " << html_escape(why) << "</p><table border=1>";
    o << "<tr><th>scan</th><th>instrument</th><th>status</th><th>bias m</th><th>boresight "
         "mdeg</th><th>sg_sd m</th></tr>";
    for (const auto& s : report["scans"]) {
      o << "<tr><td>" << html_escape(s.value("id", "")) << "</td><td>"
        << html_escape(s.value("instrument", "")) << "</td><td>"
        << html_escape(s.value("status", "")) << "</td><td>"
        << s["calibration"]["range_bias_m"].dump() << "</td><td>"
        << s["calibration"]["boresight_mdeg"].dump() << "</td><td>"
        << s["precision"]["sg_sd_m"].dump() << "</td></tr>";
    }
    o << "</table></body></html>\n";
  });
}

// report.html: figures by scripts/report.py (Debian's Python with matplotlib); without them a
// page of tables that says why.
void render_html(const RunOptions& options, const Progress& progress, const json& report,
                 RunSummary* summary) {
  // Figures read the tables: scripts/report.py, the fallback page otherwise.
  summary->report_html = options.out_dir + "/report.html";
  std::string why;
  if (options.figures) {
    const char* env = std::getenv("XCAL_SCRIPTS_DIR");
    const std::string script = std::string(env ? env : XCAL_SCRIPTS_DIR) + "/report.py";
    const std::string python = "/usr/bin/python3";
    if (!fs::exists(script)) {
      why = "the plotting script " + script + " is missing";
    } else if (!fs::exists(python)) {
      why = python + " is missing (install python3-matplotlib)";
    } else {
      progress.say("figures and report.html");
      const std::string cmd = "'" + python + "' '" + script + "' '" + options.out_dir + "'" +
                              " > '" + options.out_dir + "/report_log.txt' 2>&1";
      const int rc = std::system(cmd.c_str());
      if (rc != 0 || !fs::exists(summary->report_html)) {
        why = "scripts/report.py failed (see report_log.txt in the output folder)";
      }
    }
  } else {
    why = "figures were switched off";
  }
  if (!why.empty()) {
    summary->warnings.push_back("report.html without figures: " + why);
    write_fallback_html(summary->report_html, report, why);
  }
}

}  // namespace

std::vector<std::string> RunOptions::validate() const {
  std::vector<std::string> errors;
  if (campaign_path.empty()) errors.push_back("campaign_path is empty: name a campaign.toml");
  if (out_dir.empty()) errors.push_back("out_dir is empty: name an output folder");
  if (threads < 0) errors.push_back("threads = " + std::to_string(threads) + ": must be >= 0");
  append_prefixed(&errors, "settings.", settings.validate());
  append_prefixed(&errors, "", decoder.validate());
  return errors;
}

RunSummary run_campaign(const RunOptions& options) {
  lidar::throw_if_invalid("run options", options.validate());
  const auto t_run = Clock::now();
  std::unique_ptr<tbb::global_control> threads;
  if (options.threads > 0) {
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                    static_cast<std::size_t>(options.threads));
  }
  const json truth = read_truth(options.truth_path);
  StageTimes times;
  const Progress progress(options.progress);
  const Inputs in = load_inputs(options, progress, &times);
  RunContext ctx;
  ctx.campaign = &in.campaign;
  ctx.world = &in.world;
  ctx.scene = in.scene.get();
  ctx.settings = options.settings;
  ctx.progress = progress;
  ctx.out_dir = options.out_dir;
  ctx.decoder = options.decoder;
  ctx.times = &times;
  fs::create_directories(options.out_dir + "/scans");

  RunSummary summary;
  const std::vector<ScanOutcome> outcomes = run_scans(ctx, &summary);
  json report = build_report(options, ctx, outcomes, summary, truth);
  times.add("total_before_report", seconds_since(t_run));
  report["stages_s"] = times.snapshot();
  summary.report_json = options.out_dir + "/report.json";
  lidar::write_file_atomically(summary.report_json,
                               [&](std::ostream& o) { o << report_text(report); });
  if (!options.write_calibrated_path.empty()) {
    write_calibrated_campaign(in.campaign, report["instruments"], options.write_calibrated_path);
  }
  render_html(options, progress, report, &summary);
  summary.summary_table = brief_report(report, seconds_since(t_run));
  return summary;
}

RunSummary render_report(const std::string& out_dir, bool progress) {
  RunOptions options;
  options.out_dir = out_dir;
  const std::string path = out_dir + "/report.json";
  const json report = read_truth(path);  // the same reading: a file, JSON, named on failure
  if (report.is_null()) throw lidar::InputError(path, "", "missing");
  const Progress p(progress);
  RunSummary summary;
  summary.report_json = path;
  render_html(options, p, report, &summary);
  return summary;
}

}  // namespace xcal::pipelines
