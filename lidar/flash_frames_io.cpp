// Flash frames in HDF5 through the HDF5 C API (RAII handles below), and cutting and merging
// them: the part of lidar/flash_frames.hpp that needs neither TBB nor OpenCV, apart from the
// rest (flash_frames.cpp) so that the isolated decoder (xcal-decode-flash) links neither: each
// library loaded costs its start-up (docs/performance.md, "Isolated flash decoding").
#include <hdf5.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <system_error>
#include <unordered_map>
#include <utility>

#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"

namespace xcal::lidar {
namespace {

constexpr const char* kFormat = "xcal-flash-frames";
constexpr std::int64_t kVersion = 1;
/// Largest N*H*W the reader accepts (1 GiB of float ranges): a guard against a damaged or
/// hostile header asking for an absurd allocation; a 12-minute 10 Hz 32x32 scan is 7.4e6.
constexpr std::uint64_t kMaxPixelSamples = std::uint64_t{1} << 28;
constexpr std::size_t kMaxPixelsPerFrame = 65536;  // ShotTable::pixel is 16-bit
/// Largest N the reader accepts (116 hours at 10 Hz; a scan is one ranging period, a 12-minute
/// one has 7200 frames). Why: the per-frame arrays cost 19 bytes a frame whatever H x W is, so
/// the pixel-sample limit alone let a 3 kB file of unwritten 1 x 1 frames (N = 2^28) make the
/// reader allocate 6.7 GB before it looked at the epochs (libFuzzer: out-of-memory at 3 GB).
constexpr std::uint64_t kMaxFrames = std::uint64_t{1} << 22;

// The Debian HDF5 is built without thread safety: every HDF5 call of this file holds it.
std::mutex& hdf5_mutex() {
  static std::mutex m;
  return m;
}

/// Owns one HDF5 identifier and closes it with the matching H5?close.
class Hid {
 public:
  using Closer = herr_t (*)(hid_t);
  Hid() = default;
  Hid(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  Hid(const Hid&) = delete;
  Hid& operator=(const Hid&) = delete;
  Hid(Hid&& other) noexcept : id_(std::exchange(other.id_, -1)), closer_(other.closer_) {}
  Hid& operator=(Hid&& other) noexcept {
    if (this != &other) {
      reset();
      id_ = std::exchange(other.id_, -1);
      closer_ = other.closer_;
    }
    return *this;
  }
  ~Hid() { reset(); }
  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }
  /// Closes now and reports whether HDF5 succeeded (a file's close flushes it).
  bool close() {
    if (id_ < 0) return true;
    const herr_t status = closer_(id_);
    id_ = -1;
    return status >= 0;
  }

