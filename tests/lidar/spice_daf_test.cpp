// DAF writing and reading in both byte orders (lidar/spice/daf_writer.hpp, daf.hpp) against
// closed forms (Chebyshev series, polynomial trajectories that Hermite and Lagrange windows
// reproduce exactly, a constant-rate rotation), and bad kernels refused with the file and place.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include "lidar/errors.hpp"
#include "lidar/spice/daf.hpp"
#include "lidar/spice/daf_writer.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

namespace fs = std::filesystem;
using State = Eigen::Matrix<double, 6, 1>;

std::string temp_dir() {
  static const std::string dir = [] {
    const fs::path p =
        fs::temp_directory_path() / ("xcal_spice_test_" + std::to_string(::getpid()));
    fs::create_directories(p);
    return p.string();
  }();
  return dir;
}

// A cubic trajectory (km, s from t0): Hermite windows of 4 states and Lagrange windows of 4+
// states reproduce it exactly.
State cubic(double t) {
  State s;
  for (int k = 0; k < 3; ++k) {
    const double a = 0.5 + k, b = 1e-3 * (k + 1), c = -2e-7 * (k - 1), d = 3e-12 * (k + 2);
    s[k] = a + t * (b + t * (c + t * d));
    s[k + 3] = b + t * (2 * c + 3 * d * t);
  }
  return s;
}

void write_test_spk(const std::string& path, bool big) {
  std::vector<double> epochs;
  std::vector<State> states;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> step(40.0, 90.0);
  double t = 0.0;
  for (int k = 0; k < 250; ++k, t += step(rng)) {  // > 100 epochs: a directory entry too
    epochs.push_back(1000.0 + t);
    states.push_back(cubic(t));
  }
  // Type 2: x = T0 + 2 T1 - T2, y = 3 T1, z = 0.5 T3 on [1000, 1000 + 100 k].
  std::vector<std::array<std::vector<double>, 3>> cheb(
      3, {std::vector<double>{1, 2, -1, 0}, {0, 3, 0, 0}, {0, 0, 0, 0.5}});
  write_daf(path, "DAF/SPK",
            {spk_type13(-5, 500, 1, epochs, states, 4), spk_type9(-6, 500, 1, epochs, states, 5),
             spk_type2(-7, 500, 1, 1000.0, 100.0, cheb)},
            big);
}

TEST(SpiceDaf, SegmentsReproduceClosedFormsInBothByteOrders) {
  for (bool big : {false, true}) {
    const std::string path = temp_dir() + (big ? "/big.bsp" : "/little.bsp");
    write_test_spk(path, big);
    const DafFile daf = DafFile::read(path);
    ASSERT_EQ(daf.big_endian(), big);
    ASSERT_EQ(daf.summaries().size(), 3u);
    const SpkSegment s13(daf, daf.summaries()[0]), s9(daf, daf.summaries()[1]),
        s2(daf, daf.summaries()[2]);
    for (double t : {0.0, 33.3, 4000.0, 7777.7}) {
      const State expected = cubic(t);
      const State h = s13.state(1000.0 + t), l = s9.state(1000.0 + t);
      for (int k = 0; k < 3; ++k) {
        EXPECT_NEAR(h[k], expected[k], 1e-12) << t;
        EXPECT_NEAR(h[k + 3], expected[k + 3], 1e-15) << t;
        EXPECT_NEAR(l[k], expected[k], 1e-12) << t;
        EXPECT_NEAR(l[k + 3], expected[k + 3], 1e-15) << t;
      }
    }
    for (double et : {1000.0, 1030.0, 1150.0, 1299.0}) {
      const int rec = std::min(2, static_cast<int>((et - 1000.0) / 100.0));
      const double x = (et - (1050.0 + 100.0 * rec)) / 50.0;  // s in [-1, 1]
      const State st = s2.state(et);
      EXPECT_NEAR(st[0], 1 + 2 * x - (2 * x * x - 1), 1e-14);
      EXPECT_NEAR(st[1], 3 * x, 1e-14);
      EXPECT_NEAR(st[2], 0.5 * (4 * x * x * x - 3 * x), 1e-14);
      EXPECT_NEAR(st[3], (2 - 4 * x) / 50.0, 1e-15);
      EXPECT_NEAR(st[5], 0.5 * (12 * x * x - 3) / 50.0, 1e-15);
    }
  }
}

