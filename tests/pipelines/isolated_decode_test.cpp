// The isolated flash decoder (pipelines/isolated_decode.hpp), on its own: the frames and the
// telemetry come back from the child bit for bit as the in-process readers give them; a file the
// reader refuses comes back as the reader's own InputError; every truncation and every broken
// head field of the framing is refused; a child that segfaults, aborts, hangs or allocates
// without bound (the test-only xcal_decoder_faults, XCAL_FAULTS_EXE) ends as a status with its
// reason; seeded damage to a good file's first 8 KiB never reaches the caller as a crash.
// End-to-end runs of `xcal run` with these faults are in isolated_run_test.cpp.
#include "pipelines/isolated_decode.hpp"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <linux/filter.h>
#include <linux/seccomp.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <sys/uio.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/telemetry.hpp"

namespace {

namespace fs = std::filesystem;
namespace lidar = xcal::lidar;
using xcal::pipelines::DecodeStatus;
using xcal::pipelines::FlashDecodeResult;
using xcal::pipelines::IsolationOptions;

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/pipelines/xcal";
}
std::string faults_exe() {
  const char* env = std::getenv("XCAL_FAULTS_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/tests/xcal_decoder_faults";
}
// What `xcal run` spawns: the lean decoder beside xcal (its own build of the readers, with the
// static libhdf5 where there is one).
std::string lean_decoder_exe() {
  return (fs::path(xcal_exe()).parent_path() / xcal::pipelines::kDecoderExecutableName).string();
}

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

// A folder of this test, removed at the end.
class Scratch {
 public:
  Scratch() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("xcal_isolated_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  ~Scratch() { fs::remove_all(dir_); }
  fs::path operator/(const std::string& name) const { return dir_ / name; }

 private:
  fs::path dir_;
};

// Seeded frames with every kind of pixel value the reader keeps (NaN, negative, infinite).
lidar::FlashFrames random_frames(unsigned seed, std::size_t n, int h, int w) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> range(600.0f, 900.0f);
  std::uniform_int_distribution<int> u16(0, 65535), i16(-32768, 32767), doe(0, 2), px(0, 100);
  lidar::FlashFrames f;
  f.instrument = "GNC-1";
  f.height = h;
  f.width = w;
  double t = 6.2e8;
  for (std::size_t k = 0; k < n; ++k) {
    t += 0.1 + 1e-3 * std::uniform_real_distribution<double>(0, 1)(rng);
    f.t_emit_tdb_s.push_back(t);
    f.window_origin_px.push_back({px(rng), px(rng)});
    f.gain.push_back(static_cast<std::int16_t>(i16(rng)));
    f.doe_mode.push_back(static_cast<std::uint8_t>(doe(rng)));
    for (int p = 0; p < h * w; ++p) {
      const int kind = px(rng);
      float r = range(rng);
      if (kind < 20)
        r = std::numeric_limits<float>::quiet_NaN();
      else if (kind == 20)
        r = -1.0f;
      else if (kind == 21)
        r = std::numeric_limits<float>::infinity();
      f.range_m.push_back(r);
      f.intensity_dn.push_back(static_cast<std::uint16_t>(u16(rng)));
    }
  }
  return f;
}

template <typename T>
bool same_bits(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0;
}

void expect_same_frames(const lidar::FlashFrames& a, const lidar::FlashFrames& b) {
  EXPECT_EQ(a.instrument, b.instrument);
  EXPECT_EQ(a.height, b.height);
  EXPECT_EQ(a.width, b.width);
  EXPECT_TRUE(same_bits(a.t_emit_tdb_s, b.t_emit_tdb_s));
  EXPECT_TRUE(same_bits(a.range_m, b.range_m));
  EXPECT_TRUE(same_bits(a.intensity_dn, b.intensity_dn));
  EXPECT_TRUE(same_bits(a.window_origin_px, b.window_origin_px));
  EXPECT_TRUE(same_bits(a.gain, b.gain));
  EXPECT_TRUE(same_bits(a.doe_mode, b.doe_mode));
}

IsolationOptions options_for(const std::string& exe) {
  IsolationOptions o;
  o.executable = exe;
  o.time_limit_s = 60.0;
  return o;
}

// The framing of `frames` (and telemetry) as bytes, through a file.
std::string framing_bytes(const fs::path& file, const lidar::FlashFrames& frames,
                          const std::vector<lidar::TelemetryRow>* telemetry) {
  const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  EXPECT_GE(fd, 0);
  EXPECT_TRUE(xcal::pipelines::write_decoded_flash(fd, frames, telemetry));
  ::close(fd);
  return slurp(file);
}

FlashDecodeResult read_framing(const fs::path& file, const std::string& bytes,
                               bool expect_telemetry) {
  spit(file, bytes);
  const int fd = ::open(file.c_str(), O_RDONLY);
  FlashDecodeResult r;
  xcal::pipelines::read_decoded_flash(fd, expect_telemetry, &r);
  ::close(fd);
  return r;
}

// Whether this system lets a process read its child's memory (process_vm_readv; a container's
// seccomp profile may refuse it), probed on a child of our own.
bool child_memory_readable() {
  static const bool readable = [] {
    static volatile std::uint64_t word = 0x5843414c;
    const pid_t pid = ::fork();
    if (pid == 0) {
      for (;;) ::pause();
    }
    std::uint64_t got = 0;
    iovec here{&got, sizeof got}, there{const_cast<std::uint64_t*>(&word), sizeof word};
    const bool ok = ::process_vm_readv(pid, &here, 1, &there, 1, 0) == sizeof got && got == word;
    ::kill(pid, SIGKILL);
    ::waitpid(pid, nullptr, 0);
    return ok;
  }();
  return readable;
}

TEST(IsolatedDecode, ReturnsTheInProcessFramesAndTelemetryBitForBit) {
  Scratch dir;
  for (const int level : {0, 4}) {
    const std::string h5 = (dir / ("f" + std::to_string(level) + ".h5")).string();
    lidar::write_flash_frames(h5, random_frames(7 + level, 40, 5, 7), level);
    const std::string csv = (dir / "t.csv").string();
    const lidar::FlashFrames in_process = lidar::read_flash_frames(h5);
    lidar::write_telemetry_csv(csv, lidar::telemetry_from_frames(in_process, 500.0));
    const auto rows = lidar::read_telemetry_csv(csv);

    for (const std::string& exe : {xcal_exe(), lean_decoder_exe()}) {
      ASSERT_TRUE(fs::exists(exe)) << exe;
      for (const bool from_memory : {true, false}) {
        SCOPED_TRACE(exe + (from_memory ? ", from the child's memory" : ", memory file"));
        IsolationOptions o = options_for(exe);
        o.read_child_memory = from_memory;
        const FlashDecodeResult with = xcal::pipelines::decode_flash_isolated(h5, csv, o);
        ASSERT_TRUE(with.ok()) << with.message;
        EXPECT_EQ(with.from_child_memory, from_memory && child_memory_readable());
        expect_same_frames(with.frames, in_process);
        ASSERT_EQ(with.telemetry.size(), rows.size());
        EXPECT_EQ(std::memcmp(with.telemetry.data(), rows.data(),
                              rows.size() * sizeof(lidar::TelemetryRow)),
                  0);

        const FlashDecodeResult without =
            xcal::pipelines::decode_flash_isolated(h5, std::nullopt, o);
        ASSERT_TRUE(without.ok()) << without.message;
        expect_same_frames(without.frames, in_process);
        EXPECT_TRUE(without.telemetry.empty());
      }
    }
  }
  // An empty file (no frames) is data too.
  const std::string empty = (dir / "empty.h5").string();
  lidar::write_flash_frames(empty, lidar::FlashFrames{}, 1);
  const FlashDecodeResult e =
      xcal::pipelines::decode_flash_isolated(empty, std::nullopt, options_for(xcal_exe()));
  ASSERT_TRUE(e.ok()) << e.message;
  EXPECT_EQ(e.frames.num_frames(), 0u);
}

// Makes process_vm_readv fail with EPERM in this process and its children (a seccomp filter, as
// a container's profile may install one); false when the kernel refuses the filter.
bool deny_process_vm_readv() {
  sock_filter filter[] = {
      BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(seccomp_data, nr)),
      BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_process_vm_readv, 0, 1),
      BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ERRNO | (EPERM & SECCOMP_RET_DATA)),
      BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW),
  };
  sock_fprog program{static_cast<unsigned short>(sizeof filter / sizeof filter[0]), filter};
  return ::prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) == 0 &&
         ::prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, &program) == 0;
}

