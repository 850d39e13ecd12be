// DAF layout (1024-byte records, 1-based record numbers and 8-byte word addresses): record 1 is
// the file record (ID word, ND, NI, internal name, first/last summary record, first free
// address, binary format); summary records hold (next, previous, count) then packed summaries
// and are followed by their name record. SPK and CK segment layouts are those of NAIF's "SPK" and
// "CK Required Reading" for the types read here.
#include "lidar/spice/daf.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>

#include "lidar/errors.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr std::size_t kRecordBytes = 1024;
// Bookkeeping counts (records, states, intervals, record sizes) above this are not read as
// counts: 2^31 words would be a 16 GB segment, and the sizes are then checked against the data.
constexpr double kMaxCountInSegment = 2147483647.0;
// Interpolating polynomials of more states than this are not something SPICE writes either
// (MAXDEG 27 for types 8/9, window 2..28 for types 12/13).
constexpr int kMaxWindow = 28;
// Chebyshev coefficients per component accepted for SPK types 2 and 3 (degree 63; SPICE's own
// writers stop well below).
constexpr int kMaxChebyshevCoefficients = 64;
// Largest table of per-window Hermite coefficients kept for an SPK type 12/13 segment (doubles:
// 32 MB); beyond it windows are solved per lookup.
constexpr std::size_t kMaxHermiteCacheDoubles = 4u << 20;
// Below this angle between two CK records slerp's weights lose digits: interpolate linearly
// (the difference is below 1e-16 rad there).
constexpr double kSmallAngle_rad = 1e-8;

bool host_is_little() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

std::int32_t get_i32(const unsigned char* p, bool big) {
  unsigned char b[4];
  std::memcpy(b, p, 4);
  if (big == host_is_little()) std::swap(b[0], b[3]), std::swap(b[1], b[2]);
  std::int32_t v;
  std::memcpy(&v, b, 4);
  return v;
}

double get_f64(const unsigned char* p, bool big) {
  unsigned char b[8];
  std::memcpy(b, p, 8);
  if (big == host_is_little()) std::reverse(b, b + 8);
  double v;
  std::memcpy(&v, b, 8);
  return v;
}

std::string byte_where(std::size_t offset) { return "byte " + std::to_string(offset); }

std::string segment_where(int index, int type) {
  return "segment " + std::to_string(index) + " (type " + std::to_string(type) + ")";
}

std::string rtrim(std::string s) {
  while (!s.empty() && (s.back() == ' ' || s.back() == '\0')) s.pop_back();
  return s;
}

// Whole-number value of a bookkeeping double, or -1 when it is not one in [0, limit].
long long as_count(double v, double limit) {
  if (!std::isfinite(v) || v < 0.0 || v > limit || v != std::floor(v)) return -1;
  return static_cast<long long>(v);
}

// Lagrange interpolation of y at t through (ts, ys) (Neville's scheme).
double lagrange(const double* ts, const double* ys, int n, double t, double* work) {
  for (int i = 0; i < n; ++i) work[i] = ys[i];
  for (int j = 1; j < n; ++j)
    for (int i = 0; i < n - j; ++i)
      work[i] = ((t - ts[i + j]) * work[i] + (ts[i] - t) * work[i + 1]) / (ts[i] - ts[i + j]);
  return work[0];
}

// Hermite interpolation through values f and derivatives df at ts: the Newton coefficients q of
// the degree 2n-1 polynomial over the doubled nodes z (2n each).
void hermite_coefficients(const double* ts, const double* f, const double* df, int n, double* z,
                          double* q) {
  const int m = 2 * n;
  for (int i = 0; i < n; ++i) {
    z[2 * i] = z[2 * i + 1] = ts[i];
    q[2 * i] = q[2 * i + 1] = f[i];
  }
  // In-place divided differences; q[k] becomes f[z0..zk].
  for (int j = 1; j < m; ++j) {
    for (int i = m - 1; i >= j; --i) {
      if (j == 1 && z[i] == z[i - 1]) {
        q[i] = df[i / 2];
      } else {
        q[i] = (q[i] - q[i - 1]) / (z[i] - z[i - j]);
      }
    }
  }
}

