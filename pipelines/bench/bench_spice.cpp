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
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <vector>

#include "dtm/mesh_io.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/spice/daf_writer.hpp"
#include "lidar/spice/dsk_writer.hpp"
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

struct DskLoad {
  double dsk_s = 0.0, ply_s = 0.0, write_dsk_s = 0.0, write_ply_s = 0.0;
  std::size_t plates = 0, segments = 0;
  std::uintmax_t dsk_bytes = 0, ply_bytes = 0;
};

// A bumpy UV sphere of about `plates_wanted` plates (radius ~250 m): rings r, 2r sectors,
// 4 r (r - 1) plates.
xcal::dtm::TriangleMesh uv_sphere(std::int64_t plates_wanted) {
  const int rings =
      std::max(3, static_cast<int>(
                      std::lround(0.5 + std::sqrt(0.25 + static_cast<double>(plates_wanted) / 4))));
  const int sectors = 2 * rings;
  xcal::dtm::TriangleMesh m;
  m.vertices_m.reserve(static_cast<std::size_t>(rings - 1) * sectors + 2);
  m.facets.reserve(static_cast<std::size_t>(2) * sectors * (rings - 1));
  auto radius = [](double lat, double lon) {
    return 250.0 * (1.0 + 0.01 * std::sin(7 * lat) * std::cos(5 * lon) +
                    0.002 * std::sin(41 * lat + 3 * lon));
  };
  m.vertices_m.emplace_back(0.0, 0.0, radius(M_PI / 2, 0.0));
  for (int i = 1; i < rings; ++i) {
    const double lat = M_PI / 2 - M_PI * i / rings;
    for (int j = 0; j < sectors; ++j) {
      const double lon = 2 * M_PI * j / sectors, r = radius(lat, lon);
      m.vertices_m.emplace_back(r * std::cos(lat) * std::cos(lon),
                                r * std::cos(lat) * std::sin(lon), r * std::sin(lat));
    }
  }
  m.vertices_m.emplace_back(0.0, 0.0, -radius(-M_PI / 2, 0.0));
  const std::uint32_t south = static_cast<std::uint32_t>(m.vertices_m.size() - 1);
  auto at = [&](int ring, int j) {
    return static_cast<std::uint32_t>(1 + static_cast<std::int64_t>(ring - 1) * sectors +
                                      (j % sectors));
  };
  for (int j = 0; j < sectors; ++j) m.facets.push_back({0, at(1, j), at(1, j + 1)});
  for (int i = 1; i + 1 < rings; ++i) {
    for (int j = 0; j < sectors; ++j) {
      m.facets.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.facets.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
  }
  for (int j = 0; j < sectors; ++j)
    m.facets.push_back({at(rings - 1, j), south, at(rings - 1, j + 1)});
  return m;
}

DskLoad dsk_against_ply(const std::string& dir, std::int64_t plates_wanted, double* checksum) {
  DskLoad out;
  const std::string dsk = dir + "/shape.bds", ply = dir + "/shape.ply";
  {
    xcal::dtm::TriangleMesh mesh = uv_sphere(plates_wanted);
    out.plates = mesh.facets.size();
    auto t0 = std::chrono::steady_clock::now();
    xcal::dtm::write_ply(ply, mesh);
    out.write_ply_s = seconds_since(t0);
    DskPlateModel model;
    model.surface_id = 1;
    model.center_id = 2101955;
    model.frame_id = 1502101;
    model.vertices_m = std::move(mesh.vertices_m);
    model.plates = std::move(mesh.facets);
    t0 = std::chrono::steady_clock::now();
    const std::vector<DskPlateModel> segments = split_dsk_segments(std::move(model));
    out.segments = segments.size();
    write_dsk(dsk, segments);
    out.write_dsk_s = seconds_since(t0);
  }
  out.dsk_bytes = fs::file_size(dsk);
  out.ply_bytes = fs::file_size(ply);
  out.dsk_s = out.ply_s = 1e300;
  for (int round = 0; round < 3; ++round) {
    auto t0 = std::chrono::steady_clock::now();
    {
      const xcal::dtm::TriangleMesh m = xcal::dtm::read_mesh(dsk, 1.0, /*weld=*/false);
      out.dsk_s = std::min(out.dsk_s, seconds_since(t0));
      *checksum += static_cast<double>(m.facets.size()) + m.vertices_m.back().x();
    }
    t0 = std::chrono::steady_clock::now();
    {
      const xcal::dtm::TriangleMesh m = xcal::dtm::read_mesh(ply, 1.0, /*weld=*/false);
      out.ply_s = std::min(out.ply_s, seconds_since(t0));
      *checksum += static_cast<double>(m.facets.size()) + m.vertices_m.back().x();
    }
  }
  fs::remove(dsk);
  fs::remove(ply);
  return out;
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
  std::int64_t dsk_plates = 40000000;
  if (const char* e = std::getenv("XCAL_BENCH_DSK_PLATES")) dsk_plates = std::atoll(e);
  t0 = std::chrono::steady_clock::now();
  const DskLoad d = dsk_against_ply(dir, dsk_plates, &sum);
  std::printf(
      "dsk: %zu plates in %zu segments: DSK %.2f GB written in %.1f s, PLY %.2f GB in %.1f s; "
      "whole DSK part %.1f s\n",
      d.plates, d.segments, d.dsk_bytes / 1e9, d.write_dsk_s, d.ply_bytes / 1e9, d.write_ply_s,
      seconds_since(t0));
  fs::remove_all(dir);
  double load_1min = 0.0;
  std::ifstream("/proc/loadavg") >> load_1min;
  std::printf(
      "bench spice: spk13_per_s=%.3g spk2_per_s=%.3g ck3_per_s=%.3g table_state_per_s=%.3g "
      "table_attitude_per_s=%.3g spk_vs_table=%.2f ck_vs_table=%.2f spk13_segment_per_s=%.3g "
      "spk2_segment_per_s=%.3g ck3_segment_per_s=%.3g lookups=%d rounds=%d dsk_load_s=%.3f "
      "ply_load_s=%.3f dsk_vs_ply=%.2f dsk_plates=%zu load_avg_1min=%.1f checksum=%.6g\n",
      spk13, spk2, ck3, table_rate, atable, std::min(spk13, spk2) / table_rate, ck3 / atable,
      seg13_rate, seg2_rate, ck3_seg, kLookups, kRounds, d.dsk_s, d.ply_s, d.dsk_s / d.ply_s,
      d.plates, load_1min, sum);
  return 0;
}