// Where the system refuses the copy out of the child's memory, the parent asks the waiting
// child for the full framing through the memory file: the same frames, not from its memory. Run
// in a forked copy of this test (the filter cannot be taken off), which reports by exit status.
TEST(IsolatedDecode, RefusedMemoryReadFallsBackToTheMemoryFile) {
  Scratch dir;
  const std::string h5 = (dir / "gnc1_1.h5").string();
  const lidar::FlashFrames frames = random_frames(11, 30, 6, 5);
  lidar::write_flash_frames(h5, frames, 4);
  const lidar::FlashFrames in_process = lidar::read_flash_frames(h5);
  const IsolationOptions o = options_for(lean_decoder_exe());
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    if (!deny_process_vm_readv()) ::_exit(3);
    const FlashDecodeResult r = xcal::pipelines::decode_flash_isolated(h5, std::nullopt, o);
    if (!r.ok()) ::_exit(4);
    if (r.from_child_memory) ::_exit(5);
    const bool same = r.frames.range_m.size() == in_process.range_m.size() &&
                      std::memcmp(r.frames.range_m.data(), in_process.range_m.data(),
                                  in_process.range_m.size() * sizeof(float)) == 0 &&
                      r.frames.t_emit_tdb_s == in_process.t_emit_tdb_s &&
                      r.frames.intensity_dn == in_process.intensity_dn &&
                      r.frames.gain == in_process.gain;
    ::_exit(same ? 0 : 6);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status)) << "the forked test died (status " << status << ")";
  if (WEXITSTATUS(status) == 3) GTEST_SKIP() << "this kernel refuses a seccomp filter";
  EXPECT_EQ(WEXITSTATUS(status), 0)
      << "4: the decode failed, 5: the arrays came from the child's memory though refused, 6: "
         "other frames";
}

