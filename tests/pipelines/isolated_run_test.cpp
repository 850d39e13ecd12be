// `xcal run` with the isolated flash decoder, end to end, on the quick campaign (simulated once
// per build of xcal, seed 1, cached under the build folder like run_bad_input_test.cpp's):
//  - with and without isolation (`--no-isolation`): the same report.json ("stages_s" removed,
//    numbers compared exactly) and byte-identical per-scan CSVs;
//  - the test build xcal_decoder_faults (XCAL_FAULTS_EXE) with XCAL_DECODER_FAULT making the
//    decoder of one flash scan segfault, abort, hang, allocate without bound or write garbage:
//    exit 2, report.json written, that scan "failed" with a reason naming its file and what
//    happened, every other scan's report entry and CSVs identical to the clean run's;
//  - the flash files replaced by fuzzer crash artifacts (fixtures/flash_crashes/) and by good
//    files with seeded damage in their first 8 KiB: the run never crashes, each such scan is
//    failed with a reason naming its file or decodes the same as the clean run.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <ostream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/pipelines/xcal";
}
std::string faults_exe() {
  const char* env = std::getenv("XCAL_FAULTS_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/tests/xcal_decoder_faults";
}
std::string sh_quote(const fs::path& p) { return "'" + p.string() + "'"; }

std::string slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}
void spit(const fs::path& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << bytes;
}

struct Command {
  int status = -1;
  std::string log;  // stdout and stderr
};

// `EXE run CAMPAIGN --out OUT --no-figures EXTRA` with `env` before it; output in OUT.log.
Command run_xcal(const std::string& exe, const fs::path& toml, const fs::path& out,
                 const std::string& extra = "", const std::string& env = "") {
  const fs::path log = out.string() + ".log";
  const std::string cmd = env + " " + sh_quote(exe) + " run " + sh_quote(toml) + " --out " +
                          sh_quote(out) + " --no-figures --threads 2 " + extra + " >" +
                          sh_quote(log) + " 2>&1";
  const int rc = std::system(cmd.c_str());
  Command c;
  c.status = (rc != -1 && WIFEXITED(rc)) ? WEXITSTATUS(rc) : -1;
  c.log = slurp(log);
  return c;
}

// report.json without "stages_s" (times) and with the campaign folder `from` written as `to`
// (each test runs a copy of the campaign; the clean run read the cached one).
json report_of(const fs::path& out, const std::string& from = "", const std::string& to = "") {
  std::string text = slurp(out / "report.json");
  for (std::size_t at = 0; !from.empty() && (at = text.find(from, at)) != std::string::npos;
       at += to.size()) {
    text.replace(at, from.size(), to);
  }
  json r = json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (!r.is_discarded()) r.erase("stages_s");
  return r;
}

// Every CSV below OUT/scans/<id>/, relative path -> bytes.
std::map<std::string, std::string> csvs_of(const fs::path& out, const std::string& id = "") {
  std::map<std::string, std::string> m;
  const fs::path dir = id.empty() ? out / "scans" : out / "scans" / id;
  if (!fs::exists(dir)) return m;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file() && e.path().extension() == ".csv") {
      m[fs::relative(e.path(), out).string()] = slurp(e.path());
    }
  }
  return m;
}

const json& scan_of(const json& report, const std::string& id) {
  for (const auto& s : report["scans"]) {
    if (s.value("id", "") == id) return s;
  }
  static const json none;
  return none;
}

