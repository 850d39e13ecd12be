// SPICE kernel lookups against xcal's own tables on the same epochs, one thread, best of
// interleaved rounds: SPK type 13
// and type 2 states, CK type 3 pointing, each through lidar::spice::KernelSet (chain, segment
// search, SCLK and frames included) and on the bare segment, against EphemerisTable (cubic
// Hermite) and AttitudeTable (slerp) built from the same samples.
// Last line: `bench spice: spk13_per_s=A spk2_per_s=B ck3_per_s=C table_state_per_s=D
// table_attitude_per_s=E spk_vs_table=F ck_vs_table=G ...` (spk_vs_table: the slower of the two
// SPK types through KernelSet over the table; ck_vs_table likewise for CK).
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <vector>

#include "lidar/ephemeris.hpp"
#include "lidar/spice/daf_writer.hpp"
#include "lidar/spice/kernel_set.hpp"

namespace {

namespace fs = std::filesystem;
using namespace xcal::lidar;
using namespace xcal::lidar::spice;
using State6 = Eigen::Matrix<double, 6, 1>;

constexpr double kEt0 = 615643200.0;
constexpr double kSpan_s = 86400.0;
constexpr double kStep_s = 60.0;   // SPK type 13 and table sample spacing
constexpr double kCkStep_s = 1.0;  // CK and attitude table sample spacing
constexpr int kLookups = 400000;   // per round
constexpr int kRounds = 5;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// A spacecraft on a 1 km circular orbit (km, km/s) and an attitude turning about a tilted axis.
State6 orbit(double t) {
  const double w = 2 * M_PI / 14400.0;
  State6 s;
  s << std::cos(w * t), std::sin(w * t), 0.1 * std::sin(0.5 * w * t), -w * std::sin(w * t),
      w * std::cos(w * t), 0.05 * w * std::cos(0.5 * w * t);
  return s;
}
Eigen::Quaterniond attitude(double t) {  // q_S_to_N
  return Eigen::Quaterniond(Eigen::AngleAxisd(2e-4 * t, Eigen::Vector3d(0.2, 0.3, 1).normalized()));
}

template <typename F>
double rate(const std::vector<double>& epochs, F&& f, double* checksum) {
  const auto t0 = std::chrono::steady_clock::now();
  double sum = 0.0;
  for (double et : epochs) sum += f(et);
  *checksum += sum;
  return static_cast<double>(epochs.size()) / seconds_since(t0);
}

}  // namespace