TEST(IsolatedDecode, RefusedFileComesBackAsTheReadersOwnInputError) {
  Scratch dir;
  const std::string good = (dir / "good.h5").string();
  lidar::write_flash_frames(good, random_frames(3, 6, 4, 4), 4);
  const std::string not_h5 = (dir / "not.h5").string();
  spit(not_h5, "t_emit_tdb_s,range_unfiltered_m,range_filtered_m\n");
  const std::string bad_csv = (dir / "bad.csv").string();
  spit(bad_csv, "# a comment\nt,range_unfiltered_m,range_filtered_m\n1,2,3\n");
  const std::string missing = (dir / "missing.csv").string();

  struct Case {
    std::string frames;
    std::optional<std::string> telemetry;
  };
  for (const Case& c : {Case{not_h5, std::nullopt}, Case{not_h5, bad_csv}, Case{good, bad_csv},
                        Case{good, missing}}) {
    std::string expected;
    try {
      (void)lidar::read_flash_frames(c.frames);
      if (c.telemetry) (void)lidar::read_telemetry_csv(*c.telemetry);
    } catch (const lidar::InputError& e) {
      expected = e.what();
    }
    ASSERT_FALSE(expected.empty());
    const FlashDecodeResult r =
        xcal::pipelines::decode_flash_isolated(c.frames, c.telemetry, options_for(xcal_exe()));
    EXPECT_EQ(r.status, DecodeStatus::kBadInput) << r.message;
    EXPECT_EQ(r.message, expected);
    EXPECT_EQ(
        lidar::InputError(r.input_error_path, r.input_error_where, r.input_error_message).what(),
        expected);
    // The pipeline's entry point throws that very error, isolated or not.
    for (const bool enabled : {true, false}) {
      IsolationOptions o = options_for(xcal_exe());
      o.enabled = enabled;
      try {
        (void)xcal::pipelines::decode_flash({c.frames}, c.telemetry, o);
        ADD_FAILURE() << "no InputError for " << c.frames;
      } catch (const lidar::InputError& e) {
        EXPECT_EQ(std::string(e.what()), expected) << "enabled " << enabled;
      }
    }
  }
}

