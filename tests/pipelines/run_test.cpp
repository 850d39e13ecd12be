// End-to-end: `xcal simulate --preset quick` then `xcal run`, the report's numbers against
// truth.json (issue: biases within 5 cm, boresights within 2 mdeg, SG SD within 20%, GNC-2 jump
// size within 0.15 m, jump-frame F1 >= 0.9, <= 1% false jump frames on GNC-1), every key of
// docs/formats.md; and the CLI's exit statuses and messages on bad campaigns.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "dtm/mesh_io.hpp"
#include "lidar/campaign.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "tests/pipelines/shell_command.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/pipelines/xcal";
}

using xcal::pipelines::testing::Command;

Command run(const std::string& args) {
  return xcal::pipelines::testing::shell("'" + xcal_exe() + "' " + args);
}

json read_json(const std::string& path) {
  std::ifstream in(path);
  return json::parse(in);
}

// ctest runs every test in its own process: the campaign and its run are made once per build
// of the executable (under the build folder, keyed by the executable's size and mtime, behind
// a file lock so that parallel tests wait for the first) and reused by the others.
class QuickCampaign : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = fs::path(XCAL_BINARY_DIR) / "test-e2e-quick-seed7";
    fs::create_directories(root_.parent_path());
    const int lock = ::open((root_.string() + ".lock").c_str(), O_CREAT | O_RDWR, 0644);
    if (lock >= 0) ::flock(lock, LOCK_EX);
    struct stat st {};
    ::stat(xcal_exe().c_str(), &st);
    const std::string key = std::to_string(st.st_size) + " " + std::to_string(st.st_mtime);
    std::string done;
    std::getline(std::ifstream(root_ / "done"), done);
    if (done == key) {
      sim_status_ = run_status_ = 0;
    } else {
      fs::remove_all(root_);
      fs::create_directories(root_);
      const Command sim =
          run("simulate --preset quick --seed 7 --out '" + (root_ / "campaign").string() + "'");
      sim_status_ = sim.status;
      sim_output_ = sim.output;
      if (sim.status == 0) {
        const Command r = run("run '" + (root_ / "campaign/campaign.toml").string() + "' --out '" +
                              (root_ / "out").string() + "' --threads 2 --write-calibrated '" +
                              (root_ / "calibrated.toml").string() + "'");
        run_status_ = r.status;
        run_output_ = r.output;
        if (r.status == 0) std::ofstream(root_ / "done") << key << "\n";
      }
    }
    if (lock >= 0) ::close(lock);
  }
  void SetUp() override {
    ASSERT_EQ(sim_status_, 0) << sim_output_;
    ASSERT_EQ(run_status_, 0) << run_output_;
    report_ = read_json((root_ / "out/report.json").string());
    truth_ = read_json((root_ / "campaign/truth.json").string());
  }
  const json& scan(const std::string& id) const {
    for (const auto& s : report_["scans"]) {
      if (s["id"] == id) return s;
    }
    static const json none;
    return none;
  }
  const json& instrument(const std::string& name) const {
    for (const auto& s : report_["instruments"]) {
      if (s["name"] == name) return s;
    }
    static const json none;
    return none;
  }
  static inline fs::path root_;
  static inline int sim_status_ = -1, run_status_ = -1;
  static inline std::string sim_output_, run_output_;
  json report_, truth_;
};

