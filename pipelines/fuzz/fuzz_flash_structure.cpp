// libFuzzer target, structure-aware: the input does not become the file's bytes, it steers an
// HDF5 *writer* (the HDF5 C API), so every file is well-formed HDF5 whose content is hostile:
// missing or extra root attributes of the wrong type, size or dataspace; datasets missing,
// replaced by a group, a soft, hard or external link, or of the wrong rank, shape or type class
// (strings, compounds, enums, arrays, vlens, references, half floats, odd-precision integers);
// zero and huge dimensions; NaN, infinite, negative, huge and raw-bit values; epochs that are
// not increasing; fill values in place of data; contiguous, compact, chunked, deflate, shuffle,
// fletcher32 and external storage; several superblock/object-header versions, dense attribute
// storage, committed datatypes and a user block. Then read_flash_frames and, on success, every
// function that consumes frames.
// Why: on raw bytes (fuzz_flash_frames.cpp) libhdf5 1.10.8 itself reads out of bounds on damaged
// object headers before xcal sees any data, so that target cannot separate xcal bugs from HDF5
// ones. Here libhdf5 only parses what it wrote itself: a finding is xcal's.
// Oracles: (1) only InputError escapes the reader; (2) frames that were read pass validate(),
// and flash_to_shots gives N*H*W shots whose statuses sum up; (3) a file built from valid
// choices only must be read, with the epochs and sizes written; (4) frames written back with
// write_flash_frames read back to the same bits.
#include <fuzzer/FuzzedDataProvider.h>
#include <hdf5.h>
#include <tbb/global_control.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

namespace {

using namespace xcal::lidar;

constexpr const char* kFormat = "xcal-flash-frames";
/// Element count above which the builder leaves a dataset unwritten (fill values): keeps a run
/// in milliseconds and the harness's buffers small; huge dimensions are still declared.
constexpr std::uint64_t kMaxWrittenElements = std::uint64_t{1} << 16;
/// The epochs are written only for files of at most this many pixel samples. Why: the reader
/// accepts up to 2^28 samples by design (1.5 GB read, 13.7 GB of shots), and written epochs are
/// what lets a file with N > 1 through; larger files (unwritten epochs, all equal) must still
/// be refused, after the reader has allocated the epochs only.
constexpr std::uint64_t kMaxSamplesWithEpochs = std::uint64_t{1} << 20;

/// Failing fast with a message: libFuzzer reports the trap and keeps the input.
[[noreturn]] void fail(const std::string& why) {
  std::fprintf(stderr, "fuzz_flash_structure: %s\n", why.c_str());
  __builtin_trap();
}

/// Owns one HDF5 id: the harness must not leak ids from one run to the next.
class Id {
 public:
  Id() = default;
  Id(hid_t id, herr_t (*closer)(hid_t)) : id_(id), closer_(closer) {}
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  Id(Id&& o) noexcept : id_(std::exchange(o.id_, -1)), closer_(o.closer_) {}
  Id& operator=(Id&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = std::exchange(o.id_, -1);
      closer_ = o.closer_;
    }
    return *this;
  }
  ~Id() { reset(); }
  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }
  void reset() {
    if (id_ >= 0 && closer_ != nullptr) closer_(id_);
    id_ = -1;
  }
  hid_t release() { return std::exchange(id_, -1); }

 private:
  hid_t id_ = -1;
  herr_t (*closer_)(hid_t) = nullptr;
};

Id copy_type(hid_t t) { return Id(H5Tcopy(t), H5Tclose); }

// --- datatypes ----------------------------------------------------------------------------

struct Type {
  Id id;
  H5T_class_t cls = H5T_NO_CLASS;
  bool raw_ok = false;     ///< any byte pattern is a valid element (no pointers inside)
  bool numeric = false;    ///< HDF5 converts native doubles into it
  bool exact_f64 = false;  ///< IEEE float64 of either byte order: doubles round-trip exactly
};