int main() {
  const std::string dir =
      (fs::temp_directory_path() / ("xcal_bench_spice_" + std::to_string(::getpid()))).string();
  fs::create_directories(dir);
  // The same samples for the SPK type 13 segment and the ephemeris table; type 2 with 8
  // coefficients per axis over 1 h records; CK type 3 and the attitude table at 1 s.
  std::vector<double> epochs;
  std::vector<State6> states;
  std::vector<StateSample> table;
  for (double t = 0.0; t <= kSpan_s; t += kStep_s) {
    epochs.push_back(kEt0 + t);
    states.push_back(orbit(t));
    table.push_back({kEt0 + t, states.back().head<3>() * 1e3, states.back().tail<3>() * 1e3});
  }
  std::vector<std::array<std::vector<double>, 3>> cheb;
  for (double t = 0.0; t < kSpan_s; t += 3600.0) {
    std::array<std::vector<double>, 3> rec;
    for (int k = 0; k < 3; ++k)
      rec[k] = {1.0e8 + k + t * 1e-3, 30.0 * 1800.0, 1e-3, 1e-5, 1e-7, 1e-9, 1e-11, 1e-13};
    cheb.push_back(rec);
  }
  std::vector<double> ticks;
  std::vector<Eigen::Vector4d> q;
  std::vector<Eigen::Vector3d> av;
  std::vector<AttitudeSample> att;
  for (double t = 0.0; t <= kSpan_s; t += kCkStep_s) {
    const Eigen::Quaterniond qs = attitude(t);
    const Eigen::Quaterniond c = qs.conjugate();  // CK: C-matrix = N -> S
    ticks.push_back(kEt0 + t);                    // a clock counting TDB seconds
    q.emplace_back(c.w(), c.x(), c.y(), c.z());
    av.push_back(Eigen::Vector3d(0.2, 0.3, 1).normalized() * 2e-4);
    att.push_back({kEt0 + t, Eigen::Vector4d(qs.w(), qs.x(), qs.y(), qs.z())});
  }
  auto t0 = std::chrono::steady_clock::now();
  write_daf(dir + "/bench.bsp", "DAF/SPK",
            {spk_type2(2101955, 10, 1, kEt0, 3600.0, cheb),
             spk_type13(-64, 2101955, 1, epochs, states, 4)});
  write_daf(dir + "/bench.bc", "DAF/CK", {ck_type3(-64000, 1, ticks, q, av, {ticks.front()})});
  std::ofstream(dir + "/bench.tk")
      << "\\begindata\nFRAME_SC = -64000\nFRAME_-64000_NAME = 'SC'\nFRAME_-64000_CLASS = 3\n"
         "FRAME_-64000_CLASS_ID = -64000\nFRAME_-64000_CENTER = -64\nCK_-64000_SCLK = -64\n"
         "SCLK_DATA_TYPE_64 = ( 1 )\nSCLK01_TIME_SYSTEM_64 = ( 1 )\nSCLK01_N_FIELDS_64 = ( 1 )\n"
         "SCLK01_MODULI_64 = ( 1D12 )\nSCLK01_OFFSETS_64 = ( 0 )\nSCLK01_OUTPUT_DELIM_64 = ( 1 )\n"
         "SCLK_PARTITION_START_64 = ( 0 )\nSCLK_PARTITION_END_64 = ( 1D12 )\n"
         "SCLK01_COEFFICIENTS_64 = ( 0 0 1 )\n";
  KernelSet k;
  k.load(dir + "/bench.tk");
  k.load(dir + "/bench.bsp");
  k.load(dir + "/bench.bc");
  const EphemerisTable eph(table);
  const AttitudeTable atab(att);
  std::printf("setup: %zu SPK 13 states, %zu type 2 records, %zu CK records in %.2f s\n",
              epochs.size(), cheb.size(), ticks.size(), seconds_since(t0));

  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(kEt0 + 1.0, kEt0 + kSpan_s - 1.0);
  std::vector<double> when(kLookups);
  for (double& e : when) e = u(rng);
  std::sort(when.begin(), when.end());  // shots arrive in time order
  double sum = 0.0;
  const SpkSegment& seg13 = k.spk_segments()[1];
  const SpkSegment& seg2 = k.spk_segments()[0];
  const CkSegment& ck = k.ck_segments()[0];
  // Every rate is the best of kRounds interleaved rounds: on a shared, loaded machine the best
  // round is the one least disturbed, for the tables as for the kernels.
  double spk13 = 0, spk2 = 0, seg13_rate = 0, seg2_rate = 0, table_rate = 0, ck3 = 0, ck3_seg = 0,
         atable = 0;
  auto best = [](double* b, double r) { *b = std::max(*b, r); };
  for (int round = 0; round < kRounds; ++round) {
    best(&spk13,
         rate(
             when, [&](double et) { return k.state(-64, 2101955, et).position_m.x(); }, &sum));
    best(&table_rate, rate(
                          when, [&](double et) { return eph.state(et).position_m.x(); }, &sum));
    best(&spk2,
         rate(
             when, [&](double et) { return k.state(2101955, 10, et).position_m.x(); }, &sum));
    best(&seg13_rate, rate(
                          when, [&](double et) { return seg13.state(et)[0]; }, &sum));
    best(&seg2_rate, rate(
                         when, [&](double et) { return seg2.state(et)[0]; }, &sum));
    best(&ck3,
         rate(
             when, [&](double et) { return k.rotation(-64000, 1, et).R_to_from(0, 1); }, &sum));
    best(&atable, rate(
                      when, [&](double et) { return atab.state(et).R_N_from_S(0, 1); }, &sum));
    best(&ck3_seg,
         rate(
             when, [&](double et) { return ck.pointing(et).C_ck_from_base(0, 1); }, &sum));
  }
  fs::remove_all(dir);
  double load_1min = 0.0;
  std::ifstream("/proc/loadavg") >> load_1min;
  std::printf(
      "bench spice: spk13_per_s=%.3g spk2_per_s=%.3g ck3_per_s=%.3g table_state_per_s=%.3g "
      "table_attitude_per_s=%.3g spk_vs_table=%.2f ck_vs_table=%.2f spk13_segment_per_s=%.3g "
      "spk2_segment_per_s=%.3g ck3_segment_per_s=%.3g lookups=%d rounds=%d load_avg_1min=%.1f "
      "checksum=%.6g\n",
      spk13, spk2, ck3, table_rate, atable, std::min(spk13, spk2) / table_rate, ck3 / atable,
      seg13_rate, seg2_rate, ck3_seg, kLookups, kRounds, load_1min, sum);
  return 0;
}