TEST(SpiceDaf, CkType3InterpolatesConstantRateAndHasGaps) {
  // A rotation about a fixed axis at 1e-3 rad per tick, records every 10 ticks, two intervals.
  const Eigen::Vector3d axis = Eigen::Vector3d(1, 2, 3).normalized();
  const double rate = 1e-3;
  std::vector<double> ticks;
  std::vector<Eigen::Vector4d> q;
  std::vector<Eigen::Vector3d> av;
  for (int k = 0; k <= 30; ++k) {
    if (k == 15) continue;  // gap between record 14 (t = 140) and record 16 (t = 160)
    ticks.push_back(10.0 * k);
    // C-matrix: base -> instrument, the instrument turned by +angle about axis.
    const Eigen::Quaterniond c(Eigen::AngleAxisd(-rate * 10.0 * k, axis));
    q.emplace_back(c.w(), c.x(), c.y(), c.z());
    av.push_back(axis * rate);
  }
  for (bool big : {false, true}) {
    const std::string path = temp_dir() + (big ? "/big.bc" : "/little.bc");
    write_daf(path, "DAF/CK", {ck_type3(-9000, 1, ticks, q, av, {0.0, 160.0})}, big);
    const DafFile daf = DafFile::read(path);
    const CkSegment ck(daf, daf.summaries()[0]);
    for (double t : {0.0, 5.0, 77.7, 140.0, 160.0, 233.3, 300.0}) {
      const CkPointing p = ck.pointing(t);
      ASSERT_TRUE(p.found) << t;
      const Eigen::Matrix3d expected = Eigen::AngleAxisd(-rate * t, axis).toRotationMatrix();
      EXPECT_LT((p.C_ck_from_base - expected).cwiseAbs().maxCoeff(), 1e-14) << t;
      EXPECT_LT((p.av_base_rad_s - axis * rate).norm(), 1e-18);
    }
    EXPECT_FALSE(ck.pointing(150.0).found);  // in the gap: no pointing, never extrapolated
    EXPECT_FALSE(ck.pointing(-1.0).found);
    EXPECT_FALSE(ck.pointing(301.0).found);
  }
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "no InputError";
}

std::vector<unsigned char> bytes_of(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void write_bytes(const std::string& path, const std::vector<unsigned char>& b) {
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), b.size());
}

TEST(SpiceBadKernels, TruncatedDafNamesFileAndPlace) {
  const std::string good = temp_dir() + "/good.bsp", bad = temp_dir() + "/truncated.bsp";
  write_test_spk(good, false);
  std::vector<unsigned char> b = bytes_of(good);
  b.resize(b.size() / 2);
  write_bytes(bad, b);
  const std::string msg = error_of([&] { KernelSet().load(bad); });
  EXPECT_NE(msg.find(bad + ":segment 0 (type 13)"), std::string::npos) << msg;
  EXPECT_NE(msg.find("outside the file"), std::string::npos) << msg;
  b.resize(600);
  write_bytes(bad, b);
  EXPECT_NE(error_of([&] { KernelSet().load(bad); }).find(bad + ":byte 600: truncated"),
            std::string::npos);
}

TEST(SpiceBadKernels, WrongIdWordNamesFile) {
  const std::string good = temp_dir() + "/good2.bsp", bad = temp_dir() + "/wrongid.bsp";
  write_test_spk(good, false);
  std::vector<unsigned char> b = bytes_of(good);
  std::memcpy(b.data(), "DAF/XYZ ", 8);
  write_bytes(bad, b);
  const std::string msg = error_of([&] { KernelSet().load(bad); });
  EXPECT_NE(msg.find(bad + ":byte 0"), std::string::npos) << msg;
  EXPECT_NE(msg.find("DAF/XYZ"), std::string::npos) << msg;
  std::memcpy(b.data(), "NAIF/DAF", 8);
  write_bytes(bad, b);
  EXPECT_NE(error_of([&] { DafFile::read(bad); }).find("is not a DAF"), std::string::npos);
}