TEST_F(QuickCampaign, ReportHasEveryKeyOfTheSpec) {
  EXPECT_EQ(report_["format"], "xcal-report");
  EXPECT_EQ(report_["version"], 1);
  ASSERT_TRUE(report_.contains("campaign"));
  ASSERT_FALSE(report_["scans"].empty());
  for (const auto& s : report_["scans"]) {
    for (const char* k : {"id", "instrument", "kind", "status", "n_shots", "n_used", "rejected",
                          "range_to_surface_m", "prefit", "precision", "registration",
                          "calibration", "range_jumps", "requirement"}) {
      EXPECT_TRUE(s.contains(k)) << s["id"] << " lacks " << k;
    }
    for (const char* k : {"no_return", "off_dtm", "outlier_5m", "statistical"}) {
      EXPECT_TRUE(s["rejected"].contains(k)) << k;
    }
    for (const char* k : {"translation_m", "rotation_mdeg", "iterations", "converged",
                          "weak_directions", "median_abs_point_to_plane_m"}) {
      EXPECT_TRUE(s["registration"].contains(k)) << k;
    }
    for (const char* k :
         {"range_bias_m", "range_bias_sigma_m", "boresight_mdeg", "boresight_sigma_mdeg"}) {
      EXPECT_TRUE(s["calibration"].contains(k)) << k;
    }
    for (const char* k : {"count", "fraction", "size_m", "size_sigma_m", "frames"}) {
      EXPECT_TRUE(s["range_jumps"].contains(k)) << k;
    }
    for (const char* k : {"limit_3sigma_m", "mean_error_ok", "variation_ok"}) {
      EXPECT_TRUE(s["requirement"].contains(k)) << k;
    }
    EXPECT_EQ(s["precision"]["sg_window"], 51);
    EXPECT_EQ(s["precision"]["sg_order"], 3);
    if (s["kind"] == "scanning") {
      EXPECT_TRUE(s["calibration"].contains("trajectory_correction_m"));
    }
    // kept + rejected == read
    std::size_t rejected = 0;
    for (const auto& [k, v] : s["rejected"].items()) rejected += v.get<std::size_t>();
    EXPECT_EQ(rejected + s["n_used"].get<std::size_t>(), s["n_shots"].get<std::size_t>())
        << s["id"];
  }
  std::set<std::string> names;
  for (const auto& i : report_["instruments"]) names.insert(i["name"]);
  EXPECT_TRUE(names.count("OLA") && names.count("GNC-1") && names.count("GNC-2"));
  EXPECT_TRUE(fs::exists(root_ / "out/report.html"));
}

TEST_F(QuickCampaign, RecoversBiasAndBoresightOfEachFlashLidar) {
  for (const char* name : {"GNC-1", "GNC-2"}) {
    const json& est = instrument(name);
    const json& tru = truth_["instruments"][name];
    ASSERT_TRUE(est["range_bias_m"].is_number()) << name;
    const double bias_err = est["range_bias_m"].get<double>() - tru["range_bias_m"].get<double>();
    EXPECT_LT(std::abs(bias_err), 0.05) << name;
    EXPECT_LT(std::abs(bias_err), 4.0 * est["range_bias_sigma_m"].get<double>()) << name;
    for (int a = 0; a < 2; ++a) {
      const double err =
          est["boresight_mdeg"][a].get<double>() - tru["boresight_mdeg"][a].get<double>();
      EXPECT_LT(std::abs(err), 2.0) << name << " axis " << a;
      EXPECT_LT(std::abs(err), 4.0 * est["boresight_sigma_mdeg"][a].get<double>())
          << name << " axis " << a;
    }
  }
}

TEST_F(QuickCampaign, PrecisionMatchesTheInjectedNoise) {
  for (const auto& [id, t] : truth_["scans"].items()) {
    const json& s = scan(id);
    ASSERT_FALSE(s.is_null()) << id;
    ASSERT_TRUE(s["precision"]["sg_sd_m"].is_number()) << id;
    const double sd = s["precision"]["sg_sd_m"].get<double>();
    const double truth_sd = t["noise_sd_m"].get<double>();
    // Flash: the telemetry channel, jump frames left out. OLA: after its trajectory correction;
    // the 20-25 cm DTM's mismatch to the finer truth (about 1.6 cm RMS, OLA-like vertex error
    // included) adds in quadrature to the 3 cm noise, some 15 %.
    EXPECT_NEAR(sd / truth_sd, 1.0, 0.2) << id << " sg_sd " << sd << " truth " << truth_sd;
  }
}

