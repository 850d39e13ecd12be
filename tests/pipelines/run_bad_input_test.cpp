// `xcal run` on bad input, end to end (docs/formats.md): one quick campaign is simulated (cached
// under the build folder, keyed by the xcal executable, shared by every test process) and each
// test runs `xcal run --no-figures` on a copy of it, some with one file edited:
//  (a) campaign.toml naming a missing file: exit 2, the message names campaign.toml, the key and
//      its line, no report.json;
//  (b) one OLA label corrupted (the `et` field_location) among good files: exit 2, stderr names
//      the label, report.json still written with that scan "failed" (reason names the file) and
//      every other scan "ok";
//  (c) flash frames without a single return (all NaN; once with a telemetry file that agrees,
//      once with the original telemetry that no longer does): exit 0, those scans "failed" with
//      a reason in words, the others "ok";
//  (d) `--threads 1` and `--threads 2` give the same report.json ("stages_s" removed; numbers
//      compared exactly) and the same per-scan tables;
//  (e) every report.json is strict JSON (no NaN/Infinity tokens), no `*.tmp*` file left in OUT;
//  (f) nothing is written outside OUT: the campaign folder, the working directory, TMPDIR and
//      the test's own folder are unchanged by a run.
//  (g) `--tables summary` writes the tables of `--tables all` but the PLY clouds, each cut to the
//      rows the figures read, and the same report.json.
// Seven `xcal run`s in all (the one of (a) stops at the campaign file).
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "lidar/flash_frames.hpp"
#include "lidar/telemetry.hpp"

namespace {

namespace fs = std::filesystem;
namespace lidar = xcal::lidar;
using json = nlohmann::json;

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/pipelines/xcal";
}

std::string sh_quote(const fs::path& p) { return "'" + p.string() + "'"; }

std::string slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void spit(const fs::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << text;
}

struct Command {
  int status = -1;
  std::string out;  // stdout
  std::string err;  // stderr
  std::string all() const { return "status " + std::to_string(status) + "\n" + out + err; }
};

// Runs xcal with `args` in working directory `cwd`, TMPDIR=`tmpdir`; stdout and stderr go to
// log_stem.out / log_stem.err (outside the folders under watch).
Command run_xcal(const std::string& args, const fs::path& cwd, const fs::path& tmpdir,
                 const fs::path& log_stem) {
  Command c;
  const fs::path out = log_stem.string() + ".out", err = log_stem.string() + ".err";
  const std::string cmd = "cd " + sh_quote(cwd) + " && TMPDIR=" + sh_quote(tmpdir) + " " +
                          sh_quote(xcal_exe()) + " " + args + " >" + sh_quote(out) + " 2>" +
                          sh_quote(err);
  const int rc = std::system(cmd.c_str());
  c.status = (rc != -1 && WIFEXITED(rc)) ? WEXITSTATUS(rc) : -1;
  c.out = slurp(out);
  c.err = slurp(err);
  return c;
}

// Every file and folder below `dir`: relative path -> size and modification time (ns).
std::map<std::string, std::string> listing(const fs::path& dir) {
  std::map<std::string, std::string> m;
  if (!fs::exists(dir)) return m;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    struct stat st {};
    ::lstat(e.path().c_str(), &st);
    std::string what = S_ISDIR(st.st_mode) ? "dir" : std::to_string(st.st_size) + " bytes";
    what += " mtime " + std::to_string(st.st_mtim.tv_sec) + "." + std::to_string(st.st_mtim.tv_nsec);
    m[fs::relative(e.path(), dir).string()] = what;
  }
  return m;
}

std::string diff(const std::map<std::string, std::string>& before,
                 const std::map<std::string, std::string>& after) {
  std::string d;
  for (const auto& [k, v] : after) {
    auto it = before.find(k);
    if (it == before.end()) d += "  new: " + k + "\n";
    else if (it->second != v) d += "  changed: " + k + " (" + it->second + " -> " + v + ")\n";
  }
  for (const auto& [k, v] : before) {
    if (!after.count(k)) d += "  removed: " + k + "\n";
  }
  return d;
}