TEST(SpiceBadKernels, SummaryPointingPastTheEnd) {
  const std::string good = temp_dir() + "/good3.bsp", bad = temp_dir() + "/pastend.bsp";
  write_test_spk(good, false);
  std::vector<unsigned char> b = bytes_of(good);
  // Segment 1's end address (summary record 2, summary 1, integer 6) far past the end.
  const std::int32_t past = 1 << 28;
  std::memcpy(&b[1024 + 24 + 1 * 40 + 16 + 20], &past, 4);
  write_bytes(bad, b);
  const std::string msg = error_of([&] { KernelSet().load(bad); });
  EXPECT_NE(msg.find(bad + ":segment 1 (type 9)"), std::string::npos) << msg;
  // And an unsupported type named with its segment.
  b = bytes_of(good);
  const std::int32_t type5 = 5;
  std::memcpy(&b[1024 + 24 + 2 * 40 + 16 + 12], &type5, 4);
  write_bytes(bad, b);
  EXPECT_NE(error_of([&] {
              KernelSet().load(bad);
            }).find(bad + ":segment 2 (type 5): SPK segment type 5 of body -7 is not supported"),
            std::string::npos);
}

void write_text(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

TEST(SpiceBadKernels, CkFrameWithoutItsSclk) {
  const std::string fk = temp_dir() + "/nosclk.tf";
  write_text(fk,
             "\\begindata\nFRAME_SC = -9000\nFRAME_-9000_NAME = 'SC'\nFRAME_-9000_CLASS = 3\n"
             "FRAME_-9000_CLASS_ID = -9000\nFRAME_-9000_CENTER = -9\n\\begintext\n");
  KernelSet k;
  k.load(fk);
  const std::string msg = error_of([&] { k.rotation("SC", "J2000", 0.0); });
  EXPECT_NE(msg.find(fk + ":line 3, CK frame SC"), std::string::npos) << msg;
  EXPECT_NE(msg.find("CK_-9000_SCLK"), std::string::npos) << msg;
}

TEST(SpiceBadKernels, TkFrameChainWithACycle) {
  const std::string fk = temp_dir() + "/cycle.tf";
  std::string text = "\\begindata\n";
  for (int id : {-100, -101}) {
    const std::string s = std::to_string(id), other = id == -100 ? "B" : "A";
    text += "FRAME_" + std::string(id == -100 ? "A" : "B") + " = " + s + "\nFRAME_" + s +
            "_NAME = '" + (id == -100 ? "A" : "B") + "'\nFRAME_" + s + "_CLASS = 4\nFRAME_" + s +
            "_CLASS_ID = " + s + "\nFRAME_" + s + "_CENTER = -9\nTKFRAME_" + s + "_RELATIVE = '" +
            other + "'\nTKFRAME_" + s + "_SPEC = 'MATRIX'\nTKFRAME_" + s +
            "_MATRIX = ( 1 0 0 0 1 0 0 0 1 )\n";
  }
  write_text(fk, text);
  KernelSet k;
  k.load(fk);
  const std::string msg = error_of([&] { k.rotation("A", "J2000", 0.0); });
  EXPECT_NE(msg.find(fk + ":line "), std::string::npos) << msg;
  EXPECT_NE(msg.find("loops"), std::string::npos) << msg;
}

TEST(SpiceBadKernels, MetaKernelNamingAMissingFile) {
  const std::string mk = temp_dir() + "/missing.tm";
  write_text(temp_dir() + "/present.tk", "\\begindata\nX = 1\n");
  write_text(mk,
             "KPL/MK\n\\begindata\nPATH_VALUES = ( '.' )\nPATH_SYMBOLS = ( 'K' )\n"
             "KERNELS_TO_LOAD = ( '$K/present.tk'\n  '$K/no_such.bsp' )\n\\begintext\n");
  const std::string msg = error_of([&] { KernelSet().load(mk); });
  EXPECT_NE(msg.find(mk + ":line 5, KERNELS_TO_LOAD entry 2"), std::string::npos) << msg;
  EXPECT_NE(msg.find("no_such.bsp"), std::string::npos) << msg;
}

TEST(SpiceBadKernels, DynamicFrameAndNutationRefusedByName) {
  const std::string fk = temp_dir() + "/dynamic.tf";
  write_text(fk,
             "\\begindata\nFRAME_DYN = -300\nFRAME_-300_NAME = 'DYN'\nFRAME_-300_CLASS = 5\n"
             "FRAME_-300_CLASS_ID = -300\nFRAME_-300_CENTER = 399\n"
             "FRAME_IAU_X = 1900\nFRAME_1900_NAME = 'IAU_X'\nFRAME_1900_CLASS = 2\n"
             "FRAME_1900_CLASS_ID = 900\nFRAME_1900_CENTER = 900\n"
             "BODY900_POLE_RA = ( 1 0 0 )\nBODY900_POLE_DEC = ( 1 0 0 )\nBODY900_PM = ( 1 1 0 )\n"
             "BODY900_NUT_PREC_RA = ( 0.1 )\n");
  KernelSet k;
  k.load(fk);
  const RotationResult r = k.rotation("DYN", "J2000", 0.0);
  EXPECT_EQ(r.status, SpiceStatus::kUnsupported);
  EXPECT_NE(r.message.find("dynamic frame DYN (class 5)"), std::string::npos) << r.message;
  EXPECT_NE(error_of([&] { k.rotation("IAU_X", "J2000", 0.0); }).find("BODY900_NUT_PREC_RA"),
            std::string::npos);
}

}  // namespace
}  // namespace xcal::lidar::spice