TEST(IsolatedDecode, FramingRoundTripsWithAndWithoutTelemetry) {
  Scratch dir;
  const lidar::FlashFrames f = random_frames(11, 9, 3, 2);
  const std::vector<lidar::TelemetryRow> rows = lidar::telemetry_from_frames(f, 100.0);
  FlashDecodeResult r = read_framing(dir / "r", framing_bytes(dir / "w", f, &rows), true);
  ASSERT_TRUE(r.ok()) << r.message;
  expect_same_frames(r.frames, f);
  EXPECT_EQ(r.telemetry.size(), rows.size());
  r = read_framing(dir / "r", framing_bytes(dir / "w", f, nullptr), false);
  ASSERT_TRUE(r.ok()) << r.message;
  expect_same_frames(r.frames, f);
  // Telemetry asked for and not sent, or sent and not asked for.
  EXPECT_EQ(read_framing(dir / "r", framing_bytes(dir / "w", f, nullptr), true).status,
            DecodeStatus::kMalformed);
  EXPECT_EQ(read_framing(dir / "r", framing_bytes(dir / "w", f, &rows), false).status,
            DecodeStatus::kMalformed);
}

TEST(IsolatedDecode, EveryTruncationOfTheFramingIsMalformed) {
  Scratch dir;
  const lidar::FlashFrames f = random_frames(5, 3, 2, 2);
  const std::vector<lidar::TelemetryRow> rows = lidar::telemetry_from_frames(f, 100.0);
  const std::string bytes = framing_bytes(dir / "w", f, &rows);
  // 16 head + 40 body + 5 instrument (8 with padding), 3 epochs, 12 ranges and intensities
  // (48, 24), 3 origins (24), gains (6: 8) and modes (3: 8), 3 telemetry rows, 16 tail.
  ASSERT_EQ(bytes.size(), 16u + 40 + 8 + 24 + 48 + 24 + 24 + 8 + 8 + 3 * 24 + 16);
  for (std::size_t n = 0; n < bytes.size(); ++n) {
    const FlashDecodeResult r = read_framing(dir / "r", bytes.substr(0, n), true);
    EXPECT_EQ(r.status, DecodeStatus::kMalformed) << n << " bytes";
    EXPECT_NE(r.message.find("truncated"), std::string::npos) << n << ": " << r.message;
    EXPECT_EQ(r.frames.num_frames(), 0u);
  }
  const FlashDecodeResult extra = read_framing(dir / "r", bytes + "x", true);
  EXPECT_EQ(extra.status, DecodeStatus::kMalformed);
  EXPECT_NE(extra.message.find("after the tail"), std::string::npos) << extra.message;
}

TEST(IsolatedDecode, BrokenHeadFieldsAndInconsistentArraysAreMalformed) {
  Scratch dir;
  const lidar::FlashFrames f = random_frames(5, 3, 2, 2);
  const std::string bytes = framing_bytes(dir / "w", f, nullptr);
  auto with = [&](std::size_t offset, const void* value, std::size_t n) {
    std::string b = bytes;
    std::memcpy(b.data() + offset, value, n);
    return read_framing(dir / "r", b, false);
  };
  const std::uint32_t u32_9 = 9, u32_0 = 0, u32_2 = 2, u32_big = 70000;
  const std::uint64_t n_frames_4 = 4, n_samples_13 = 13, huge = std::uint64_t{1} << 40;
  struct Case {
    const char* what;
    std::size_t offset;
    const void* value;
    std::size_t n;
    const char* expected;
  };
  const char x = 'X';
  const Case cases[] = {
      {"magic", 0, &x, 1, "bad magic"},
      {"version", 8, &u32_9, 4, "framing version 9"},
      {"kind", 12, &u32_9, 4, "unknown record kind 9"},
      {"n_frames", 16, &n_frames_4, 8, "4 frames with 12 pixel samples"},
      {"n_samples", 24, &n_samples_13, 8, "3 frames with 13"},
      {"n_frames huge", 16, &huge, 8, "1099511627776 frames"},
      {"height 0", 40, &u32_0, 4, "frames of 0 x 2"},
      {"width too large", 44, &u32_big, 4, "frames of 2 x 70000"},
      {"has_telemetry", 52, &u32_2, 4, "telemetry flag 2"},
      // "GNC-1" ends at byte 61; the epochs start at 64.
      {"padding", 62, &x, 1, "padding after the instrument is not zero"},
      {"tail count", bytes.size() - 8, &n_frames_4, 8, "tail counts 4 bytes"},
      {"tail magic", bytes.size() - 16, &x, 1, "bad tail magic"},
  };
  for (const Case& c : cases) {
    const FlashDecodeResult r = with(c.offset, c.value, c.n);
    EXPECT_EQ(r.status, DecodeStatus::kMalformed) << c.what;
    EXPECT_NE(r.message.find(c.expected), std::string::npos) << c.what << ": " << r.message;
  }
  // Epochs out of order: the arrays are read, then FlashFrames::validate() refuses them.
  lidar::FlashFrames swapped = f;
  std::swap(swapped.t_emit_tdb_s[0], swapped.t_emit_tdb_s[1]);
  const FlashDecodeResult r =
      read_framing(dir / "r", framing_bytes(dir / "w", swapped, nullptr), false);
  EXPECT_EQ(r.status, DecodeStatus::kMalformed);
  EXPECT_NE(r.message.find("inconsistent frames"), std::string::npos) << r.message;
}