// NaN, Infinity and other bare words outside strings: what strict JSON forbids and lenient
// writers emit. Returns the first offending token with its offset, or "".
std::string non_strict_token(const std::string& text) {
  bool in_string = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char ch = text[i];
    if (in_string) {
      if (ch == '\\') ++i;
      else if (ch == '"') in_string = false;
      continue;
    }
    if (ch == '"') {
      in_string = true;
      continue;
    }
    if (std::isalpha(static_cast<unsigned char>(ch))) {
      std::size_t j = i;
      while (j < text.size() && std::isalpha(static_cast<unsigned char>(text[j]))) ++j;
      const std::string word = text.substr(i, j - i);
      if (word != "true" && word != "false" && word != "null" && word != "e" && word != "E") {
        return "'" + word + "' at byte " + std::to_string(i);
      }
      i = j - 1;
    }
  }
  return "";
}

// (e) on one output folder: report.json strict (when present), no temporary left behind.
void expect_clean_outputs(const fs::path& out, const std::string& what) {
  const fs::path report = out / "report.json";
  if (fs::exists(report)) {
    const std::string text = slurp(report);
    EXPECT_EQ(non_strict_token(text), "") << what << ": report.json is not strict JSON";
    EXPECT_FALSE(json::parse(text, nullptr, /*allow_exceptions=*/false).is_discarded())
        << what << ": report.json does not parse";
  }
  if (!fs::exists(out)) return;
  for (const auto& e : fs::recursive_directory_iterator(out)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos)
        << what << ": temporary left behind: " << e.path();
  }
}

const json& scan_of(const json& report, const std::string& id) {
  for (const auto& s : report["scans"]) {
    if (s.value("id", "") == id) return s;
  }
  static const json none;
  return none;
}

// Replaces the first occurrence of `from` in the file; fails the test when absent.
void edit(const fs::path& path, const std::string& from, const std::string& to) {
  std::string text = slurp(path);
  const auto at = text.find(from);
  ASSERT_NE(at, std::string::npos) << path << " lacks " << from;
  text.replace(at, from.size(), to);
  spit(path, text);
}

// 1-based line of the first line of `path` that contains `needle`, 0 when none.
int line_of(const fs::path& path, const std::string& needle) {
  std::ifstream in(path);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (line.find(needle) != std::string::npos) return n;
  }
  return 0;
}

// Rewrites a flash-frames file with every range NaN (no return anywhere), through the project's
// writer; the rest (epochs, windows, intensities) unchanged.
void blank_frames(const fs::path& from, const fs::path& to) {
  lidar::FlashFrames frames = lidar::read_flash_frames(from.string());
  std::fill(frames.range_m.begin(), frames.range_m.end(),
            std::numeric_limits<float>::quiet_NaN());
  lidar::write_flash_frames(to.string(), frames);
}

class RunBadInput : public ::testing::Test {
 protected:
  // The simulated campaign, once per build of xcal: ctest runs every test in its own process,
  // so the campaign is cached under the build folder (keyed by the executable's size and time,
  // guarded by a lock against parallel test processes).
  static void SetUpTestSuite() {
    const fs::path cache = fs::path(XCAL_BINARY_DIR) / "test-cache" / "run_bad_input";
    fs::create_directories(cache);
    std::error_code ec;
    const auto exe_size = fs::file_size(xcal_exe(), ec);
    const auto exe_time = fs::last_write_time(xcal_exe(), ec).time_since_epoch().count();
    const std::string key = xcal_exe() + " " + std::to_string(exe_size) + " " +
                            std::to_string(exe_time) + " quick seed 11";
    const int lock = ::open((cache / "lock").c_str(), O_CREAT | O_RDWR, 0644);
    if (lock >= 0) ::flock(lock, LOCK_EX);
    campaign_ = cache / "campaign";
    if (!fs::exists(cache / "stamp") || slurp(cache / "stamp") != key ||
        !fs::exists(campaign_ / "campaign.toml")) {
      fs::remove(cache / "stamp", ec);
      fs::remove_all(campaign_, ec);
      Command sim;
      const std::string cmd = sh_quote(xcal_exe()) + " simulate --preset quick --seed 11 --out " +
                              sh_quote(campaign_) + " >" + sh_quote(cache / "simulate.log") + " 2>&1";
      const int rc = std::system(cmd.c_str());
      sim_status_ = (rc != -1 && WIFEXITED(rc)) ? WEXITSTATUS(rc) : -1;
      sim_output_ = slurp(cache / "simulate.log");
      if (sim_status_ == 0) spit(cache / "stamp", key);
    } else {
      sim_status_ = 0;
    }
    if (lock >= 0) ::close(lock);  // releases the lock
  }