namespace xcal::lidar::spice {
namespace {

// The toolkit's little-endian file rewritten big-endian: file record integers, every summary
// record's control words, doubles and integers, every data word; name records as they are.
std::vector<unsigned char> to_big_endian(std::vector<unsigned char> b) {
  auto swap = [&](std::size_t at, int n) { std::reverse(b.begin() + at, b.begin() + at + n); };
  std::int32_t nd, ni, fward;
  std::memcpy(&nd, &b[8], 4);
  std::memcpy(&ni, &b[12], 4);
  std::memcpy(&fward, &b[76], 4);
  for (std::size_t at : {8, 12, 76, 80, 84}) swap(at, 4);
  std::memcpy(&b[88], "BIG-IEEE", 8);
  const int ss = nd + (ni + 1) / 2;
  std::vector<bool> keep(b.size() / 1024, false);  // records not to swap as doubles
  keep[0] = true;
  for (int r = 1; r < fward - 1; ++r) keep[r] = true;  // comment records
  for (int record = fward; record != 0;) {
    const std::size_t base = (record - 1) * 1024;
    double next, count;
    std::memcpy(&next, &b[base], 8);
    std::memcpy(&count, &b[base + 16], 8);
    for (int k = 0; k < 3; ++k) swap(base + 8 * k, 8);
    for (int s = 0; s < static_cast<int>(count); ++s) {
      const std::size_t at = base + 24 + s * ss * 8;
      for (int j = 0; j < nd; ++j) swap(at + 8 * j, 8);
      for (int j = 0; j < ni; ++j) swap(at + 8 * nd + 4 * j, 4);
    }
    keep[record - 1] = keep[record] = true;  // summary and name records
    record = static_cast<int>(next);
  }
  for (std::size_t r = 0; r < keep.size(); ++r)
    if (!keep[r])
      for (int w = 0; w < 128; ++w) swap(r * 1024 + 8 * w, 8);
  return b;
}

TEST(SpiceDaf, ToolkitFilesReadTheSameInBigEndian) {
  XCAL_REQUIRE_SPICE_DATA();
  for (const char* name : {"xcal_test_a.bsp", "xcal_test_b.bsp"}) {
    const std::string big = temp_dir() + "/big_" + name;
    write_bytes(big, to_big_endian(bytes_of(testing::kernel(name))));
    const DafFile a = DafFile::read(testing::kernel(name)), b = DafFile::read(big);
    ASSERT_TRUE(b.big_endian());
    ASSERT_EQ(a.summaries().size(), b.summaries().size());
    for (std::size_t s = 0; s < a.summaries().size(); ++s) {
      const SpkSegment sa(a, a.summaries()[s]), sb(b, b.summaries()[s]);
      EXPECT_EQ(sa.type(), sb.type());
      EXPECT_EQ(b.summaries()[s].name, a.summaries()[s].name);
      for (double f : {0.0, 0.25, 0.5, 0.99}) {
        const double et = sa.start_et() + f * (sa.end_et() - sa.start_et());
        EXPECT_EQ(sa.state(et), sb.state(et)) << name << " segment " << s;
      }
    }
  }
}

}  // namespace
}  // namespace xcal::lidar::spice
