// Flash frames: HDF5 round trips, h5py-style layouts written here with the raw HDF5 C API,
// every bad-input case of docs/formats.md, lines of sight, the un-filtered channel and spots.
#include "lidar/flash_frames.hpp"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"
#include "tests/lidar/temp_dir.hpp"

namespace xcal::lidar {
namespace {

namespace fs = std::filesystem;
constexpr float kNaNf = std::numeric_limits<float>::quiet_NaN();
constexpr double kLosTol = 1e-15;  // unit vectors: a few ulps

using testing::TempDir;

/// Seeded frames with returns on a sub-grid, a few NaNs, a moving window origin.
FlashFrames make_frames(std::size_t n, int h, int w, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> range(640.0f, 740.0f);
  std::uniform_int_distribution<int> intensity(0, 1400);
  FlashFrames f;
  f.instrument = "GNC-1";
  f.height = h;
  f.width = w;
  for (std::size_t k = 0; k < n; ++k) {
    f.t_emit_tdb_s.push_back(6.2e8 + 0.1 * static_cast<double>(k));
    f.window_origin_px.push_back({48 + static_cast<int>(k % 3), 40 - static_cast<int>(k % 2)});
    f.gain.push_back(static_cast<std::int16_t>(k % 7 - 3));
    f.doe_mode.push_back(static_cast<std::uint8_t>(k % 3));
    for (int p = 0; p < h * w; ++p) {
      const bool ret = (rng() % 4) != 0;
      f.range_m.push_back(ret ? range(rng) : kNaNf);
      f.intensity_dn.push_back(static_cast<std::uint16_t>(ret ? intensity(rng) : 0));
    }
  }
  return f;
}

bool same_float(float a, float b) {
  return (std::isnan(a) && std::isnan(b)) || std::memcmp(&a, &b, sizeof a) == 0;
}

void expect_same_frames(const FlashFrames& a, const FlashFrames& b) {
  EXPECT_EQ(a.instrument, b.instrument);
  EXPECT_EQ(a.height, b.height);
  EXPECT_EQ(a.width, b.width);
  EXPECT_EQ(a.t_emit_tdb_s, b.t_emit_tdb_s);
  ASSERT_EQ(a.range_m.size(), b.range_m.size());
  std::size_t differing = 0;
  for (std::size_t i = 0; i < a.range_m.size(); ++i) {
    if (!same_float(a.range_m[i], b.range_m[i])) ++differing;
  }
  EXPECT_EQ(differing, 0u);
  EXPECT_EQ(a.intensity_dn, b.intensity_dn);
  EXPECT_EQ(a.window_origin_px, b.window_origin_px);
  EXPECT_EQ(a.gain, b.gain);
  EXPECT_EQ(a.doe_mode, b.doe_mode);
}

// --- a raw HDF5 writer with the variations other tools (h5py, MATLAB, C) produce ----------

struct Variation {
  bool vlen_strings = false;          ///< h5py's default for Python str
  bool space_padded_strings = false;  ///< Fortran-style fixed strings
  hid_t version_type = H5T_STD_I32LE;
  std::int64_t version = 1;
  std::string format = "xcal-flash-frames";
  bool chunked = false;
  int deflate = 0;
  hid_t range_type = H5T_IEEE_F32LE;
  hid_t time_type = H5T_IEEE_F64LE;
  hid_t intensity_type = H5T_STD_U16LE;
  hid_t origin_type = H5T_STD_I32LE;
  hid_t small_int_type = 0;     ///< 0: the spec's types for gain (int16) and doe_mode (uint8)
  std::string skip_dataset;     ///< leave this dataset out
  std::string reshape_dataset;  ///< write this dataset with `reshape_dims`
  std::vector<hsize_t> reshape_dims;
};

void put_string_attr(hid_t file, const char* name, const std::string& value, const Variation& v) {
  hid_t type = H5Tcopy(H5T_C_S1);
  hid_t space = H5Screate(H5S_SCALAR);
  hid_t attr;
  if (v.vlen_strings) {
    H5Tset_size(type, H5T_VARIABLE);
    H5Tset_cset(type, H5T_CSET_UTF8);
    attr = H5Acreate2(file, name, type, space, H5P_DEFAULT, H5P_DEFAULT);
    const char* p = value.c_str();
    H5Awrite(attr, type, &p);
  } else if (v.space_padded_strings) {
    std::string padded = value + std::string(8, ' ');
    H5Tset_size(type, padded.size());
    H5Tset_strpad(type, H5T_STR_SPACEPAD);
    attr = H5Acreate2(file, name, type, space, H5P_DEFAULT, H5P_DEFAULT);
    H5Awrite(attr, type, padded.c_str());
  } else {
    H5Tset_size(type, value.size() + 5);
    H5Tset_strpad(type, H5T_STR_NULLPAD);
    attr = H5Acreate2(file, name, type, space, H5P_DEFAULT, H5P_DEFAULT);
    std::string buf = value + std::string(5, '\0');
    H5Awrite(attr, type, buf.data());
  }
  H5Aclose(attr);
  H5Sclose(space);
  H5Tclose(type);
}

void put_dataset(hid_t file, const std::string& name, hid_t file_type, hid_t mem_type,
                 std::vector<hsize_t> dims, const void* data, const Variation& v) {
  if (name == v.skip_dataset) return;
  if (name == v.reshape_dataset) dims = v.reshape_dims;
  hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
  if (v.chunked) {
    std::vector<hsize_t> chunk = dims;
    chunk[0] = std::max<hsize_t>(1, std::min<hsize_t>(dims[0], 3));
    H5Pset_chunk(dcpl, static_cast<int>(dims.size()), chunk.data());
    if (v.deflate > 0) H5Pset_deflate(dcpl, static_cast<unsigned>(v.deflate));
  }
  hid_t space = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
  hid_t ds = H5Dcreate2(file, name.c_str(), file_type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  if (name != v.reshape_dataset) H5Dwrite(ds, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data);
  H5Dclose(ds);
  H5Sclose(space);
  H5Pclose(dcpl);
}

void write_variation(const std::string& path, const FlashFrames& f, const Variation& v) {
  hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  put_string_attr(file, "format", v.format, v);
  {
    hid_t space = H5Screate(H5S_SCALAR);
    hid_t attr = H5Acreate2(file, "version", v.version_type, space, H5P_DEFAULT, H5P_DEFAULT);
    H5Awrite(attr, H5T_NATIVE_INT64, &v.version);
    H5Aclose(attr);
    H5Sclose(space);
  }
  put_string_attr(file, "instrument", f.instrument, v);
  const hsize_t n = f.num_frames(), h = f.height, w = f.width;
  std::vector<std::int32_t> origin;
  for (const auto& o : f.window_origin_px) {
    origin.push_back(o[0]);
    origin.push_back(o[1]);
  }
  put_dataset(file, "t_emit_tdb_s", v.time_type, H5T_NATIVE_DOUBLE, {n}, f.t_emit_tdb_s.data(), v);
  put_dataset(file, "range_m", v.range_type, H5T_NATIVE_FLOAT, {n, h, w}, f.range_m.data(), v);
  put_dataset(file, "intensity_dn", v.intensity_type, H5T_NATIVE_UINT16, {n, h, w},
              f.intensity_dn.data(), v);
  put_dataset(file, "window_origin_px", v.origin_type, H5T_NATIVE_INT32, {n, 2}, origin.data(), v);
  put_dataset(file, "gain", v.small_int_type ? v.small_int_type : H5T_STD_I16LE, H5T_NATIVE_INT16,
              {n}, f.gain.data(), v);
  put_dataset(file, "doe_mode", v.small_int_type ? v.small_int_type : H5T_STD_U8LE,
              H5T_NATIVE_UINT8, {n}, f.doe_mode.data(), v);
  H5Fclose(file);
}

std::string error_of(const std::string& path) {
  try {
    read_flash_frames(path);
  } catch (const InputError& e) {
    return e.what();
  }
  return "no error";
}

// --- round trips ----------------------------------------------------------------------------

TEST(FlashFrames, RoundTripIsIdenticalWithAndWithoutCompression) {
  TempDir dir;
  const FlashFrames frames = make_frames(25, 32, 32, 7);
  for (int level : {0, 1, 4, 9}) {
    const std::string path = dir.file("frames_" + std::to_string(level) + ".h5");
    write_flash_frames(path, frames, level);
    SCOPED_TRACE("deflate " + std::to_string(level));
    expect_same_frames(read_flash_frames(path), frames);
  }
  EXPECT_FALSE(fs::exists(dir.file("frames_4.h5") + ".tmp-" + std::to_string(::getpid())));
}

TEST(FlashFrames, FilesOfOneScanMergeInEpochOrderWhateverTheirListOrder) {
  TempDir dir;
  const FlashFrames whole = make_frames(30, 32, 32, 21);
  const std::vector<FlashFrames> parts = {frames_subset(whole, 20, 30), frames_subset(whole, 0, 8),
                                          frames_subset(whole, 8, 20)};
  std::vector<FlashFrames> read;
  std::vector<std::string> paths;
  for (std::size_t k = 0; k < parts.size(); ++k) {
    paths.push_back(dir.file("part" + std::to_string(k) + ".h5"));
    write_flash_frames(paths.back(), parts[k], 1);
    read.push_back(read_flash_frames(paths.back()));
  }
  expect_same_frames(merge_flash_frames(read, paths), whole);
}

TEST(FlashFrames, MergeRefusesOverlapAndOtherInstrumentsAndSaysMixedSizesAreUnsupported) {
  const FlashFrames whole = make_frames(20, 32, 32, 22);
  const std::vector<std::string> paths = {"a.h5", "b.h5"};
  try {
    merge_flash_frames({frames_subset(whole, 0, 12), frames_subset(whole, 11, 20)}, paths);
    FAIL() << "overlap accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.path(), "b.h5");
    EXPECT_EQ(e.where(), "dataset /t_emit_tdb_s");
    EXPECT_NE(std::string(e.what()).find("overlaps in time with a.h5"), std::string::npos);
  }
  FlashFrames other = frames_subset(whole, 10, 20);
  other.instrument = "GNC-2";
  try {
    merge_flash_frames({frames_subset(whole, 0, 10), other}, paths);
    FAIL() << "two instruments accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.path(), "b.h5");
    EXPECT_EQ(e.where(), "attribute instrument");
  }
  FlashFrames full = make_frames(3, 64, 64, 23);
  for (double& t : full.t_emit_tdb_s) t += 100.0;
  EXPECT_THROW(merge_flash_frames({frames_subset(whole, 0, 10), full}, paths), UnsupportedInput);
  EXPECT_THROW(frames_subset(whole, 5, 21), std::out_of_range);
}

TEST(FlashFrames, RoundTripGivesIdenticalShots) {
  TempDir dir;
  const FlashFrames frames = make_frames(12, 32, 32, 11);
  const std::string path = dir.file("f.h5");
  write_flash_frames(path, frames);
  InstrumentConfig gnc;
  gnc.name = "GNC-1";
  gnc.kind = InstrumentKind::kFlash;
  const ShotTable a = flash_to_shots(frames, gnc);
  const ShotTable b = flash_to_shots(read_flash_frames(path), gnc);
  ASSERT_EQ(a.size(), 12u * 32u * 32u);
  ASSERT_EQ(a.size(), b.size());
  std::size_t differing = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const bool same_range =
        (std::isnan(a.range_m[i]) && std::isnan(b.range_m[i])) || a.range_m[i] == b.range_m[i];
    if (!same_range || a.t_emit_tdb_s[i] != b.t_emit_tdb_s[i] || a.los(i) != b.los(i) ||
        a.intensity_dn[i] != b.intensity_dn[i] || a.index[i] != b.index[i] ||
        a.pixel[i] != b.pixel[i] || a.status[i] != b.status[i]) {
      ++differing;
    }
  }
  EXPECT_EQ(differing, 0u);
}

TEST(FlashFrames, EmptyScanRoundTrips) {
  TempDir dir;
  FlashFrames empty;
  empty.instrument = "GNC-2";
  write_flash_frames(dir.file("e.h5"), empty, 4);
  const FlashFrames back = read_flash_frames(dir.file("e.h5"));
  EXPECT_EQ(back.num_frames(), 0u);
  EXPECT_EQ(back.instrument, "GNC-2");
  EXPECT_EQ(back.height, 32);
}

TEST(FlashFrames, H5pyLikeVariationsReadTheSame) {
  TempDir dir;
  const FlashFrames frames = make_frames(7, 32, 32, 3);
  std::vector<std::pair<std::string, Variation>> variations;
  Variation v;
  v.vlen_strings = true;           // h5py: attrs['format'] = 'xcal-flash-frames'
  v.version_type = H5T_STD_I64LE;  // h5py: attrs['version'] = 1 (numpy int64)
  variations.push_back({"vlen_int64_contiguous", v});
  v = Variation{};
  v.version_type = H5T_STD_U8LE;
  v.chunked = true;
  v.deflate = 6;  // deflate without shuffle
  variations.push_back({"fixed_nullpad_uint8_deflate", v});
  v = Variation{};
  v.space_padded_strings = true;
  v.version_type = H5T_STD_I16BE;  // big-endian storage, converted by HDF5
  v.chunked = true;
  variations.push_back({"spacepad_int16be_chunked", v});
  v = Variation{};
  v.vlen_strings = true;
  v.version_type = H5T_STD_U64LE;
  v.range_type = H5T_IEEE_F64LE;  // numpy float64 ranges
  v.intensity_type = H5T_STD_I32LE;
  v.origin_type = H5T_STD_I64LE;
  v.small_int_type = H5T_STD_I64LE;
  v.chunked = true;
  v.deflate = 1;
  variations.push_back({"wide_types", v});
  for (const auto& [name, variation] : variations) {
    SCOPED_TRACE(name);
    const std::string path = dir.file(name + ".h5");
    write_variation(path, frames, variation);
    expect_same_frames(read_flash_frames(path), frames);
  }
}

// --- bad input --------------------------------------------------------------------------------

TEST(FlashFrames, TruncatedFileIsAnInputErrorNamingTheFile) {
  TempDir dir;
  const std::string path = dir.file("t.h5");
  write_flash_frames(path, make_frames(40, 32, 32, 1), 0);
  const auto size = fs::file_size(path);
  for (double fraction : {0.9, 0.5, 0.01}) {
    fs::copy_file(path, dir.file("cut.h5"), fs::copy_options::overwrite_existing);
    fs::resize_file(dir.file("cut.h5"), static_cast<std::uintmax_t>(size * fraction));
    const std::string msg = error_of(dir.file("cut.h5"));
    SCOPED_TRACE(msg);
    EXPECT_NE(msg.find(dir.file("cut.h5")), std::string::npos);
    EXPECT_NE(msg, "no error");
  }
}

TEST(FlashFrames, NonHdf5FileIsAnInputError) {
  TempDir dir;
  const std::string path = dir.file("text.h5");
  std::ofstream(path) << "t_emit_tdb_s,range_unfiltered_m\n1,2\n";
  EXPECT_NE(error_of(path).find("not an HDF5 file"), std::string::npos) << error_of(path);
  EXPECT_NE(error_of(dir.file("absent.h5")).find("no such file"), std::string::npos);
}

TEST(FlashFrames, MissingDatasetIsNamed) {
  TempDir dir;
  const FlashFrames frames = make_frames(4, 32, 32, 2);
  for (const char* name :
       {"t_emit_tdb_s", "range_m", "intensity_dn", "window_origin_px", "gain", "doe_mode"}) {
    Variation v;
    v.skip_dataset = name;
    const std::string path = dir.file(std::string("missing_") + name + ".h5");
    write_variation(path, frames, v);
    const std::string msg = error_of(path);
    EXPECT_NE(msg.find(std::string("dataset /") + name + ": missing dataset"), std::string::npos)
        << msg;
  }
}

TEST(FlashFrames, ShapeMismatchAndWrongRankAreNamed) {
  TempDir dir;
  const FlashFrames frames = make_frames(4, 32, 32, 2);
  struct Case {
    const char* dataset;
    std::vector<hsize_t> dims;
    const char* expect;
  };
  const Case cases[] = {
      {"intensity_dn", {4, 32, 31}, "dataset /intensity_dn: shape (4 x 32 x 31), expected"},
      {"range_m", {5, 32, 32}, "dataset /range_m: shape (5 x 32 x 32) does not match 4 frames"},
      {"range_m", {4, 1024}, "dataset /range_m: rank 2, expected 3"},
      {"window_origin_px", {4, 3}, "dataset /window_origin_px: shape (4 x 3)"},
      {"gain", {3}, "dataset /gain: shape (3)"},
      {"doe_mode", {4, 1}, "dataset /doe_mode: rank 2, expected 1"},
  };
  int i = 0;
  for (const Case& c : cases) {
    Variation v;
    v.reshape_dataset = c.dataset;
    v.reshape_dims = c.dims;
    const std::string path = dir.file("shape" + std::to_string(i++) + ".h5");
    write_variation(path, frames, v);
    const std::string msg = error_of(path);
    EXPECT_NE(msg.find(c.expect), std::string::npos) << msg;
  }
}

TEST(FlashFrames, NonIncreasingEpochNamesTheFrame) {
  TempDir dir;
  FlashFrames frames = make_frames(6, 32, 32, 4);
  frames.t_emit_tdb_s[3] = frames.t_emit_tdb_s[2];  // equal: not increasing
  write_variation(dir.file("epochs.h5"), frames, Variation{});
  std::string msg = error_of(dir.file("epochs.h5"));
  EXPECT_NE(msg.find("dataset /t_emit_tdb_s: frame 3: epoch"), std::string::npos) << msg;
  frames.t_emit_tdb_s[3] = frames.t_emit_tdb_s[2] - 1.0;
  write_variation(dir.file("epochs2.h5"), frames, Variation{});
  msg = error_of(dir.file("epochs2.h5"));
  EXPECT_NE(msg.find("frame 3"), std::string::npos) << msg;
  // The writer refuses such frames too (a programming error on that side).
  EXPECT_THROW(write_flash_frames(dir.file("w.h5"), frames), std::invalid_argument);
  EXPECT_FALSE(fs::exists(dir.file("w.h5")));
}

/// A tiny file declaring N frames of H x W whose datasets are chunked and never written (HDF5
/// returns fill values, 0): its header alone decides what the reader allocates. With
/// `range_external`, range_m's raw data live in a file that does not exist.
void write_unwritten_frames(const std::string& path, hsize_t n, hsize_t h, hsize_t w,
                            bool range_external = false) {
  Variation v;
  hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  put_string_attr(file, "format", "xcal-flash-frames", v);
  {
    hid_t space = H5Screate(H5S_SCALAR);
    hid_t attr = H5Acreate2(file, "version", H5T_STD_I32LE, space, H5P_DEFAULT, H5P_DEFAULT);
    const std::int32_t one = 1;
    H5Awrite(attr, H5T_NATIVE_INT32, &one);
    H5Aclose(attr);
    H5Sclose(space);
  }
  put_string_attr(file, "instrument", "GNC-1", v);
  const struct {
    const char* name;
    hid_t type;
    std::vector<hsize_t> dims;
  } datasets[] = {{"t_emit_tdb_s", H5T_IEEE_F64LE, {n}},
                  {"range_m", H5T_IEEE_F32LE, {n, h, w}},
                  {"intensity_dn", H5T_STD_U16LE, {n, h, w}},
                  {"window_origin_px", H5T_STD_I32LE, {n, 2}},
                  {"gain", H5T_STD_I16LE, {n}},
                  {"doe_mode", H5T_STD_U8LE, {n}}};
  for (const auto& d : datasets) {
    const int rank = static_cast<int>(d.dims.size());
    hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
    std::vector<hsize_t> max_dims(d.dims.size(), H5S_UNLIMITED);
    if (range_external && std::string(d.name) == "range_m") {
      max_dims = d.dims;
      H5Pset_external(dcpl, (path + ".missing.raw").c_str(), 0, n * h * w * 4);
    } else {
      std::vector<hsize_t> chunk(d.dims.size(), 1);
      chunk[0] = 4096;
      H5Pset_chunk(dcpl, rank, chunk.data());
    }
    hid_t space = H5Screate_simple(rank, d.dims.data(), max_dims.data());
    hid_t ds = H5Dcreate2(file, d.name, d.type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
    ASSERT_GE(ds, 0) << d.name;
    H5Dclose(ds);
    H5Sclose(space);
    H5Pclose(dcpl);
  }
  H5Fclose(file);
}

// Found with the fuzzers' huge extents (libFuzzer out-of-memory at 3 GB): a 3 kB file of 2^28
// unwritten 1 x 1 frames passed the pixel-sample limit, and the reader allocated its per-frame
// arrays (6.7 GB) before it looked at the epochs. Now the frame count has a limit of its own,
// checked before any allocation.
TEST(FlashFrames, HugeFrameCountIsRefusedBeforeAnyAllocation) {
  TempDir dir;
  for (hsize_t n : {hsize_t{1} << 28, (hsize_t{1} << 22) + 1}) {
    const std::string path = dir.file("frames_" + std::to_string(n) + ".h5");
    write_unwritten_frames(path, n, 1, 1);
    ASSERT_LT(fs::file_size(path), 64u << 10);
    const std::string msg = error_of(path);
    EXPECT_NE(msg.find("dataset /t_emit_tdb_s: " + std::to_string(n) +
                       " frames exceed the reader's limit of 4194304"),
              std::string::npos)
        << msg;
  }
}

// The epochs are read and checked before the pixels: with range_m unreadable (its external raw
// file is missing), the error is still the epochs'.
TEST(FlashFrames, EpochsAreCheckedBeforeThePixelsAreRead) {
  TempDir dir;
  const std::string path = dir.file("fill.h5");
  write_unwritten_frames(path, 1u << 22, 1, 1, /*range_external=*/true);
  const std::string msg = error_of(path);
  EXPECT_NE(msg.find("dataset /t_emit_tdb_s: frame 1: epoch 0 is not after frame 0's 0"),
            std::string::npos)
      << msg;
}

TEST(FlashFrames, WrongFormatOrVersionIsNamed) {
  TempDir dir;
  const FlashFrames frames = make_frames(2, 32, 32, 5);
  Variation v;
  v.format = "something-else";
  write_variation(dir.file("fmt.h5"), frames, v);
  EXPECT_NE(error_of(dir.file("fmt.h5")).find("attribute format"), std::string::npos);
  v = Variation{};
  v.version = 2;
  write_variation(dir.file("ver.h5"), frames, v);
  EXPECT_NE(error_of(dir.file("ver.h5")).find("attribute version: is 2"), std::string::npos)
      << error_of(dir.file("ver.h5"));
}

// --- shots, lines of sight, channel, spots -------------------------------------------------

TEST(FlashFrames, BadPixelsAreCountedRejections) {
  FlashFrames frames = make_frames(3, 32, 32, 9);
  for (float& r : frames.range_m) {
    if (std::isnan(r)) r = 700.0f;  // start from all returns
  }
  frames.range_m[5] = kNaNf;
  frames.range_m[1030] = kNaNf;
  frames.range_m[6] = -1.5f;
  frames.range_m[7] = std::numeric_limits<float>::infinity();
  frames.range_m[2047] = 0.0f;
  frames.range_m[3000] = -std::numeric_limits<float>::infinity();
  InstrumentConfig gnc;
  const ShotTable shots = flash_to_shots(frames, gnc);
  const auto counts = shots.count_by_status();
  EXPECT_EQ(counts[static_cast<std::size_t>(ShotStatus::kNoReturn)], 2u);
  EXPECT_EQ(counts[static_cast<std::size_t>(ShotStatus::kBadValue)], 4u);
  EXPECT_EQ(counts[static_cast<std::size_t>(ShotStatus::kValid)], 3u * 1024u - 6u);
  EXPECT_EQ(shots.status[6], ShotStatus::kBadValue);
  EXPECT_EQ(shots.range_m[6], -1.5);  // kept as read, for the report
  EXPECT_EQ(shots.index[1030], 1u);
  EXPECT_EQ(shots.pixel[1030], 6u);
}

TEST(FlashFrames, WindowOriginPerFrameGivesTheFormulaLineOfSight) {
  FlashFrames frames = make_frames(3, 32, 32, 10);
  frames.window_origin_px = {{48, 48}, {10, 70}, {96, 0}};
  InstrumentConfig gnc;
  gnc.principal_point_px = {63.5, 62.25};
  gnc.ifov_rad = 0.818e-3;
  const ShotTable shots = flash_to_shots(frames, gnc);
  for (std::size_t k = 0; k < 3; ++k) {
    for (auto [row, col] : {std::pair{3, 5}, std::pair{0, 0}, std::pair{31, 31}, {17, 2}}) {
      const double u = frames.window_origin_px[k][0] + col;
      const double v = frames.window_origin_px[k][1] + row;
      // docs/conventions.md, written out independently of lidar/frames.cpp.
      const Eigen::Vector3d expect =
          Eigen::Vector3d(std::tan((u - 63.5) * 0.818e-3), std::tan((v - 62.25) * 0.818e-3), 1.0)
              .normalized();
      const std::size_t i = k * 1024 + static_cast<std::size_t>(row) * 32 + col;
      EXPECT_LT((shots.los(i) - expect).norm(), kLosTol)
          << "frame " << k << " px " << row << "," << col;
      EXPECT_EQ(shots.pixel[i], row * 32 + col);
    }
  }
  // Columns run along +X, rows along +Y.
  EXPECT_GT(shots.los(1 * 1024 + 31).x(), shots.los(1 * 1024 + 0).x());
  EXPECT_GT(shots.los(1 * 1024 + 31 * 32).y(), shots.los(1 * 1024).y());
}

// flash_to_shots shares one line-of-sight table per distinct window origin: a window hopping
// among nine origins in an irregular order, on one task or several, must still give exactly
// flash_los_L's value for every shot, the same table, and nine H x W tables, no more.
TEST(FlashFrames, HoppingWindowGivesExactlyTheFormulaOnAnyThreadCount) {
  FlashFrames frames = make_frames(300, 8, 5, 21);
  for (std::size_t k = 0; k < frames.num_frames(); ++k) {
    const int hop = static_cast<int>((k * 7 + k / 13) % 9);  // nine origins, irregular order
    frames.window_origin_px[k] = {10 * hop - 20, 95 - 3 * hop};
  }
  InstrumentConfig gnc;
  gnc.principal_point_px = {63.5, 62.25};
  gnc.ifov_rad = 0.818e-3;
  ShotTable one, many;
  tbb::task_arena(1).execute([&] { one = flash_to_shots(frames, gnc); });
  tbb::task_arena(4).execute([&] { many = flash_to_shots(frames, gnc); });
  ASSERT_EQ(one.size(), 300u * 40u);
  ASSERT_EQ(many.size(), one.size());
  std::size_t wrong = 0, differing = 0;
  for (std::size_t i = 0; i < one.size(); ++i) {
    const std::size_t k = i / 40, row = (i % 40) / 5, col = i % 5;
    const Eigen::Vector3d expect = flash_los_L(
        frames.window_origin_px[k][0] + static_cast<double>(col),
        frames.window_origin_px[k][1] + static_cast<double>(row), 63.5, 62.25, 0.818e-3);
    if (std::memcmp(one.los(i).data(), expect.data(), sizeof expect) != 0 || one.index[i] != k ||
        one.pixel[i] != row * 5 + col) {
      ++wrong;
    }
    if (many.los_id[i] != one.los_id[i] || many.status[i] != one.status[i] ||
        many.t_emit_tdb_s[i] != one.t_emit_tdb_s[i] || many.index[i] != one.index[i]) {
      ++differing;
    }
  }
  EXPECT_EQ(wrong, 0u);
  EXPECT_EQ(differing, 0u);
  EXPECT_EQ(one.los_table_L.size(), 9u * 40u);
  EXPECT_EQ(many.los_table_L, one.los_table_L);
  EXPECT_TRUE(one.validate().empty());
}

// The shared layout's point: a 12-minute-like scan (one window origin, as in flight, plus a
// few shifts) costs at most 32 bytes a shot, line-of-sight table included, where a line of
// sight per shot cost 51; every pixel of every frame still gets flash_los_L's bits.
TEST(FlashFrames, SharedLineOfSightTableIsBitwiseTheFormulaAndUnder32BytesAShot) {
  FlashFrames frames = make_frames(200, 32, 32, 12);
  frames.window_origin_px.assign(200, {48, 48});
  for (std::size_t k = 50; k < 60; ++k) frames.window_origin_px[k] = {47, 48};
  for (std::size_t k = 120; k < 125; ++k) frames.window_origin_px[k] = {48, 49};
  InstrumentConfig gnc;
  gnc.kind = InstrumentKind::kFlash;
  gnc.principal_point_px = {63.5, 62.25};
  gnc.ifov_rad = 0.818e-3;
  const ShotTable shots = flash_to_shots(frames, gnc);
  ASSERT_EQ(shots.size(), 200u * 1024u);
  EXPECT_EQ(shots.los_layout(), LosLayout::kShared);
  EXPECT_TRUE(shots.los_L.empty());
  EXPECT_EQ(shots.los_table_L.size(), 3u * 1024u);  // three distinct origins
  EXPECT_TRUE(shots.validate().empty());
  std::size_t wrong = 0;
  for (std::size_t i = 0; i < shots.size(); ++i) {
    const std::size_t k = i / 1024, row = (i % 1024) / 32, col = i % 32;
    const Eigen::Vector3d expect = flash_los_L(
        frames.window_origin_px[k][0] + static_cast<double>(col),
        frames.window_origin_px[k][1] + static_cast<double>(row), 63.5, 62.25, 0.818e-3);
    if (std::memcmp(shots.los(i).data(), expect.data(), sizeof expect) != 0) ++wrong;
  }
  EXPECT_EQ(wrong, 0u);
  const double bytes_per_shot = static_cast<double>(shots.memory_bytes()) / shots.size();
  EXPECT_LE(bytes_per_shot, 32.0);
  EXPECT_GE(bytes_per_shot, 31.0);  // 8 + 8 + 4 + 4 + 4 + 2 + 1, and a small table
}

TEST(FlashFrames, UnfilteredChannelEqualsHandComputation) {
  FlashFrames f;
  f.height = 2;
  f.width = 3;
  f.t_emit_tdb_s = {1.0, 2.0, 3.0};
  f.window_origin_px = {{0, 0}, {0, 0}, {0, 0}};
  f.gain = {0, 0, 0};
  f.doe_mode = {2, 2, 2};
  f.range_m = {700.0f, 701.0f, kNaNf,  702.0f, -5.0f,  703.5f,  // frame 0
               650.0f, 651.0f, 652.0f, 653.0f, 654.0f, 655.0f,  // frame 1: all below threshold
               kNaNf,  kNaNf,  kNaNf,  kNaNf,  kNaNf,  660.25f};
  f.intensity_dn = {600, 400, 900, 500, 900, 1000,  //
                    10,  20,  30,  40,  50,  499,   //
                    0,   0,   0,   0,   0,   500};
  const std::vector<double> ch = unfiltered_channel(f, 500.0);
  ASSERT_EQ(ch.size(), 3u);
  // Frame 0: 700 (600 DN), 702 (500 DN, at the threshold) and 703.5 (1000 DN); 701 is below the
  // threshold, the NaN has no return and -5 is not a valid return despite its 900 DN.
  EXPECT_DOUBLE_EQ(ch[0], (700.0 + 702.0 + 703.5) / 3.0);
  EXPECT_TRUE(std::isnan(ch[1]));
  EXPECT_DOUBLE_EQ(ch[2], 660.25);
  EXPECT_DOUBLE_EQ(unfiltered_channel(f, 0.0)[1], (650.0 + 651 + 652 + 653 + 654 + 655) / 6.0);
}

TEST(FlashFrames, SpotsAreFoundWithBoxAndCentroid) {
  FlashFrames f = make_frames(1, 32, 32, 12);
  std::fill(f.range_m.begin(), f.range_m.end(), kNaNf);
  const auto set = [&](int row, int col) { f.range_m[row * 32 + col] = 700.0f; };
  for (int r = 10; r < 16; ++r) {
    for (int c = 20; c < 26; ++c) set(r, c);  // one 6x6 spot
  }
  for (int r = 2; r < 4; ++r) {
    for (int c = 1; c < 4; ++c) set(r, c);  // a 2x3 spot
  }
  set(30, 30);  // a lone pixel
  const std::vector<std::uint8_t> mask = valid_return_mask(f, 0);
  EXPECT_EQ(std::count(mask.begin(), mask.end(), 255), 36 + 6 + 1);
  const std::vector<FlashSpot> spots = detect_spots(f, 0);
  ASSERT_EQ(spots.size(), 3u);
  EXPECT_EQ(spots[0].col0, 20);
  EXPECT_EQ(spots[0].row0, 10);
  EXPECT_EQ(spots[0].width, 6);
  EXPECT_EQ(spots[0].height, 6);
  EXPECT_EQ(spots[0].area_px, 36);
  EXPECT_DOUBLE_EQ(spots[0].centroid_col, 22.5);
  EXPECT_DOUBLE_EQ(spots[0].centroid_row, 12.5);
  EXPECT_EQ(spots[1].area_px, 6);
  EXPECT_DOUBLE_EQ(spots[1].centroid_col, 2.0);
  EXPECT_DOUBLE_EQ(spots[1].centroid_row, 2.5);
  EXPECT_EQ(detect_spots(f, 0, 2).size(), 2u);
  EXPECT_THROW(valid_return_mask(f, 1), std::out_of_range);
}

TEST(FlashFrames, ValidateNamesEveryBrokenRule) {
  FlashFrames f = make_frames(3, 32, 32, 13);
  EXPECT_TRUE(f.validate().empty());
  f.gain.pop_back();
  f.range_m.pop_back();
  f.t_emit_tdb_s[2] = std::nan("");
  const auto errors = f.validate();
  ASSERT_EQ(errors.size(), 3u);
  EXPECT_NE(errors[0].find("range_m"), std::string::npos);
  EXPECT_NE(errors[1].find("gain"), std::string::npos);
  EXPECT_NE(errors[2].find("t_emit_tdb_s[2]"), std::string::npos);
}

}  // namespace
}  // namespace xcal::lidar
