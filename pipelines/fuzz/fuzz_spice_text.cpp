// libFuzzer target: bytes -> a text kernel (LSK, PCK, FK, SCLK or meta-kernel) -> KernelSet::load,
// then every frame it defines rotated to J2000 and every clock converted. Only InputError may
// escape (a status for frames without data).
#include <cstdint>
#include <filesystem>
#include <string>

#include "lidar/errors.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

namespace {

void put(const std::string& dir, const std::string& name, const std::string& text) {
  xcal::fuzz::write_file(dir + "/" + name, reinterpret_cast<const std::uint8_t*>(text.data()),
                         text.size());
}

void make_seeds(const std::string& dir) {
  put(dir, "lsk",
      "KPL/LSK\n\\begindata\nDELTET/DELTA_T_A = 32.184\nDELTET/K = 1.657D-3\n"
      "DELTET/EB = 1.671D-2\nDELTET/M = ( 6.239996D0 1.99096871D-7 )\n"
      "DELTET/DELTA_AT = ( 10, @1972-JAN-1\n 37, @2017-JAN-1 )\n\\begintext\n");
  put(dir, "fk",
      "\\begindata\nFRAME_F = -64901\nFRAME_-64901_NAME = 'F'\nFRAME_-64901_CLASS = 4\n"
      "FRAME_-64901_CLASS_ID = -64901\nFRAME_-64901_CENTER = -64\n"
      "TKFRAME_-64901_RELATIVE = 'J2000'\nTKFRAME_-64901_SPEC = 'ANGLES'\n"
      "TKFRAME_-64901_UNITS = 'DEGREES'\nTKFRAME_-64901_AXES = ( 3, 2, 1 )\n"
      "TKFRAME_-64901_ANGLES = ( 0.25, -0.15, 0.05 )\n"
      "FRAME_B = 1502101\nFRAME_1502101_NAME = 'B'\nFRAME_1502101_CLASS = 2\n"
      "FRAME_1502101_CLASS_ID = 2101955\nFRAME_1502101_CENTER = 2101955\n"
      "BODY2101955_POLE_RA = ( 85.45 -0.0125 0.0 )\nBODY2101955_POLE_DEC = ( -60.36 0.004 0 )\n"
      "BODY2101955_PM = ( 150.0 2011.145755 1.815D-6 )\nNAME = ( 'a//' 'b' )\n");
  put(dir, "sclk",
      "\\begindata\nSCLK_KERNEL_ID = ( @2019-07-01/00:00 )\nSCLK_DATA_TYPE_64 = ( 1 )\n"
      "SCLK01_TIME_SYSTEM_64 = ( 2 )\nSCLK01_N_FIELDS_64 = ( 2 )\n"
      "SCLK01_MODULI_64 = ( 4294967296 65536 )\nSCLK01_OFFSETS_64 = ( 0 0 )\n"
      "SCLK01_OUTPUT_DELIM_64 = ( 2 )\nSCLK_PARTITION_START_64 = ( 0.0 3.93216E+13 )\n"
      "SCLK_PARTITION_END_64 = ( 3.93216E+13 2.8147497671065E+14 )\n"
      "SCLK01_COEFFICIENTS_64 = ( 0 6.12D8 1.0 3.93216E13 6.126D8 1.000000012 )\n");
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  xcal::fuzz::make_seeds_if_requested(make_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string path = xcal::fuzz::scratch_dir() + "/input.tk";
  xcal::fuzz::write_file(path, data, size);
  try {
    xcal::lidar::spice::KernelSet k;
    k.load(path);
    for (const std::string& name : k.pool().names_with_prefix("FRAME_")) {
      const auto* v = k.pool().find(name);
      if (v->is_string && !v->strings.empty()) (void)k.rotation(v->strings.front(), "J2000", 1e8);
    }
    if (k.pool().has("SCLK_DATA_TYPE_64")) {
      const double t = k.et_to_ticks(-64, 6.15e8);
      (void)k.sclk(-64).ticks_to_string(t);
      (void)k.ticks_to_et(-64, t);
    }
  } catch (const xcal::lidar::InputError&) {
  }
  return 0;
}
