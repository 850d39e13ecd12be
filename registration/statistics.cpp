// Robust and descriptive statistics, the requirement check and the weighted combination.
#include "registration/statistics.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "registration/robust_stats.hpp"

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<double> finite_values(const std::vector<double>& values) {
  std::vector<double> out;
  out.reserve(values.size());
  for (double v : values) {
    if (std::isfinite(v)) out.push_back(v);
  }
  return out;
}

// numpy's "linear" method on sorted values: rank q/100 (n - 1), interpolated.
double percentile_sorted(const std::vector<double>& sorted, double q) {
  if (sorted.empty()) return kNaN;
  const double rank = q / 100.0 * static_cast<double>(sorted.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(rank));
  const std::size_t hi = std::min(lo + 1, sorted.size() - 1);
  const double frac = rank - static_cast<double>(lo);
  return sorted[lo] + frac * (sorted[hi] - sorted[lo]);
}

void check_q(double q) {
  if (!(q >= 0.0 && q <= 100.0)) {
    throw std::invalid_argument("percentile: q = " + std::to_string(q) + ": must be in [0, 100]");
  }
}

}  // namespace

double median(const std::vector<double>& values) {
  std::vector<double> v = finite_values(values);
  return median_in_place(v);
}

double mad_sd(const std::vector<double>& values) {
  std::vector<double> v = finite_values(values);
  return mad_sd_in_place(v);
}

MeanSd mean_sd(const std::vector<double>& values) {
  MeanSd out;
  double sum = 0.0;
  for (double v : values) {
    if (std::isfinite(v)) {
      sum += v;
      ++out.n;
    }
  }
  if (out.n == 0) return out;
  out.mean = sum / static_cast<double>(out.n);
  double ss = 0.0;
  for (double v : values) {
    if (std::isfinite(v)) ss += (v - out.mean) * (v - out.mean);
  }
  out.sd = std::sqrt(ss / static_cast<double>(out.n));
  return out;
}

double percentile(const std::vector<double>& values, double q) {
  check_q(q);
  std::vector<double> v = finite_values(values);
  std::sort(v.begin(), v.end());
  return percentile_sorted(v, q);
}

std::vector<BinStat> binned_stats(const std::vector<double>& x, const std::vector<double>& y,
                                  const std::vector<double>& edges) {
  if (x.size() != y.size()) {
    throw std::invalid_argument("binned_stats: x has " + std::to_string(x.size()) +
                                " values, y has " + std::to_string(y.size()));
  }
  if (edges.size() < 2) {
    throw std::invalid_argument("binned_stats: " + std::to_string(edges.size()) +
                                " edges: need at least 2");
  }
  for (std::size_t k = 0; k < edges.size(); ++k) {
    if (!std::isfinite(edges[k]) || (k > 0 && !(edges[k] > edges[k - 1]))) {
      throw std::invalid_argument("binned_stats: edges[" + std::to_string(k) +
                                  "] = " + std::to_string(edges[k]) +
                                  ": edges must be finite and strictly increasing");
    }
  }
  const std::size_t n_bins = edges.size() - 1;
  std::vector<std::vector<double>> members(n_bins);
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i])) continue;
    if (x[i] < edges.front() || x[i] > edges.back()) continue;
    // upper_bound: x equal to an inner edge goes to the bin that starts there.
    auto k = static_cast<std::size_t>(std::upper_bound(edges.begin(), edges.end(), x[i]) -
                                      edges.begin()) -
             1;
    if (k == n_bins) k = n_bins - 1;  // x == last edge: the last bin is closed
    members[k].push_back(y[i]);
  }
  std::vector<BinStat> out(n_bins);
  for (std::size_t k = 0; k < n_bins; ++k) {
    BinStat& b = out[k];
    b.lo = edges[k];
    b.hi = edges[k + 1];
    std::vector<double>& v = members[k];
    b.n = v.size();
    if (v.empty()) continue;
    const MeanSd ms = mean_sd(v);
    b.mean = ms.mean;
    b.sd = ms.sd;
    std::sort(v.begin(), v.end());
    b.median = percentile_sorted(v, 50.0);
    b.p05 = percentile_sorted(v, 5.0);
    b.p95 = percentile_sorted(v, 95.0);
  }
  return out;
}

RequirementCheck check_requirement(double range_bias_m, double sg_sd_m, double mean_range_m,
                                   const lidar::Requirement& requirement) {
  RequirementCheck out;
  out.limit_3sigma_m = requirement.fixed_m + requirement.fraction_of_range * mean_range_m;
  // Comparisons with NaN are false: an unmeasured quantity never passes.
  out.mean_error_ok = std::abs(range_bias_m) <= out.limit_3sigma_m;
  out.variation_ok = requirement.sigma * sg_sd_m <= out.limit_3sigma_m;
  return out;
}

WeightedMean combine_estimates(const std::vector<double>& values,
                               const std::vector<double>& sigmas) {
  if (values.size() != sigmas.size()) {
    throw std::invalid_argument("combine_estimates: " + std::to_string(values.size()) +
                                " values but " + std::to_string(sigmas.size()) + " sigmas");
  }
  if (values.empty()) throw std::invalid_argument("combine_estimates: no estimates");
  double sum_w = 0.0;
  double sum_wx = 0.0;
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i]) || !std::isfinite(sigmas[i]) || !(sigmas[i] > 0.0)) {
      throw std::invalid_argument("combine_estimates: estimate " + std::to_string(i) + " = " +
                                  std::to_string(values[i]) + " +- " + std::to_string(sigmas[i]) +
                                  ": value must be finite and sigma finite and > 0");
    }
    const double w = 1.0 / (sigmas[i] * sigmas[i]);
    sum_w += w;
    sum_wx += w * values[i];
  }
  WeightedMean out;
  out.n = values.size();
  out.value = sum_wx / sum_w;
  out.sigma = 1.0 / std::sqrt(sum_w);
  if (out.n >= 2) {
    double chi2 = 0.0;
    for (std::size_t i = 0; i < values.size(); ++i) {
      const double r = (values[i] - out.value) / sigmas[i];
      chi2 += r * r;
    }
    out.chi2_per_dof = chi2 / static_cast<double>(out.n - 1);
    // Birge ratio: inflate, never deflate, when the scans disagree beyond their sigmas.
    if (out.chi2_per_dof > 1.0) out.sigma *= std::sqrt(out.chi2_per_dof);
  }
  return out;
}

}  // namespace xcal::registration
