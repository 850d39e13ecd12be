// A set of loaded SPICE kernels and the geometry xcal asks of them: states (spkgeo / spkezr),
// frame rotations (pxform / sxform) through PCK, CK and TK frames, time and clock conversions.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "lidar/spice/daf.hpp"
#include "lidar/spice/dsk.hpp"
#include "lidar/spice/pool.hpp"
#include "lidar/spice/time_kernels.hpp"

namespace xcal::lidar::spice {

enum class SpiceStatus {
  kOk,
  kOutsideEphemeris,  ///< no SPK data chain the bodies at the epoch
  kNoPointing,        ///< no CK pointing at the epoch (outside coverage or in a gap)
  kUnknownName,       ///< a body or frame no loaded kernel defines
  kUnsupported,       ///< a frame class or correction xcal does not evaluate
};

/// Geometric or apparent state of a target relative to an observer. Metres, m/s.
struct StateResult {
  SpiceStatus status = SpiceStatus::kOk;
  std::string message;  ///< why not kOk, in words naming the bodies, frame and epoch
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d velocity_m_s = Eigen::Vector3d::Zero();
  double light_time_s = 0.0;  ///< one-way light time (|position| / c, or the corrected one)
  bool ok() const { return status == SpiceStatus::kOk; }
};

/// Rotation of coordinates from one frame to another (v_to = R_to_from v_from), and the 6x6
/// state transformation [[R, 0], [dR/dt, R]] (SPICE's sxform).
struct RotationResult {
  SpiceStatus status = SpiceStatus::kOk;
  std::string message;
  Eigen::Matrix3d R_to_from = Eigen::Matrix3d::Identity();
  Eigen::Matrix<double, 6, 6> state_transform = Eigen::Matrix<double, 6, 6>::Identity();
  bool ok() const { return status == SpiceStatus::kOk; }
};

/// SPICE's aberration corrections (spkezr's abcorr strings).
enum class Aberration { kNone, kLt, kLtS, kCn, kCnS, kXlt, kXltS, kXcn, kXcnS };
/// "NONE", "LT", "LT+S", "CN", "CN+S", "XLT", "XLT+S", "XCN", "XCN+S" (case and blanks ignored).
/// Throws std::invalid_argument naming the string.
Aberration parse_aberration(const std::string& text);

/// Loading is not thread-safe; once loaded, every const member may be called from many threads
/// at once (the segment cache is per thread).
class KernelSet {
 public:
  KernelSet() = default;
  /// Loads a kernel by its contents: a meta-kernel (KERNELS_TO_LOAD, with PATH_SYMBOLS /
  /// PATH_VALUES; relative paths from the meta-kernel's folder), a text kernel, an SPK or CK
  /// (DAF) or a DSK (DAS). Throws lidar::InputError naming the file and place for bad or
  /// unsupported content and for missing files.
  void load(const std::string& path);

  /// Geometric state of target wrt observer at ET in `frame` (spkgeo): chains through centres,
  /// the later loaded file and the later segment winning.
  StateResult state(int target_id, int observer_id, double et, const std::string& frame) const;
  /// The same in J2000 (the per-shot form: no frame name to look at).
  StateResult state(int target_id, int observer_id, double et) const;
  /// Apparent state (spkezr) in an inertial frame, with light time and stellar aberration.
  StateResult state_corrected(int target_id, int observer_id, const std::string& frame,
                              Aberration correction, double et) const;
  /// pxform / sxform. Throws InputError for a frame chain that loops, a CK frame without its
  /// SCLK kernel or a PCK frame without its body's constants.
  RotationResult rotation(const std::string& from_frame, const std::string& to_frame,
                          double et) const;
  RotationResult rotation(int from_frame_id, int to_frame_id, double et) const;

  /// A frame as its FK defines it; J2000 and ECLIPJ2000 are built in (class 1).
  struct FrameInfo {
    int id = 0;
    std::string name;
    int frame_class = 0;  ///< 1 inertial, 2 PCK, 3 CK, 4 TK, 5 dynamic, 6 switch
    int class_id = 0;     ///< PCK: the body; CK: the CK id
    int center = 0;
    int sclk_id = 0;      ///< CK frames: the clock their CK is read with (0: none set)
    std::string file;     ///< where FRAME_<id>_NAME was set (empty for the built-ins)
    int line = 0;
  };
  std::optional<FrameInfo> frame_info(const std::string& name) const;
  /// The CK frames a frame's rotation to J2000 reads: those on its TK chain and below it (through
  /// each CK's base frame), nearest first. Empty for a frame fixed to J2000 or a PCK frame.
  std::vector<FrameInfo> ck_frames_below(const std::string& name) const;

