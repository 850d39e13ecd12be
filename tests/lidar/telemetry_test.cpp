// Flash telemetry: CSV round trip and fixture, every reading error with its physical line, the
// running-mean filter against a hand computation and brute force, the telemetry line of sight
// and the check against frames.
#include "lidar/telemetry.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>

#include "lidar/errors.hpp"

namespace xcal::lidar {
namespace {

namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr float kNaNf = std::numeric_limits<float>::quiet_NaN();

class TempDir {
 public:
  TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = fs::temp_directory_path() /
            ("xcal_telemetry_" + std::string(info->name()) + "_" + std::to_string(::getpid()));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  std::string write(const std::string& name, const std::string& text) const {
    const std::string p = (path_ / name).string();
    std::ofstream(p) << text;
    return p;
  }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  fs::path path_;
};

bool same(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

std::string error_of(const std::string& path) {
  try {
    read_telemetry_csv(path);
  } catch (const InputError& e) {
    return e.what();
  }
  return "no error";
}

FlashFrames small_frames(std::size_t n, unsigned seed) {
  std::mt19937 rng(seed);
  FlashFrames f;
  f.instrument = "GNC-2";
  f.height = 8;
  f.width = 8;
  for (std::size_t k = 0; k < n; ++k) {
    f.t_emit_tdb_s.push_back(6.3e8 + 0.1 * static_cast<double>(k));
    f.window_origin_px.push_back({40 + static_cast<int>(k), 50});
    f.gain.push_back(1);
    f.doe_mode.push_back(2);
    for (int p = 0; p < 64; ++p) {
      const bool ret = (rng() % 3) != 0 && k != 4;  // frame 4 has no return at all
      f.range_m.push_back(ret ? 650.0f + static_cast<float>(rng() % 1000) * 0.01f : kNaNf);
      f.intensity_dn.push_back(static_cast<std::uint16_t>(rng() % 1400));
    }
  }
  return f;
}

TEST(Telemetry, RoundTripIsExactIncludingNaN) {
  TempDir dir;
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> r(600.0, 800.0);
  std::vector<TelemetryRow> rows;
  double t = 6.2e8 + 0.123456789;
  for (int k = 0; k < 200; ++k) {
    t += 0.1 + 1e-9 * k;
    rows.push_back({t, k % 17 == 3 ? kNaN : r(rng), k % 29 == 0 ? kNaN : r(rng)});
  }
  const std::string path = dir.file("t.csv");
  write_telemetry_csv(path, rows);
  const auto back = read_telemetry_csv(path);
  ASSERT_EQ(back.size(), rows.size());
  std::size_t differing = 0;
  for (std::size_t k = 0; k < rows.size(); ++k) {
    if (back[k].t_emit_tdb_s != rows[k].t_emit_tdb_s ||
        !same(back[k].range_unfiltered_m, rows[k].range_unfiltered_m) ||
        !same(back[k].range_filtered_m, rows[k].range_filtered_m)) {
      ++differing;
    }
  }
  EXPECT_EQ(differing, 0u);
}

TEST(Telemetry, FixtureWithCommentsCrlfAndEmptyFieldsReads) {
  const std::string path = std::string(XCAL_SOURCE_DIR) + "/fixtures/decoders/telemetry_small.csv";
  const auto rows = read_telemetry_csv(path);
  ASSERT_EQ(rows.size(), 4u);
  EXPECT_EQ(rows[0].t_emit_tdb_s, 620000000.0);
  EXPECT_EQ(rows[0].range_unfiltered_m, 700.25);
  EXPECT_TRUE(std::isnan(rows[1].range_unfiltered_m));
  EXPECT_EQ(rows[1].range_filtered_m, 700.25);
  EXPECT_TRUE(std::isnan(rows[2].range_unfiltered_m));
  EXPECT_EQ(rows[2].range_filtered_m, 700.25);
  EXPECT_EQ(rows[3].range_unfiltered_m, 701.5);
  EXPECT_EQ(rows[3].range_filtered_m, 700.875);
  // The fixture's filtered column is the running mean of its un-filtered column.
  const auto filtered = filtered_channel({rows[0].range_unfiltered_m, rows[1].range_unfiltered_m,
                                          rows[2].range_unfiltered_m, rows[3].range_unfiltered_m});
  for (std::size_t k = 0; k < 4; ++k) EXPECT_TRUE(same(filtered[k], rows[k].range_filtered_m));
}

TEST(Telemetry, ErrorsNameTheFileAndPhysicalLine) {
  TempDir dir;
  const std::string head = "# comment\n\nt_emit_tdb_s,range_unfiltered_m,range_filtered_m\n";
  struct Case {
    const char* name;
    std::string text;
    const char* expect;
  };
  const Case cases[] = {
      {"nonnumber", head + "1.0,700,700\n2.0,70O.5,700\n", ":line 5: column range_unfiltered_m"},
      {"trailing", head + "1.0,700,700\n2.0,700.5x,700\n", ":line 5: column range_unfiltered_m"},
      {"columns", head + "1.0,700,700\n#c\n2.0,700\n", ":line 6: 2 columns, expected 3"},
      {"extra", head + "1.0,700,700,1\n", ":line 4: 4 columns"},
      {"time_equal", head + "1.0,700,700\n1.0,700,700\n", ":line 5: t_emit_tdb_s 1 does not"},
      {"time_back", head + "1.0,700,700\n0.5,700,700\n", ":line 5: t_emit_tdb_s 0.5"},
      {"time_empty", head + ",700,700\n", ":line 4: column t_emit_tdb_s"},
      {"time_nan", head + "nan,700,700\n", ":line 4: column t_emit_tdb_s"},
      {"range_inf", head + "1.0,inf,700\n", ":line 4: column range_unfiltered_m"},
      {"header", "# c\nt,range_unfiltered_m,range_filtered_m\n", ":line 2: header is"},
      {"no_header", "# only comments\n", ":line 1: no header line"},
  };
  for (const Case& c : cases) {
    const std::string path = dir.write(std::string(c.name) + ".csv", c.text);
    const std::string msg = error_of(path);
    EXPECT_NE(msg.find(path + c.expect), std::string::npos) << c.name << ": " << msg;
  }
  EXPECT_NE(error_of(dir.file("absent.csv")).find("cannot open"), std::string::npos);
  // A byte-order mark before the header is tolerated.
  const std::string bom = dir.write("bom.csv", "\xEF\xBB\xBF" + head.substr(11) + "1.0,700,nan\n");
  EXPECT_EQ(error_of(bom), "no error");
}

TEST(Telemetry, FilteredChannelIsTheTrailingMeanSkippingNaN) {
  const std::vector<double> x = {1.0, 3.0, kNaN, 8.0, kNaN, kNaN, kNaN, 2.0};
  const std::vector<double> f = filtered_channel(x, 3);
  // Windows of 3 (this frame and the 2 before), NaNs skipped, first frames average what exists.
  const std::vector<double> expect = {1.0, 2.0, 2.0, 5.5, 8.0, 8.0, kNaN, 2.0};
  ASSERT_EQ(f.size(), expect.size());
  for (std::size_t k = 0; k < f.size(); ++k) EXPECT_TRUE(same(f[k], expect[k])) << k;
  EXPECT_THROW(filtered_channel(x, 0), std::invalid_argument);
  EXPECT_TRUE(filtered_channel({}, 10).empty());
  // n = 1 is the identity.
  const auto id = filtered_channel(x, 1);
  for (std::size_t k = 0; k < x.size(); ++k) EXPECT_TRUE(same(id[k], x[k]));
}

TEST(Telemetry, FilteredChannelOfTenMatchesBruteForce) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> r(600.0, 800.0);
  std::vector<double> x(300);
  for (std::size_t k = 0; k < x.size(); ++k) x[k] = (rng() % 5 == 0) ? kNaN : r(rng);
  const auto f = filtered_channel(x);
  constexpr double kTol = 1e-12;  // metres; sums of ten ~700 m values
  for (std::size_t k = 0; k < x.size(); ++k) {
    double sum = 0;
    int n = 0;
    for (std::size_t j = (k >= 9 ? k - 9 : 0); j <= k; ++j) {
      if (!std::isnan(x[j])) {
        sum += x[j];
        ++n;
      }
    }
    if (n == 0) {
      EXPECT_TRUE(std::isnan(f[k]));
    } else {
      EXPECT_NEAR(f[k], sum / n, kTol) << k;
    }
  }
}

TEST(Telemetry, LineOfSightIsTheWindowCentre) {
  FlashFrames f = small_frames(3, 1);
  f.window_origin_px[2] = {-3, 100};
  InstrumentConfig gnc;
  gnc.principal_point_px = {63.5, 63.5};
  gnc.ifov_rad = 0.818e-3;
  constexpr double kTol = 1e-15;
  for (std::size_t k = 0; k < 3; ++k) {
    const double u = f.window_origin_px[k][0] + 3.5;  // (W - 1) / 2 for W = 8
    const double v = f.window_origin_px[k][1] + 3.5;
    const Eigen::Vector3d expect =
        Eigen::Vector3d(std::tan((u - 63.5) * 0.818e-3), std::tan((v - 63.5) * 0.818e-3), 1.0)
            .normalized();
    EXPECT_LT((telemetry_los_L(f, k, gnc) - expect).norm(), kTol);
  }
  // A 32x32 window at origin (48, 48) is centred on the principal point: the boresight.
  FlashFrames centred = small_frames(1, 2);
  centred.height = centred.width = 32;
  centred.window_origin_px = {{48, 48}};
  EXPECT_LT((telemetry_los_L(centred, 0, gnc) - Eigen::Vector3d::UnitZ()).norm(), kTol);
  EXPECT_THROW(telemetry_los_L(f, 3, gnc), std::out_of_range);
}

TEST(Telemetry, CheckAgreesWithItsOwnFramesAndFindsEachDisagreement) {
  const FlashFrames f = small_frames(30, 3);
  std::vector<TelemetryRow> rows = telemetry_from_frames(f, 500.0);
  ASSERT_TRUE(std::isnan(rows[4].range_unfiltered_m));
  TelemetryCheck c = check_telemetry(f, rows, 500.0);
  EXPECT_TRUE(c.ok) << c.message;
  EXPECT_EQ(c.compared, 30u);
  EXPECT_EQ(c.mismatched, 0u);
  EXPECT_EQ(c.max_abs_diff_m, 0.0);

  // Through the CSV (17 digits) it still agrees exactly.
  TempDir dir;
  write_telemetry_csv(dir.file("t.csv"), rows);
  c = check_telemetry(f, read_telemetry_csv(dir.file("t.csv")), 500.0);
  EXPECT_TRUE(c.ok) << c.message;
  EXPECT_EQ(c.max_abs_diff_m, 0.0);

  std::vector<TelemetryRow> bad = rows;
  bad[7].range_unfiltered_m += 0.01;
  bad[9].range_unfiltered_m += 0.0005;  // within the 1 mm tolerance
  bad[4].range_unfiltered_m = 700.0;    // a value where the frames have no return
  bad[12].t_emit_tdb_s += 1e-3;
  c = check_telemetry(f, bad, 500.0);
  EXPECT_FALSE(c.ok);
  EXPECT_EQ(c.mismatched, 2u);
  EXPECT_EQ(c.epoch_mismatches, 1u);
  EXPECT_NEAR(c.max_abs_diff_m, 0.01, 1e-9);
  EXPECT_NE(c.message.find("row 4"), std::string::npos) << c.message;

  // A different threshold gives a different channel: the check notices.
  c = check_telemetry(f, rows, 900.0);
  EXPECT_FALSE(c.ok);
  EXPECT_GT(c.mismatched, 20u);

  rows.pop_back();
  c = check_telemetry(f, rows, 500.0);
  EXPECT_FALSE(c.ok);
  EXPECT_EQ(c.compared, 29u);
  EXPECT_NE(c.message.find("29 telemetry rows for 30 frames"), std::string::npos);
}

}  // namespace
}  // namespace xcal::lidar