// Value and derivative at t of the Newton form (nodes z, coefficients q, m terms).
void newton_eval(const double* z, const double* q, int m, double t, double* value, double* deriv) {
  double p = q[m - 1], dp = 0.0;
  for (int k = m - 2; k >= 0; --k) {
    dp = dp * (t - z[k]) + p;
    p = p * (t - z[k]) + q[k];
  }
  *value = p;
  *deriv = dp;
}

// First index of the `window` consecutive states around t (SPICE's rule: an even window puts
// half the states on each side of t, an odd one centres on the nearest state), clamped to the
// segment.
int window_start(int last_at_or_before, bool next_is_nearer, int window, int n) {
  int near = last_at_or_before;
  int first;
  if (window % 2 == 0) {
    first = near - window / 2 + 1;
  } else {
    if (next_is_nearer) ++near;
    first = near - window / 2;
  }
  return std::clamp(first, 0, n - window);
}

}  // namespace

DafFile DafFile::read(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "", "cannot open the DAF file");
  std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)),
                                   std::istreambuf_iterator<char>());
  return parse(std::move(bytes), path);
}

DafFile DafFile::parse(std::vector<unsigned char> bytes, const std::string& path) {
  DafFile f;
  f.path_ = path;
  if (bytes.size() < kRecordBytes) {
    throw InputError(path, byte_where(bytes.size()),
                     "truncated: a DAF needs at least its 1024-byte file record, the file has " +
                         std::to_string(bytes.size()) + " bytes");
  }
  const std::string id(reinterpret_cast<const char*>(bytes.data()), 8);
  f.id_word_ = rtrim(id);
  if (id.compare(0, 4, "DAF/") != 0) {
    throw InputError(path, byte_where(0),
                     "ID word '" + f.id_word_ +
                         "' is not a DAF's (expected DAF/SPK, DAF/CK, DAF/PCK...; pre-1996 "
                         "NAIF/DAF files are not supported)");
  }
  const std::string format = rtrim(std::string(reinterpret_cast<const char*>(&bytes[88]), 8));
  if (format == "BIG-IEEE") {
    f.big_endian_ = true;
  } else if (format == "LTL-IEEE") {
    f.big_endian_ = false;
  } else {
    throw InputError(path, byte_where(88),
                     "binary file format '" + format +
                         "' is not supported (BIG-IEEE or LTL-IEEE; convert VAX or other formats "
                         "with NAIF's tools)");
  }
  const bool big = f.big_endian_;
  f.nd_ = get_i32(&bytes[8], big);
  f.ni_ = get_i32(&bytes[12], big);
  if (f.nd_ < 0 || f.nd_ > 124 || f.ni_ < 2 || f.ni_ > 250 || f.nd_ + (f.ni_ + 1) / 2 > 125) {
    throw InputError(path, byte_where(8),
                     "ND = " + std::to_string(f.nd_) + ", NI = " + std::to_string(f.ni_) +
                         " do not fit a summary record");
  }
  const std::int32_t fward = get_i32(&bytes[76], big);
  const std::size_t n_records = bytes.size() / kRecordBytes;
  const int ss = f.nd_ + (f.ni_ + 1) / 2;  // summary size in doubles
  const int max_per_record = (125 - 3) / ss;
  std::int64_t record = fward;
  std::size_t visited = 0;
  int index = 0;
  while (record != 0) {
    if (record < 2 || static_cast<std::size_t>(record) + 1 > n_records) {
      throw InputError(path, "record " + std::to_string(record),
                       "summary record (and its name record) " + std::to_string(record) +
                           " is outside the file's " + std::to_string(n_records) +
                           " records (truncated?)");
    }
    if (++visited > n_records) {
      throw InputError(path, "record " + std::to_string(record), "summary records form a loop");
    }
    const unsigned char* rec = &bytes[(record - 1) * kRecordBytes];
    const unsigned char* names = &bytes[record * kRecordBytes];
    const double next = get_f64(rec, big);
    const long long count = as_count(get_f64(rec + 16, big), max_per_record);
    const long long next_record = as_count(next, static_cast<double>(n_records));
    if (count < 0 || next_record < 0) {
      throw InputError(path, "record " + std::to_string(record),
                       "summary record control words (next, previous, count) are invalid");
    }
    for (long long k = 0; k < count; ++k) {
      DafSummary s;
      const unsigned char* p = rec + 24 + k * ss * 8;
      for (int j = 0; j < f.nd_; ++j) s.d.push_back(get_f64(p + 8 * j, big));
      for (int j = 0; j < f.ni_; ++j) s.i.push_back(get_i32(p + 8 * f.nd_ + 4 * j, big));
      s.name = rtrim(std::string(reinterpret_cast<const char*>(names + k * ss * 8), ss * 8));
      s.index = index++;
      s.record = static_cast<int>(record);
      f.summaries_.push_back(std::move(s));
    }
    record = next_record;
  }
  f.bytes_ = std::move(bytes);
  return f;
}

