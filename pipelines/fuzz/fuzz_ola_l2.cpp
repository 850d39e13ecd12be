// libFuzzer target: bytes -> an OLA Level 2 file (first byte even) or its PDS4 label beside a
// valid file (first byte odd) -> read_ola_scan. Only InputError may escape the decoder.
#include <cstdint>
#include <filesystem>
#include <random>
#include <vector>

#include "lidar/errors.hpp"
#include "lidar/ola_l2.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

namespace {

using namespace xcal::lidar;

std::vector<OlaRecord> seed_records(std::size_t n) {
  std::vector<OlaRecord> records(n);
  for (std::size_t i = 0; i < n; ++i) {
    OlaRecord& r = records[i];
    r.met = "1/0600000000.00001";
    r.utc = "2019-189T12:00:00.000000";
    r.et = 6.1555e8 + 1e-4 * static_cast<double>(i);
    r.flag_status = static_cast<std::int16_t>(i % 4);
    r.range_mm = 700000.0 + static_cast<double>(i);
    r.azimuth_mrad = 10.0 * static_cast<double>(i);
    r.elevation_mrad = -5.0 * static_cast<double>(i);
    r.intensity_trr = 300.0;
    r.x_m = 200.0;
    r.scx_m = 900.0;
  }
  return records;
}

void make_seeds(const std::string& dir) {
  const std::string& tmp = xcal::fuzz::scratch_dir();
  write_ola_l2(tmp + "/seed.dat", seed_records(5), /*write_label=*/true);
  std::string data = xcal::fuzz::read_file(tmp + "/seed.dat");
  const std::string label = xcal::fuzz::read_file(tmp + "/seed.xml");
  const auto put = [&](const std::string& name, char mode, const std::string& body) {
    const std::string bytes = std::string(1, mode) + body;
    xcal::fuzz::write_file(dir + "/" + name, reinterpret_cast<const std::uint8_t*>(bytes.data()),
                           bytes.size());
  };
  put("records", '\0', data);
  put("records_partial", '\0', data + "garbage");
  put("label", '\1', label);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  xcal::fuzz::make_seeds_if_requested(make_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string& dir = xcal::fuzz::scratch_dir();
  const bool label_mode = size > 0 && (data[0] & 1u);
  const std::uint8_t* body = size > 0 ? data + 1 : data;
  const std::size_t body_size = size > 0 ? size - 1 : 0;
  std::string path;
  if (label_mode) {
    static const bool written = [&] {
      write_ola_l2(dir + "/valid.dat", seed_records(3), /*write_label=*/false);
      return true;
    }();
    (void)written;
    path = dir + "/valid.dat";
    xcal::fuzz::write_file(dir + "/valid.xml", body, body_size);
  } else {
    path = dir + "/input.dat";
    xcal::fuzz::write_file(path, body, body_size);
  }
  try {
    InstrumentConfig ola;
    ola.name = "OLA";
    const OlaScan scan = read_ola_scan({path}, ola);
    std::size_t counted = 0;
    for (std::size_t c : scan.shots.count_by_status()) counted += c;
    if (counted != scan.shots.size()) __builtin_trap();  // kept + rejected == read
  } catch (const InputError&) {
  }
  return 0;
}