TEST_F(QuickCampaign, DetectsTheRangeJumpsOfGnc2AndNoneOnGnc1) {
  for (const auto& [id, t] : truth_["scans"].items()) {
    const json& s = scan(id);
    if (s["kind"] != "flash") continue;
    std::set<std::size_t> truth_frames, found;
    if (t.contains("jump_frames")) {
      for (const auto& f : t["jump_frames"]) truth_frames.insert(f.get<std::size_t>());
    }
    for (const auto& f : s["range_jumps"]["frames"]) found.insert(f.get<std::size_t>());
    std::size_t tp = 0;
    for (auto f : found) tp += truth_frames.count(f);
    const std::size_t n_frames = s["n_frames"].get<std::size_t>();
    if (truth_frames.empty()) {
      EXPECT_LE(found.size(), n_frames / 100) << id << ": false jump frames";
      continue;
    }
    const double precision = found.empty() ? 0.0 : double(tp) / found.size();
    const double recall = double(tp) / truth_frames.size();
    const double f1 = precision + recall > 0 ? 2 * precision * recall / (precision + recall) : 0;
    EXPECT_GE(f1, 0.9) << id;
    const double jump_m = truth_["instruments"][s["instrument"].get<std::string>()]["jump_m"];
    ASSERT_TRUE(s["range_jumps"]["size_m"].is_number()) << id;
    EXPECT_NEAR(s["range_jumps"]["size_m"].get<double>(), jump_m, 0.15) << id;
  }
}

TEST_F(QuickCampaign, WritesTheTablesBehindEveryFigure) {
  for (const auto& s : report_["scans"]) {
    if (s["status"] != "ok") continue;
    const fs::path dir = root_ / "out/scans" / s["id"].get<std::string>();
    EXPECT_TRUE(fs::exists(dir / "prefit.csv")) << dir;
    EXPECT_TRUE(fs::exists(dir / "registered.csv")) << dir;
    EXPECT_TRUE(fs::exists(dir / "registered.ply")) << dir;
    EXPECT_TRUE(fs::exists(dir / "hillshade.png")) << dir;
    if (s["kind"] == "flash") {
      EXPECT_TRUE(fs::exists(dir / "pixels.csv")) << dir;
    }
  }
  // Nothing half-written is left behind.
  for (const auto& e : fs::recursive_directory_iterator(root_ / "out")) {
    EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
  }
}

// Clock drift when asked: it enters the range only as a scale (RTLT (b + 2 a u)), so a scan's
// few metres of range spread rarely separate it from the bias; then the report says so and the
// scan is calibrated without it. Either way the answer is honest: an estimate within 4 sigma of
// the truth, or "not estimable" with the solver's reason, and the bias still recovered.
TEST_F(QuickCampaign, EstimatesTheClockDriftWhenAskedOrSaysWhyNot) {
  const fs::path out = root_ / ("out-clock-" + std::to_string(::getpid()));
  const Command r = run("run '" + (root_ / "campaign/campaign.toml").string() + "' --out '" +
                        out.string() + "' --no-figures --estimate-clock quadratic");
  ASSERT_EQ(r.status, 0) << r.output;
  const json rep = read_json((out / "report.json").string());
  int flash = 0;
  for (const auto& s : rep["scans"]) {
    if (s["kind"] != "flash") continue;
    ++flash;
    ASSERT_EQ(s["status"], "ok") << s["id"];
    const json& c = s["calibration"]["clock"];
    EXPECT_EQ(c["asked"], "quadratic");
    const json& tc = truth_["instruments"][s["instrument"].get<std::string>()]["clock"];
    if (c["estimated"] == "quadratic") {
      ASSERT_TRUE(c["b_sigma"].is_number() && c["a_sigma"].is_number()) << s["id"];
      EXPECT_LT(std::abs(c["b"].get<double>() - tc["b"].get<double>()),
                4.0 * c["b_sigma"].get<double>());
      EXPECT_LT(std::abs(c["a"].get<double>() - tc["a"].get<double>()),
                4.0 * c["a_sigma"].get<double>());
    } else {
      EXPECT_EQ(c["estimated"], "none") << s["id"];
      ASSERT_TRUE(c["message"].is_string()) << s["id"];
      EXPECT_NE(c["message"].get<std::string>().find("not estimable"), std::string::npos);
      // The a-priori clock is kept (the simulator hands the campaign the true one).
      EXPECT_EQ(c["b"].get<double>(), tc["b"].get<double>());
    }
    const double bias_err =
        s["calibration"]["range_bias_m"].get<double>() -
        truth_["instruments"][s["instrument"].get<std::string>()]["range_bias_m"].get<double>();
    EXPECT_LT(std::abs(bias_err), 0.05) << s["id"];
  }
  EXPECT_EQ(flash, 2);
  fs::remove_all(out);
}

