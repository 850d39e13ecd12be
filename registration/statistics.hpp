// Descriptive and robust statistics of residuals (medians, MAD, percentiles, binned statistics
// against intensity and range), the instrument-requirement check (docs/formats.md,
// report.json requirement) and the inverse-variance combination of per-scan estimates into a
// per-instrument value. NaN samples are skipped everywhere (they are frames or shots without a
// value); an empty input gives NaN.
#pragma once

#include <cstddef>
#include <limits>
#include <vector>

#include "lidar/campaign.hpp"

namespace xcal::registration {

/// Median of the finite values (mean of the two central ones for an even count); NaN if none.
double median(const std::vector<double>& values);

/// Robust SD: 1.4826 x median(|x - median(x)|) (the MAD scaled to a Gaussian SD); NaN if none.
double mad_sd(const std::vector<double>& values);

struct MeanSd {
  double mean = std::numeric_limits<double>::quiet_NaN();
  double sd = std::numeric_limits<double>::quiet_NaN();  ///< ddof 0 (numpy's std default)
  std::size_t n = 0;                                     ///< finite values used
};

/// Mean and SD (ddof 0) of the finite values, two-pass (no cancellation); NaN if none.
MeanSd mean_sd(const std::vector<double>& values);

/// Percentile q in [0, 100] of the finite values, linear interpolation between order statistics
/// (numpy.percentile's default, "linear": rank q/100 (n - 1)). NaN if none.
/// Throws std::invalid_argument for q outside [0, 100] or NaN.
double percentile(const std::vector<double>& values, double q);

/// Statistics of the y whose x falls in [lo, hi).
struct BinStat {
  double lo = 0.0;
  double hi = 0.0;
  std::size_t n = 0;
  double median = std::numeric_limits<double>::quiet_NaN();  ///< NaN in an empty bin, likewise:
  double mean = std::numeric_limits<double>::quiet_NaN();
  double sd = std::numeric_limits<double>::quiet_NaN();  ///< ddof 0
  double p05 = std::numeric_limits<double>::quiet_NaN();
  double p95 = std::numeric_limits<double>::quiet_NaN();
};

/// One BinStat per pair of consecutive edges; bins are [edges[k], edges[k+1]), the last one
/// closed [.., edges.back()] (numpy.histogram's convention). Pairs where x or y is NaN, and x
/// outside the edges, are skipped. Throws std::invalid_argument when x and y differ in size,
/// there are fewer than 2 edges, or the edges are not finite and strictly increasing.
std::vector<BinStat> binned_stats(const std::vector<double>& x, const std::vector<double>& y,
                                  const std::vector<double>& edges);

struct RequirementCheck {
  double limit_3sigma_m = std::numeric_limits<double>::quiet_NaN();  ///< fixed + fraction x range
  bool mean_error_ok = false;                                        ///< |range bias| <= limit
  bool variation_ok = false;  ///< requirement.sigma x sg_sd <= limit
};

/// The instrument requirement (docs/formats.md): limit = fixed_m + fraction_of_range x
/// mean_range_m (6.6 m at 650 m with the defaults 0.1 m and 1 %). A NaN input makes the check
/// that needs it false (and the limit NaN when the range is NaN): nothing passes unmeasured.
RequirementCheck check_requirement(double range_bias_m, double sg_sd_m, double mean_range_m,
                                   const lidar::Requirement& requirement = {});

struct WeightedMean {
  double value = std::numeric_limits<double>::quiet_NaN();
  /// 1 / sqrt(sum w), w = 1 / sigma^2, multiplied by sqrt(chi2_per_dof) when that exceeds 1
  /// (the scans scatter more than their sigmas say: the Birge ratio, PDG's scale factor); never
  /// scaled down.
  double sigma = std::numeric_limits<double>::quiet_NaN();
  /// sum w (x - value)^2 / (n - 1); NaN for a single estimate (no scaling then).
  double chi2_per_dof = std::numeric_limits<double>::quiet_NaN();
  std::size_t n = 0;
};

/// Inverse-variance weighted mean of per-scan estimates (the per-instrument combination).
/// Throws std::invalid_argument when the sizes differ, the input is empty, or a value is not
/// finite or a sigma is not finite and > 0 (leave failed scans out before calling).
WeightedMean combine_estimates(const std::vector<double>& values,
                               const std::vector<double>& sigmas);

}  // namespace xcal::registration