class IsolatedRun : public ::testing::Test {
 protected:
  // The campaign and its clean run, once per build of the two executables (ctest runs every
  // test in its own process): under the build folder, keyed by the executables' sizes and
  // times, behind a lock against parallel test processes.
  static void SetUpTestSuite() {
    cache_ = fs::path(XCAL_BINARY_DIR) / "test-cache" / "isolated_run";
    fs::create_directories(cache_);
    std::string key = "quick seed 1";
    for (const std::string& exe : {xcal_exe(), faults_exe()}) {
      std::error_code ec;
      key += " " + exe + " " + std::to_string(fs::file_size(exe, ec)) + " " +
             std::to_string(fs::last_write_time(exe, ec).time_since_epoch().count());
    }
    const int lock = ::open((cache_ / "lock").c_str(), O_CREAT | O_RDWR, 0644);
    if (lock >= 0) ::flock(lock, LOCK_EX);
    if (!fs::exists(cache_ / "stamp") || slurp(cache_ / "stamp") != key) {
      std::error_code ec;
      fs::remove(cache_ / "stamp", ec);
      fs::remove_all(cache_ / "campaign", ec);
      fs::remove_all(cache_ / "clean", ec);
      const std::string cmd = sh_quote(xcal_exe()) + " simulate --preset quick --seed 1 --out " +
                              sh_quote(cache_ / "campaign") + " >" +
                              sh_quote(cache_ / "simulate.log") + " 2>&1";
      const int rc = std::system(cmd.c_str());
      setup_error_ = rc == 0 ? "" : "xcal simulate failed: " + slurp(cache_ / "simulate.log");
      if (setup_error_.empty()) {
        const Command c =
            run_xcal(xcal_exe(), cache_ / "campaign" / "campaign.toml", cache_ / "clean");
        if (c.status != 0) setup_error_ = "the clean run failed: " + c.log;
      }
      if (setup_error_.empty()) spit(cache_ / "stamp", key);
    }
    if (lock >= 0) ::close(lock);
  }