std::vector<double> DafFile::doubles(std::int64_t first, std::int64_t last) const {
  std::vector<double> out;
  if (first < 1 || last < first || last > word_count()) return out;
  out.resize(static_cast<std::size_t>(last - first + 1));
  const unsigned char* p = &bytes_[(first - 1) * 8];
  if (big_endian_ == !host_is_little()) {
    std::memcpy(out.data(), p, out.size() * 8);
  } else {
    for (std::size_t k = 0; k < out.size(); ++k) out[k] = get_f64(p + 8 * k, big_endian_);
  }
  return out;
}

std::vector<double> SpkSegment::state_epochs() const {
  if (type_ == 9 || type_ == 13) return epochs_;
  std::vector<double> out;
  if (type_ == 8 || type_ == 12) {
    out.reserve(static_cast<std::size_t>(n_));
    for (int k = 0; k < n_; ++k) out.push_back(begin_ + k * step_);
  }
  return out;
}

std::vector<double> CkSegment::sample_ticks() const {
  std::vector<double> out(times_.begin(), times_.end());
  out.insert(out.end(), stops_.begin(), stops_.end());
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

Eigen::Matrix3d spice_quaternion_to_matrix(double w, double x, double y, double z) {
  // SPICE quaternions are Hamilton quaternions with the scalar first; the matrix is the one
  // Eigen builds for the same (normalised) quaternion.
  return Eigen::Quaterniond(w, x, y, z).normalized().toRotationMatrix();
}

SpkSegment::SpkSegment(const DafFile& daf, const DafSummary& s) {
  file_ = daf.path();
  index_ = s.index;
  if (daf.nd() != 2 || daf.ni() != 6) {
    throw InputError(file_, "segment " + std::to_string(index_),
                     "an SPK needs ND = 2, NI = 6 (has " + std::to_string(daf.nd()) + ", " +
                         std::to_string(daf.ni()) + ")");
  }
  start_et_ = s.d[0];
  end_et_ = s.d[1];
  target_ = s.i[0];
  center_ = s.i[1];
  frame_ = s.i[2];
  type_ = s.i[3];
  const std::int64_t first = s.i[4], last = s.i[5];
  const std::string where = segment_where(index_, type_);
  if (type_ != 2 && type_ != 3 && type_ != 8 && type_ != 9 && type_ != 12 && type_ != 13) {
    throw InputError(file_, where,
                     "SPK segment type " + std::to_string(type_) + " of body " +
                         std::to_string(target_) +
                         " is not supported (xcal reads types 2, 3, 8, 9, 12, 13)");
  }
  if (first < 1 || last < first || last > daf.word_count()) {
    throw InputError(file_, where,
                     "addresses " + std::to_string(first) + ".." + std::to_string(last) +
                         " point outside the file's " + std::to_string(daf.word_count()) +
                         " words (truncated?)");
  }
  if (!(start_et_ <= end_et_)) throw InputError(file_, where, "start time after stop time");
  data_ = daf.doubles(first, last);
  const std::int64_t size = static_cast<std::int64_t>(data_.size());
  auto bad = [&](const std::string& why) { throw InputError(file_, where, why); };
  if (type_ == 2 || type_ == 3) {
    if (size < 4) bad("too short for its trailer");
    init_ = data_[size - 4];
    intlen_ = data_[size - 3];
    const long long rsize = as_count(data_[size - 2], kMaxCountInSegment),
                    n = as_count(data_[size - 1], kMaxCountInSegment);
    const int per_axis = type_ == 2 ? 3 : 6;
    if (rsize < 2 + per_axis || n < 1 || (rsize - 2) % per_axis != 0 || !(intlen_ > 0.0) ||
        rsize * n + 4 != size) {
      bad("record size / count / interval length are inconsistent with the segment's size");
    }
    rsize_ = static_cast<int>(rsize);
    n_ = static_cast<int>(n);
    ncoef_ = (rsize_ - 2) / per_axis;
    if (ncoef_ > kMaxChebyshevCoefficients) {
      bad("Chebyshev degree " + std::to_string(ncoef_ - 1) + " above the supported " +
          std::to_string(kMaxChebyshevCoefficients - 1));
    }
    return;
  }
  if (type_ == 8 || type_ == 12) {
    if (size < 4) bad("too short for its trailer");
    begin_ = data_[size - 4];
    step_ = data_[size - 3];
    const long long w = as_count(data_[size - 2], kMaxWindow),
                    n = as_count(data_[size - 1], kMaxCountInSegment);
    if (w < 0 || n < 1 || !(step_ > 0.0) || 6 * n + 4 != size) {
      bad("step / window / state count are inconsistent with the segment's size");
    }
    window_ = static_cast<int>(w) + 1;  // degree + 1 (8) or window size - 1 stored (12)
    n_ = static_cast<int>(n);
  } else {
    if (size < 2) bad("too short for its trailer");
    const long long w = as_count(data_[size - 2], kMaxWindow),
                    n = as_count(data_[size - 1], kMaxCountInSegment);
    if (w < 0 || n < 1 || 7 * n + (n - 1) / 100 + 2 != size) {
      bad("window / state count are inconsistent with the segment's size");
    }
    window_ = static_cast<int>(w) + 1;
    n_ = static_cast<int>(n);
    epochs_.assign(data_.begin() + 6 * n_, data_.begin() + 7 * n_);
    for (int k = 1; k < n_; ++k)
      if (!(epochs_[k] > epochs_[k - 1])) bad("epoch " + std::to_string(k) + " not increasing");
  }
  if (window_ > n_) window_ = n_;
  if (window_ < 1) bad("window of no states");
  // Hermite types: the Newton coefficients of every window, once (the per-lookup cost is then a
  // Horner sum), unless that table would be large.
  const std::size_t per_window = 8 * static_cast<std::size_t>(window_);
  if ((type_ == 12 || type_ == 13) &&
      static_cast<std::size_t>(n_ - window_ + 1) * per_window <= kMaxHermiteCacheDoubles) {
    hermite_cache_.resize(static_cast<std::size_t>(n_ - window_ + 1) * per_window);
    for (int first = 0; first + window_ <= n_; ++first) {
      double* block = &hermite_cache_[static_cast<std::size_t>(first) * per_window];
      window_coefficients(first, block, block + 2 * window_);
    }
  }
}

double SpkSegment::window_nodes(int first, double* ts) const {
  if (type_ == 8 || type_ == 12) {
    for (int k = 0; k < window_; ++k) ts[k] = k * step_;
    return begin_ + first * step_;
  }
  const double t0 = epochs_[first];
  for (int k = 0; k < window_; ++k) ts[k] = epochs_[first + k] - t0;
  return t0;
}

void SpkSegment::window_coefficients(int first, double* z, double* q) const {
  double ts[kMaxWindow], ys[kMaxWindow], dys[kMaxWindow];
  window_nodes(first, ts);
  for (int c = 0; c < 3; ++c) {
    for (int k = 0; k < window_; ++k) {
      ys[k] = data_[static_cast<std::size_t>(first + k) * 6 + c];
      dys[k] = data_[static_cast<std::size_t>(first + k) * 6 + c + 3];
    }
    // Every component shares the nodes z; its coefficients follow in q.
    hermite_coefficients(ts, ys, dys, window_, z, q + c * 2 * window_);
  }
}

StateKm SpkSegment::state(double et) const {
  return type_ == 2 || type_ == 3 ? chebyshev(et) : discrete(et);
}

StateKm SpkSegment::chebyshev(double et) const {
  // Clamped as a double first: an epoch far outside (or NaN) must not overflow the cast.
  const double x = (et - init_) / intlen_;
  const int rec = x >= 0.0 ? static_cast<int>(std::min(x, static_cast<double>(n_ - 1))) : 0;
  const double* r = &data_[static_cast<std::size_t>(rec) * rsize_];
  const double mid = r[0], radius = r[1];
  const double s = (et - mid) / radius;
  // T_k(s) and T_k'(s) by the three-term recurrences, once for the three axes.
  double t[kMaxChebyshevCoefficients], dt[kMaxChebyshevCoefficients];
  const int n = ncoef_;
  t[0] = 1.0;
  dt[0] = 0.0;
  t[1] = s;
  dt[1] = 1.0;
  for (int k = 2; k < n; ++k) {
    t[k] = 2.0 * s * t[k - 1] - t[k - 2];
    dt[k] = 2.0 * t[k - 1] + 2.0 * s * dt[k - 1] - dt[k - 2];
  }
  // Sums in two interleaved halves: half the latency of one running sum.
  auto dot = [n](const double* c, const double* b) {
    double e = 0.0, o = 0.0;
    int k = 0;
    for (; k + 1 < n; k += 2) {
      e += c[k] * b[k];
      o += c[k + 1] * b[k + 1];
    }
    if (k < n) e += c[k] * b[k];
    return e + o;
  };
  StateKm out;
  const double* c = r + 2;
  for (int axis = 0; axis < 3; ++axis, c += ncoef_) out[axis] = dot(c, t);
  if (type_ == 2) {
    c = r + 2;
    for (int axis = 0; axis < 3; ++axis, c += ncoef_) out[axis + 3] = dot(c, dt) / radius;
  } else {
    for (int axis = 0; axis < 3; ++axis, c += ncoef_) out[axis + 3] = dot(c, t);
  }
  return out;
}

StateKm SpkSegment::discrete(double et) const {
  int first;
  if (type_ == 8 || type_ == 12) {
    const double x = (et - begin_) / step_;
    const double fx = std::floor(x);
    const int below = fx >= 0.0 ? static_cast<int>(std::min(fx, static_cast<double>(n_ - 1))) : 0;
    first = window_start(below, x - below > 0.5, window_, n_);
  } else {
    const int below = std::max(
        0,
        static_cast<int>(std::upper_bound(epochs_.begin(), epochs_.end(), et) - epochs_.begin()) -
            1);
    const bool next_nearer =
        below + 1 < n_ && std::abs(epochs_[below + 1] - et) < std::abs(et - epochs_[below]);
    first = window_start(below, next_nearer, window_, n_);
  }
  // Epochs relative to the window's first, so that the node differences are exact.
  double ts[kMaxWindow];
  const double t = et - window_nodes(first, ts);
  StateKm out;
  if (type_ == 12 || type_ == 13) {
    const int m = 2 * window_;
    double zq[8 * kMaxWindow];
    const double* z = zq;
    if (!hermite_cache_.empty()) {
      z = &hermite_cache_[static_cast<std::size_t>(first) * 8 * window_];
    } else {
      window_coefficients(first, zq, zq + m);
    }
    for (int c = 0; c < 3; ++c) newton_eval(z, z + m + c * m, m, t, &out[c], &out[c + 3]);
    return out;
  }
  double ys[kMaxWindow], dys[kMaxWindow], work[kMaxWindow];
  for (int c = 0; c < 3; ++c) {
    for (int k = 0; k < window_; ++k) {
      ys[k] = data_[static_cast<std::size_t>(first + k) * 6 + c];
      dys[k] = data_[static_cast<std::size_t>(first + k) * 6 + c + 3];
    }
    // Types 8 and 9 interpolate positions and velocities each on their own.
    out[c] = lagrange(ts, ys, window_, t, work);
    out[c + 3] = lagrange(ts, dys, window_, t, work);
  }
  return out;
}

CkSegment::CkSegment(const DafFile& daf, const DafSummary& s) {
  file_ = daf.path();
  index_ = s.index;
  if (daf.nd() != 2 || daf.ni() != 6) {
    throw InputError(file_, "segment " + std::to_string(index_),
                     "a CK needs ND = 2, NI = 6 (has " + std::to_string(daf.nd()) + ", " +
                         std::to_string(daf.ni()) + ")");
  }
  start_ticks_ = s.d[0];
  end_ticks_ = s.d[1];
  instrument_ = s.i[0];
  base_frame_ = s.i[1];
  type_ = s.i[2];
  has_av_ = s.i[3] != 0;
  const std::int64_t first = s.i[4], last = s.i[5];
  const std::string where = segment_where(index_, type_);
  if (type_ != 2 && type_ != 3) {
    throw InputError(file_, where,
                     "CK segment type " + std::to_string(type_) + " of instrument " +
                         std::to_string(instrument_) +
                         " is not supported (xcal reads types 2 and 3)");
  }
  if (first < 1 || last < first || last > daf.word_count()) {
    throw InputError(file_, where,
                     "addresses " + std::to_string(first) + ".." + std::to_string(last) +
                         " point outside the file's " + std::to_string(daf.word_count()) +
                         " words (truncated?)");
  }
  const std::vector<double> data = daf.doubles(first, last);
  const std::int64_t size = static_cast<std::int64_t>(data.size());
  auto bad = [&](const std::string& why) { throw InputError(file_, where, why); };
  if (type_ == 3) {
    if (size < 2) bad("too short for its trailer");
    const long long nints = as_count(data[size - 2], kMaxCountInSegment),
                    n = as_count(data[size - 1], kMaxCountInSegment);
    record_size_ = has_av_ ? 7 : 4;
    if (nints < 1 || n < 1 ||
        n * (record_size_ + 1) + (n - 1) / 100 + nints + (nints - 1) / 100 + 2 != size) {
      bad("record / interval counts are inconsistent with the segment's size");
    }
    n_ = static_cast<int>(n);
    records_.assign(data.begin(), data.begin() + n_ * record_size_);
    times_.assign(data.begin() + n_ * record_size_, data.begin() + n_ * (record_size_ + 1));
    const std::size_t ib = n_ * (record_size_ + 1) + (n_ - 1) / 100;
    interval_starts_.assign(data.begin() + ib, data.begin() + ib + nints);
  } else {
    // 8 words per record, then N starts, N stops and (N-1)/100 directory entries.
    record_size_ = 8;
    long long n = size / 10;
    while (n > 0 && 10 * n + (n - 1) / 100 > size) --n;
    if (n < 1 || 10 * n + (n - 1) / 100 != size) {
      bad("the segment's size fits no whole number of type 2 records");
    }
    n_ = static_cast<int>(n);
    records_.assign(data.begin(), data.begin() + 8 * n_);
    times_.assign(data.begin() + 8 * n_, data.begin() + 9 * n_);
    stops_.assign(data.begin() + 9 * n_, data.begin() + 10 * n_);
    has_av_ = true;
  }
  for (int k = 1; k < n_; ++k)
    if (!(times_[k] >= times_[k - 1])) bad("time " + std::to_string(k) + " not increasing");
  if (type_ == 3) {
    arc_theta_.resize(n_ > 1 ? n_ - 1 : 0);
    for (int k = 0; k + 1 < n_; ++k) {
      const double* a = &records_[static_cast<std::size_t>(k) * record_size_];
      const double* b = a + record_size_;
      const double na = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]);
      const double nb = std::sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3]);
      const double dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]) / (na * nb);
      if (!std::isfinite(dot) || !(na > 0.0) || !(nb > 0.0)) {
        bad("record " + std::to_string(k) + " or " + std::to_string(k + 1) +
            " is not a quaternion");
      }
      const double theta = std::acos(std::min(std::abs(dot), 1.0));
      // -0.0 keeps the sign for a zero angle between opposite quaternions.
      arc_theta_[k] = dot < 0.0 ? -theta - 0.0 : theta;
    }
  }
}

