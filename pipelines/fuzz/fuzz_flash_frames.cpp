// libFuzzer target: bytes -> a temporary .h5 -> the isolated flash decoder (decode_flash_isolated,
// pipelines/isolated_decode.hpp), then the frames -> shots, channel and spot code on whatever
// came back. The decoder child is this fuzzer's own executable re-run as `decode-flash`, as the
// xcal executable is for `xcal run`. In the fuzzing bar (scripts/fuzz.sh): a crash inside the
// child (Debian's libhdf5 1.10.8 reads out of bounds on damaged object headers, H5Aexists ->
// H5O__msg_iterate_real) is contained, which is what is tested, and passes; a crash of this
// process, an escaped exception, malformed data from a child that exited normally, or an
// internal failure of the child is a finding. The child's coverage does not reach libFuzzer
// (another process): fuzz_flash_structure.cpp covers xcal's side of the reader in-process.
// XCAL_FUZZ_IN_PROCESS=1 decodes in this process instead, to hunt libhdf5's own crashes (their
// inputs are replayed through `xcal run` by tests/pipelines/isolated_run_test.cpp from
// fixtures/flash_crashes/).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>

#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"
#include "pipelines/isolated_decode.hpp"

namespace {

using namespace xcal::lidar;
namespace pipelines = xcal::pipelines;

// Below libFuzzer's -timeout (20 s in scripts/fuzz.sh): a hang of the child is contained too.
constexpr double kChildTimeLimitS = 10.0;

FlashFrames seed_frames(std::size_t n, int h, int w) {
  FlashFrames f;
  f.instrument = "GNC-1";
  f.height = h;
  f.width = w;
  for (std::size_t k = 0; k < n; ++k) {
    f.t_emit_tdb_s.push_back(6.2e8 + 0.1 * static_cast<double>(k));
    f.window_origin_px.push_back({48 + static_cast<int>(k), 48});
    f.gain.push_back(1);
    f.doe_mode.push_back(2);
    for (int p = 0; p < h * w; ++p) {
      f.range_m.push_back(p % 3 ? 700.0f + static_cast<float>(p) : std::nanf(""));
      f.intensity_dn.push_back(static_cast<std::uint16_t>(p * 37 % 1400));
    }
  }
  return f;
}

bool in_process() {
  const char* v = std::getenv("XCAL_FUZZ_IN_PROCESS");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

void check_frames(const FlashFrames& frames) {
  InstrumentConfig gnc;
  const ShotTable shots = flash_to_shots(frames, gnc);
  if (shots.size() != frames.num_frames() * frames.pixels_per_frame()) __builtin_trap();
  (void)unfiltered_channel(frames, 500.0);
  if (frames.num_frames() > 0) (void)detect_spots(frames, 0);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int* argc, char*** argv) {
  // The decoder child: decode, write the framing, exit (before libFuzzer looks at argv).
  if (*argc >= 2 && std::strcmp((*argv)[1], "decode-flash") == 0) {
    std::exit(pipelines::flash_decoder_main(*argc, *argv));
  }
  // The children's leaks are not findings (whatever a child does is contained): no leak check at
  // their exit, which costs more than their decode.
  const char* asan = std::getenv("ASAN_OPTIONS");
  ::setenv("ASAN_OPTIONS",
           ((asan ? std::string(asan) + ":" : std::string()) + "detect_leaks=0").c_str(), 1);
  const std::string seeds = xcal::fuzz::seed_dir_requested();
  if (!seeds.empty()) {
    std::filesystem::create_directories(seeds);
    write_flash_frames(seeds + "/deflate.h5", seed_frames(3, 4, 4), 4);
    write_flash_frames(seeds + "/contiguous.h5", seed_frames(2, 4, 4), 0);
    write_flash_frames(seeds + "/empty.h5", FlashFrames{}, 1);
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = xcal::fuzz::scratch_dir() + "/input.h5";
  xcal::fuzz::write_file(path, data, size);
  if (in_process()) {
    try {
      check_frames(read_flash_frames(path));
    } catch (const InputError&) {
    }
    return 0;
  }
  pipelines::IsolationOptions options;
  options.memory_limit_bytes = 0;  // AddressSanitizer maps terabytes of shadow: no RLIMIT_AS
  options.time_limit_s = kChildTimeLimitS;
  options.executable = "/proc/self/exe";  // this fuzzer, ASan and all
  const pipelines::FlashDecodeResult r =
      pipelines::decode_flash_isolated(path, std::nullopt, options);
  switch (r.status) {
    case pipelines::DecodeStatus::kOk:
      check_frames(r.frames);
      break;
    case pipelines::DecodeStatus::kBadInput:     // refused cleanly
    case pipelines::DecodeStatus::kCrashed:      // contained (libhdf5, or ASan in the child)
    case pipelines::DecodeStatus::kOutOfMemory:  // contained
    case pipelines::DecodeStatus::kTimedOut:     // contained
      break;
    case pipelines::DecodeStatus::kMalformed:    // our framing is broken
    case pipelines::DecodeStatus::kInternal:     // a non-InputError escaped the reader
    case pipelines::DecodeStatus::kSpawnFailed:  // the harness itself is broken
      std::fprintf(stderr, "fuzz_flash_frames: %s: %s\n", pipelines::to_string(r.status),
                   r.message.c_str());
      __builtin_trap();
  }
  return 0;
}