  void SetUp() override {
    ASSERT_EQ(sim_status_, 0) << "xcal simulate failed: " << sim_output_;
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() /
            ("xcal_bad_input_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(root_);
    fs::create_directories(root_ / "logs");
    fs::create_directories(root_ / "cwd");
    fs::create_directories(root_ / "tmp");
    fs::copy(campaign_, root_ / "campaign", fs::copy_options::recursive);
    toml_ = root_ / "campaign" / "campaign.toml";
  }
  void TearDown() override {
    if (!std::getenv("XCAL_KEEP_TEST_OUTPUT")) fs::remove_all(root_);
  }

  // `xcal run` on the copied campaign into root_/name, with (f) checked around it.
  Command run(const std::string& name, const std::string& extra = "") {
    const fs::path out = root_ / name;
    const auto campaign_before = listing(root_ / "campaign");
    std::set<std::string> top_before;
    for (const auto& e : fs::directory_iterator(root_)) top_before.insert(e.path().filename().string());
    const Command c = run_xcal("run " + sh_quote(toml_) + " --out " + sh_quote(out) +
                                   " --no-figures " + extra,
                               root_ / "cwd", root_ / "tmp", root_ / "logs" / name);
    // (f) nothing outside OUT.
    EXPECT_EQ(diff(campaign_before, listing(root_ / "campaign")), "")
        << name << ": the campaign folder changed";
    EXPECT_TRUE(fs::is_empty(root_ / "cwd")) << name << ": wrote into the working directory";
    EXPECT_TRUE(fs::is_empty(root_ / "tmp")) << name << ": left files in TMPDIR";
    std::set<std::string> top_after;
    for (const auto& e : fs::directory_iterator(root_)) top_after.insert(e.path().filename().string());
    top_before.insert(name);
    for (const auto& n : top_after) {
      EXPECT_TRUE(top_before.count(n)) << name << ": wrote " << (root_ / n) << " outside OUT";
    }
    // (e) strict report, no temporaries.
    expect_clean_outputs(out, name);
    return c;
  }

  json report(const std::string& name) const {
    const std::string text = slurp(root_ / name / "report.json");
    return json::parse(text, nullptr, /*allow_exceptions=*/false);
  }

  static inline fs::path campaign_;
  static inline int sim_status_ = -1;
  static inline std::string sim_output_;
  fs::path root_, toml_;
};

// (a)
TEST_F(RunBadInput, MissingFileNamedByTheCampaignIsExit2WithKeyAndLineAndNoReport) {
  const int line = line_of(toml_, "frames = \"lidar/gnc2_1.h5\"");
  ASSERT_GT(line, 0);
  edit(toml_, "frames = \"lidar/gnc2_1.h5\"", "frames = \"lidar/gnc2_9.h5\"");
  const Command c = run("out");
  EXPECT_EQ(c.status, 2) << c.all();
  EXPECT_NE(c.err.find("campaign.toml"), std::string::npos) << c.all();
  EXPECT_NE(c.err.find("frames"), std::string::npos) << "the key: " << c.all();
  EXPECT_NE(c.err.find("line " + std::to_string(line)), std::string::npos)
      << "line " << line << ": " << c.all();
  EXPECT_NE(c.err.find("gnc2_9.h5"), std::string::npos) << c.all();
  EXPECT_EQ(c.err.find("internal failure"), std::string::npos) << c.all();
  EXPECT_FALSE(fs::exists(root_ / "out" / "report.json"));
}

// (b)
TEST_F(RunBadInput, NegativeAttitudeSigmaIsExit2WithKeyAndLineAndNoReport) {
  const std::string attitude = "attitude = \"ephemeris/attitude.csv\"";
  const int line = line_of(toml_, attitude) + 1;
  ASSERT_GT(line, 1);
  edit(toml_, attitude, attitude + "\nattitude_sigma_urad = -15.0");
  const Command c = run("out");
  EXPECT_EQ(c.status, 2) << c.all();
  EXPECT_NE(c.err.find("campaign.toml"), std::string::npos) << c.all();
  EXPECT_NE(c.err.find("spacecraft.attitude_sigma_urad"), std::string::npos) << c.all();
  EXPECT_NE(c.err.find("line " + std::to_string(line)), std::string::npos)
      << "line " << line << ": " << c.all();
  EXPECT_EQ(c.err.find("internal failure"), std::string::npos) << c.all();
  EXPECT_FALSE(fs::exists(root_ / "out" / "report.json"));
}

TEST_F(RunBadInput, CorruptOlaLabelFailsThatScanOnlyAndExits2) {
  const fs::path label = root_ / "campaign" / "lidar" / "ola_02.xml";
  ASSERT_TRUE(fs::exists(label));
  // The `et` field moved from byte 51 to 52: the label no longer describes the records.
  edit(label,
       "<name>et</name>\n          <field_number>4</field_number>\n"
       "          <field_location unit=\"byte\">51</field_location>",
       "<name>et</name>\n          <field_number>4</field_number>\n"
       "          <field_location unit=\"byte\">52</field_location>");
  const Command c = run("out");
  EXPECT_EQ(c.status, 2) << c.all();
  EXPECT_NE(c.err.find("ola_02.xml"), std::string::npos) << c.all();
  EXPECT_EQ(c.err.find("internal failure"), std::string::npos) << c.all();
  ASSERT_TRUE(fs::exists(root_ / "out" / "report.json")) << c.all();
  const json r = report("out");
  ASSERT_FALSE(r.is_discarded());
  ASSERT_TRUE(r["scans"].is_array());
  EXPECT_EQ(r["scans"].size(), 5u);
  for (const auto& s : r["scans"]) {
    const std::string id = s.value("id", "?");
    if (id == "OLA-02") {
      EXPECT_EQ(s.value("status", ""), "failed") << s.dump();
      ASSERT_TRUE(s.contains("reason") && s["reason"].is_string()) << s.dump();
      EXPECT_NE(s["reason"].get<std::string>().find("ola_02"), std::string::npos) << s.dump();
    } else {
      EXPECT_EQ(s.value("status", ""), "ok") << id << ": " << s.value("reason", "");
    }
  }
  EXPECT_FALSE(scan_of(r, "OLA-02").is_null());
}

// (c)
TEST_F(RunBadInput, FlashScanWithoutAnyReturnFailsInWordsAndTheRunSucceeds) {
  const fs::path lidar = root_ / "campaign" / "lidar";
  // GNC-1-1: every range NaN, and a telemetry file that agrees (its channels all NaN).
  blank_frames(lidar / "gnc1_1.h5", lidar / "gnc1_1.h5");
  const lidar::FlashFrames blank = lidar::read_flash_frames((lidar / "gnc1_1.h5").string());
  lidar::write_telemetry_csv((lidar / "gnc1_1_telemetry.csv").string(),
                             lidar::telemetry_from_frames(blank, 500.0));
  // GNC-2-9 (an extra scan): GNC-2-1's frames blanked, with GNC-2-1's telemetry that still
  // reports ranges (it disagrees with the frames: a warning, not an error).
  blank_frames(lidar / "gnc2_1.h5", lidar / "gnc2_9.h5");
  std::string toml = slurp(toml_);
  toml += "\n[[scan]]\nid = \"GNC-2-9\"\ninstrument = \"GNC-2\"\nframes = \"lidar/gnc2_9.h5\"\n"
          "telemetry = \"lidar/gnc2_1_telemetry.csv\"\n";
  spit(toml_, toml);

  const Command c = run("out");
  EXPECT_EQ(c.status, 0) << c.all();
  EXPECT_EQ(c.err.find("internal failure"), std::string::npos) << c.all();
  ASSERT_TRUE(fs::exists(root_ / "out" / "report.json")) << c.all();
  const json r = report("out");
  ASSERT_FALSE(r.is_discarded());
  ASSERT_TRUE(r["scans"].is_array());
  EXPECT_EQ(r["scans"].size(), 6u);
  const std::size_t pixels = blank.num_frames() * blank.pixels_per_frame();
  for (const auto& s : r["scans"]) {
    const std::string id = s.value("id", "?");
    if (id == "GNC-1-1" || id == "GNC-2-9") {
      EXPECT_EQ(s.value("status", ""), "failed") << s.dump();
      ASSERT_TRUE(s.contains("reason") && s["reason"].is_string()) << s.dump();
      const std::string reason = s["reason"].get<std::string>();
      EXPECT_GE(reason.size(), 10u) << id << ": " << reason;
      EXPECT_EQ(reason.find("internal failure"), std::string::npos) << id << ": " << reason;
      EXPECT_EQ(reason.find("bad input"), std::string::npos) << id << ": " << reason;
      // Every pixel sample read, none used: kept + rejected == read.
      if (s.contains("n_shots") && s["n_shots"].is_number()) {
        if (id == "GNC-1-1") {
          EXPECT_EQ(s["n_shots"].get<std::size_t>(), pixels) << id;
        }
        if (s.contains("rejected") && s["rejected"].contains("no_return")) {
          EXPECT_EQ(s["rejected"]["no_return"], s["n_shots"]) << id << ": " << s.dump();
        }
      }
    } else {
      EXPECT_EQ(s.value("status", ""), "ok") << id << ": " << s.value("reason", "");
    }
  }
}

// (d), with (e) and (f) on the unmodified campaign.
TEST_F(RunBadInput, ResultsDoNotDependOnTheThreadCount) {
  const Command one = run("out1", "--threads 1");
  ASSERT_EQ(one.status, 0) << one.all();
  const Command two = run("out2", "--threads 2");
  ASSERT_EQ(two.status, 0) << two.all();
  json r1 = report("out1"), r2 = report("out2");
  ASSERT_FALSE(r1.is_discarded());
  ASSERT_FALSE(r2.is_discarded());
  for (const auto& s : r1["scans"]) {
    EXPECT_EQ(s.value("status", ""), "ok") << s.value("id", "?") << ": " << s.value("reason", "");
  }
  r1.erase("stages_s");
  r2.erase("stages_s");
  // nlohmann compares numbers exactly; the patch names every differing value.
  EXPECT_TRUE(r1 == r2) << "report.json differs between --threads 1 and 2:\n"
                        << json::diff(r1, r2).dump(1).substr(0, 4000);
  // The tables behind the figures, byte for byte.
  std::size_t compared = 0;
  for (const auto& e : fs::recursive_directory_iterator(root_ / "out1" / "scans")) {
    if (!e.is_regular_file() || e.path().extension() != ".csv") continue;
    const fs::path rel = fs::relative(e.path(), root_ / "out1");
    ASSERT_TRUE(fs::exists(root_ / "out2" / rel)) << rel;
    EXPECT_TRUE(slurp(e.path()) == slurp(root_ / "out2" / rel))
        << rel << " differs between --threads 1 and 2";
    ++compared;
  }
  EXPECT_GT(compared, 0u);
}


// Data lines (neither empty nor a '#' comment) of a CSV, the header first.
std::vector<std::string> csv_lines(const fs::path& path) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line[0] != '#') lines.push_back(line);
  }
  return lines;
}