TEST(IsolatedDecode, MissingExecutableFailsToStartAndAForeignOneIsMalformed) {
  Scratch dir;
  const std::string h5 = (dir / "f.h5").string();
  lidar::write_flash_frames(h5, random_frames(1, 2, 2, 2), 4);
  FlashDecodeResult r = xcal::pipelines::decode_flash_isolated(
      h5, std::nullopt, options_for((dir / "no_such_xcal").string()));
  EXPECT_EQ(r.status, DecodeStatus::kSpawnFailed);
  EXPECT_NE(r.message.find("cannot start the decoder"), std::string::npos) << r.message;
  r = xcal::pipelines::decode_flash_isolated(h5, std::nullopt, options_for("/bin/true"));
  EXPECT_EQ(r.status, DecodeStatus::kMalformed);
  EXPECT_EQ(r.message, h5 + ": decoder returned malformed data (truncated: end of data at byte 0 "
                            "in the head)");
  EXPECT_THROW((void)xcal::pipelines::decode_flash({h5}, std::nullopt, options_for("/bin/true")),
               lidar::InputError);
  EXPECT_THROW(
      (void)xcal::pipelines::decode_flash({h5}, std::nullopt, options_for("/nonexistent/xcal")),
      std::runtime_error);
}

TEST(IsolatedDecode, PrintableTextKeepsUtf8AndEscapesEverythingElse) {
  using xcal::pipelines::printable_text;
  const std::string utf8 = "GNC-1 \xc3\xa9 \xe2\x82\xac \xf0\x9d\x84\x9e";  // e-acute, euro, G clef
  EXPECT_EQ(printable_text(utf8), utf8);
  EXPECT_EQ(printable_text("a\x98z"), "a\\x98z");
  EXPECT_EQ(printable_text("line\nnext\t"), "line\\x0anext\\x09");
  EXPECT_EQ(printable_text("\xc0\xaf"), "\\xc0\\xaf");                    // overlong '/'
  EXPECT_EQ(printable_text("\xed\xa0\x80"), "\\xed\\xa0\\x80");           // a surrogate
  EXPECT_EQ(printable_text("\xe2\x82"), "\\xe2\\x82");                    // cut short
  EXPECT_EQ(printable_text("\xf4\x90\x80\x80"), "\\xf4\\x90\\x80\\x80");  // > U+10FFFF
  EXPECT_EQ(printable_text(std::string("a\0b", 3)), "a\\x00b");
}

// The child's command line is checked before it sets any limit (so this runs in the test
// process): a "done" descriptor must be a number above the standard three.
TEST(IsolatedDecode, DecoderRefusesADoneDescriptorThatIsNotItsOwn) {
  for (const std::string fd : {"2", "1", "x3", ""}) {
    std::vector<std::string> args = {"xcal", "decode-flash", "--done-fd", fd, "frames.h5"};
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    EXPECT_EQ(xcal::pipelines::flash_decoder_main(static_cast<int>(argv.size()), argv.data()),
              xcal::pipelines::kDecoderExitUsage)
        << "--done-fd '" << fd << "'";
  }
}

