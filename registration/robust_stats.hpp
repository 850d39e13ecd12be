// Robust location and scale shared by the estimators of registration/: the median and the MAD
// scaled to a Gaussian SD, on scratch vectors (reordered in place, no copy) so that inner loops
// (ICP passes, GLS reweighting) do not allocate. The public NaN-skipping forms for residual
// series are median() and mad_sd() in registration/statistics.hpp, built on these.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

namespace xcal::registration {

/// The MAD of a Gaussian times this is its SD (Hampel 1974): 1 / Phi^-1(3/4) = 1.482602...,
/// rounded to the customary four decimals (the 1.6e-6 relative difference is far below any
/// scale estimate's sampling error). The one MAD constant of the project.
inline constexpr double kMadToSd = 1.4826;

/// Median of `values`, reordered in place (std::nth_element, O(n)); the mean of the two central
/// values for an even count; NaN when empty. NaN entries are not skipped: filter first.
inline double median_in_place(std::vector<double>& values) {
  if (values.empty()) return std::numeric_limits<double>::quiet_NaN();
  const std::size_t mid = values.size() / 2;
  const auto mid_it = values.begin() + static_cast<std::ptrdiff_t>(mid);
  std::nth_element(values.begin(), mid_it, values.end());
  const double upper = *mid_it;
  if (values.size() % 2 == 1) return upper;
  // After nth_element the lower half holds the smaller values: its maximum is the other one.
  return 0.5 * (upper + *std::max_element(values.begin(), mid_it));
}

/// Median of a copy of `values` (see median_in_place).
inline double median_of(std::vector<double> values) { return median_in_place(values); }

/// kMadToSd x median(|x - median(x)|) of `values`, reordered and overwritten in place with the
/// absolute deviations; NaN when empty.
inline double mad_sd_in_place(std::vector<double>& values) {
  const double m = median_in_place(values);
  if (std::isnan(m)) return m;
  for (double& v : values) v = std::abs(v - m);
  return kMadToSd * median_in_place(values);
}

/// kMadToSd x median(|x|): the robust SD of values whose centre is known to be 0 (residuals of
/// a fit), reordered in place; NaN when empty.
inline double mad_sd_about_zero_in_place(std::vector<double>& values) {
  for (double& v : values) v = std::abs(v);
  return kMadToSd * median_in_place(values);
}

}  // namespace xcal::registration
