// The DSK writer (lidar/spice/dsk_writer.hpp) against the toolkit-written test DSK in the shared
// data: the same plates written here give the toolkit's own file record, directory, DLA and DSK
// descriptors and spatial index byte for byte; read back, the plates and vertices are
// bit-identical and the toolkit's dskx02 intercepts are found again; and models built here
// (random, seeded) round-trip in both byte orders and across several segments.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <random>

#include "lidar/errors.hpp"
#include "lidar/spice/dsk.hpp"
#include "lidar/spice/dsk_writer.hpp"
#include "tests/lidar/dsk_intercepts.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

namespace fs = std::filesystem;
using testing::expect_toolkit_intercepts;
using testing::kernel;

std::vector<unsigned char> bytes_of(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

std::string temp_path(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("xcal_dsk_writer_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  return (dir / name).string();
}

// A bumpy UV sphere of radius ~radius_m (metres), seeded.
DskPlateModel random_model(int rings, int sectors, double radius_m, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> bump(-0.02, 0.02);
  DskPlateModel m;
  m.surface_id = 7;
  m.center_id = 2101955;
  m.frame_id = 1502101;
  m.vertices_m.emplace_back(0.0, 0.0, radius_m);
  for (int i = 1; i < rings; ++i) {
    const double lat = M_PI / 2 - M_PI * i / rings;
    for (int j = 0; j < sectors; ++j) {
      const double lon = 2 * M_PI * j / sectors;
      const double r_km = radius_m / 1000.0 * (1.0 + bump(rng));
      // Metres from km, as every DSK vertex read is: those come back bit for bit.
      m.vertices_m.push_back(Eigen::Vector3d(r_km * std::cos(lat) * std::cos(lon),
                                             r_km * std::cos(lat) * std::sin(lon),
                                             r_km * std::sin(lat)) *
                             1000.0);
    }
  }
  m.vertices_m.emplace_back(0.0, 0.0, -radius_m);
  const std::uint32_t south = static_cast<std::uint32_t>(m.vertices_m.size() - 1);
  auto at = [&](int ring, int j) {
    return static_cast<std::uint32_t>(1 + (ring - 1) * sectors + (j % sectors));
  };
  for (int j = 0; j < sectors; ++j) m.plates.push_back({0, at(1, j), at(1, j + 1)});
  for (int i = 1; i + 1 < rings; ++i) {
    for (int j = 0; j < sectors; ++j) {
      m.plates.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.plates.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
  }
  for (int j = 0; j < sectors; ++j)
    m.plates.push_back({at(rings - 1, j), south, at(rings - 1, j + 1)});
  return m;
}

void expect_same_model(const DskPlateModel& a, const DskPlateModel& b) {
  EXPECT_EQ(a.surface_id, b.surface_id);
  EXPECT_EQ(a.center_id, b.center_id);
  EXPECT_EQ(a.frame_id, b.frame_id);
  ASSERT_EQ(a.vertices_m.size(), b.vertices_m.size());
  ASSERT_EQ(a.plates.size(), b.plates.size());
  std::size_t vertex_mismatch = 0, plate_mismatch = 0;
  for (std::size_t v = 0; v < a.vertices_m.size(); ++v)
    vertex_mismatch += a.vertices_m[v] != b.vertices_m[v];  // bit for bit
  for (std::size_t p = 0; p < a.plates.size(); ++p) plate_mismatch += a.plates[p] != b.plates[p];
  EXPECT_EQ(vertex_mismatch, 0u);
  EXPECT_EQ(plate_mismatch, 0u);
}

TEST(SpiceDskWriter, ToolkitDskWrittenBackMatchesItsLayoutAndIndex) {
  XCAL_REQUIRE_SPICE_DATA();
  const std::string original = kernel("xcal_test.bds");
  const std::vector<DskPlateModel> models = read_dsk(original);
  ASSERT_EQ(models.size(), 1u);
  DskWriteOptions options;
  options.internal_name = "xcal test DSK";  // the toolkit file's name, so the records compare
  const std::string copy = temp_path("copy.bds");
  write_dsk(copy, models, options);
  const std::vector<unsigned char> a = bytes_of(original), b = bytes_of(copy);
  ASSERT_EQ(a.size(), b.size());
  // File record (ID word, internal name, record counts, binary format, FTP string) and the
  // directory record: every byte.
  EXPECT_TRUE(std::equal(a.begin(), a.begin() + 2048, b.begin()));
  // The double records: the DSK descriptor (ids, class, type, frame, coordinate system and
  // bounds, coverage) word for word except the minimum radius (the toolkit finds the plates'
  // nearest point its own way: 1e-15 km); then the index doubles and the vertices. These hold
  // the km whose multiple of 1000 is the metres read: the toolkit's own km or, for 2 % of the
  // values, its neighbour (both give the same metres), so one unit in the last place at most.
  auto dp = [](const std::vector<unsigned char>& f, std::size_t word) {
    double v;
    std::memcpy(&v, &f[2048 + 8 * word], 8);
    return v;
  };
  for (std::size_t w = 0; w < 24; ++w) {
    if (w == 20) {
      EXPECT_NEAR(dp(b, w), dp(a, w), 1e-15);
    } else {
      EXPECT_EQ(dp(b, w), dp(a, w)) << "DSK descriptor word " << w;
    }
  }
  const std::size_t dp_records = 241, dp_words = 30760, int_words = 113575;
  std::size_t dp_equal = 0;
  for (std::size_t w = 24; w < dp_words; ++w) {
    const double x = dp(a, w), y = dp(b, w);
    dp_equal += x == y;
    EXPECT_LE(std::abs(y - x), std::abs(std::nextafter(x, 2 * x) - x)) << "double word " << w;
  }
  EXPECT_GT(dp_equal, (dp_words - 24) * 95 / 100);
  // The integer records: DLA header and descriptor, counts, plates, voxel pointers, voxel-plate
  // lists, vertex pointers and coarse grid: every byte in use (the toolkit leaves buffer residue
  // after the last word, this writer zeros), so the spatial index is the toolkit's own.
  const std::size_t int_start = 2048 + dp_records * 1024;
  std::size_t int_mismatch = 0, first_bad = 0;
  for (std::size_t k = int_start; k < int_start + 4 * int_words; ++k) {
    if (a[k] != b[k] && int_mismatch++ == 0) first_bad = (k - int_start) / 4;
  }
  EXPECT_EQ(int_mismatch, 0u) << "first differing integer word " << first_bad;
  fs::remove(copy);
}

TEST(SpiceDskWriter, RewrittenToolkitDskGivesTheSameIntercepts) {
  XCAL_REQUIRE_SPICE_DATA();
  const std::vector<DskPlateModel> models = read_dsk(kernel("xcal_test.bds"));
  const std::string copy = temp_path("intercepts.bds");
  write_dsk(copy, models);
  const std::vector<DskPlateModel> back = read_dsk(copy);
  ASSERT_EQ(back.size(), 1u);
  expect_same_model(models.front(), back.front());
  expect_toolkit_intercepts(back.front());
  fs::remove(copy);
}

TEST(SpiceDskWriter, SegmentsRoundTripBitForBitInBothByteOrders) {
  std::vector<DskPlateModel> segments = {random_model(40, 64, 250.0, 1),
                                         random_model(12, 20, 1500.0, 2)};
  segments[1].surface_id = 8;
  segments[1].frame_id = 10013;
  for (const bool big : {false, true}) {
    DskWriteOptions options;
    options.big_endian = big;
    const std::string path = temp_path(big ? "big.bds" : "little.bds");
    write_dsk(path, segments, options);
    const std::vector<DskPlateModel> back = read_dsk(path);
    ASSERT_EQ(back.size(), 2u);
    for (std::size_t s = 0; s < 2; ++s) {
      expect_same_model(segments[s], back[s]);
      EXPECT_EQ(back[s].segment, static_cast<int>(s));
    }
    // Joined (the shape-model reader's entry): the segments one after the other.
    const DskPlateModel joined = read_dsk_joined(path);
    ASSERT_EQ(joined.plates.size(), segments[0].plates.size() + segments[1].plates.size());
    const std::uint32_t shift = static_cast<std::uint32_t>(segments[0].vertices_m.size());
    std::size_t mismatch = 0;
    for (std::size_t p = 0; p < joined.plates.size(); ++p) {
      const bool first = p < segments[0].plates.size();
      auto q = first ? segments[0].plates[p] : segments[1].plates[p - segments[0].plates.size()];
      if (!first) q = {q[0] + shift, q[1] + shift, q[2] + shift};
      mismatch += joined.plates[p] != q;
    }
    EXPECT_EQ(mismatch, 0u);
    EXPECT_EQ(joined.vertices_m[shift], segments[1].vertices_m[0]);
    EXPECT_EQ(joined.vertices_m.back(), segments[1].vertices_m.back());
    const std::vector<unsigned char> bytes = bytes_of(path);
    EXPECT_EQ(bytes.size() % 1024, 0u);
    EXPECT_EQ(std::string(bytes.begin() + 84, bytes.begin() + 92), big ? "BIG-IEEE" : "LTL-IEEE");
    fs::remove(path);
  }
}

// A model past a segment's limits is cut into segments within both limits that hold the same
// triangles, plate for plate, and write and read back as such.
TEST(SpiceDskWriter, SplitSegmentsKeepEveryTriangleWithinTheLimits) {
  const DskPlateModel m = random_model(30, 40, 500.0, 8);  // 2320 plates, 1162 vertices
  const std::vector<DskPlateModel> parts = split_dsk_segments(m, 700, 300);
  ASSERT_GT(parts.size(), 3u);
  const std::string path = temp_path("split.bds");
  write_dsk(path, parts);
  const std::vector<DskPlateModel> back = read_dsk(path);
  ASSERT_EQ(back.size(), parts.size());
  std::size_t p = 0;
  for (std::size_t s = 0; s < back.size(); ++s) {
    EXPECT_LE(back[s].plates.size(), 700u);
    EXPECT_LE(back[s].vertices_m.size(), 300u);
    for (const auto& q : back[s].plates) {
      ASSERT_LT(p, m.plates.size());
      for (int c = 0; c < 3; ++c)
        EXPECT_EQ(back[s].vertices_m[q[c]], m.vertices_m[m.plates[p][c]]) << "plate " << p;
      ++p;
    }
  }
  EXPECT_EQ(p, m.plates.size());
  fs::remove(path);
}

// Every plate is listed in every voxel its box touches, and nowhere else: checked against a
// direct box test on each voxel of the grid, for a model built here.
TEST(SpiceDskWriter, IndexListsEachPlateInTheVoxelsItsBoxTouches) {
  const DskPlateModel m = random_model(10, 16, 300.0, 3);
  std::vector<Eigen::Vector3d> km;
  for (const auto& v : m.vertices_m) km.push_back(v / 1000.0);
  const DskSpatialIndex index = make_dsk_index(km, m.plates);
  const int cg = index.coarse_scale;
  const auto& n = index.grid_extent;
  ASSERT_EQ(n[0] % cg, 0);
  const double tol = 1e-3 * index.voxel_size_km;
  std::size_t listed = 0, expected = 0;
  for (int iz = 0; iz < n[2]; ++iz) {
    for (int iy = 0; iy < n[1]; ++iy) {
      for (int ix = 0; ix < n[0]; ++ix) {
        const int cid = ix / cg + (n[0] / cg) * (iy / cg + (n[1] / cg) * (iz / cg));
        std::vector<int> plates;
        if (index.coarse_pointers[cid] > 0) {
          const int ptr = index.voxel_pointers[index.coarse_pointers[cid] - 1 + ix % cg +
                                               cg * (iy % cg + cg * (iz % cg))];
          if (ptr > 0) {
            for (int k = 0; k < index.voxel_plates[ptr - 1]; ++k)
              plates.push_back(index.voxel_plates[ptr + k]);
          }
        }
        listed += plates.size();
        const Eigen::Vector3d lo =
            index.voxel_origin_km + index.voxel_size_km * Eigen::Vector3d(ix, iy, iz);
        const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(index.voxel_size_km);
        for (std::size_t p = 0; p < m.plates.size(); ++p) {
          Eigen::Vector3d bmin = km[m.plates[p][0]], bmax = bmin;
          for (int c = 1; c < 3; ++c) {
            bmin = bmin.cwiseMin(km[m.plates[p][c]]);
            bmax = bmax.cwiseMax(km[m.plates[p][c]]);
          }
          bmin.array() -= tol;
          bmax.array() += tol;
          const bool touches =
              (bmin.array() < hi.array()).all() && (bmax.array() >= lo.array()).all();
          if (!touches) continue;
          ++expected;
          EXPECT_NE(std::find(plates.begin(), plates.end(), static_cast<int>(p + 1)), plates.end())
              << "plate " << p + 1 << " voxel " << ix << " " << iy << " " << iz;
        }
      }
    }
  }
  EXPECT_EQ(listed, expected);
  EXPECT_GT(listed, m.plates.size());
}

TEST(SpiceDskWriter, RefusesSegmentsItCannotWrite) {
  DskPlateModel empty;
  EXPECT_THROW(write_dsk(temp_path("empty.bds"), {empty}), std::invalid_argument);
  DskPlateModel bad = random_model(4, 6, 100.0, 4);
  bad.plates[3][1] = static_cast<std::uint32_t>(bad.vertices_m.size());
  try {
    write_dsk(temp_path("bad.bds"), {bad});
    ADD_FAILURE() << "a plate naming no vertex was written";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("plate 4"), std::string::npos) << e.what();
  }
  DskWriteOptions options;
  options.index.fine_scale = 0.0;
  EXPECT_THROW(write_dsk(temp_path("opt.bds"), {random_model(4, 6, 100.0, 5)}, options),
               std::invalid_argument);
  EXPECT_FALSE(fs::exists(temp_path("bad.bds")));
}

// Bad DSKs are refused with the file and the place, from a file and from memory alike (the
// file reader reads straight from disk, the fuzzer's entry from bytes).
TEST(SpiceDskWriter, DamagedFilesAreRefusedNamingFileAndPlace) {
  const std::string good = temp_path("good.bds");
  write_dsk(good, {random_model(20, 32, 400.0, 7)});
  const std::vector<unsigned char> bytes = bytes_of(good);
  const std::vector<DskPlateModel> from_file = read_dsk(good), from_memory = parse_dsk(bytes, good);
  ASSERT_EQ(from_file.size(), 1u);
  ASSERT_EQ(from_memory.size(), 1u);
  expect_same_model(from_file.front(), from_memory.front());
  auto refusal = [&](const std::vector<unsigned char>& damaged, const std::string& name) {
    const std::string path = temp_path(name);
    std::ofstream(path, std::ios::binary)
        .write(reinterpret_cast<const char*>(damaged.data()),
               static_cast<std::streamsize>(damaged.size()));
    std::string file_message, memory_message;
    try {
      read_dsk(path);
    } catch (const InputError& e) {
      file_message = e.what();
    }
    try {
      parse_dsk(damaged, path);
    } catch (const InputError& e) {
      memory_message = e.what();
    }
    fs::remove(path);
    EXPECT_EQ(file_message, memory_message);
    EXPECT_EQ(file_message.rfind(path, 0), 0u) << file_message;
    return file_message;
  };
  // Truncated after the first data record: the directory's clusters run past the end.
  std::vector<unsigned char> cut(bytes.begin(), bytes.begin() + 3 * 1024);
  EXPECT_NE(refusal(cut, "cut.bds").find("truncated"), std::string::npos);
  std::vector<unsigned char> daf = bytes;
  std::memcpy(daf.data(), "DAF/SPK ", 8);
  EXPECT_NE(refusal(daf, "daf.bds").find("not a DAS file"), std::string::npos);
  std::vector<unsigned char> format = bytes;
  std::memcpy(format.data() + 84, "VAX-GFLT", 8);
  EXPECT_NE(refusal(format, "vax.bds").find("VAX-GFLT"), std::string::npos);
  // Plate 5's second corner (integer word 3 + 8 + 10 + 3 * 4 + 2, 1-based) names vertex 0.
  std::vector<unsigned char> plate = bytes;
  const std::size_t int_records_start =
      2048 + 1024 * ((24 + 10 + 3 * from_file.front().vertices_m.size() + 127) / 128);
  const std::int32_t zero = 0;
  std::memcpy(plate.data() + int_records_start + 4 * (3 + 8 + 10 + 3 * 4 + 1), &zero, 4);
  const std::string message = refusal(plate, "plate.bds");
  EXPECT_NE(message.find("plate 5"), std::string::npos) << message;
  fs::remove(good);
}

// Metres that came from km (as every DSK vertex read does) come back exactly; any other metres
// (a float PLY's: not every double is 1000 times a double) within one unit in the last place.
TEST(SpiceDskWriter, KmForMetresReproducesTheMetres) {
  std::mt19937_64 rng(6);
  std::uniform_real_distribution<double> u(-300.0, 300.0);
  std::size_t exact = 0;
  const int n = 200000;
  for (int k = 0; k < n; ++k) {
    const double m = u(rng) * 1000.0;
    exact += km_for_metres(m) * 1000.0 == m;
    const double f = static_cast<double>(static_cast<float>(m));
    const double back = km_for_metres(f) * 1000.0;
    ASSERT_LE(std::abs(back - f), std::abs(std::nextafter(f, 2 * f) - f)) << f;
  }
  EXPECT_EQ(exact, static_cast<std::size_t>(n));
}

}  // namespace
}  // namespace xcal::lidar::spice
