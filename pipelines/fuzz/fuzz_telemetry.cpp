// libFuzzer target: bytes -> a temporary telemetry CSV -> read_telemetry_csv and the filter.
// Only InputError may escape the reader.
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <string>

#include "lidar/errors.hpp"
#include "lidar/telemetry.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  const std::string seeds = xcal::fuzz::seed_dir_requested();
  if (!seeds.empty()) {
    std::filesystem::create_directories(seeds);
    const std::string text =
        "# seed\nt_emit_tdb_s,range_unfiltered_m,range_filtered_m\n"
        "620000000.0,700.25,700.25\n620000000.1,,700.25\n620000000.2,nan,700.25\n"
        "620000000.3,701.5,700.875\n";
    xcal::fuzz::write_file(seeds + "/telemetry.csv",
                           reinterpret_cast<const std::uint8_t*>(text.data()), text.size());
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = xcal::fuzz::scratch_dir() + "/input.csv";
  xcal::fuzz::write_file(path, data, size);
  try {
    const auto rows = xcal::lidar::read_telemetry_csv(path);
    std::vector<double> unfiltered;
    for (std::size_t k = 0; k < rows.size(); ++k) {
      if (!std::isfinite(rows[k].t_emit_tdb_s)) __builtin_trap();
      if (k > 0 && !(rows[k].t_emit_tdb_s > rows[k - 1].t_emit_tdb_s)) __builtin_trap();
      unfiltered.push_back(rows[k].range_unfiltered_m);
    }
    (void)xcal::lidar::filtered_channel(unfiltered, 10);
  } catch (const xcal::lidar::InputError&) {
  }
  return 0;
}
