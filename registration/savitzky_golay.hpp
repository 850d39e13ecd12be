// Savitzky-Golay smoothing (Savitzky & Golay 1964): a local least-squares polynomial through a
// window of samples, evaluated at the sample. Used to remove terrain-model structure from range
// residuals before taking the instrument precision (docs/formats.md, precision.sg_sd_m: cubic,
// 51 points, the paper's Table 3) and as the baseline of the range-jump detector.
#pragma once

#include <cstddef>
#include <limits>
#include <string>
#include <vector>

namespace xcal::registration {

/// Settings of the smoothing on an uneven time axis. Defaults are the paper's (cubic, 51 points).
struct SavitzkyGolayOptions {
  int window = 51;  ///< samples per local fit; odd, >= 3, > order.
  int order = 3;    ///< polynomial order; >= 0, < window.
  /// A step between consecutive samples with data larger than this times the median step
  /// splits the series into segments smoothed independently (a data gap, e.g. frames without
  /// a return). Must be >= 1.
  double max_gap_factor = 3.0;
  /// One message per broken rule, e.g. "window = 50: must be odd".
  std::vector<std::string> validate() const;
};

/// Weights w_j (j = 0 .. window-1) such that sum_j w_j y_j is the value at sample `position`
/// (0-based in the window) of the order-`order` least-squares polynomial through `window` evenly
/// spaced samples. position = window / 2 gives the classic convolution coefficients, e.g.
/// (-3, 12, 17, 12, -3) / 35 for window 5, order 2 or 3.
/// Throws std::invalid_argument for window < 1, order < 0, order >= window or a position outside
/// the window.
std::vector<double> savitzky_golay_weights(int window, int order, int position);

/// Smooths evenly spaced samples. Interior samples use the centred window; the first and last
/// window/2 samples use the polynomial fitted to the first (last) `window` samples evaluated at
/// the sample (exact at the ends: a polynomial of degree <= order is reproduced everywhere; no
/// padding). A series shorter than the window is fitted with one polynomial of order
/// min(order, y.size() - 1). Throws std::invalid_argument for an even window, window < 3,
/// order < 0, order >= window, or a non-finite sample (use the time-axis overload for gaps).
std::vector<double> savitzky_golay_smooth(const std::vector<double>& y, int window, int order);

/// Smooths samples on an uneven time axis, with gaps and missing values. A sample "has data"
/// when t and y are finite; samples without data are skipped and are NaN in the output.
/// Segments are split where the step between consecutive samples with data exceeds
/// max_gap_factor times the median positive step. In each segment of n samples, sample k is
/// the value at t_k of the least-squares polynomial on the actual t of the `window` samples
/// centred on k (clamped to the first / last `window` samples of the segment at its ends); a
/// segment with n < window is fitted with one polynomial of order min(order, n - 1). Repeated
/// epochs (ties) are allowed; a window with fewer than order + 1 distinct t is fitted with
/// order (distinct - 1). Runs in parallel (TBB); the result does not depend on the threads.
/// Throws std::invalid_argument when t and y differ in size, the finite t decrease somewhere,
/// or options.validate() is not empty.
std::vector<double> savitzky_golay_smooth(const std::vector<double>& t,
                                          const std::vector<double>& y,
                                          const SavitzkyGolayOptions& options = {});

/// Like the time-axis savitzky_golay_smooth, but the samples with exclude[i] != 0 are left out
/// of the fits and still receive the fitted value (the baseline under a jump frame). Segments
/// are found on all samples with data, so excluded samples never split a segment. In a segment,
/// the local fit for sample k uses the `window` non-excluded samples nearest to k in index
/// (clamped at the segment's ends); a segment with m < window non-excluded samples uses one
/// polynomial of order min(order, m - 1); one with none gives NaN. `exclude` may be empty (none).
/// Throws as savitzky_golay_smooth, and when exclude is neither empty nor of t's size.
std::vector<double> savitzky_golay_baseline(const std::vector<double>& t,
                                            const std::vector<double>& y,
                                            const std::vector<char>& exclude,
                                            const SavitzkyGolayOptions& options = {});

/// The precision after removing terrain structure (docs/formats.md, precision.sg_sd_m).
struct DetrendedPrecision {
  double sd_m = std::numeric_limits<double>::quiet_NaN();  ///< NaN when status is "failed"
  std::size_t n = 0;                                       ///< residuals in the SD
  int window = 0;
  int order = 0;
  std::string status;   ///< "ok" or "failed"
  std::string message;  ///< what was left out and why, in words
};

/// SD (ddof 0, about the mean of the residuals) of y minus its Savitzky-Golay baseline, taken
/// over samples with data that are not excluded (exclude: jump frames; may be empty). The
/// excluded samples are also left out of the fits (savitzky_golay_baseline). Samples in a
/// segment with fewer than `window` non-excluded samples are left out of the SD (a short
/// polynomial fit there would absorb the noise) and counted in the message. On white noise of
/// SD s this is about sqrt(1 - h0) s = 0.978 s for the 51-point cubic (h0 = 0.0441, the central
/// weight). Status "failed" (sd_m NaN) when fewer than 2 residuals remain.
/// Throws as savitzky_golay_baseline.
DetrendedPrecision sg_detrended_sd(const std::vector<double>& t, const std::vector<double>& y,
                                   const std::vector<char>& exclude,
                                   const SavitzkyGolayOptions& options = {});

}  // namespace xcal::registration