CkPointing CkSegment::pointing(double ticks) const {
  CkPointing out;
  if (!(ticks >= start_ticks_ && ticks <= end_ticks_)) return out;
  const int below =
      static_cast<int>(std::upper_bound(times_.begin(), times_.end(), ticks) - times_.begin()) - 1;
  if (below < 0) return out;
  const double* r = &records_[static_cast<std::size_t>(below) * record_size_];
  if (type_ == 2) {
    if (ticks > stops_[below]) return out;  // between constant-rate intervals
    const Eigen::Vector3d av(r[4], r[5], r[6]);
    const double angle = (ticks - times_[below]) * r[7] * av.norm();
    const Eigen::Matrix3d C0 = spice_quaternion_to_matrix(r[0], r[1], r[2], r[3]);
    // The CK frame turns at av (base coordinates): C(t) = C0 R(av, angle)^T.
    const Eigen::Matrix3d R = av.norm() > 0.0
                                  ? Eigen::AngleAxisd(angle, av.normalized()).toRotationMatrix()
                                  : Eigen::Matrix3d::Identity();
    out.C_ck_from_base = C0 * R.transpose();
    out.av_base_rad_s = av;
    out.has_av = true;
    out.found = true;
    return out;
  }
  // Type 3: the interpolation interval holding `ticks`, and its last record.
  const int interval =
      static_cast<int>(std::upper_bound(interval_starts_.begin(), interval_starts_.end(), ticks) -
                       interval_starts_.begin()) -
      1;
  if (interval < 0) return out;
  const Eigen::Vector3d av1 = has_av_ ? Eigen::Vector3d(r[4], r[5], r[6]) : Eigen::Vector3d::Zero();
  if (times_[below] == ticks) {
    out.found = true;
    out.C_ck_from_base = spice_quaternion_to_matrix(r[0], r[1], r[2], r[3]);
    out.av_base_rad_s = av1;
    out.has_av = has_av_;
    return out;
  }
  const double next_start = interval + 1 < static_cast<int>(interval_starts_.size())
                                ? interval_starts_[interval + 1]
                                : std::numeric_limits<double>::infinity();
  if (below + 1 >= n_ || times_[below + 1] >= next_start ||
      times_[below] < interval_starts_[interval]) {
    return out;  // after the interval's last record: a gap, no pointing
  }
  const double* r2 = r + record_size_;
  const double frac = (ticks - times_[below]) / (times_[below + 1] - times_[below]);
  // Constant angular rate between the records: the rotation from C1 toward C2 by the fraction
  // of their angle (the shorter way), i.e. the slerp of their unit quaternions.
  const Eigen::Quaterniond q1(r[0], r[1], r[2], r[3]);
  Eigen::Quaterniond q2(r2[0], r2[1], r2[2], r2[3]);
  // The half-angle of the pair was solved at load; its sign says q2 is taken negated.
  const double signed_theta = arc_theta_[below];
  if (std::signbit(signed_theta)) q2.coeffs() = -q2.coeffs();
  const double theta = std::abs(signed_theta);
  Eigen::Quaterniond q;
  if (theta < kSmallAngle_rad) {
    q.coeffs() = (1.0 - frac) * q1.coeffs() + frac * q2.coeffs();
  } else {
    const double s = std::sin(theta);
    q.coeffs() = (std::sin((1.0 - frac) * theta) / s) * q1.coeffs() +
                 (std::sin(frac * theta) / s) * q2.coeffs();
  }
  out.C_ck_from_base = q.normalized().toRotationMatrix();
  if (has_av_) {
    const Eigen::Vector3d av2(r2[4], r2[5], r2[6]);
    out.av_base_rad_s = av1 + frac * (av2 - av1);
  }
  out.has_av = has_av_;
  out.found = true;
  return out;
}

}  // namespace xcal::lidar::spice