TEST(IsolatedDecode, OptionsValidateNamesEveryBrokenRule) {
  IsolationOptions o;
  EXPECT_TRUE(o.validate().empty());
  EXPECT_EQ(o.memory_limit_bytes, std::size_t{4} << 30);
  EXPECT_EQ(o.time_limit_s, 120.0);
  o.time_limit_s = 0.0;
  o.memory_limit_bytes = 1 << 20;
  const auto errors = o.validate();
  ASSERT_EQ(errors.size(), 2u);
  EXPECT_NE(errors[0].find("time_limit_s = 0"), std::string::npos) << errors[0];
  EXPECT_NE(errors[1].find("memory_limit_bytes = 1048576"), std::string::npos) << errors[1];
  o.time_limit_s = std::nan("");
  o.memory_limit_bytes = 0;  // no limit
  EXPECT_EQ(o.validate().size(), 1u);
  EXPECT_THROW((void)xcal::pipelines::decode_flash_isolated("x.h5", std::nullopt, o),
               std::invalid_argument);
}

// XCAL_DECODER_FAULT=KIND:NEEDLE for one decode by the child `o` names (the test build obeys it).
FlashDecodeResult decode_with_fault(const std::string& kind, const std::string& h5,
                                    IsolationOptions o) {
  ::setenv("XCAL_DECODER_FAULT", (kind + ":" + fs::path(h5).filename().string()).c_str(), 1);
  FlashDecodeResult r = xcal::pipelines::decode_flash_isolated(h5, std::nullopt, o);
  ::unsetenv("XCAL_DECODER_FAULT");
  return r;
}

TEST(IsolatedDecodeFaults, CrashingAbortingAndBabblingChildrenEndWithTheirReason) {
  Scratch dir;
  const std::string h5 = (dir / "gnc1_1.h5").string();
  lidar::write_flash_frames(h5, random_frames(2, 4, 3, 3), 4);
  const IsolationOptions o = options_for(faults_exe());
  FlashDecodeResult r = decode_with_fault("segv", h5, o);
  EXPECT_EQ(r.status, DecodeStatus::kCrashed);
  EXPECT_EQ(r.message, h5 + ": decoder crashed (signal 11, SIGSEGV)");
  r = decode_with_fault("abort", h5, o);
  EXPECT_EQ(r.status, DecodeStatus::kCrashed);
  EXPECT_EQ(r.message, h5 + ": decoder crashed (signal 6, SIGABRT)");
  r = decode_with_fault("garbage", h5, o);
  EXPECT_EQ(r.status, DecodeStatus::kMalformed);
  EXPECT_NE(r.message.find("decoder returned malformed data"), std::string::npos) << r.message;
  // The shipped executables are built without the switch: they ignore the variable.
  for (const std::string& exe :
       {xcal_exe(), (fs::path(xcal_exe()).parent_path() / "xcal-decode-flash").string()}) {
    r = decode_with_fault("segv", h5, options_for(exe));
    EXPECT_TRUE(r.ok()) << exe << ": " << r.message;
  }
  // A fault aimed at another file leaves this one alone.
  ::setenv("XCAL_DECODER_FAULT", "segv:some_other_file.h5", 1);
  r = xcal::pipelines::decode_flash_isolated(h5, std::nullopt, o);
  ::unsetenv("XCAL_DECODER_FAULT");
  EXPECT_TRUE(r.ok()) << r.message;
}

// The child of fault `kind` must be killed at a 1.5 s limit: a timed-out scan, no frames kept,
// killed neither early nor late.
void expect_killed_at_the_time_limit(const std::string& kind) {
  Scratch dir;
  const std::string h5 = (dir / "gnc1_1.h5").string();
  lidar::write_flash_frames(h5, random_frames(2, 4, 3, 3), 4);
  IsolationOptions o = options_for(faults_exe());
  o.time_limit_s = 1.5;
  const auto t0 = std::chrono::steady_clock::now();
  const FlashDecodeResult r = decode_with_fault(kind, h5, o);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.status, DecodeStatus::kTimedOut);
  EXPECT_EQ(r.message, h5 + ": decoder timed out after 1.5 s");
  EXPECT_TRUE(r.frames.t_emit_tdb_s.empty()) << "a timed-out child's output was kept";
  EXPECT_GE(s, 1.5);
  EXPECT_LT(s, 1.5 + 5.0) << "killed late";
}

TEST(IsolatedDecodeFaults, HangingChildIsKilledAtTheTimeLimit) {
  expect_killed_at_the_time_limit("hang");
}