// The calibration product: the campaign again with the estimates as a-priori values. Run again,
// the estimates stay where they were (the corrections to the new a priori are within their
// sigma of zero), and the file says where its numbers came from.
TEST_F(QuickCampaign, CalibratedCampaignRunsAgainWithCorrectionsWithinSigmaOfZero) {
  const fs::path calibrated = root_ / "calibrated.toml";
  ASSERT_TRUE(fs::exists(calibrated));
  std::string text;
  {
    std::ifstream in(calibrated);
    std::stringstream ss;
    ss << in.rdbuf();
    text = ss.str();
  }
  EXPECT_NE(text.find("# Calibrated by xcal run of"), std::string::npos) << text;
  const fs::path out = root_ / ("out-calibrated-" + std::to_string(::getpid()));
  const Command r = run("run '" + calibrated.string() + "' --out '" + out.string() +
                        "' --no-figures");
  ASSERT_EQ(r.status, 0) << r.output;
  const json again = read_json((out / "report.json").string());
  int compared = 0;
  for (const auto& i : again["instruments"]) {
    if (i.value("reference", false)) continue;
    const json& before = instrument(i["name"].get<std::string>());
    ASSERT_TRUE(before["range_bias_m"].is_number() && i["range_bias_m"].is_number());
    EXPECT_LT(std::abs(i["range_bias_m"].get<double>() - before["range_bias_m"].get<double>()),
              before["range_bias_sigma_m"].get<double>())
        << i["name"];
    for (int k = 0; k < 2; ++k) {
      EXPECT_LT(std::abs(i["boresight_mdeg"][k].get<double>() -
                         before["boresight_mdeg"][k].get<double>()),
                before["boresight_sigma_mdeg"][k].get<double>())
          << i["name"] << " axis " << k;
    }
    ++compared;
  }
  EXPECT_EQ(compared, 2);
  fs::remove_all(out);
}