 private:
  void reset() {
    if (id_ >= 0 && closer_ != nullptr) closer_(id_);
    id_ = -1;
  }
  hid_t id_ = -1;
  Closer closer_ = nullptr;
};

// HDF5 prints its error stack to stderr by default; our errors carry their own message.
void silence_hdf5_errors() { H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr); }

std::string dataset_where(const std::string& name) { return "dataset /" + name; }

const char* class_name(H5T_class_t c) {
  switch (c) {
    case H5T_INTEGER:
      return "integer";
    case H5T_FLOAT:
      return "float";
    case H5T_STRING:
      return "string";
    case H5T_COMPOUND:
      return "compound";
    case H5T_ENUM:
      return "enum";
    case H5T_ARRAY:
      return "array";
    case H5T_VLEN:
      return "vlen";
    default:
      return "other";
  }
}

// --- reading ------------------------------------------------------------------------------

Hid open_attribute(const std::string& path, hid_t file, const char* name) {
  const htri_t exists = H5Aexists(file, name);
  if (exists <= 0) {
    throw InputError(path, std::string("attribute ") + name, "missing root attribute");
  }
  Hid attr(H5Aopen(file, name, H5P_DEFAULT), H5Aclose);
  if (!attr.valid()) throw InputError(path, std::string("attribute ") + name, "cannot open");
  Hid space(H5Aget_space(attr.get()), H5Sclose);
  if (!space.valid() || H5Sget_simple_extent_npoints(space.get()) != 1) {
    throw InputError(path, std::string("attribute ") + name, "must hold exactly one value");
  }
  return attr;
}

std::string read_string_attribute(const std::string& path, hid_t file, const char* name) {
  const std::string where = std::string("attribute ") + name;
  Hid attr = open_attribute(path, file, name);
  Hid type(H5Aget_type(attr.get()), H5Tclose);
  if (!type.valid() || H5Tget_class(type.get()) != H5T_STRING) {
    throw InputError(path, where,
                     std::string("must be a string, found ") +
                         (type.valid() ? class_name(H5Tget_class(type.get())) : "no type"));
  }
  std::string value;
  const htri_t is_vlen = H5Tis_variable_str(type.get());
  if (is_vlen < 0) throw InputError(path, where, "unreadable string type");
  if (is_vlen > 0) {
    Hid mem(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(mem.get(), H5T_VARIABLE);
    H5Tset_cset(mem.get(), H5Tget_cset(type.get()));
    char* buffer = nullptr;
    if (H5Aread(attr.get(), mem.get(), &buffer) < 0) {
      throw InputError(path, where, "cannot read variable-length string");
    }
    if (buffer != nullptr) {
      value = buffer;
      H5free_memory(buffer);
    }
  } else {
    const std::size_t size = H5Tget_size(type.get());
    if (size == 0 || size > (1u << 20)) throw InputError(path, where, "implausible string size");
    std::string buffer(size + 1, '\0');
    if (H5Aread(attr.get(), type.get(), buffer.data()) < 0) {
      throw InputError(path, where, "cannot read fixed-length string");
    }
    value.assign(buffer.c_str());  // stops at the first NUL (null-terminated or -padded)
  }
  // Fixed-length strings may be space-padded (Fortran style).
  while (!value.empty() && (value.back() == ' ' || value.back() == '\0')) value.pop_back();
  return value;
}

std::int64_t read_integer_attribute(const std::string& path, hid_t file, const char* name) {
  const std::string where = std::string("attribute ") + name;
  Hid attr = open_attribute(path, file, name);
  Hid type(H5Aget_type(attr.get()), H5Tclose);
  if (!type.valid() || H5Tget_class(type.get()) != H5T_INTEGER) {
    throw InputError(path, where,
                     std::string("must be an integer, found ") +
                         (type.valid() ? class_name(H5Tget_class(type.get())) : "no type"));
  }
  std::int64_t value = 0;
  if (H5Aread(attr.get(), H5T_NATIVE_INT64, &value) < 0) {
    throw InputError(path, where, "cannot read integer");
  }
  return value;
}

struct OpenDataset {
  Hid dataset;
  std::vector<hsize_t> dims;
};

OpenDataset open_dataset(const std::string& path, hid_t file, const std::string& name,
                         H5T_class_t expected_class, int expected_rank) {
  const std::string where = dataset_where(name);
  const htri_t exists = H5Lexists(file, name.c_str(), H5P_DEFAULT);
  if (exists <= 0) throw InputError(path, where, "missing dataset");
  OpenDataset out;
  out.dataset = Hid(H5Dopen2(file, name.c_str(), H5P_DEFAULT), H5Dclose);
  if (!out.dataset.valid()) throw InputError(path, where, "cannot open (not a dataset?)");
  Hid type(H5Dget_type(out.dataset.get()), H5Tclose);
  const H5T_class_t cls = type.valid() ? H5Tget_class(type.get()) : H5T_NO_CLASS;
  if (cls != expected_class) {
    throw InputError(
        path, where,
        std::string("type class ") + class_name(cls) + ", expected " + class_name(expected_class));
  }
  Hid space(H5Dget_space(out.dataset.get()), H5Sclose);
  const int rank = space.valid() ? H5Sget_simple_extent_ndims(space.get()) : -1;
  if (rank != expected_rank) {
    throw InputError(
        path, where,
        "rank " + std::to_string(rank) + ", expected " + std::to_string(expected_rank));
  }
  out.dims.assign(static_cast<std::size_t>(rank), 0);
  if (rank > 0 && H5Sget_simple_extent_dims(space.get(), out.dims.data(), nullptr) < 0) {
    throw InputError(path, where, "cannot read the shape");
  }
  return out;
}

std::string shape_string(const std::vector<hsize_t>& dims) {
  std::string s = "(";
  for (std::size_t i = 0; i < dims.size(); ++i) {
    s += (i ? " x " : "") + std::to_string(dims[i]);
  }
  return s + ")";
}

template <typename T>
void read_dataset(const std::string& path, const std::string& name, OpenDataset& ds, hid_t mem_type,
                  std::vector<T>& out) {
  std::uint64_t count = 1;
  for (hsize_t d : ds.dims) count *= d;
  out.reserve(count);
  advise_huge_pages(out.data(), out.capacity() * sizeof(T));  // before HDF5 first touches it
  out.resize(count);
  if (count == 0) return;
  if (H5Dread(ds.dataset.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()) < 0) {
    throw InputError(path, dataset_where(name),
                     "cannot read the data (truncated or damaged file, or an unavailable "
                     "filter)");
  }
}

// --- writing ------------------------------------------------------------------------------

void check_h5(herr_t status, const std::string& what) {
  if (status < 0) throw std::runtime_error("HDF5 write failed: " + what);
}

void write_string_attribute(hid_t file, const char* name, const std::string& value) {
  Hid type(H5Tcopy(H5T_C_S1), H5Tclose);
  check_h5(H5Tset_size(type.get(), value.size() + 1), name);
  check_h5(H5Tset_strpad(type.get(), H5T_STR_NULLTERM), name);
  Hid space(H5Screate(H5S_SCALAR), H5Sclose);
  Hid attr(H5Acreate2(file, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (!attr.valid()) throw std::runtime_error(std::string("HDF5: cannot create attribute ") + name);
  check_h5(H5Awrite(attr.get(), type.get(), value.c_str()), name);
}

void write_integer_attribute(hid_t file, const char* name, std::int32_t value) {
  Hid space(H5Screate(H5S_SCALAR), H5Sclose);
  Hid attr(H5Acreate2(file, name, H5T_STD_I32LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (!attr.valid()) throw std::runtime_error(std::string("HDF5: cannot create attribute ") + name);
  check_h5(H5Awrite(attr.get(), H5T_NATIVE_INT32, &value), name);
}

void write_dataset(hid_t file, const char* name, hid_t file_type, hid_t mem_type,
                   const std::vector<hsize_t>& dims, const void* data, int deflate_level) {
  const int rank = static_cast<int>(dims.size());
  std::vector<hsize_t> max_dims = dims;
  Hid dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  if (deflate_level > 0) {
    // Chunks of about 256 KiB along the frame axis; the frame axis is unlimited so that an
    // empty scan (0 frames) can still be chunked.
    max_dims[0] = H5S_UNLIMITED;
    std::vector<hsize_t> chunk = dims;
    std::size_t row_bytes = H5Tget_size(file_type);
    for (int i = 1; i < rank; ++i) row_bytes *= dims[i];
    const hsize_t rows = std::max<hsize_t>(1, (256u << 10) / std::max<std::size_t>(1, row_bytes));
    chunk[0] = std::max<hsize_t>(1, std::min(rows, dims[0]));
    for (int i = 1; i < rank; ++i) chunk[i] = std::max<hsize_t>(1, chunk[i]);
    check_h5(H5Pset_chunk(dcpl.get(), rank, chunk.data()), name);
    check_h5(H5Pset_shuffle(dcpl.get()), name);
    check_h5(H5Pset_deflate(dcpl.get(), static_cast<unsigned>(deflate_level)), name);
  }
  Hid space(H5Screate_simple(rank, dims.data(), max_dims.data()), H5Sclose);
  Hid ds(H5Dcreate2(file, name, file_type, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
         H5Dclose);
  if (!ds.valid()) throw std::runtime_error(std::string("HDF5: cannot create dataset ") + name);
  std::uint64_t count = 1;
  for (hsize_t d : dims) count *= d;
  if (count > 0) check_h5(H5Dwrite(ds.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), name);
  if (!ds.close()) throw std::runtime_error(std::string("HDF5: cannot close dataset ") + name);
}

}  // namespace

std::vector<std::string> FlashFrames::validate() const {
  std::vector<std::string> errors;
  if (height < 1 || width < 1) {
    errors.push_back("height x width = " + std::to_string(height) + " x " + std::to_string(width) +
                     ": both must be >= 1");
  } else if (pixels_per_frame() > kMaxPixelsPerFrame) {
    errors.push_back("height x width = " + std::to_string(pixels_per_frame()) +
                     " pixels: must be <= 65536");
  }
  const std::size_t n = num_frames();
  const std::size_t n_pix = (height > 0 && width > 0) ? n * pixels_per_frame() : 0;
  if (range_m.size() != n_pix) {
    errors.push_back("range_m has " + std::to_string(range_m.size()) +
                     " values: must be N*H*W = " + std::to_string(n_pix));
  }
  if (intensity_dn.size() != n_pix) {
    errors.push_back("intensity_dn has " + std::to_string(intensity_dn.size()) +
                     " values: must be N*H*W = " + std::to_string(n_pix));
  }
  if (window_origin_px.size() != n) {
    errors.push_back("window_origin_px has " + std::to_string(window_origin_px.size()) +
                     " rows: must be N = " + std::to_string(n));
  }
  if (gain.size() != n) {
    errors.push_back("gain has " + std::to_string(gain.size()) +
                     " values: must be N = " + std::to_string(n));
  }
  if (doe_mode.size() != n) {
    errors.push_back("doe_mode has " + std::to_string(doe_mode.size()) +
                     " values: must be N = " + std::to_string(n));
  }
  for (std::size_t k = 0; k < n; ++k) {
    if (!std::isfinite(t_emit_tdb_s[k]) || (k > 0 && !(t_emit_tdb_s[k] > t_emit_tdb_s[k - 1]))) {
      errors.push_back("t_emit_tdb_s[" + std::to_string(k) +
                       "]: epochs must be finite and strictly increasing");
      break;
    }
  }
  return errors;
}

namespace {

// The file open for reading (hdf5_mutex held), its HDF5 signature checked first.
Hid open_flash_file(const std::string& path) {
  const htri_t is_hdf5 = H5Fis_hdf5(path.c_str());
  if (is_hdf5 <= 0) throw InputError(path, "byte 0", "not an HDF5 file (no HDF5 signature)");
  Hid file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  if (!file.valid()) {
    throw InputError(path, "", "cannot open as HDF5 (truncated or damaged file)");
  }
  return file;
}

// The root attributes: format and version checked, the instrument into *out.
void read_root_attributes(const std::string& path, hid_t f, FlashFrames* out) {
  const std::string format = read_string_attribute(path, f, "format");
  if (format != kFormat) {
    throw InputError(path, "attribute format",
                     "is \"" + format + "\", expected \"" + kFormat + "\"");
  }
  const std::int64_t version = read_integer_attribute(path, f, "version");
  if (version != kVersion) {
    throw InputError(path, "attribute version",
                     "is " + std::to_string(version) + ", this reader knows version 1");
  }
  out->instrument = read_string_attribute(path, f, "instrument");
}

struct FlashDatasets {
  OpenDataset t, range, intensity, origin, gain, doe;
};

// The six datasets open, their classes and ranks checked, their shapes against each other and
// the reader's limits before anything is allocated.
FlashDatasets open_flash_datasets(const std::string& path, hid_t f) {
  FlashDatasets d{open_dataset(path, f, "t_emit_tdb_s", H5T_FLOAT, 1),
                  open_dataset(path, f, "range_m", H5T_FLOAT, 3),
                  open_dataset(path, f, "intensity_dn", H5T_INTEGER, 3),
                  open_dataset(path, f, "window_origin_px", H5T_INTEGER, 2),
                  open_dataset(path, f, "gain", H5T_INTEGER, 1),
                  open_dataset(path, f, "doe_mode", H5T_INTEGER, 1)};
  const hsize_t n = d.t.dims[0];
  const hsize_t h = d.range.dims[1];
  const hsize_t w = d.range.dims[2];
  if (n > kMaxFrames) {
    throw InputError(
        path, dataset_where("t_emit_tdb_s"),
        std::to_string(n) + " frames exceed the reader's limit of " + std::to_string(kMaxFrames));
  }
  if (d.range.dims[0] != n) {
    throw InputError(path, dataset_where("range_m"),
                     "shape " + shape_string(d.range.dims) + " does not match " +
                         std::to_string(n) + " frames of /t_emit_tdb_s");
  }
  if (h < 1 || w < 1 || h > kMaxPixelsPerFrame || w > kMaxPixelsPerFrame ||
      h * w > kMaxPixelsPerFrame) {
    throw InputError(path, dataset_where("range_m"),
                     "frame size " + std::to_string(h) + " x " + std::to_string(w) +
                         ": must be at least 1 x 1 and at most 65536 pixels");
  }
  if (n > kMaxPixelSamples / (h * w)) {
    throw InputError(path, dataset_where("range_m"),
                     "shape " + shape_string(d.range.dims) + " exceeds the reader's limit of " +
                         std::to_string(kMaxPixelSamples) + " pixel samples");
  }
  const auto expect_shape = [&](const OpenDataset& ds, const char* name,
                                std::vector<hsize_t> expected, const char* meaning) {
    if (ds.dims != expected) {
      throw InputError(path, dataset_where(name),
                       "shape " + shape_string(ds.dims) + ", expected " + shape_string(expected) +
                           " (" + meaning + ")");
    }
  };
  expect_shape(d.intensity, "intensity_dn", {n, h, w}, "as /range_m");
  expect_shape(d.origin, "window_origin_px", {n, 2}, "frames x (u0, v0)");
  expect_shape(d.gain, "gain", {n}, "one per frame");
  expect_shape(d.doe, "doe_mode", {n}, "one per frame");
  return d;
}

// The epochs, checked at once: a file with bad epochs is refused before the reader allocates
// and reads its pixels (up to 1.5 GB).
void read_epochs(const std::string& path, OpenDataset& t, FlashFrames* out) {
  read_dataset(path, "t_emit_tdb_s", t, H5T_NATIVE_DOUBLE, out->t_emit_tdb_s);
  for (std::size_t k = 0; k < out->t_emit_tdb_s.size(); ++k) {
    const double tk = out->t_emit_tdb_s[k];
    if (!std::isfinite(tk)) {
      throw InputError(path, dataset_where("t_emit_tdb_s"),
                       "frame " + std::to_string(k) + ": epoch is not finite");
    }
    if (k > 0 && !(tk > out->t_emit_tdb_s[k - 1])) {
      char buf[160];
      std::snprintf(buf, sizeof buf, "frame %llu: epoch %.17g is not after frame %llu's %.17g",
                    static_cast<unsigned long long>(k), tk, static_cast<unsigned long long>(k - 1),
                    out->t_emit_tdb_s[k - 1]);
      throw InputError(path, dataset_where("t_emit_tdb_s"), buf);
    }
  }
}

// The pixels and the per-frame arrays.
void read_frame_arrays(const std::string& path, FlashDatasets& d, FlashFrames* out) {
  const hsize_t n = d.t.dims[0];
  read_dataset(path, "range_m", d.range, H5T_NATIVE_FLOAT, out->range_m);
  read_dataset(path, "intensity_dn", d.intensity, H5T_NATIVE_UINT16, out->intensity_dn);
  std::vector<std::int32_t> origin_flat;
  read_dataset(path, "window_origin_px", d.origin, H5T_NATIVE_INT32, origin_flat);
  read_dataset(path, "gain", d.gain, H5T_NATIVE_INT16, out->gain);
  read_dataset(path, "doe_mode", d.doe, H5T_NATIVE_UINT8, out->doe_mode);
  out->window_origin_px.resize(n);
  for (hsize_t k = 0; k < n; ++k) {
    out->window_origin_px[k] = {origin_flat[2 * k], origin_flat[2 * k + 1]};
  }
}

}  // namespace

FlashFrames read_flash_frames(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw InputError(path, "", "no such file");
  }
  std::lock_guard<std::mutex> lock(hdf5_mutex());
  silence_hdf5_errors();
  const Hid file = open_flash_file(path);
  FlashFrames out;
  read_root_attributes(path, file.get(), &out);
  FlashDatasets d = open_flash_datasets(path, file.get());
  out.height = static_cast<int>(d.range.dims[1]);
  out.width = static_cast<int>(d.range.dims[2]);
  read_epochs(path, d.t, &out);
  read_frame_arrays(path, d, &out);
  return out;
}

void write_flash_frames(const std::string& path, const FlashFrames& frames, int deflate_level) {
  const std::vector<std::string> errors = frames.validate();
  if (!errors.empty()) {
    std::string msg = "write_flash_frames: invalid frames:";
    for (const auto& e : errors) msg += " " + e + ";";
    throw std::invalid_argument(msg);
  }
  if (deflate_level < 0 || deflate_level > 9) {
    throw std::invalid_argument("write_flash_frames: deflate_level = " +
                                std::to_string(deflate_level) + ": must be in 0..9");
  }
  std::lock_guard<std::mutex> lock(hdf5_mutex());
  silence_hdf5_errors();
  if (deflate_level > 0 && H5Zfilter_avail(H5Z_FILTER_DEFLATE) <= 0) {
    throw std::runtime_error("write_flash_frames: this HDF5 has no deflate filter");
  }
  const std::string tmp = temporary_path_for(path);
  try {
    Hid file(H5Fcreate(tmp.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose);
    if (!file.valid()) throw std::runtime_error("HDF5: cannot create " + tmp);
    const hid_t f = file.get();
    write_string_attribute(f, "format", kFormat);
    write_integer_attribute(f, "version", static_cast<std::int32_t>(kVersion));
    write_string_attribute(f, "instrument", frames.instrument);

    const hsize_t n = frames.num_frames();
    const hsize_t h = static_cast<hsize_t>(frames.height);
    const hsize_t w = static_cast<hsize_t>(frames.width);
    std::vector<std::int32_t> origin_flat(2 * n);
    for (hsize_t k = 0; k < n; ++k) {
      origin_flat[2 * k] = frames.window_origin_px[k][0];
      origin_flat[2 * k + 1] = frames.window_origin_px[k][1];
    }
    write_dataset(f, "t_emit_tdb_s", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, {n},
                  frames.t_emit_tdb_s.data(), deflate_level);
    write_dataset(f, "range_m", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {n, h, w}, frames.range_m.data(),
                  deflate_level);
    write_dataset(f, "intensity_dn", H5T_STD_U16LE, H5T_NATIVE_UINT16, {n, h, w},
                  frames.intensity_dn.data(), deflate_level);
    write_dataset(f, "window_origin_px", H5T_STD_I32LE, H5T_NATIVE_INT32, {n, 2},
                  origin_flat.data(), deflate_level);
    write_dataset(f, "gain", H5T_STD_I16LE, H5T_NATIVE_INT16, {n}, frames.gain.data(),
                  deflate_level);
    write_dataset(f, "doe_mode", H5T_STD_U8LE, H5T_NATIVE_UINT8, {n}, frames.doe_mode.data(),
                  deflate_level);
    if (!file.close()) throw std::runtime_error("HDF5: cannot close " + tmp);
    commit_temporary(tmp, path);
  } catch (...) {
    std::error_code ec;
    std::filesystem::remove(tmp, ec);
    throw;
  }
}

FlashFrames frames_subset(const FlashFrames& f, std::size_t first, std::size_t last) {
  if (first > last || last > f.num_frames()) {
    throw std::out_of_range("frames_subset: frames " + std::to_string(first) + ".." +
                            std::to_string(last) + " of " + std::to_string(f.num_frames()));
  }
  FlashFrames s;
  s.instrument = f.instrument;
  s.height = f.height;
  s.width = f.width;
  const std::size_t ppf = f.pixels_per_frame();
  auto cut = [&](auto& to, const auto& from, std::size_t per) {
    to.assign(from.begin() + first * per, from.begin() + last * per);
  };
  cut(s.t_emit_tdb_s, f.t_emit_tdb_s, 1);
  cut(s.range_m, f.range_m, ppf);
  cut(s.intensity_dn, f.intensity_dn, ppf);
  cut(s.window_origin_px, f.window_origin_px, 1);
  cut(s.gain, f.gain, 1);
  cut(s.doe_mode, f.doe_mode, 1);
  return s;
}

std::vector<std::size_t> order_flash_parts(const std::vector<FlashFrames>& parts,
                                           const std::vector<std::string>& paths) {
  if (parts.size() != paths.size() || parts.empty()) {
    throw std::invalid_argument("order_flash_parts: one path per part, at least one part");
  }
  std::vector<std::size_t> order(parts.size());
  for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
  auto first_epoch = [&](std::size_t k) {
    return parts[k].t_emit_tdb_s.empty() ? std::numeric_limits<double>::infinity()
                                         : parts[k].t_emit_tdb_s.front();
  };
  std::stable_sort(order.begin(), order.end(),
                   [&](std::size_t a, std::size_t b) { return first_epoch(a) < first_epoch(b); });
  const FlashFrames& head = parts[order.front()];
  double end_s = -std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < order.size(); ++i) {
    const std::size_t k = order[i];
    const FlashFrames& p = parts[k];
    if (p.instrument != head.instrument) {
      throw InputError(paths[k], "attribute instrument",
                       "names instrument \"" + p.instrument + "\" but " + paths[order.front()] +
                           " of the same scan names \"" + head.instrument + "\"");
    }
    if (p.t_emit_tdb_s.empty()) continue;
    if (i > 0 && !(p.t_emit_tdb_s.front() > end_s)) {
      throw InputError(paths[k], "dataset /t_emit_tdb_s",
                       "overlaps in time with " + paths[order[i - 1]] +
                           " of the same scan (its frames start at " +
                           std::to_string(p.t_emit_tdb_s.front()) +
                           " s, before that file ends at " + std::to_string(end_s) + " s)");
    }
    end_s = p.t_emit_tdb_s.back();
  }
  return order;
}

FlashFrames merge_flash_frames(std::vector<FlashFrames> parts,
                               const std::vector<std::string>& paths) {
  if (parts.size() != paths.size() || parts.empty()) {
    throw std::invalid_argument("merge_flash_frames: one path per part, at least one part");
  }
  if (parts.size() == 1) return std::move(parts.front());
  const std::vector<std::size_t> order = order_flash_parts(parts, paths);
  const FlashFrames& head = parts[order.front()];
  for (std::size_t k : order) {
    const FlashFrames& p = parts[k];
    if (p.height != head.height || p.width != head.width) {
      throw UnsupportedInput(
          paths[k] + ": windows of " + std::to_string(p.width) + "x" + std::to_string(p.height) +
          " pixels beside " + std::to_string(head.width) + "x" + std::to_string(head.height) +
          " in " + paths[order.front()] +
          ": frames of different sizes in one cross-calibration scan are not analysed by this "
          "version of xcal (a limb-crossing scan takes them)");
    }
  }
  FlashFrames out;
  out.instrument = head.instrument;
  out.height = head.height;
  out.width = head.width;
  for (std::size_t i = 0; i < order.size(); ++i) {
    FlashFrames& p = parts[order[i]];
    auto append = [](auto& to, auto& from) { to.insert(to.end(), from.begin(), from.end()); };
    append(out.t_emit_tdb_s, p.t_emit_tdb_s);
    append(out.range_m, p.range_m);
    append(out.intensity_dn, p.intensity_dn);
    append(out.window_origin_px, p.window_origin_px);
    append(out.gain, p.gain);
    append(out.doe_mode, p.doe_mode);
    p = FlashFrames{};  // release each part once copied
  }
  return out;
}

}  // namespace xcal::lidar