  void SetUp() override {
    ASSERT_EQ(setup_error_, "");
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() /
            ("xcal_isolated_run_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(root_);
    fs::create_directories(root_);
    fs::copy(cache_ / "campaign", root_ / "campaign", fs::copy_options::recursive);
    toml_ = root_ / "campaign" / "campaign.toml";
    clean_ = report_of(cache_ / "clean");
    ASSERT_FALSE(clean_.is_discarded());
    for (const auto& s : clean_["scans"]) {
      ASSERT_EQ(s.value("status", ""), "ok") << s.dump();
      if (s.value("kind", "") == "flash") flash_ids_.push_back(s.value("id", ""));
    }
    ASSERT_EQ(flash_ids_.size(), 2u);
  }
  void TearDown() override {
    if (!std::getenv("XCAL_KEEP_TEST_OUTPUT")) fs::remove_all(root_);
  }

  // The frames file of the flash scan of instrument GNC-k (quick: one scan each).
  fs::path frames_of(int k) const {
    return root_ / "campaign" / "lidar" / ("gnc" + std::to_string(k) + "_1.h5");
  }
  std::string flash_id_of(int k) const {
    for (const auto& id : flash_ids_) {
      if (scan_of(clean_, id).value("instrument", "") == "GNC-" + std::to_string(k)) return id;
    }
    return "";
  }

  // Every scan but `failed_ids` as in the clean run (report entry and CSVs, exactly); each of
  // `failed_ids` either "failed" with a reason containing its frames file name and `reason`,
  // or (when `may_decode`) exactly as in the clean run. Returns how many failed.
  int expect_others_clean(const fs::path& out, const std::map<std::string, std::string>& failed,
                          bool may_decode) {
    const json r = report(out);
    EXPECT_FALSE(r.is_discarded()) << "no report.json in " << out;
    if (r.is_discarded()) return 0;
    EXPECT_EQ(r["scans"].size(), clean_["scans"].size());
    int n_failed = 0;
    for (const auto& s : clean_["scans"]) {
      const std::string id = s.value("id", "");
      const json& got = scan_of(r, id);
      const auto f = failed.find(id);
      const bool same = got == s && csvs_of(out, id) == csvs_of(cache_ / "clean", id);
      if (f == failed.end()) {
        EXPECT_TRUE(same) << id << " differs from the clean run:\n"
                          << json::diff(s, got).dump(1).substr(0, 2000);
        continue;
      }
      if (may_decode && same) continue;
      ++n_failed;
      EXPECT_EQ(got.value("status", ""), "failed") << id << ": " << got.dump().substr(0, 400);
      const std::string reason = got.value("reason", "");
      EXPECT_NE(reason.find(f->second), std::string::npos) << id << ": " << reason;
    }
    return n_failed;
  }

  // A report of this test's copy of the campaign, its paths written as the clean run's.
  json report(const fs::path& out) const {
    return report_of(out, (root_ / "campaign").string(), (cache_ / "campaign").string());
  }

  static inline fs::path cache_;
  static inline std::string setup_error_;
  fs::path root_, toml_;
  json clean_;
  std::vector<std::string> flash_ids_;
};

TEST_F(IsolatedRun, ResultsAreIdenticalWithAndWithoutIsolation) {
  const Command c = run_xcal(xcal_exe(), toml_, root_ / "out", "--no-isolation");
  ASSERT_EQ(c.status, 0) << c.log;
  const json r = report(root_ / "out");
  EXPECT_TRUE(r == clean_) << json::diff(clean_, r).dump(1).substr(0, 4000);
  const auto a = csvs_of(cache_ / "clean"), b = csvs_of(root_ / "out");
  EXPECT_GT(a.size(), 4u);
  EXPECT_TRUE(a == b) << "per-scan CSVs differ with --no-isolation";
}

struct Fault {
  const char* kind;
  int instrument;      // the GNC whose scan's decoder fails
  const char* flags;   // limits small enough for a quick test
  const char* reason;  // in the failed scan's reason
};

// For the test names ctest lists (otherwise the struct's bytes).
void PrintTo(const Fault& f, std::ostream* os) { *os << f.kind << " on GNC-" << f.instrument; }

class IsolatedRunFault : public IsolatedRun, public ::testing::WithParamInterface<Fault> {};

TEST_P(IsolatedRunFault, FailsThatScanWithItsReasonAndLeavesTheOthersAsInTheCleanRun) {
  const Fault& f = GetParam();
  const fs::path h5 = frames_of(f.instrument);
  ASSERT_TRUE(fs::exists(h5));
  const Command c =
      run_xcal(faults_exe(), toml_, root_ / "out", f.flags,
               "XCAL_DECODER_FAULT=" + std::string(f.kind) + ":" + h5.filename().string());
  EXPECT_EQ(c.status, 2) << c.log;
  EXPECT_EQ(c.log.find("internal failure"), std::string::npos) << c.log;
  const std::string id = flash_id_of(f.instrument);
  ASSERT_FALSE(id.empty());
  EXPECT_EQ(expect_others_clean(root_ / "out", {{id, h5.filename().string()}}, false), 1);
  const std::string reason = scan_of(report(root_ / "out"), id).value("reason", "");
  EXPECT_NE(reason.find(f.reason), std::string::npos) << reason;
  EXPECT_NE(c.log.find(h5.filename().string() + ": " + f.reason), std::string::npos) << c.log;
}

INSTANTIATE_TEST_SUITE_P(
    Faults, IsolatedRunFault,
    ::testing::Values(Fault{"segv", 1, "", "decoder crashed (signal 11, SIGSEGV)"},
                      Fault{"abort", 2, "", "decoder crashed (signal 6, SIGABRT)"},
                      Fault{"hang", 1, "--decoder-timeout-s 10", "decoder timed out after 10 s"},
                      Fault{"alloc", 2, "--decoder-memory-mb 1024",
                            "decoder ran out of memory (limit 1024 MiB)"},
                      Fault{"garbage", 1, "", "decoder returned malformed data"}),
    [](const ::testing::TestParamInfo<Fault>& info) { return std::string(info.param.kind); });

// The inputs on which the raw flash_frames fuzzer found libhdf5 reading out of bounds
// (fixtures/flash_crashes/README.md), two per run (one per flash scan).
TEST_F(IsolatedRun, FuzzerCrashArtifactsFailTheirScanOnly) {
  std::vector<fs::path> artifacts;
  for (const auto& e :
       fs::directory_iterator(fs::path(XCAL_SOURCE_DIR) / "fixtures" / "flash_crashes")) {
    if (e.path().extension() == ".h5") artifacts.push_back(e.path());
  }
  std::sort(artifacts.begin(), artifacts.end());
  ASSERT_FALSE(artifacts.empty());
  for (std::size_t i = 0; i < artifacts.size(); i += 2) {
    std::map<std::string, std::string> failed;
    for (int k = 1; k <= 2 && i + k - 1 < artifacts.size(); ++k) {
      fs::copy_file(artifacts[i + k - 1], frames_of(k), fs::copy_options::overwrite_existing);
      failed[flash_id_of(k)] = frames_of(k).filename().string();
    }
    const fs::path out = root_ / ("out" + std::to_string(i));
    const Command c = run_xcal(xcal_exe(), toml_, out);
    EXPECT_EQ(c.status, 2) << artifacts[i] << ": " << c.log;
    EXPECT_EQ(c.log.find("internal failure"), std::string::npos) << c.log;
    EXPECT_EQ(expect_others_clean(out, failed, false), static_cast<int>(failed.size()))
        << artifacts[i];
    // Refused by the reader or a crash of the decoder contained, both "bad input: PATH: ...".
    // Which one depends on the heap under libhdf5's out-of-bounds read (crash-79191a89.h5
    // segfaults the Release xcal-decode-flash with glibc's default allocator, and is refused
    // for its garbage epochs with the decoder's own heap tuning).
    const json r = report(out);
    ASSERT_FALSE(r.is_discarded()) << artifacts[i] << ": no report.json";
    for (const auto& entry : failed) {
      const std::string reason = scan_of(r, entry.first).value("reason", "");
      EXPECT_EQ(reason.rfind("bad input: ", 0), 0u) << reason;
    }
    fs::copy(cache_ / "campaign" / "lidar", root_ / "campaign" / "lidar",
             fs::copy_options::overwrite_existing | fs::copy_options::recursive);
  }
}

// Good flash files with 24-64 bytes overwritten in their first 8 KiB (seeded), both flash
// scans at once, three seeds: the run always ends with report.json (exit 0 or 2), each damaged
// scan failed with a reason naming its file, or the same as in the clean run.
TEST_F(IsolatedRun, DamagedFlashFilesFailWithAReasonOrDecodeAsBefore) {
  int n_failed = 0;
  for (unsigned seed = 1; seed <= 3; ++seed) {
    std::map<std::string, std::string> damaged;
    for (int k = 1; k <= 2; ++k) {
      std::mt19937 rng(seed * 10 + k);
      const fs::path h5 = frames_of(k);
      std::string bytes = slurp(cache_ / "campaign" / "lidar" / h5.filename());
      const std::size_t span = std::min<std::size_t>(8192, bytes.size());
      const int count = std::uniform_int_distribution<int>(24, 64)(rng);
      for (int i = 0; i < count; ++i) {
        bytes[std::uniform_int_distribution<std::size_t>(0, span - 1)(rng)] =
            static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
      }
      spit(h5, bytes);
      damaged[flash_id_of(k)] = h5.filename().string();
    }
    const fs::path out = root_ / ("out" + std::to_string(seed));
    const Command c = run_xcal(xcal_exe(), toml_, out);
    EXPECT_TRUE(c.status == 0 || c.status == 2) << "seed " << seed << ": " << c.log;
    EXPECT_EQ(c.log.find("internal failure"), std::string::npos) << c.log;
    n_failed += expect_others_clean(out, damaged, true);
  }
  std::printf("damaged flash scans failed: %d of 6\n", n_failed);
}

}  // namespace
