// DAF files (NAIF "DAF Required Reading") in either byte order, and the SPK and CK segment types
// xcal reads: SPK 2, 3 (Chebyshev), 8, 9 (Lagrange), 12, 13 (Hermite); CK 2 (constant rate
// intervals) and 3 (linear interpolation within interpolation intervals).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace xcal::lidar::spice {

/// One array summary of a DAF: ND doubles, NI integers and the array's name.
struct DafSummary {
  std::vector<double> d;
  std::vector<int> i;
  std::string name;
  int index = 0;   ///< 0-based position of the array in the file (the "segment index")
  int record = 0;  ///< 1-based summary record holding it
};

/// A DAF read whole into memory. Throws lidar::InputError naming the file and the byte offset,
/// record or summary for a truncated file, a wrong ID word, an unknown binary format, a summary
/// chain that loops or leaves the file, or an array whose addresses leave the file.
class DafFile {
 public:
  static DafFile read(const std::string& path);
  /// As read(), from bytes in memory (the fuzzer's entry); `path` names them in messages.
  static DafFile parse(std::vector<unsigned char> bytes, const std::string& path);

  const std::string& path() const { return path_; }
  const std::string& id_word() const { return id_word_; }  ///< e.g. "DAF/SPK", "DAF/CK"
  bool big_endian() const { return big_endian_; }
  int nd() const { return nd_; }
  int ni() const { return ni_; }
  const std::vector<DafSummary>& summaries() const { return summaries_; }
  /// Doubles at 1-based word addresses first..last (inclusive), in native order.
  std::vector<double> doubles(std::int64_t first, std::int64_t last) const;
  std::int64_t word_count() const { return static_cast<std::int64_t>(bytes_.size() / 8); }

 private:
  std::string path_;
  std::string id_word_;
  bool big_endian_ = false;
  int nd_ = 0;
  int ni_ = 0;
  std::vector<unsigned char> bytes_;
  std::vector<DafSummary> summaries_;
};

/// State of a target relative to a centre in the segment's frame: km and km/s.
using StateKm = Eigen::Matrix<double, 6, 1>;

/// One SPK segment, decoded and checked at load.
class SpkSegment {
 public:
  /// Throws InputError naming file, segment index and type when the type is not 2, 3, 8, 9,
  /// 12 or 13 or the segment's own bookkeeping is inconsistent.
  SpkSegment(const DafFile& daf, const DafSummary& summary);
  int target() const { return target_; }
  int center() const { return center_; }
  int frame() const { return frame_; }
  int type() const { return type_; }
  double start_et() const { return start_et_; }
  double end_et() const { return end_et_; }
  bool covers(double et) const { return et >= start_et_ && et <= end_et_; }
  const std::string& file() const { return file_; }
  int index() const { return index_; }
  /// State at et (which covers() must accept).
  StateKm state(double et) const;
  /// The epochs of the states of a discrete segment (types 8, 9, 12, 13), in order; empty for
  /// the Chebyshev types.
  std::vector<double> state_epochs() const;

 private:
  StateKm chebyshev(double et) const;
  StateKm discrete(double et) const;
  // Window nodes relative to the window's first epoch (returned) and the Hermite nodes z (2W)
  // and coefficients q (3 x 2W) of the window starting at state `first`.
  double window_nodes(int first, double* ts) const;
  void window_coefficients(int first, double* z, double* q) const;
  int target_ = 0, center_ = 0, frame_ = 0, type_ = 0, index_ = 0;
  double start_et_ = 0.0, end_et_ = 0.0;
  std::string file_;
  std::vector<double> data_;
  // Types 2, 3: first epoch, interval length, record size, record count, coefficients per axis.
  double init_ = 0.0, intlen_ = 0.0;
  int rsize_ = 0, n_ = 0, ncoef_ = 0;
  // Types 8, 12: first epoch and step; 9, 13: epochs. Window: states used per evaluation.
  double begin_ = 0.0, step_ = 0.0;
  int window_ = 0;
  std::vector<double> epochs_;
  std::vector<double> hermite_cache_;  // per window start: z (2W), then q (3 x 2W)
};

/// Pointing from one CK segment: the C-matrix (base frame -> CK frame coordinates) and the
/// angular velocity of the CK frame relative to the base, in base coordinates (rad/s).
struct CkPointing {
  bool found = false;
  Eigen::Matrix3d C_ck_from_base = Eigen::Matrix3d::Identity();
  Eigen::Vector3d av_base_rad_s = Eigen::Vector3d::Zero();
  bool has_av = false;
};

class CkSegment {
 public:
  /// Throws InputError naming file, segment index and type for types other than 2 and 3 and for
  /// inconsistent bookkeeping.
  CkSegment(const DafFile& daf, const DafSummary& summary);
  int instrument() const { return instrument_; }
  int base_frame() const { return base_frame_; }
  int type() const { return type_; }
  double start_ticks() const { return start_ticks_; }
  double end_ticks() const { return end_ticks_; }
  const std::string& file() const { return file_; }
  int index() const { return index_; }
  /// Pointing at encoded SCLK `ticks`; found = false outside the segment, in a gap between
  /// interpolation intervals (type 3) or between constant-rate intervals (type 2).
  CkPointing pointing(double ticks) const;
  /// The encoded SCLK epochs where the pointing is given: type 3 record times, type 2 interval
  /// starts and stops; sorted. Between two consecutive ones the rotation turns about one axis at
  /// a constant rate (type 3 within an interval, type 2 within its interval) or is not covered.
  std::vector<double> sample_ticks() const;

 private:
  int instrument_ = 0, base_frame_ = 0, type_ = 0, index_ = 0;
  bool has_av_ = false;
  double start_ticks_ = 0.0, end_ticks_ = 0.0;
  std::string file_;
  int n_ = 0, record_size_ = 0;
  std::vector<double> records_;
  std::vector<double> times_;            // type 3 record times, type 2 interval starts
  std::vector<double> stops_;            // type 2 interval stops
  std::vector<double> interval_starts_;  // type 3
  std::vector<double> arc_theta_;        // type 3: half-angle to the next record, < 0: negate it
};

/// Quaternion (SPICE order: cos(a/2), then the axis * sin(a/2)) -> its rotation matrix.
Eigen::Matrix3d spice_quaternion_to_matrix(double w, double x, double y, double z);

}  // namespace xcal::lidar::spice