// `xcal simulate --spice`: the same seed's geometry as SPICE kernels (LSK, PCK, FK, SCLK, SPK,
// CK, a meta-kernel) gives the table campaign's report.json: every number within 1e-6 (m, mdeg,
// and the rest in their units), every count equal (the SPK's own states are the resampled
// table's samples, docs/spice.md).
TEST_F(QuickCampaign, SpiceCampaignGivesTheSameReportAsTheTables) {
  const fs::path dir = root_ / ("spice-" + std::to_string(::getpid()));
  const Command sim = run("simulate --preset quick --seed 7 --spice --out '" +
                          (dir / "campaign").string() + "'");
  ASSERT_EQ(sim.status, 0) << sim.output;
  EXPECT_TRUE(fs::exists(dir / "campaign/kernels/sim.tm"));
  EXPECT_FALSE(fs::exists(dir / "campaign/ephemeris"));
  {
    // The DTMs are DSKs in kernels/ holding the table campaign's facets and vertices, to the
    // bit (the simulator writes metres that are 1000 times a double: the DSK's km).
    const xcal::lidar::Campaign tables =
        xcal::lidar::load_campaign((root_ / "campaign/campaign.toml").string());
    const xcal::lidar::Campaign kernels =
        xcal::lidar::load_campaign((dir / "campaign/campaign.toml").string());
    ASSERT_EQ(kernels.body.dtms.size(), tables.body.dtms.size());
    EXPECT_FALSE(fs::exists(dir / "campaign/dtm"));
    for (std::size_t k = 0; k < tables.body.dtms.size(); ++k) {
      const auto& d = kernels.body.dtms[k];
      EXPECT_EQ(fs::path(d.path).extension(), ".bds") << d.path;
      EXPECT_EQ(fs::path(d.path).parent_path().filename(), "kernels") << d.path;
      const auto a = xcal::dtm::read_mesh(tables.body.dtms[k].path,
                                          tables.body.dtms[k].units_to_m, false);
      const auto b = xcal::dtm::read_mesh(d.path, d.units_to_m, false);
      EXPECT_GT(a.facets.size(), 0u);
      EXPECT_TRUE(a.facets == b.facets) << d.path;
      EXPECT_TRUE(a.vertices_m == b.vertices_m) << d.path;
    }
  }
  const Command r = run("run '" + (dir / "campaign/campaign.toml").string() + "' --out '" +
                        (dir / "out").string() + "' --threads 2 --write-calibrated '" +
                        (dir / "calibrated.toml").string() + "'");
  ASSERT_EQ(r.status, 0) << r.output;
  const json spice = read_json((dir / "out/report.json").string());
  constexpr double kTolerance = 1e-6;
  int numbers = 0;
  std::function<void(const json&, const json&, const std::string&)> same =
      [&](const json& a, const json& b, const std::string& at) {
        if (at == "/stages_s" || at == "/campaign_path" || at == "/out") return;
        if (a.is_object()) {
          for (auto it = a.begin(); it != a.end(); ++it) {
            ASSERT_TRUE(b.contains(it.key())) << at << "/" << it.key();
            same(it.value(), b[it.key()], at + "/" + it.key());
          }
        } else if (a.is_array()) {
          ASSERT_EQ(a.size(), b.size()) << at;
          for (std::size_t i = 0; i < a.size(); ++i)
            same(a[i], b[i], at + "[" + std::to_string(i) + "]");
        } else if (a.is_number_integer() || a.is_boolean()) {
          EXPECT_EQ(a, b) << at;
        } else if (a.is_number()) {
          EXPECT_NEAR(a.get<double>(), b.get<double>(), kTolerance) << at;
          ++numbers;
        }
      };
  same(report_["scans"], spice["scans"], "/scans");
  same(report_["instruments"], spice["instruments"], "/instruments");
  EXPECT_GT(numbers, 100);

  // The calibration product's FK fragment: each GNC frame redefined so that its +Z is the
  // corrected line of sight R_S_from_L Rx(dx) Ry(dy) z of the estimates.
  const fs::path fragment = dir / "calibrated.tf";
  ASSERT_TRUE(fs::exists(fragment));
  const xcal::lidar::Campaign c =
      xcal::lidar::load_campaign((dir / "campaign/campaign.toml").string());
  xcal::lidar::spice::KernelSet k;
  k.load(c.spice_kernels.front());
  k.load(fragment.string());
  int frames = 0;
  for (const auto& inst : c.instruments) {
    if (inst.kind != xcal::lidar::InstrumentKind::kFlash) continue;
    const json& e = instrument(inst.name);
    const double dx = e["boresight_mdeg"][0].get<double>() * xcal::lidar::kMdegToRad;
    const double dy = e["boresight_mdeg"][1].get<double>() * xcal::lidar::kMdegToRad;
    const Eigen::Vector3d expected = xcal::lidar::rotation_from_wxyz(inst.mount_q_L_to_S) *
                                     (xcal::lidar::Rx(dx) * (xcal::lidar::Ry(dy) *
                                                             Eigen::Vector3d::UnitZ()));
    const auto r = xcal::lidar::spice::fixed_rotation(k, *inst.spice_frame,
                                                      *c.spacecraft.spice_frame);
    ASSERT_TRUE(r.ok()) << r.message;
    EXPECT_LT((r.R_to_from * Eigen::Vector3d::UnitZ() - expected).norm(), 1e-12) << inst.name;
    ++frames;
  }
  EXPECT_EQ(frames, 2);
  fs::remove_all(dir);
}