// The parent reads the output as soon as the child says it is complete, while the child ends;
// a child that then does not end is still a hang, its output not taken.
TEST(IsolatedDecodeFaults, ChildThatLingersAfterItsOutputIsKilledAtTheTimeLimit) {
  expect_killed_at_the_time_limit("linger");
}

TEST(IsolatedDecodeFaults, UnboundedAllocationEndsAtTheMemoryLimit) {
  Scratch dir;
  const std::string h5 = (dir / "gnc1_1.h5").string();
  lidar::write_flash_frames(h5, random_frames(2, 4, 3, 3), 4);
  IsolationOptions o = options_for(faults_exe());
  o.memory_limit_bytes = std::size_t{768} << 20;
  const FlashDecodeResult r = decode_with_fault("alloc", h5, o);
  EXPECT_EQ(r.status, DecodeStatus::kOutOfMemory);
  EXPECT_EQ(r.message, h5 + ": decoder ran out of memory (limit 768 MiB)");
  // The same limit decodes the file itself.
  o.executable = xcal_exe();
  EXPECT_TRUE(xcal::pipelines::decode_flash_isolated(h5, std::nullopt, o).ok());
}

// Damage of the kind a bad downlink leaves: a few dozen bytes overwritten in the first 8 KiB
// of a good file (object headers, B-trees, the superblock). Decoded in the child only (in this
// process it could take the test down, which is the point of the isolation): each ends with a
// status and a message naming the file, or decodes to exactly the frames of the good file.
TEST(IsolatedDecode, DamagedFilesEndWithAReasonOrDecodeAsBefore) {
  Scratch dir;
  const std::string good = (dir / "good.h5").string();
  lidar::write_flash_frames(good, random_frames(21, 60, 8, 8), 4);
  const std::string bytes = slurp(good);
  const FlashDecodeResult clean =
      xcal::pipelines::decode_flash_isolated(good, std::nullopt, options_for(xcal_exe()));
  ASSERT_TRUE(clean.ok()) << clean.message;
  int same = 0, refused = 0, crashed = 0, other = 0, changed = 0;
  for (unsigned seed = 1; seed <= 24; ++seed) {
    std::mt19937 rng(seed);
    std::string damaged = bytes;
    const std::size_t span = std::min<std::size_t>(8192, damaged.size());
    const int count = std::uniform_int_distribution<int>(24, 64)(rng);
    for (int i = 0; i < count; ++i) {
      damaged[std::uniform_int_distribution<std::size_t>(0, span - 1)(rng)] =
          static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
    }
    const std::string path = (dir / ("damaged_" + std::to_string(seed) + ".h5")).string();
    spit(path, damaged);
    const FlashDecodeResult r =
        xcal::pipelines::decode_flash_isolated(path, std::nullopt, options_for(xcal_exe()));
    if (r.ok()) {
      // Damage to bytes the reader never looks at: then the data must be the good file's.
      const bool identical = same_bits(r.frames.range_m, clean.frames.range_m) &&
                             same_bits(r.frames.t_emit_tdb_s, clean.frames.t_emit_tdb_s) &&
                             same_bits(r.frames.intensity_dn, clean.frames.intensity_dn) &&
                             same_bits(r.frames.window_origin_px, clean.frames.window_origin_px) &&
                             same_bits(r.frames.gain, clean.frames.gain) &&
                             same_bits(r.frames.doe_mode, clean.frames.doe_mode) &&
                             r.frames.instrument == clean.frames.instrument;
      identical ? ++same : ++changed;
      EXPECT_TRUE(identical) << "seed " << seed << ": decoded, but not as the good file";
      continue;
    }
    EXPECT_NE(r.message.find(path), std::string::npos) << "seed " << seed << ": " << r.message;
    EXPECT_NE(r.status, DecodeStatus::kMalformed) << "seed " << seed << ": " << r.message;
    EXPECT_NE(r.status, DecodeStatus::kInternal) << "seed " << seed << ": " << r.message;
    if (r.status == DecodeStatus::kBadInput)
      ++refused;
    else if (r.status == DecodeStatus::kCrashed)
      ++crashed;
    else
      ++other;
  }
  std::printf(
      "damaged files: %d decoded as before, %d refused, %d crashed (contained), "
      "%d other, %d changed\n",
      same, refused, crashed, other, changed);
  EXPECT_EQ(same + refused + crashed + other + changed, 24);
}

}  // namespace