/// code 0..3 IEEE floats, 4..19 standard integers, then the odd ones.
Type make_type(int code, FuzzedDataProvider& in) {
  Type t;
  if (code < 4) {
    const hid_t f[] = {H5T_IEEE_F64LE, H5T_IEEE_F64BE, H5T_IEEE_F32LE, H5T_IEEE_F32BE};
    t.id = copy_type(f[code]);
    t.cls = H5T_FLOAT;
    t.raw_ok = t.numeric = true;
    t.exact_f64 = code < 2;
    return t;
  }
  if (code < 20) {
    const hid_t integers[] = {H5T_STD_I8LE,  H5T_STD_I8BE,  H5T_STD_U8LE,  H5T_STD_U8BE,
                              H5T_STD_I16LE, H5T_STD_I16BE, H5T_STD_U16LE, H5T_STD_U16BE,
                              H5T_STD_I32LE, H5T_STD_I32BE, H5T_STD_U32LE, H5T_STD_U32BE,
                              H5T_STD_I64LE, H5T_STD_I64BE, H5T_STD_U64LE, H5T_STD_U64BE};
    t.id = copy_type(integers[code - 4]);
    t.cls = H5T_INTEGER;
    t.raw_ok = t.numeric = true;
    return t;
  }
  switch (code) {
    case 20: {  // IEEE half precision, as h5py builds it
      t.id = copy_type(H5T_IEEE_F32LE);
      if (H5Tset_fields(t.id.get(), 15, 10, 5, 0, 10) < 0 || H5Tset_size(t.id.get(), 2) < 0 ||
          H5Tset_ebias(t.id.get(), 15) < 0) {
        t.id.reset();
        return t;
      }
      t.cls = H5T_FLOAT;
      t.raw_ok = t.numeric = true;
      return t;
    }
    case 21: {  // an integer using only some bits of its 32
      t.id = copy_type(in.ConsumeBool() ? H5T_STD_I32LE : H5T_STD_U32BE);
      const auto precision = in.ConsumeIntegralInRange<std::size_t>(8, 31);
      const auto offset = in.ConsumeIntegralInRange<std::size_t>(0, 32 - precision);
      if (H5Tset_precision(t.id.get(), precision) < 0 || H5Tset_offset(t.id.get(), offset) < 0) {
        t.id.reset();
        return t;
      }
      t.cls = H5T_INTEGER;
      t.raw_ok = t.numeric = true;
      return t;
    }
    case 22: {
      t.id = copy_type(H5T_C_S1);
      H5Tset_size(t.id.get(), in.ConsumeIntegralInRange<std::size_t>(1, 16));
      t.cls = H5T_STRING;
      t.raw_ok = true;
      return t;
    }
    case 23:
      t.id = copy_type(H5T_C_S1);
      H5Tset_size(t.id.get(), H5T_VARIABLE);
      t.cls = H5T_STRING;
      return t;
    case 24: {
      t.id = Id(H5Tcreate(H5T_COMPOUND, 12), H5Tclose);
      H5Tinsert(t.id.get(), "a", 0, H5T_STD_I32LE);
      H5Tinsert(t.id.get(), "b", 4, H5T_IEEE_F64LE);
      t.cls = H5T_COMPOUND;
      t.raw_ok = true;
      return t;
    }
    case 25: {
      t.id = Id(H5Tenum_create(H5T_STD_U8LE), H5Tclose);
      const std::uint8_t a = 0, b = 1;
      H5Tenum_insert(t.id.get(), "a", &a);
      H5Tenum_insert(t.id.get(), "b", &b);
      t.cls = H5T_ENUM;
      t.raw_ok = true;
      return t;
    }
    case 26: {
      const hsize_t two = 2;
      t.id = Id(H5Tarray_create2(H5T_IEEE_F32LE, 1, &two), H5Tclose);
      t.cls = H5T_ARRAY;
      t.raw_ok = true;
      return t;
    }
    case 27:
      t.id = Id(H5Tvlen_create(H5T_STD_I32LE), H5Tclose);
      t.cls = H5T_VLEN;
      return t;
    case 28:
      t.id = Id(H5Tcreate(H5T_OPAQUE, 4), H5Tclose);
      H5Tset_tag(t.id.get(), "xcal fuzz");
      t.cls = H5T_OPAQUE;
      t.raw_ok = true;
      return t;
    case 29:
      t.id = copy_type(H5T_STD_B16LE);
      t.cls = H5T_BITFIELD;
      t.raw_ok = true;
      return t;
    default:
      t.id = copy_type(H5T_STD_REF_OBJ);
      t.cls = H5T_REFERENCE;
      return t;
  }
}
constexpr int kTypeCodes = 31;

// --- the plan: what was built, and whether the reader must accept it ----------------------

struct Plan {
  bool valid = true;  ///< every choice is one read_flash_frames must accept
  int hostility = 0;  ///< 0: every part valid (content varies); 1..3: parts spoiled more often
  std::uint64_t n = 0, h = 0, w = 0;
  std::vector<double> epochs;  ///< as written, when valid
  bool instrument_known = false;
  std::string instrument;  ///< what the reader must return, when known
};

/// Whether to spoil the next part of the file: never in a valid file, else with probability
/// 1/16, 1/4 or 1/2. Why: if every part chose freely among right and wrong, almost no file
/// would be valid and the reader's success path would go unfuzzed. An exhausted input gives 0:
/// not spoiled.
bool spoil(FuzzedDataProvider& in, const Plan& plan) {
  constexpr int kSpoiledOf16[] = {0, 1, 4, 8};
  if (plan.hostility == 0) return false;
  return in.ConsumeIntegralInRange<int>(0, 15) >= 16 - kSpoiledOf16[plan.hostility];
}

/// What the reader makes of a C string attribute: up to the first NUL, trailing blanks off.
std::string as_read(const std::string& bytes) {
  std::string s = bytes.substr(0, bytes.find('\0'));
  while (!s.empty() && s.back() == ' ') s.pop_back();
  return s;
}

/// A string attribute's value: the expected one (maybe blank-padded, which the reader strips)
/// or, spoiled, another (NULs, spaces, UTF-8, ...). The instrument may be any string.
std::string pick_string(FuzzedDataProvider& in, const Plan& plan, const std::string& expected,
                        bool any_value) {
  if (any_value || spoil(in, plan)) {
    switch (in.ConsumeIntegralInRange<int>(0, 3)) {
      case 0:
        return expected.substr(0, expected.size() / 2);
      case 1:
        return "";
      default:
        return in.ConsumeRandomLengthString(40);
    }
  }
  if (in.ConsumeBool()) return expected;
  return expected + std::string(in.ConsumeIntegralInRange<std::size_t>(1, 4), ' ');
}