// A flash scan's frames split over two files listed out of order (`frames = [...]`) give the
// same calibration bit for bit; a scan marked `activity = "limb-crossing"` is analysed as the
// limb-crossing checkout (nadir frames: no crossing), and the run still succeeds.
TEST_F(QuickCampaign, FramesInSeveralFilesAndALimbCrossingScan) {
  const fs::path dir = root_ / ("split-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  fs::copy(root_ / "campaign", dir / "campaign", fs::copy_options::recursive);
  const fs::path h5 = dir / "campaign/lidar/gnc1_1.h5";
  ASSERT_TRUE(fs::exists(h5));
  const xcal::lidar::FlashFrames f = xcal::lidar::read_flash_frames(h5.string());
  const std::size_t cut = f.num_frames() / 3;
  xcal::lidar::write_flash_frames((dir / "campaign/lidar/gnc1_1_a.h5").string(),
                                  xcal::lidar::frames_subset(f, 0, cut));
  xcal::lidar::write_flash_frames((dir / "campaign/lidar/gnc1_1_b.h5").string(),
                                  xcal::lidar::frames_subset(f, cut, f.num_frames()));
  std::string text;
  {
    std::ifstream in(dir / "campaign/campaign.toml");
    std::stringstream ss;
    ss << in.rdbuf();
    text = ss.str();
  }
  auto replace = [&text](const std::string& a, const std::string& b) {
    const auto at = text.find(a);
    ASSERT_NE(at, std::string::npos) << a;
    text.replace(at, a.size(), b);
  };
  replace("frames = \"lidar/gnc1_1.h5\"",
          "frames = [\"lidar/gnc1_1_b.h5\", \"lidar/gnc1_1_a.h5\"]");
  replace("frames = \"lidar/gnc2_1.h5\"",
          "activity = \"limb-crossing\"\nframes = \"lidar/gnc2_1.h5\"");
  std::ofstream(dir / "campaign/campaign.toml") << text;
  fs::remove(h5);
  const Command r = run("run '" + (dir / "campaign/campaign.toml").string() + "' --out '" +
                        (dir / "out").string() + "' --threads 2 --no-figures");
  ASSERT_EQ(r.status, 0) << r.output;
  const json split = read_json((dir / "out/report.json").string());
  for (const auto& s : split["scans"]) {
    if (s["id"] == "GNC-1-1") {
      EXPECT_EQ(s["n_shots"], scan("GNC-1-1")["n_shots"]);
      EXPECT_EQ(s["calibration"]["range_bias_m"], scan("GNC-1-1")["calibration"]["range_bias_m"]);
      EXPECT_EQ(s["calibration"]["boresight_mdeg"],
                scan("GNC-1-1")["calibration"]["boresight_mdeg"]);
    }
    if (s["id"] == "GNC-2-1") {
      // Analysed as a limb-crossing scan: nadir frames without a limb, every sample counted.
      EXPECT_EQ(s["status"], "ok") << s.dump();
      EXPECT_EQ(s["activity"], "limb-crossing");
      EXPECT_EQ(s["n_shots"], scan("GNC-2-1")["n_shots"]);
      EXPECT_TRUE(s["limb"]["crossings"].empty());
      EXPECT_TRUE(s["calibration"]["range_bias_m"].is_null());
      EXPECT_FALSE(s["incidence_bins"].empty());
    }
  }
  fs::remove_all(dir);
}

// `xcal validate`: every file a run reads, decoded and checked in seconds without tracing; a
// damaged flash file is named, the exit status 2, and the other scans still checked.
TEST_F(QuickCampaign, ValidateChecksEveryScanAndNamesADamagedFile) {
  const Command ok = run("validate '" + (root_ / "campaign/campaign.toml").string() + "'");
  EXPECT_EQ(ok.status, 0) << ok.output;
  for (const auto& s : report_["scans"]) {
    const std::string id = s["id"];
    EXPECT_NE(ok.output.find("scan " + id), std::string::npos) << ok.output;
  }
  EXPECT_EQ(ok.output.find("FAILED"), std::string::npos) << ok.output;
  EXPECT_NE(ok.output.find("0 outside the ephemeris or attitude"), std::string::npos) << ok.output;

  const fs::path copy = root_ / ("validate-" + std::to_string(::getpid()));
  fs::remove_all(copy);
  fs::copy(root_ / "campaign", copy, fs::copy_options::recursive);
  const fs::path h5 = copy / "lidar/gnc1_1.h5";
  ASSERT_TRUE(fs::exists(h5));
  fs::resize_file(h5, 100);
  const Command bad = run("validate '" + (copy / "campaign.toml").string() + "'");
  EXPECT_EQ(bad.status, 2) << bad.output;
  EXPECT_NE(bad.output.find("gnc1_1.h5"), std::string::npos) << bad.output;
  EXPECT_NE(bad.output.find("FAILED"), std::string::npos) << bad.output;
  EXPECT_NE(bad.output.find("scan OLA-01"), std::string::npos) << bad.output;
  fs::remove_all(copy);
}

// The report as a user sees it: rendered headless (Chromium) to a PNG by
// scripts/check_report.sh, which checks that every scan has its four figures as embedded,
// labelled images, the GNC-1/GNC-2/OLA comparison is there, nothing is loaded from outside the
// file and the rendering is not blank.
TEST_F(QuickCampaign, ReportHtmlRendersHeadlessWithEveryFigure) {
  if (!fs::exists("/usr/bin/chromium")) GTEST_SKIP() << "no /usr/bin/chromium to render with";
  if (std::system("/usr/bin/python3 -c 'import matplotlib' >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "no Debian matplotlib: report.html has no figures to check";
  const Command c = xcal::pipelines::testing::shell(
      "'" + std::string(XCAL_SOURCE_DIR) + "/scripts/check_report.sh' '" +
      (root_ / "out").string() + "'");
  EXPECT_EQ(c.status, 0) << c.output;
  EXPECT_GT(fs::file_size(root_ / "out/report_screenshot.png"), 10000u);
}

TEST(XcalCli, RefusesEveryBadCampaignFixtureWithExitStatus2AndTheFileInTheMessage) {
  const fs::path dir = fs::path(XCAL_SOURCE_DIR) / "fixtures/bad_campaigns";
  ASSERT_TRUE(fs::exists(dir));
  int count = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() != ".toml") continue;
    ++count;
    const fs::path out = fs::temp_directory_path() / ("xcal_bad_" + std::to_string(::getpid()));
    const Command c = run("run '" + e.path().string() + "' --out '" + out.string() + "'");
    EXPECT_EQ(c.status, 2) << e.path() << ": " << c.output;
    EXPECT_NE(c.output.find(e.path().filename().string()), std::string::npos)
        << e.path() << ": " << c.output;
    EXPECT_NE(c.output.find("line"), std::string::npos) << e.path() << ": " << c.output;
    EXPECT_FALSE(fs::exists(out / "report.json")) << e.path();
    fs::remove_all(out);
  }
  EXPECT_GE(count, 10);
}

TEST(XcalCli, PrintsVersionAndRejectsUnknownSubcommands) {
  const Command v = run("--version");
  EXPECT_EQ(v.status, 0);
  EXPECT_NE(v.output.find("xcal "), std::string::npos);
  const Command bad = run("frobnicate");
  EXPECT_EQ(bad.status, 2) << bad.output;
}

}  // namespace
