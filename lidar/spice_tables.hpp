// The world's tables from SPICE kernels: SPK states resampled into a cubic Hermite table whose
// error against the kernel is bounded, CK pointing sampled at its own records (where slerp
// reproduces CK types 2 and 3 exactly), coverage gaps kept as gaps (docs/spice.md).
#pragma once

#include <string>
#include <vector>

#include "lidar/ephemeris.hpp"
#include "lidar/spice/kernel_set.hpp"

namespace xcal::lidar {

struct SpiceTableOptions {
  /// Largest distance allowed between the Hermite table and the kernel's state, checked at the
  /// quarter points of every interval (an interval failing it is halved).
  double position_tolerance_m = 1e-4;
  /// The coarsest interval tried (and the longest a table interval may be).
  double initial_step_s = 60.0;
  /// Intervals are not halved below this (only at a discontinuity of the kernels' states, where
  /// segments of different files meet).
  double min_step_s = 1e-3;
  /// Pointing samples further apart in angle than this get samples between them (a long type 2
  /// interval: slerp is exact for a constant rate only below half a turn).
  double max_sample_turn_rad = 0.5;
  std::vector<std::string> validate() const;
};

/// A time span, TDB seconds past J2000 (ET).
struct EtSpan {
  double begin_s = 0.0;
  double end_s = 0.0;
  bool empty() const { return !(end_s > begin_s); }
};

/// The hull of the SPK segments of `target` (first start to last end), or an empty span.
EtSpan spk_hull(const spice::KernelSet& kernels, int target);
/// The hull of the CK pointing `frame` reads (its nearest CK frame's segments), or an empty span.
EtSpan ck_hull(const spice::KernelSet& kernels, const std::string& frame);

/// Geometric state of `target` wrt `observer` (J2000, metres) over `span`, resampled: samples
/// at every SPK segment boundary and at most initial_step_s apart, halved until the quarter
/// points agree with the kernel to position_tolerance_m (plus the double rounding of the
/// position). Pieces without data are gaps; the table starts and ends with covered samples.
/// Throws InputError naming the kernels when no part of the span is covered.
EphemerisTable tabulate_spk(const spice::KernelSet& kernels, int target, int observer,
                            const EtSpan& span, const SpiceTableOptions& options = {});

/// q_S_to_N of `frame` (R_N_from_S = the rotation from `frame` to J2000) at every CK record and
/// interval bound in `span`, with gaps where the CK has none. Throws InputError naming the frame
/// when no pointing lies in the span.
AttitudeTable tabulate_ck(const spice::KernelSet& kernels, const std::string& frame,
                          const EtSpan& span, const SpiceTableOptions& options = {});

}  // namespace xcal::lidar
