// Range jumps of a flash LIDAR (GNC-2: +2.9 m, about 19.3 ns of round-trip time, over whole
// frames, in runs of any length): per-frame offsets of the range residuals from a baseline
// that no run can lift (a long-window low quantile first, then Savitzky-Golay through the
// frames that are not jumps), a two-component Gaussian mixture fitted by EM for the states and
// a two-state hidden Markov chain for the frames' posteriors.
// docs/formats.md, report.json range_jumps. Method and defaults: docs/statistics.md.
#pragma once

#include <cstddef>
#include <limits>
#include <string>
#include <vector>

#include "registration/savitzky_golay.hpp"

namespace xcal::registration {

/// Detector settings. Metres.
struct RangeJumpOptions {
  /// Prior jump size: seeds the jump component of the mixture. The detector is not tied to it:
  /// EM is also seeded from the data (the mean offset of the frames beyond
  /// seed_threshold_sigma), so jumps of other sizes are found (tests: 1.5-5 m at 0.5 m jitter).
  /// Its sign picks the side searched unless two_sided. Must be finite and != 0.
  double expected_jump_m = 2.9;
  bool two_sided = false;  ///< also search jumps of the opposite sign
  /// Baseline of the rounds: Savitzky-Golay through the frames not (possibly) jumps; under a
  /// run, the local polynomial through the frames on both sides (docs/statistics.md).
  SavitzkyGolayOptions baseline = {};
  /// First baseline: the running init_quantile over init_window frames. A low quantile of a
  /// long window sits on the baseline frames as long as jumps fill less than 1 - init_quantile
  /// of the window (runs of up to about 450 frames in the default 601). Odd, >= 3.
  int init_window = 601;
  double init_quantile = 0.25;  ///< in (0, 0.5]
  /// The jump component must sit at least this many noise SDs from the baseline component.
  double min_separation_sigma = 3.0;
  /// A frame is a jump frame when its posterior probability of the jump state exceeds this.
  /// In (0, 1).
  double posterior_threshold = 0.5;
  /// Frames whose jump posterior exceeds this are left out of the next round's baseline (more
  /// than are called jumps: a missed jump frame inside the fit lifts the baseline under its
  /// neighbours). In (0, posterior_threshold].
  double baseline_exclusion_posterior = 0.1;
  /// The size and the acceptance come from the gap offsets (from the baseline through the
  /// non-jump frames) within this many frames (by position among frames with data) of a
  /// fitted frame: deeper inside a long run that baseline is an extrapolation. Also the edge
  /// width of the per-run check.
  std::size_t edge_frames = 5;
  /// Frames farther than this many noise SDs from both states' means are left out of the
  /// baseline fits (heavy-tailed noise, frame-wide outliers). > 0.
  double baseline_outlier_sigma = 4.0;
  /// Hidden-Markov transition P(jump -> baseline) between consecutive frames with data, fixed
  /// (the baseline -> jump rate is fitted by Baum-Welch): a learned run-end rate would make the
  /// run-length mix of one scan a prior against the others (a few 300-frame runs would make
  /// single jump frames implausible). 0.5 gives a run no prior length. In (0, 1).
  double run_end_probability = 0.5;
  /// Per-run check: a run is kept only when the mean of its gap offsets over its first and
  /// last edge_frames frames (n of them) is closer to mu1 than to mu0 and within
  /// run_size_tolerance_sigma x sqrt(s^2 / n + run_size_spread_m^2) of mu1 (a frame-wide
  /// +10 m outlier is not a 2.9 m jump; a run without a step at its edges is none).
  /// run_size_tolerance_sigma > 0, run_size_spread_m >= 0 (allowed run-to-run spread of the
  /// jump size and of the baseline).
  double run_size_tolerance_sigma = 4.0;
  double run_size_spread_m = 0.3;
  /// Jumps are one-sided, noise tails symmetric: with n classified frames and m frames as far
  /// from the baseline on the other side (the mirror), (n - m) / n must be at least this (the
  /// mirror estimates the false alarms: at least this precision). Rejects heavy-tailed noise
  /// (Student t, 4 dof: 0.4-0.8 % of frames flagged without it). In [0, 1].
  double min_excess_over_mirror = 0.5;
  std::size_t min_jump_frames = 3;  ///< fewer classified jump frames: no jumps (>= 1)
  /// BIC(one Gaussian) - BIC(mixture) must exceed this (Kass & Raftery 1995: > 10 is "very
  /// strong" evidence). >= 0.
  double min_bic_improvement = 10.0;
  double seed_threshold_sigma = 3.0;  ///< data seed: offsets beyond this many robust SDs (> 0)
  /// Baseline / classification rounds after the first classification (>= 1); they stop when
  /// the baseline exclusions no longer change.
  int max_rounds = 10;
  int max_em_iterations = 200;  ///< of the mixture EM (>= 1); a fit still moving is rejected
  double em_tolerance = 1e-10;  ///< on the change of mean log-likelihood (> 0)
  /// One message per broken rule (the baseline's included), e.g. "posterior_threshold = 1.2:
  /// must be in (0, 1)".
  std::vector<std::string> validate() const;
};

struct RangeJumpResult {
  std::vector<std::size_t> frames;  ///< 0-based indices into the input series, increasing
  std::vector<char> is_jump;        ///< per input sample (0 where there is no data)
  std::size_t count = 0;            ///< frames.size()
  double fraction = 0.0;            ///< count / frames with data
  /// mu1 - mu0 of the fitted mixture: the posterior-weighted mean offset of the jump frames
  /// minus that of the baseline frames (unbiased by the decision threshold); NaN when none.
  double size_m = std::numeric_limits<double>::quiet_NaN();
  /// Standard error of size_m: from the mixture's empirical information (outer products of the
  /// per-frame scores, Meilijson 1989: it accounts for frames the two components share), and at
  /// least the cluster-sandwich error of the kept runs' edge means (frames of one edge share
  /// its baseline's error); NaN when none found.
  double size_sigma_m = std::numeric_limits<double>::quiet_NaN();
  /// SD (ddof 0) of the offsets of the frames classified as jumps: larger than noise_sd_m when
  /// the jump size varies from frame to frame. NaN when none found.
  double jump_sd_m = std::numeric_limits<double>::quiet_NaN();
  /// The mixture's tied SD s; without jumps the SD of all offsets.
  double noise_sd_m = std::numeric_limits<double>::quiet_NaN();
  /// BIC(1) - BIC(2) of the mixture on the final offsets.
  double bic_improvement = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> offset_m;  ///< per input sample: residual minus baseline (NaN: no data)
  /// Fitted hidden-Markov P(baseline -> jump) per frame; NaN when none found.
  double run_start_probability = std::numeric_limits<double>::quiet_NaN();
  std::size_t runs = 0;           ///< runs of consecutive jump frames (frames with data)
  std::size_t rejected_runs = 0;  ///< runs dropped by the per-run size check
  int rounds = 0;
  std::string status;   ///< "ok" (with or without jumps) or "failed" (too few frames)
  std::string message;  ///< why jumps were, or were not, found
};

/// Finds the frames of a residual series (one value per frame, metres, NaN where a frame has no
/// valid return; t non-decreasing where finite, seconds) that carry a range jump. Pass the
/// series indexed like the frames in the scan's file so that `frames` are file frame indices.
/// 1. First classification: offsets d = y - (running init_quantile over init_window frames),
///    then EM for p(d) = (1 - pi) N(mu0, s^2) + pi N(mu1, s^2) seeded from expected_jump_m and
///    from the data; if no mixture is accepted there, once more on d = y - SG(y).
/// 2. Rounds: the posteriors of a two-state hidden Markov chain on the level offsets with the
///    mixture's states (P(jump -> baseline) = run_end_probability, P(baseline -> jump) by
///    Baum-Welch); runs without the jump's step at their edges dropped (per-run check); the
///    level baseline, Savitzky-Golay through y - (mu1 - mu0) on confident jump frames and y on
///    the others (ambiguous, outlying and dropped frames left out): the offsets classified; the
///    gap baseline, Savitzky-Golay through the frames of posterior <= baseline_exclusion_
///    posterior only (not outlying, not dropped): the mixture refitted on its offsets within
///    edge_frames of a fitted frame (size and acceptance).
/// A mixture is accepted only when |mu1 - mu0| >= min_separation_sigma s, at least
/// min_jump_frames frames are classified as jumps, few enough frames sit as far on the other
/// side (min_excess_over_mirror), and BIC improves by min_bic_improvement over one Gaussian;
/// otherwise no jumps (status "ok", count 0). Rounds stop when the baseline exclusions no
/// longer change (the message says so when max_rounds stopped them instead).
/// Throws std::invalid_argument when the sizes differ, t decreases somewhere, or
/// options.validate() is not empty.
RangeJumpResult detect_range_jumps(const std::vector<double>& t,
                                   const std::vector<double>& frame_residual_m,
                                   const RangeJumpOptions& options = {});

}  // namespace xcal::registration