// `--tables summary` (docs/formats.md, "Which tables"): the files of `--tables all` but the PLY
// clouds; a table of at most 50 000 rows byte for byte the same, a longer one every k-th row of
// the full table, k = ceil(rows / 50 000), from the first, said in a '#' line; report.json the
// same but for its "tables" (top level, and each scan's registered_ply).
TEST_F(RunBadInput, SummaryTablesAreTheRowsTheFiguresReadAndTheReportIsTheSame) {
  constexpr std::size_t kSummaryMaxRows = 50000;  // OutputSettings::summary_max_rows
  const Command all = run("all", "--threads 2");
  ASSERT_EQ(all.status, 0) << all.all();
  const Command summary = run("summary", "--threads 2 --tables summary");
  ASSERT_EQ(summary.status, 0) << summary.all();
  json ra = report("all"), rs = report("summary");
  ASSERT_FALSE(ra.is_discarded());
  ASSERT_FALSE(rs.is_discarded());
  EXPECT_EQ(ra["tables"]["set"], "all");
  EXPECT_EQ(rs["tables"]["set"], "summary");
  EXPECT_EQ(rs["tables"]["summary_max_rows"], kSummaryMaxRows);
  std::size_t plys = 0;
  for (auto& s : ra["scans"]) {
    if (s["tables"].is_object() && s["tables"].contains("registered_ply")) {
      ++plys;
      s["tables"].erase("registered_ply");
    }
  }
  EXPECT_GT(plys, 0u);
  for (auto* r : {&ra, &rs}) {
    r->erase("stages_s");
    r->erase("tables");
  }
  EXPECT_TRUE(ra == rs) << "report.json differs between --tables all and summary:\n"
                        << json::diff(ra, rs).dump(1).substr(0, 4000);

  std::set<std::string> expected, written;
  for (const auto& e : fs::recursive_directory_iterator(root_ / "all" / "scans")) {
    if (e.is_regular_file() && e.path().extension() != ".ply")
      expected.insert(fs::relative(e.path(), root_ / "all").string());
  }
  for (const auto& e : fs::recursive_directory_iterator(root_ / "summary" / "scans")) {
    if (e.is_regular_file()) written.insert(fs::relative(e.path(), root_ / "summary").string());
  }
  EXPECT_EQ(written, expected);
  std::size_t cut = 0, same = 0;
  for (const auto& rel : expected) {
    if (fs::path(rel).extension() != ".csv" || !written.count(rel)) continue;
    const fs::path full = root_ / "all" / rel, part = root_ / "summary" / rel;
    const std::vector<std::string> lines = csv_lines(full);
    ASSERT_FALSE(lines.empty()) << rel;
    const std::size_t rows = lines.size() - 1;
    if (rows <= kSummaryMaxRows) {
      EXPECT_TRUE(slurp(full) == slurp(part)) << rel << " differs though it has " << rows
                                              << " rows";
      ++same;
      continue;
    }
    const std::size_t k = (rows + kSummaryMaxRows - 1) / kSummaryMaxRows;
    std::vector<std::string> every_kth{lines[0]};
    for (std::size_t i = 0; i < rows; i += k) every_kth.push_back(lines[1 + i]);
    const std::vector<std::string> got = csv_lines(part);
    EXPECT_LE(got.size() - 1, kSummaryMaxRows) << rel;
    EXPECT_TRUE(got == every_kth) << rel << ": not every " << k << "-th of " << rows << " rows";
    std::string first;
    std::getline(std::ifstream(part), first);
    EXPECT_EQ(first, "# --tables summary: every " + std::to_string(k) + "-th of " +
                         std::to_string(rows) + " rows")
        << rel;
    ++cut;
  }
  EXPECT_GT(same, 0u);
  EXPECT_GT(cut, 0u) << "no table of the quick campaign was long enough to be cut";
}

}  // namespace
