// libFuzzer target: bytes -> a temporary .h5 -> read_flash_frames, then the frames -> shots,
// channel and spot code on whatever was read. Only InputError may escape the reader.
// Not in the fuzzing bar: on damaged object headers Debian's libhdf5 1.10.8 itself reads out of
// bounds before xcal sees any data (scripts/fuzz.sh); fuzz_flash_structure.cpp covers xcal's
// side of the reader with well-formed files instead.
#include <cmath>
#include <cstdint>
#include <filesystem>

#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

namespace {

using namespace xcal::lidar;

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

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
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
  try {
    const FlashFrames frames = read_flash_frames(path);
    InstrumentConfig gnc;
    const ShotTable shots = flash_to_shots(frames, gnc);
    if (shots.size() != frames.num_frames() * frames.pixels_per_frame()) __builtin_trap();
    (void)unfiltered_channel(frames, 500.0);
    if (frames.num_frames() > 0) (void)detect_spots(frames, 0);
  } catch (const InputError&) {
  }
  return 0;
}
