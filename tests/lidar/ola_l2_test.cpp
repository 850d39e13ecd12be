// OLA Level 2: the byte layout against the docs/formats.md table, record and file round trips, the
// shot conversion against the line-of-sight formula, flags, bad values, truncation, multi-file
// scans, the PDS4 label check, garbage bytes and thread-count independence.
#include "lidar/ola_l2.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>

#include "lidar/errors.hpp"
#include "tests/lidar/temp_dir.hpp"

namespace xcal::lidar {
namespace {

namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kLosTol = 1e-15;

using testing::TempDir;

OlaRecord sample_record(std::size_t i, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  OlaRecord r;
  char met[32];
  std::snprintf(met, sizeof met, "1/%010zu.%05zu", 600000000 + i / 10000, i % 10000);
  r.met = met;
  r.met_offset = 1.5e9 + 7.0 * static_cast<double>(i);
  r.utc = "2019-189T12:00:00.000000";
  r.et = 6.1555e8 + 1e-4 * static_cast<double>(i);
  r.scan_ola_time = 1e-4 * static_cast<double>(i);
  r.power_cycle = 3;
  r.laser_selection = 1;
  r.scan_mode = 0;
  r.flag_status = (i % 5 == 0) ? 100 : 0;
  r.range_mm = 700000.0 + 50000.0 * u(rng);
  r.azimuth_mrad = 87.0 * u(rng);
  r.elevation_mrad = 87.0 * u(rng);
  r.intensity_t0 = 900.0 + 10 * u(rng);
  r.intensity_trr = 400.0 + 100 * u(rng);
  r.x_m = 245.0 * u(rng);
  r.y_m = 245.0 * u(rng);
  r.z_m = 245.0 * u(rng);
  r.elongitude_deg = 180 * u(rng);
  r.latitude_deg = 90 * u(rng);
  r.radius_km = 0.245 + 0.01 * u(rng);
  r.scx_m = 900.0 + u(rng);
  r.scy_m = 100.0 * u(rng);
  r.scz_m = 100.0 * u(rng);
  return r;
}

std::vector<OlaRecord> sample_records(std::size_t n, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::vector<OlaRecord> v;
  for (std::size_t i = 0; i < n; ++i) v.push_back(sample_record(i, rng));
  return v;
}

bool same(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

bool same_record(const OlaRecord& a, const OlaRecord& b) {
  return a.met == b.met && a.utc == b.utc && same(a.met_offset, b.met_offset) && same(a.et, b.et) &&
         same(a.scan_ola_time, b.scan_ola_time) && a.power_cycle == b.power_cycle &&
         a.laser_selection == b.laser_selection && a.scan_mode == b.scan_mode &&
         a.flag_status == b.flag_status && same(a.range_mm, b.range_mm) &&
         same(a.azimuth_mrad, b.azimuth_mrad) && same(a.elevation_mrad, b.elevation_mrad) &&
         same(a.intensity_t0, b.intensity_t0) && same(a.intensity_trr, b.intensity_trr) &&
         same(a.x_m, b.x_m) && same(a.y_m, b.y_m) && same(a.z_m, b.z_m) &&
         same(a.elongitude_deg, b.elongitude_deg) && same(a.latitude_deg, b.latitude_deg) &&
         same(a.radius_km, b.radius_km) && same(a.scx_m, b.scx_m) && same(a.scy_m, b.scy_m) &&
         same(a.scz_m, b.scz_m);
}

void write_bytes(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  std::ofstream(path, std::ios::binary)
      .write(reinterpret_cast<const char*>(bytes.data()),
             static_cast<std::streamsize>(bytes.size()));
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::string scan_error(const std::vector<std::string>& paths) {
  try {
    read_ola_scan(paths, InstrumentConfig{});
  } catch (const InputError& e) {
    return e.what();
  }
  return "no error";
}

/// Little-endian double at a 1-based offset, decoded by hand.
double le_double_at(const std::uint8_t* rec, int offset_1based) {
  std::uint64_t u = 0;
  for (int i = 0; i < 8; ++i) u |= std::uint64_t{rec[offset_1based - 1 + i]} << (8 * i);
  double d;
  std::memcpy(&d, &u, 8);
  return d;
}
int le_int16_at(const std::uint8_t* rec, int offset_1based) {
  return static_cast<std::int16_t>(rec[offset_1based - 1] | (rec[offset_1based] << 8));
}

TEST(OlaL2, EncodedBytesSitAtTheSpecOffsets) {
  std::mt19937_64 rng(1);
  OlaRecord r = sample_record(123, rng);
  r.power_cycle = -2;
  r.flag_status = 101;
  std::uint8_t rec[kOlaRecordBytes];
  encode_ola_record(r, rec);
  // Offsets from docs/formats.md (1-based), read back independently of the decoder.
  EXPECT_EQ(std::string(reinterpret_cast<char*>(rec), 18),
            r.met + std::string(18 - r.met.size(), ' '));
  EXPECT_EQ(le_double_at(rec, 19), r.met_offset);
  EXPECT_EQ(std::string(reinterpret_cast<char*>(rec + 26), 24), r.utc);
  EXPECT_EQ(le_double_at(rec, 51), r.et);
  EXPECT_EQ(le_double_at(rec, 59), r.scan_ola_time);
  EXPECT_EQ(le_int16_at(rec, 67), -2);
  EXPECT_EQ(le_int16_at(rec, 69), 1);
  EXPECT_EQ(le_int16_at(rec, 71), 0);
  EXPECT_EQ(le_int16_at(rec, 73), 101);
  const std::pair<int, double> doubles[] = {
      {75, r.range_mm},        {83, r.azimuth_mrad},  {91, r.elevation_mrad}, {99, r.intensity_t0},
      {107, r.intensity_trr},  {115, r.x_m},          {123, r.y_m},           {131, r.z_m},
      {139, r.elongitude_deg}, {147, r.latitude_deg}, {155, r.radius_km},     {163, r.scx_m},
      {171, r.scy_m},          {179, r.scz_m}};
  for (const auto& [offset, value] : doubles) EXPECT_EQ(le_double_at(rec, offset), value) << offset;
  // The layout table agrees with the same offsets and tiles the record exactly.
  int next = 1;
  for (const OlaField& f : ola_l2_layout()) {
    EXPECT_EQ(f.location, next) << f.name;
    next += f.length;
  }
  EXPECT_EQ(next, 187);
  EXPECT_EQ(ola_l2_layout().size(), 23u);
  EXPECT_TRUE(same_record(decode_ola_record(rec), r));
  r.met = std::string(19, '1');
  EXPECT_THROW(encode_ola_record(r, rec), std::invalid_argument);
}

TEST(OlaL2, FileRoundTripGivesIdenticalRecordsAndShots) {
  TempDir dir;
  const auto records = sample_records(1000, 2);
  const std::string path = dir.file("ola_01.dat");
  write_ola_l2(path, records);
  EXPECT_EQ(fs::file_size(path), 1000u * 186u);
  EXPECT_TRUE(fs::exists(dir.file("ola_01.xml")));
  const auto back = read_ola_records(path, 0, 5000);
  ASSERT_EQ(back.size(), 1000u);
  std::size_t differing = 0;
  for (std::size_t i = 0; i < back.size(); ++i) differing += !same_record(back[i], records[i]);
  EXPECT_EQ(differing, 0u);
  const auto middle = read_ola_records(path, 998, 10);
  ASSERT_EQ(middle.size(), 2u);
  EXPECT_TRUE(same_record(middle[1], records[999]));

  InstrumentConfig ola;
  ola.name = "OLA";
  const OlaScan scan = read_ola_scan({path}, ola);
  ASSERT_EQ(scan.shots.size(), 1000u);
  EXPECT_EQ(scan.shots.instrument, "OLA");
  EXPECT_TRUE(scan.warnings.empty());
  ASSERT_EQ(scan.files.size(), 1u);
  EXPECT_TRUE(scan.files[0].label_checked);
  for (std::size_t i = 0; i < 1000; ++i) {
    const OlaRecord& r = records[i];
    ASSERT_EQ(scan.shots.status[i], ShotStatus::kValid) << i;
    EXPECT_EQ(scan.shots.t_emit_tdb_s[i], r.et);
    EXPECT_EQ(scan.shots.range_m[i], r.range_mm * 1e-3);
    const double az = r.azimuth_mrad * 1e-3, el = r.elevation_mrad * 1e-3;
    // docs/conventions.md: u_L = (sin el, -sin az cos el, cos az cos el).
    const Eigen::Vector3d expect(std::sin(el), -std::sin(az) * std::cos(el),
                                 std::cos(az) * std::cos(el));
    EXPECT_LT((scan.shots.los_L[i] - expect).norm(), kLosTol);
    EXPECT_EQ(scan.shots.intensity_dn[i], static_cast<float>(r.intensity_trr));
    EXPECT_EQ(scan.shots.index[i], i);
    EXPECT_EQ(scan.shots.pixel[i], 0u);
    EXPECT_EQ(scan.spot_B_m[i],
              Eigen::Vector3f(static_cast<float>(r.x_m), static_cast<float>(r.y_m),
                              static_cast<float>(r.z_m)));
  }
  // About 63 bytes a shot (ShotTable 51 with a line of sight per shot + the float spot
  // position 12).
  EXPECT_EQ(scan.shots.los_layout(), LosLayout::kPerShot);
  EXPECT_LE(static_cast<double>(scan.memory_bytes()) / 1000.0, 64.0);
}

TEST(OlaL2, FlagsMapToStatuses) {
  TempDir dir;
  auto records = sample_records(12, 3);
  const std::int16_t flags[12] = {0, 1, 100, 101, 2, 102, 3, 103, 4, -1, 200, 99};
  const ShotStatus expect[12] = {
      ShotStatus::kValid,    ShotStatus::kValid,    ShotStatus::kValid,    ShotStatus::kValid,
      ShotStatus::kNoReturn, ShotStatus::kNoReturn, ShotStatus::kMissing,  ShotStatus::kMissing,
      ShotStatus::kBadValue, ShotStatus::kBadValue, ShotStatus::kBadValue, ShotStatus::kBadValue};
  for (int i = 0; i < 12; ++i) records[i].flag_status = flags[i];
  records[4].range_mm = 0.0;  // no-return records carry 0
  write_ola_l2(dir.file("f.dat"), records);
  const OlaScan scan = read_ola_scan({dir.file("f.dat")}, InstrumentConfig{});
  for (int i = 0; i < 12; ++i) EXPECT_EQ(scan.shots.status[i], expect[i]) << "flag " << flags[i];
  EXPECT_TRUE(std::isnan(scan.shots.range_m[4]));
  EXPECT_TRUE(std::isnan(scan.shots.range_m[7]));
  const auto counts = scan.shots.count_by_status();
  EXPECT_EQ(counts[0] + counts[static_cast<std::size_t>(ShotStatus::kNoReturn)] +
                counts[static_cast<std::size_t>(ShotStatus::kMissing)] +
                counts[static_cast<std::size_t>(ShotStatus::kBadValue)],
            12u);
}

TEST(OlaL2, NanNegativeRangesAndBadAnglesAreCountedRejections) {
  TempDir dir;
  auto records = sample_records(10, 4);
  records[1].range_mm = kNaN;
  records[2].range_mm = -5.0;
  records[3].range_mm = 0.0;
  records[4].range_mm = std::numeric_limits<double>::infinity();
  records[5].azimuth_mrad = kNaN;
  records[6].elevation_mrad = -std::numeric_limits<double>::infinity();
  records[7].et = kNaN;  // a record whose epoch is garbage
  write_ola_l2(dir.file("b.dat"), records);
  const OlaScan scan = read_ola_scan({dir.file("b.dat")}, InstrumentConfig{});
  const auto counts = scan.shots.count_by_status();
  EXPECT_EQ(counts[static_cast<std::size_t>(ShotStatus::kBadValue)], 7u);
  EXPECT_EQ(counts[static_cast<std::size_t>(ShotStatus::kValid)], 3u);
  EXPECT_EQ(scan.shots.range_m[2], -5e-3);  // kept as read (converted), for the report
  EXPECT_TRUE(std::isnan(scan.shots.los_L[5].x()));
}

TEST(OlaL2, PartialRecordIsATruncatedShotWithAWarningNamingTheByte) {
  TempDir dir;
  const auto records = sample_records(9, 5);
  const std::string path = dir.file("t.dat");
  write_ola_l2(path, records, /*write_label=*/false);
  { std::ofstream(path, std::ios::binary | std::ios::app).write("garbage", 7); }
  ASSERT_EQ(fs::file_size(path), 186u * 9u + 7u);
  const OlaScan scan = read_ola_scan({path}, InstrumentConfig{});
  ASSERT_EQ(scan.shots.size(), 10u);
  for (int i = 0; i < 9; ++i) EXPECT_EQ(scan.shots.status[i], ShotStatus::kValid);
  EXPECT_EQ(scan.shots.status[9], ShotStatus::kTruncated);
  EXPECT_EQ(scan.shots.index[9], 9u);
  ASSERT_EQ(scan.warnings.size(), 1u);
  EXPECT_NE(scan.warnings[0].find(path), std::string::npos);
  EXPECT_NE(scan.warnings[0].find("at byte 1674 "), std::string::npos) << scan.warnings[0];
  EXPECT_TRUE(scan.files[0].truncated);
  EXPECT_EQ(read_ola_records(path, 0, 100).size(), 9u);
}

TEST(OlaL2, FilesReadInOrderAsOneScanAndEtMustNotDecrease) {
  TempDir dir;
  const auto all = sample_records(30, 6);
  write_ola_l2(dir.file("a.dat"), {all.begin(), all.begin() + 10});
  write_ola_l2(dir.file("b.dat"), {all.begin() + 10, all.begin() + 30});
  const OlaScan scan = read_ola_scan({dir.file("a.dat"), dir.file("b.dat")}, InstrumentConfig{});
  ASSERT_EQ(scan.shots.size(), 30u);
  for (std::size_t i = 0; i < 30; ++i) {
    EXPECT_EQ(scan.shots.index[i], i);
    EXPECT_EQ(scan.shots.t_emit_tdb_s[i], all[i].et);
  }
  EXPECT_EQ(scan.files[1].first_shot, 10u);
  // The wrong order: b's first record is after a's last.
  std::string msg = scan_error({dir.file("b.dat"), dir.file("a.dat")});
  EXPECT_NE(msg.find(dir.file("a.dat") + ":record 0: et"), std::string::npos) << msg;
  EXPECT_NE(msg.find(dir.file("b.dat") + " record 19"), std::string::npos) << msg;
  // Within one file.
  auto records = sample_records(10, 7);
  records[6].et = records[5].et - 1e-3;
  write_ola_l2(dir.file("c.dat"), records);
  msg = scan_error({dir.file("c.dat")});
  EXPECT_NE(msg.find(dir.file("c.dat") + ":record 6: et"), std::string::npos) << msg;
  // Equal epochs are allowed (not decreasing).
  records[6].et = records[5].et;
  write_ola_l2(dir.file("d.dat"), records);
  EXPECT_EQ(scan_error({dir.file("d.dat")}), "no error");
  EXPECT_NE(scan_error({dir.file("absent.dat")}).find("cannot open"), std::string::npos);
}

TEST(OlaL2, WrittenLabelHasTheLayoutAndAVariantLabelPasses) {
  TempDir dir;
  write_ola_l2(dir.file("l.dat"), sample_records(3, 8));
  const std::string label = read_text(dir.file("l.xml"));
  EXPECT_NE(label.find("<record_length unit=\"byte\">186</record_length>"), std::string::npos);
  EXPECT_NE(label.find("<name>intensity_trr</name>"), std::string::npos);
  EXPECT_NE(label.find("<field_location unit=\"byte\">107</field_location>"), std::string::npos);
  EXPECT_NE(label.find("<records>3</records>"), std::string::npos);
  EXPECT_NO_THROW(check_ola_label(dir.file("l.xml")));
  EXPECT_NO_THROW(
      check_ola_label(std::string(XCAL_SOURCE_DIR) + "/fixtures/decoders/ola_label_variant.xml"));
}

TEST(OlaL2, LabelThatDisagreesWithTheLayoutIsAnInputError) {
  TempDir dir;
  write_ola_l2(dir.file("l.dat"), sample_records(3, 9));
  const std::string good = read_text(dir.file("l.xml"));
  struct Case {
    const char* name;
    std::string from, to;
    const char* expect;
  };
  const Case cases[] = {
      {"offset", "<field_location unit=\"byte\">75</field_location>",
       "<field_location unit=\"byte\">76</field_location>",
       ":field range: field_location \"76\", the OLA Level 2 layout has 75"},
      {"name", "<name>range</name>", "<name>range_m</name>",
       ":field range: the label names the field at byte 75 \"range_m\""},
      {"record_length", "<record_length unit=\"byte\">186</record_length>",
       "<record_length unit=\"byte\">188</record_length>",
       ":record_length: is \"188\", the OLA Level 2 layout has 186 bytes"},
      {"missing", "<name>scz</name>", "<name>scz_spare</name>",
       ":field scz: the label names the field at byte 179"},
      {"malformed", "</Record_Binary>", "</Record_Binar>", ":byte "},
  };
  for (const Case& c : cases) {
    std::string text = good;
    const auto at = text.find(c.from);
    ASSERT_NE(at, std::string::npos) << c.name;
    text.replace(at, c.from.size(), c.to);
    std::ofstream(dir.file("l.xml")) << text;
    const std::string msg = scan_error({dir.file("l.dat")});
    EXPECT_NE(msg.find(dir.file("l.xml") + c.expect), std::string::npos) << c.name << ": " << msg;
  }
  // No label at all: nothing to check, the data still reads.
  fs::remove(dir.file("l.xml"));
  EXPECT_EQ(scan_error({dir.file("l.dat")}), "no error");
}

TEST(OlaL2, GarbageBytesNeverCrashAndEveryShotHasAStatus) {
  TempDir dir;
  std::mt19937_64 rng(10);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<std::uint8_t> bytes(186 * (trial * 7) + (trial % 5) * 31);
    for (auto& b : bytes) b = static_cast<std::uint8_t>(rng());
    // Half the trials keep et increasing, so that decoding goes through to the statuses.
    if (trial % 2 == 0) {
      for (std::size_t r = 0; r + 1 <= bytes.size() / 186; ++r) {
        const double et = 6e8 + static_cast<double>(r);
        std::memcpy(&bytes[r * 186 + 50], &et, 8);
      }
    }
    const std::string path = dir.file("g" + std::to_string(trial) + ".dat");
    write_bytes(path, bytes);
    try {
      const OlaScan scan = read_ola_scan({path}, InstrumentConfig{});
      const std::size_t expect = bytes.size() / 186 + (bytes.size() % 186 ? 1 : 0);
      EXPECT_EQ(scan.shots.size(), expect);
      std::size_t counted = 0;
      for (std::size_t c : scan.shots.count_by_status()) counted += c;
      EXPECT_EQ(counted, expect);
      for (std::size_t i = 0; i < scan.shots.size(); ++i) {
        if (scan.shots.status[i] == ShotStatus::kValid) {
          EXPECT_TRUE(std::isfinite(scan.shots.range_m[i]) && scan.shots.range_m[i] > 0);
          EXPECT_NEAR(scan.shots.los_L[i].norm(), 1.0, 1e-12);
        }
      }
    } catch (const InputError& e) {
      EXPECT_EQ(trial % 2, 1) << e.what();  // only a decreasing garbage et may refuse the file
    }
  }
}

TEST(OlaL2, ResultDoesNotDependOnTheThreadCount) {
  TempDir dir;
  write_ola_l2(dir.file("p.dat"), sample_records(70000, 11), false);
  OlaScan one;
  {
    tbb::global_control c(tbb::global_control::max_allowed_parallelism, 1);
    one = read_ola_scan({dir.file("p.dat")}, InstrumentConfig{});
  }
  const OlaScan many = read_ola_scan({dir.file("p.dat")}, InstrumentConfig{});
  ASSERT_EQ(one.shots.size(), many.shots.size());
  EXPECT_EQ(one.shots.t_emit_tdb_s, many.shots.t_emit_tdb_s);
  EXPECT_EQ(one.shots.range_m, many.shots.range_m);
  EXPECT_EQ(one.shots.los_L, many.shots.los_L);
  EXPECT_EQ(one.shots.status, many.shots.status);
}

TEST(OlaL2, EmptyFileIsAnEmptyScan) {
  TempDir dir;
  write_ola_l2(dir.file("e.dat"), {});
  const OlaScan scan = read_ola_scan({dir.file("e.dat")}, InstrumentConfig{});
  EXPECT_EQ(scan.shots.size(), 0u);
  EXPECT_TRUE(scan.warnings.empty());
  EXPECT_NO_THROW(check_ola_label(dir.file("e.xml")));
}

}  // namespace
}  // namespace xcal::lidar