/// The attribute's dataspace: scalar, {1} or {1, 1} (one value); spoiled: {0}, {k > 1}, null.
Id attribute_space(FuzzedDataProvider& in, const Plan& plan, hsize_t& points) {
  if (!spoil(in, plan)) {
    points = 1;
    const hsize_t one[2] = {1, 1};
    switch (in.ConsumeIntegralInRange<int>(0, 2)) {
      case 0:
        return Id(H5Screate(H5S_SCALAR), H5Sclose);
      case 1:
        return Id(H5Screate_simple(1, one, nullptr), H5Sclose);
      default:
        return Id(H5Screate_simple(2, one, nullptr), H5Sclose);
    }
  }
  switch (in.ConsumeIntegralInRange<int>(0, 2)) {
    case 0:
      points = 0;
      return Id(H5Screate(H5S_NULL), H5Sclose);
    case 1: {
      points = 0;
      const hsize_t zero = 0;
      return Id(H5Screate_simple(1, &zero, nullptr), H5Sclose);
    }
    default: {
      points = in.ConsumeIntegralInRange<hsize_t>(2, 5);
      return Id(H5Screate_simple(1, &points, nullptr), H5Sclose);
    }
  }
}

/// A root string attribute (format, instrument): fixed (3 paddings) or variable length,
/// a NULL variable-length string, or the wrong class. Returns what the reader must see, or
/// nothing known (with plan.valid cleared) when the attribute is not a one-value string.
bool add_string_attribute(FuzzedDataProvider& in, hid_t file, const char* name,
                          const std::string& expected, bool any_value, Plan& plan,
                          std::string& seen) {
  // 0..3 fixed length, 4 variable length, 5 a NULL variable-length string (valid for the
  // instrument only: it reads as ""); spoiled: 6..8 the wrong class, 9 absent.
  const int kind = spoil(in, plan) ? in.ConsumeIntegralInRange<int>(5, 9)
                                   : in.ConsumeIntegralInRange<int>(0, any_value ? 5 : 4);
  if (kind == 9) {  // absent
    plan.valid = false;
    return false;
  }
  hsize_t points = 1;
  Id space = attribute_space(in, plan, points);
  if (points != 1) plan.valid = false;
  const std::string value = pick_string(in, plan, expected, any_value);
  if (kind <= 3) {  // fixed length, null-terminated, null-padded or space-padded
    const H5T_str_t pads[] = {H5T_STR_NULLTERM, H5T_STR_NULLTERM, H5T_STR_NULLPAD,
                              H5T_STR_SPACEPAD};
    const H5T_str_t pad = pads[kind];
    const std::size_t size =
        value.size() + (pad == H5T_STR_NULLTERM ? 1 : 0) + in.ConsumeIntegralInRange<int>(0, 3);
    Id type = copy_type(H5T_C_S1);
    if (size == 0 || H5Tset_size(type.get(), size) < 0 || H5Tset_strpad(type.get(), pad) < 0) {
      plan.valid = false;
      return false;
    }
    H5Tset_cset(type.get(), in.ConsumeBool() ? H5T_CSET_UTF8 : H5T_CSET_ASCII);
    std::string element = value;
    element.resize(size, pad == H5T_STR_SPACEPAD ? ' ' : '\0');
    std::string buffer;
    for (hsize_t i = 0; i < points; ++i) buffer += element;
    Id attr(H5Acreate2(file, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    if (!attr.valid() || (points > 0 && H5Awrite(attr.get(), type.get(), buffer.data()) < 0)) {
      plan.valid = false;
      return false;
    }
    seen = as_read(element);
    return points == 1;
  }
  if (kind <= 5) {  // variable length; kind 5 writes a NULL pointer
    Id type = copy_type(H5T_C_S1);
    H5Tset_size(type.get(), H5T_VARIABLE);
    H5Tset_cset(type.get(), in.ConsumeBool() ? H5T_CSET_UTF8 : H5T_CSET_ASCII);
    std::vector<const char*> pointers(points, kind == 5 ? nullptr : value.c_str());
    Id attr(H5Acreate2(file, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    if (!attr.valid() || (points > 0 && H5Awrite(attr.get(), type.get(), pointers.data()) < 0)) {
      plan.valid = false;
      return false;
    }
    seen = kind == 5 ? std::string() : as_read(value);
    return points == 1;
  }
  // The wrong class: an integer, a float, an enum or a compound holding "1".
  plan.valid = false;
  const int code = kind == 6   ? 4 + in.ConsumeIntegralInRange<int>(0, 15)
                   : kind == 7 ? in.ConsumeIntegralInRange<int>(0, 3)
                               : 24 + in.ConsumeIntegralInRange<int>(0, 1);
  Type type = make_type(code, in);
  if (!type.id.valid()) return false;
  Id attr(H5Acreate2(file, name, type.id.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (attr.valid() && points > 0) {
    std::vector<std::uint8_t> raw(points * H5Tget_size(type.id.get()), 1);
    H5Awrite(attr.get(), type.id.get(), raw.data());
  }
  return false;
}

/// The version attribute: any integer type holding 1 (valid), another value, or the wrong class.
void add_version_attribute(FuzzedDataProvider& in, hid_t file, Plan& plan) {
  // 0 a standard integer, 1 a partial-precision one, holding 1; spoiled: 2 another integer
  // value, 3 a float, 4 a string or an enum, 5 absent.
  const int kind =
      spoil(in, plan) ? in.ConsumeIntegralInRange<int>(2, 5) : in.ConsumeIntegralInRange<int>(0, 1);
  if (kind == 5) {
    plan.valid = false;
    return;
  }
  hsize_t points = 1;
  Id space = attribute_space(in, plan, points);
  if (points != 1) plan.valid = false;
  if (kind <= 2) {  // an integer of any width, order or precision
    const int code = kind == 1 ? 21 : 4 + in.ConsumeIntegralInRange<int>(0, 15);
    Type type = make_type(code, in);
    if (!type.id.valid()) {
      plan.valid = false;
      return;
    }
    const std::int64_t value = kind == 2 ? in.ConsumeIntegral<std::int64_t>() : 1;
    if (value != 1) plan.valid = false;
    std::vector<std::int64_t> values(points, value);
    Id attr(H5Acreate2(file, "version", type.id.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT),
            H5Aclose);
    if (!attr.valid() ||
        (points > 0 && H5Awrite(attr.get(), H5T_NATIVE_INT64, values.data()) < 0)) {
      plan.valid = false;
    }
    return;
  }
  plan.valid = false;  // a float 1.0, a string "1" or an enum
  const int code = kind == 3 ? in.ConsumeIntegralInRange<int>(0, 3) : (in.ConsumeBool() ? 22 : 25);
  Type type = make_type(code, in);
  if (!type.id.valid()) return;
  Id attr(H5Acreate2(file, "version", type.id.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT),
          H5Aclose);
  if (attr.valid() && points > 0) {
    std::vector<std::uint8_t> raw(points * H5Tget_size(type.id.get()), '1');
    H5Awrite(attr.get(), type.id.get(), raw.data());
  }
}

// --- datasets -----------------------------------------------------------------------------

enum Dataset { kT, kRange, kIntensity, kOrigin, kGain, kDoe, kDatasets };
constexpr const char* kNames[kDatasets] = {"t_emit_tdb_s",     "range_m", "intensity_dn",
                                           "window_origin_px", "gain",    "doe_mode"};
constexpr int kSpecType[kDatasets] = {0, 2, 10, 12, 8, 6};  // make_type codes of docs/formats.md

std::vector<hsize_t> expected_dims(Dataset d, const Plan& p) {
  switch (d) {
    case kT:
    case kGain:
    case kDoe:
      return {p.n};
    case kOrigin:
      return {p.n, 2};
    default:
      return {p.n, p.h, p.w};
  }
}

/// Dimensions: of the file (frames, rows, columns) mostly plausible, sometimes zero or huge.
std::uint64_t pick_extent(FuzzedDataProvider& in, const Plan& plan, std::uint64_t lowest,
                          bool& plausible) {
  if (!spoil(in, plan)) return lowest + in.ConsumeIntegralInRange<std::uint64_t>(0, 23);
  constexpr std::uint64_t kOdd[] = {0,
                                    128,
                                    65536,
                                    65537,
                                    std::uint64_t{1} << 22,
                                    (std::uint64_t{1} << 22) + 1,
                                    std::uint64_t{1} << 28,
                                    (std::uint64_t{1} << 28) + 1,
                                    std::uint64_t{1} << 31,
                                    (std::uint64_t{1} << 32) + 1,
                                    std::uint64_t{1} << 40,
                                    std::uint64_t{1} << 62};
  const std::uint64_t v = kOdd[in.ConsumeIntegralInRange<std::size_t>(0, std::size(kOdd) - 1)];
  if (v > 128) plausible = false;  // the plan's oracle covers small files only
  return v;
}

/// The shape the dataset is given: the expected one, or wrong in one of several ways.
std::vector<hsize_t> pick_dims(FuzzedDataProvider& in, const Plan& plan, std::vector<hsize_t> dims,
                               bool& right, bool& null_space) {
  null_space = false;
  right = !spoil(in, plan);
  if (right) return dims;
  switch (in.ConsumeIntegralInRange<int>(7, 11)) {
    case 7: {  // one extent off
      hsize_t& e = dims[in.ConsumeIntegralInRange<std::size_t>(0, dims.size() - 1)];
      const int how = in.ConsumeIntegralInRange<int>(0, 3);
      e = how == 0 ? e + 1 : how == 1 ? (e > 0 ? e - 1 : 1) : how == 2 ? 0 : e * 2 + 1;
      return dims;
    }
    case 8:  // one axis fewer or more
      if (in.ConsumeBool() && !dims.empty()) {
        dims.pop_back();
      } else {
        dims.push_back(in.ConsumeIntegralInRange<hsize_t>(1, 3));
      }
      return dims;
    case 9:  // scalar
      return {};
    case 10:
      null_space = true;
      return {};
    default: {  // anything small
      std::vector<hsize_t> any(in.ConsumeIntegralInRange<std::size_t>(1, 4));
      for (hsize_t& e : any) e = in.ConsumeIntegralInRange<hsize_t>(0, 5);
      return any;
    }
  }
}

/// A value of one dataset's "nice" kind (what an instrument would write), as a double.
double nice_value(Dataset d, std::size_t i, std::mt19937& rng) {
  switch (d) {
    case kRange:
      return rng() % 4 == 0 ? std::nan("") : 600.0 + static_cast<double>(rng() % 20000) * 0.01;
    case kIntensity:
      return static_cast<double>(rng() % 1400);
    case kOrigin:
      return static_cast<double>(rng() % 97);
    case kGain:
      return static_cast<double>(static_cast<int>(rng() % 7) - 3);
    case kDoe:
      return static_cast<double>(i % 3);
    default:
      return 0.0;
  }
}

double special_value(FuzzedDataProvider& in) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const double specials[] = {std::nan(""), -std::nan(""), kInf,
                             -kInf,        0.0,           -0.0,
                             -1.0,         -700.0,        3.5e38,
                             -3.5e38,      1e308,         std::numeric_limits<double>::denorm_min(),
                             2147483648.0, -2147483649.0, 18446744073709551616.0,
                             65535.0,      65536.0,       -32769.0,
                             6.2e8};
  return specials[in.ConsumeIntegralInRange<std::size_t>(0, std::size(specials) - 1)];
}

/// The epochs: increasing from some start by some step, then perhaps spoiled at one frame,
/// or raw bits. The plan decides validity from the values themselves.
std::vector<double> make_epochs(FuzzedDataProvider& in, const Plan& plan, std::size_t n) {
  std::vector<double> t(n);
  const bool spoiled = spoil(in, plan);
  const int kind = in.ConsumeIntegralInRange<int>(0, spoiled ? 7 : 6);
  if (kind == 7) {
    for (double& v : t)
      v = in.ConsumeBool() ? special_value(in) : in.ConsumeFloatingPoint<double>();
    return t;
  }
  const double starts[] = {6.2e8, 0.0, -1e9, 1e300, -1e300, 5e-324, 6.2e8};
  const double steps[] = {0.1, 1.0, 1e-9, 1e290, 0.1, 0.1, 0.1};
  const double start = starts[kind];
  const double step = steps[in.ConsumeIntegralInRange<std::size_t>(0, std::size(steps) - 1)];
  for (std::size_t k = 0; k < n; ++k) t[k] = start + step * static_cast<double>(k);
  if (spoiled && n > 0) {
    const std::size_t j = in.ConsumeIntegralInRange<std::size_t>(0, n - 1);
    const int spoil = in.ConsumeIntegralInRange<int>(0, 4);
    t[j] = spoil == 0   ? (j > 0 ? t[j - 1] : t[j])
           : spoil == 1 ? t[j] - 2.0 * step
           : spoil == 2 ? std::nan("")
           : spoil == 3 ? std::numeric_limits<double>::infinity()
                        : -std::numeric_limits<double>::infinity();
  }
  return t;
}

bool epochs_acceptable(const std::vector<double>& t) {
  for (std::size_t k = 0; k < t.size(); ++k) {
    if (!std::isfinite(t[k]) || (k > 0 && !(t[k] > t[k - 1]))) return false;
  }
  return true;
}

/// Where external raw storage points (an absolute path, so HDF5 never writes into the cwd).
const std::string& missing_raw_path() {
  static const std::string path = xcal::fuzz::scratch_dir() + "/missing.raw";
  return path;
}

/// Dataset creation properties: contiguous, compact, chunked (filters) or external storage.
/// Clears `readable` when the data will not be there to read (external file missing).
Id make_dcpl(FuzzedDataProvider& in, const Plan& plan, const std::vector<hsize_t>& dims,
             std::size_t bytes, bool null_space, const Type& type, bool& chunked, bool& readable) {
  Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  chunked = false;
  readable = true;
  // 0, 7 contiguous; 1 compact; 3..6 chunked; spoiled: 2 external storage.
  int layout = in.ConsumeIntegralInRange<int>(0, 7);
  if (layout == 2 && !spoil(in, plan)) layout = 0;
  if (!null_space && !dims.empty() && layout >= 3 && layout <= 6) {
    std::vector<hsize_t> chunk(dims.size());
    std::uint64_t elements = 1;
    for (std::size_t i = 0; i < dims.size(); ++i) {
      const hsize_t cap = std::max<hsize_t>(1, std::min<hsize_t>(dims[i], 64));
      chunk[i] = in.ConsumeIntegralInRange<hsize_t>(1, cap);
      elements *= chunk[i];
    }
    while (elements > (1u << 16)) {  // keep a chunk small: HDF5 buffers whole chunks
      for (hsize_t& c : chunk) {
        if (c > 1) {
          elements = elements / c * ((c + 1) / 2);
          c = (c + 1) / 2;
        }
      }
    }
    H5Pset_chunk(dcpl.get(), static_cast<int>(chunk.size()), chunk.data());
    chunked = true;
    const int filters = in.ConsumeIntegralInRange<int>(0, 7);
    if (filters & 1) H5Pset_shuffle(dcpl.get());
    if (filters & 2) H5Pset_deflate(dcpl.get(), in.ConsumeIntegralInRange<unsigned>(1, 9));
    if (filters & 4) H5Pset_fletcher32(dcpl.get());
  } else if (layout == 1 && bytes < 60000) {
    H5Pset_layout(dcpl.get(), H5D_COMPACT);
  } else if (layout == 2 && !null_space && bytes > 0) {
    // Raw data in a separate file, removed before the read: the read must fail cleanly.
    H5Pset_external(dcpl.get(), missing_raw_path().c_str(), 0, bytes);
    readable = false;
  }
  if (type.raw_ok && in.ConsumeIntegralInRange<int>(0, 3) == 0) {
    std::vector<std::uint8_t> fill = in.ConsumeBytes<std::uint8_t>(H5Tget_size(type.id.get()));
    fill.resize(H5Tget_size(type.id.get()), 0xff);
    H5Pset_fill_value(dcpl.get(), type.id.get(), fill.data());
  }
  return dcpl;
}

/// Something other than a dataset where dataset d belongs (kind 11..15).
void add_non_dataset(FuzzedDataProvider& in, hid_t file, Dataset d, int kind) {
  const char* name = kNames[d];
  switch (kind) {
    case 11:  // absent
      return;
    case 12: {  // a group of that name
      Id g(H5Gcreate2(file, name, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
      return;
    }
    case 13:  // a soft link, dangling or to another dataset (maybe one of the same shape)
      H5Lcreate_soft(in.ConsumeBool() ? "/nowhere" : kNames[in.ConsumeIntegralInRange<int>(0, 5)],
                     file, name, H5P_DEFAULT, H5P_DEFAULT);
      return;
    case 14:  // a hard link to an earlier dataset
      if (d > 0) {
        H5Lcreate_hard(file, kNames[in.ConsumeIntegralInRange<int>(0, d - 1)], file, name,
                       H5P_DEFAULT, H5P_DEFAULT);
      }
      return;
    default:  // an external link: to a missing file, or back into this file
      H5Lcreate_external(in.ConsumeBool() ? "xcal-fuzz-missing.h5" : "input.h5",
                         kNames[in.ConsumeIntegralInRange<int>(0, 5)], file, name, H5P_DEFAULT,
                         H5P_DEFAULT);
      return;
  }
}

/// The values of dataset d (created as ds with `count` elements of `type`, `bytes` in all).
void write_values(FuzzedDataProvider& in, hid_t ds, Dataset d, const Type& type,
                  std::uint64_t count, std::size_t bytes, bool writable, bool readable, Plan& plan,
                  std::mt19937& rng) {
  if (d == kT) {
    // The epochs are chosen even when they are not written: the input stays aligned.
    std::vector<double> t = make_epochs(in, plan, writable ? static_cast<std::size_t>(count) : 0);
    const bool small =
        plan.h <= 65536 && plan.w <= 65536 &&
        plan.n <= kMaxSamplesWithEpochs / std::max<std::uint64_t>(1, plan.h * plan.w);
    if (!writable || !small || !type.numeric || !readable) {
      plan.valid = false;
      return;
    }
    if (count > 0 && H5Dwrite(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, t.data()) < 0) {
      plan.valid = false;
      return;
    }
    if (!epochs_acceptable(t)) plan.valid = false;
    plan.epochs = std::move(t);
    return;
  }
  const int content = in.ConsumeIntegralInRange<int>(0, 3);
  if (!writable || count == 0 || content == 3 || !readable) return;  // fill values
  if (type.numeric && content <= 1) {  // doubles converted by HDF5 (clipped where out of range)
    std::vector<double> v(static_cast<std::size_t>(count));
    for (std::size_t i = 0; i < v.size(); ++i) {
      v[i] = content == 0 ? nice_value(d, i, rng) : special_value(in);
    }
    if (H5Dwrite(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) < 0) {
      plan.valid = false;
    }
    return;
  }
  if (type.raw_ok) {  // raw element bits from the input (NaN payloads, denormals, ...)
    std::vector<std::uint8_t> raw = in.ConsumeBytes<std::uint8_t>(bytes);
    raw.resize(bytes, 0x7f);
    if (H5Dwrite(ds, type.id.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, raw.data()) < 0) {
      plan.valid = false;
    }
  }
}

/// One of the six datasets, or something in its place. Updates the plan.
void add_dataset(FuzzedDataProvider& in, hid_t file, Dataset d, Plan& plan, std::mt19937& rng) {
  const char* name = kNames[d];
  // Spoiled: 11..15 something else in its place, 0..10 a dataset of any type.
  const bool spoiled = spoil(in, plan);
  const int kind = spoiled ? in.ConsumeIntegralInRange<int>(0, 15) : 0;
  if (kind >= 11) {
    plan.valid = false;
    add_non_dataset(in, file, d, kind);
    return;
  }
  // A dataset: unspoiled, a type of the right class (for the epochs a float64); spoiled, any.
  int code = kSpecType[d];
  if (spoiled) {
    code = in.ConsumeIntegralInRange<int>(0, kTypeCodes - 1);
  } else if (d == kT) {
    code = in.ConsumeIntegralInRange<int>(0, 1);
  } else if (d == kRange) {
    const int floats[] = {0, 1, 2, 3, 20};
    code = floats[in.ConsumeIntegralInRange<int>(0, 4)];
  } else if (in.ConsumeBool()) {
    code = in.ConsumeIntegralInRange<int>(4, 21);
    if (code == 20) code = kSpecType[d];
  }
  Type type = make_type(code, in);
  if (!type.id.valid()) {
    plan.valid = false;
    return;
  }
  const H5T_class_t want = (d == kT || d == kRange) ? H5T_FLOAT : H5T_INTEGER;
  if (type.cls != want) plan.valid = false;
  if (d == kT && !type.exact_f64) plan.valid = false;  // the oracle compares exact epochs
  bool right_shape = false, null_space = false;
  std::vector<hsize_t> dims = pick_dims(in, plan, expected_dims(d, plan), right_shape, null_space);
  if (!right_shape) plan.valid = false;
  std::uint64_t count = null_space ? 0 : 1;
  bool countable = true;
  for (hsize_t e : dims) {
    if (e != 0 && count > std::numeric_limits<std::uint64_t>::max() / e) countable = false;
    count *= e;
  }
  const bool writable = countable && count <= kMaxWrittenElements;
  const std::size_t type_size = H5Tget_size(type.id.get());
  const std::size_t bytes = writable ? static_cast<std::size_t>(count) * type_size : 0;

  bool chunked = false, readable = true;
  Id dcpl = make_dcpl(in, plan, dims, bytes, null_space, type, chunked, readable);
  if (!readable) plan.valid = false;
  std::vector<hsize_t> max_dims = dims;
  if (chunked) {
    for (hsize_t& m : max_dims) m = H5S_UNLIMITED;
  }
  Id space = null_space ? Id(H5Screate(H5S_NULL), H5Sclose)
             : dims.empty()
                 ? Id(H5Screate(H5S_SCALAR), H5Sclose)
                 : Id(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), max_dims.data()),
                      H5Sclose);
  if (in.ConsumeIntegralInRange<int>(0, 7) == 0) {  // a committed (named, shared) datatype
    H5Tcommit2(file, (std::string("type_") + name).c_str(), type.id.get(), H5P_DEFAULT, H5P_DEFAULT,
               H5P_DEFAULT);
  }
  Id ds(H5Dcreate2(file, name, type.id.get(), space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
        H5Dclose);
  if (!ds.valid()) {  // e.g. storage too large for the file's addresses: leave it missing
    plan.valid = false;
    return;
  }
  write_values(in, ds.get(), d, type, count, bytes, writable, readable, plan, rng);
}

/// Builds the file at `path` from the input; returns the plan (valid = must be readable).
Plan build_file(FuzzedDataProvider& in, const std::string& path) {
  Plan plan;
  plan.hostility = in.ConsumeIntegralInRange<int>(0, 3);
  Id fcpl(H5Pcreate(H5P_FILE_CREATE), H5Pclose);
  Id fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  const int layout = in.ConsumeIntegralInRange<int>(0, 7);
  hsize_t userblock = 0;
  if (layout & 1) {  // newer superblock and object headers; attributes in dense storage
    const H5F_libver_t low[] = {H5F_LIBVER_EARLIEST, H5F_LIBVER_V18, H5F_LIBVER_V110};
    H5Pset_libver_bounds(fapl.get(), low[in.ConsumeIntegralInRange<int>(0, 2)], H5F_LIBVER_LATEST);
    if (in.ConsumeBool()) H5Pset_attr_phase_change(fcpl.get(), 0, 0);
    if (in.ConsumeBool()) {
      H5Pset_attr_creation_order(fcpl.get(), H5P_CRT_ORDER_TRACKED | H5P_CRT_ORDER_INDEXED);
    }
  }
  if (layout & 2) {
    userblock = hsize_t{512} << in.ConsumeIntegralInRange<int>(0, 2);
    H5Pset_userblock(fcpl.get(), userblock);
  }
  Id file(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, fcpl.get(), fapl.get()), H5Fclose);
  if (!file.valid()) fail("cannot create " + path);
  const hid_t f = file.get();

  bool plausible = true;
  plan.n = pick_extent(in, plan, 0, plausible);
  plan.h = pick_extent(in, plan, 1, plausible);
  plan.w = pick_extent(in, plan, 1, plausible);
  if (!plausible || plan.h == 0 || plan.w == 0 || plan.h * plan.w > 65536) plan.valid = false;
  std::mt19937 rng(in.ConsumeIntegral<std::uint32_t>());

  // Unrelated root attributes first (they may take a reserved name and so spoil the real one).
  for (int i = in.ConsumeIntegralInRange<int>(0, 3) == 0 ? in.ConsumeIntegralInRange<int>(1, 12)
                                                         : 0;
       i > 0; --i) {
    const std::string name =
        in.ConsumeBool() ? "extra_" + std::to_string(i) : in.ConsumeRandomLengthString(12);
    Id space(H5Screate(H5S_SCALAR), H5Sclose);
    Id attr(H5Acreate2(f, name.c_str(), H5T_STD_I32LE, space.get(), H5P_DEFAULT, H5P_DEFAULT),
            H5Aclose);
    if (attr.valid()) {
      const std::int32_t v = i;
      H5Awrite(attr.get(), H5T_NATIVE_INT32, &v);
    }
  }
  std::string format_seen;
  const bool format_one =
      add_string_attribute(in, f, "format", kFormat, /*any_value=*/false, plan, format_seen);
  if (!format_one || format_seen != kFormat) plan.valid = false;
  add_version_attribute(in, f, plan);
  plan.instrument_known =
      add_string_attribute(in, f, "instrument", "GNC-1", /*any_value=*/true, plan, plan.instrument);

  // The datasets in a fuzzed order (a hard link can only point back).
  std::array<int, kDatasets> order = {kT, kRange, kIntensity, kOrigin, kGain, kDoe};
  if (in.ConsumeBool()) {
    for (std::size_t i = kDatasets - 1; i > 0; --i) {
      std::swap(order[i], order[in.ConsumeIntegralInRange<std::size_t>(0, i)]);
    }
  }
  for (int d : order) add_dataset(in, f, static_cast<Dataset>(d), plan, rng);
  if (in.ConsumeIntegralInRange<int>(0, 7) == 0) {  // unrelated objects beside them
    Id g(H5Gcreate2(f, "housekeeping", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
  }
  if (H5Fclose(file.release()) < 0) fail("cannot close " + path);

  // The user block belongs to the user: garbage there must not matter. No HDF5 signature may
  // appear where the library looks for one (offsets 0, 512, 1024, ...), or this would be a
  // damaged-file test again.
  if (userblock > 0) {
    std::vector<std::uint8_t> junk = in.ConsumeBytes<std::uint8_t>(userblock);
    junk.resize(userblock, 0);
    for (std::size_t at = 0; at < junk.size(); at += 512) junk[at] = 'X';
    std::fstream io(path, std::ios::in | std::ios::out | std::ios::binary);
    io.write(reinterpret_cast<const char*>(junk.data()), static_cast<std::streamsize>(junk.size()));
  }
  return plan;
}

bool same_bits(const void* a, const void* b, std::size_t bytes) {
  return bytes == 0 || std::memcmp(a, b, bytes) == 0;
}

template <typename T>
bool same_vector(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && same_bits(a.data(), b.data(), a.size() * sizeof(T));
}

/// Everything that consumes frames, on frames that were read; the oracles of the header.
void exercise(const FlashFrames& frames, FuzzedDataProvider& in, const Plan& plan) {
  const std::vector<std::string> errors = frames.validate();
  if (!errors.empty()) fail("read_flash_frames returned invalid frames: " + errors.front());
  if (plan.valid) {
    if (frames.num_frames() != plan.n || static_cast<std::uint64_t>(frames.height) != plan.h ||
        static_cast<std::uint64_t>(frames.width) != plan.w) {
      fail("the frames read do not have the shape written");
    }
    if (!same_vector(frames.t_emit_tdb_s, plan.epochs))
      fail("the epochs read are not those written");
    if (plan.instrument_known && frames.instrument != plan.instrument) {
      fail("instrument \"" + frames.instrument + "\", written \"" + plan.instrument + "\"");
    }
  }
  InstrumentConfig gnc;
  gnc.kind = InstrumentKind::kFlash;
  if (in.ConsumeBool()) {  // any optics, NaN and infinity included
    gnc.principal_point_px = {in.ConsumeFloatingPoint<double>(), in.ConsumeFloatingPoint<double>()};
    gnc.ifov_rad = in.ConsumeFloatingPoint<double>();
  }
  const ShotTable shots = flash_to_shots(frames, gnc);
  const std::size_t total = frames.num_frames() * frames.pixels_per_frame();
  if (shots.size() != total || !shots.validate().empty()) {
    fail("flash_to_shots: table size is not N*H*W or its columns disagree");
  }
  std::size_t counted = 0;
  for (std::size_t c : shots.count_by_status()) counted += c;
  if (counted != total) fail("flash_to_shots: statuses do not add up to the shots");
  const std::vector<double> channel = unfiltered_channel(frames, in.ConsumeFloatingPoint<double>());
  if (channel.size() != frames.num_frames()) fail("unfiltered_channel: one value per frame");
  for (std::size_t k = 0; k < std::min<std::size_t>(frames.num_frames(), 3); ++k) {
    (void)detect_spots(frames, k, in.ConsumeIntegralInRange<int>(-1, 40));
  }

  // Written back and read again: the same bits (the writer takes whatever the reader gives).
  const std::string again = xcal::fuzz::scratch_dir() + "/again.h5";
  write_flash_frames(again, frames, in.ConsumeIntegralInRange<int>(0, 9));
  const FlashFrames back = read_flash_frames(again);
  if (back.instrument != frames.instrument || back.height != frames.height ||
      back.width != frames.width || !same_vector(back.t_emit_tdb_s, frames.t_emit_tdb_s) ||
      !same_vector(back.range_m, frames.range_m) ||
      !same_vector(back.intensity_dn, frames.intensity_dn) ||
      !same_vector(back.window_origin_px, frames.window_origin_px) ||
      !same_vector(back.gain, frames.gain) || !same_vector(back.doe_mode, frames.doe_mode)) {
    fail("write_flash_frames + read_flash_frames changed the frames");
  }
}

/// XCAL_FUZZ_STATS=1 prints at exit how the runs ended: a check that the builder reaches both
/// sides of the reader (valid files read, hostile ones refused).
struct Stats {
  std::size_t runs = 0, valid = 0, read = 0, refused = 0;
  ~Stats() {
    if (std::getenv("XCAL_FUZZ_STATS") != nullptr) {
      std::fprintf(stderr,
                   "fuzz_flash_structure: %zu runs: %zu valid plans, %zu read, %zu refused\n", runs,
                   valid, read, refused);
    }
  }
} g_stats;

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);  // the harness expects failures; no stack dumps
  // Speed (39 runs/s -> 166 on the 2-core VM): HDF5 calloc's a metadata cache of some hundred
  // kB per file it opens (four a run) and by default hands blocks that large back to malloc,
  // which under ASan means an mmap, page faults and, with TBB's worker threads alive, TLB
  // shootdowns. Larger HDF5 free lists (16 MiB a list, 64 MiB a kind: bounded, so the RSS
  // stays far from libFuzzer's limit) and one TBB thread avoid all three; neither changes what
  // is tested (flash_to_shots gives the same table on any thread count, a unit test checks it).
  H5set_free_list_limits(64 << 20, 16 << 20, 64 << 20, 16 << 20, 64 << 20, 16 << 20);
  static tbb::global_control one_thread(tbb::global_control::max_allowed_parallelism, 1);
  const std::string seeds = xcal::fuzz::seed_dir_requested();
  if (!seeds.empty()) {
    // Inputs are choices, not files: all-zero bytes choose the docs/formats.md layout everywhere; a
    // few seeded random inputs start the fuzzer elsewhere in the space.
    std::filesystem::create_directories(seeds);
    const std::vector<std::uint8_t> zeros(256, 0);
    xcal::fuzz::write_file(seeds + "/spec.bin", zeros.data(), zeros.size());
    std::mt19937 rng(7);
    for (int i = 0; i < 8; ++i) {
      std::vector<std::uint8_t> bytes(64u << (i % 4));
      for (auto& b : bytes) b = static_cast<std::uint8_t>(rng());
      xcal::fuzz::write_file(seeds + "/random" + std::to_string(i) + ".bin", bytes.data(),
                             bytes.size());
    }
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  // "input.h5": external links in the file may point back at it by that name.
  const std::string path = xcal::fuzz::scratch_dir() + "/input.h5";
  const Plan plan = build_file(in, path);
  std::error_code ec;
  std::filesystem::remove(missing_raw_path(), ec);  // whatever HDF5 put there at creation
  ++g_stats.runs;
  g_stats.valid += plan.valid ? 1 : 0;
  try {
    const FlashFrames frames = read_flash_frames(path);
    ++g_stats.read;
    exercise(frames, in, plan);
  } catch (const InputError& e) {
    ++g_stats.refused;
    if (plan.valid) fail(std::string("a valid file was refused: ") + e.what());
  }
  return 0;
}