  std::optional<int> frame_id(const std::string& name) const;
  std::optional<std::string> frame_name(int id) const;
  /// NAIF body codes: NAIF_BODY_NAME/CODE pairs, a few built-ins, or a number in the string.
  std::optional<int> body_id(const std::string& name) const;

  /// UTC <-> ET with the loaded LSK (the built-in table until one is loaded).
  double str2et(const std::string& utc) const { return lsk_.str2et(utc); }
  std::string et2utc(double et, int digits = 6) const { return lsk_.et2utc(et, digits); }
  const LeapSeconds& leap_seconds() const { return lsk_; }
  /// The clock of a spacecraft (SCLK id, e.g. -64). Throws InputError when none is loaded.
  const Sclk& sclk(int sclk_id) const;
  double et_to_ticks(int sclk_id, double et) const { return sclk(sclk_id).et_to_ticks(et, lsk_); }
  double ticks_to_et(int sclk_id, double ticks) const {
    return sclk(sclk_id).ticks_to_et(ticks, lsk_);
  }

  const KernelPool& pool() const { return pool_; }
  const std::vector<SpkSegment>& spk_segments() const { return spk_; }
  const std::vector<CkSegment>& ck_segments() const { return ck_; }
  const std::vector<DskPlateModel>& dsk_models() const { return dsk_; }
  const std::vector<std::string>& loaded_files() const { return files_; }

 private:
  struct FrameDef {
    int id = 0;
    std::string name;
    int frame_class = 0;
    int class_id = 0;
    int center = 0;
    std::string file;  // where FRAME_<id>_NAME was set
    int line = 0;
    bool has_ck_sclk = false;  // class 3: CK_<class_id>_SCLK is set, naming clock ck_sclk_id
    int ck_sclk_id = 0;
  };
  struct Transform {  // frame_from_J2000 and its rate
    SpiceStatus status = SpiceStatus::kOk;
    std::string message;
    Eigen::Matrix3d M = Eigen::Matrix3d::Identity();
    Eigen::Matrix3d dM = Eigen::Matrix3d::Zero();
  };
  void load_meta(const std::string& path, const KernelPool& meta, int depth);
  void load_one(const std::string& path, int depth);
  void refresh();
  Transform from_j2000(int frame_id, double et, int depth) const;
  Transform tk_from_relative(const FrameDef& f, double et, int depth) const;
  // One TK link: TK coordinates from RELATIVE coordinates, and the RELATIVE frame's id. False
  // (with the status in `unknown`) when the RELATIVE frame is not defined.
  bool tk_step(const FrameDef& f, Eigen::Matrix3d* M, int* relative_id, Transform* unknown) const;
  // The TK links above a frame: ids[0] = the frame, ..., ids.back() the first non-TK frame (the
  // anchor); M_from_anchor[k] = ids[k] coordinates from anchor coordinates.
  struct TkChain {
    std::vector<int> ids;
    std::vector<Eigen::Matrix3d> M_from_anchor;
  };
  TkChain tk_chain(int id) const;
  Transform pck_from_j2000(const FrameDef& f, double et) const;
  Transform ck_from_j2000(const FrameDef& f, double et, int depth) const;
  // The chain of centres of `body` at an epoch: each link's body and the segment giving its
  // state wrt the next link's body (-1 for the last).
  static constexpr int kMaxChainLinks = 32;
  struct Link {
    int body;
    int segment;
  };
  struct Chain {
    Link links[kMaxChainLinks];
    int size = 0;
  };
  // Stops at `stop_at` when the chain reaches it.
  bool chain(int body, double et, int stop_at, Chain* c, std::string* why) const;
  StateKm link_state(const Link& link, double et) const;
  // The highest-priority SPK segment of `body` covering et, or -1.
  int select_segment(int body, double et) const;
  StateResult relative_km(int target, int observer, double et_target, double et_observer,
                          StateKm* out) const;

  KernelPool pool_;
  LeapSeconds lsk_;
  std::map<int, Sclk> sclks_;
  std::map<int, FrameDef> frames_;
  std::map<std::string, int> frame_ids_;
  std::vector<SpkSegment> spk_;
  std::vector<CkSegment> ck_;
  std::vector<DskPlateModel> dsk_;
  std::unordered_map<int, std::vector<int>> spk_by_target_;  // highest priority first
  std::unordered_map<int, std::vector<int>> ck_by_instrument_;
  std::vector<std::string> files_;
  std::uint64_t generation_ = 0;  // changes at every load (keys the per-thread segment cache)
};

/// The rotation between two frames fixed to each other (TK links only between them, the same
/// CK frames below both), evaluated at the first CK record of the CK frames below `to` (any
/// epoch with pointing gives the same matrix) or at ET 0 when there are none.
RotationResult fixed_rotation(const KernelSet& kernels, const std::string& from,
                              const std::string& to);

}  // namespace xcal::lidar::spice
