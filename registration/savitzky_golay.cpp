// Savitzky-Golay smoothing on even and uneven axes, and the detrended precision.
#include "registration/savitzky_golay.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

void throw_if_invalid(const SavitzkyGolayOptions& options) {
  const std::vector<std::string> problems = options.validate();
  if (problems.empty()) return;
  std::string all = "SavitzkyGolayOptions:";
  for (const std::string& p : problems) all += " " + p + ";";
  throw std::invalid_argument(all);
}

// Value at x = 0 of the least-squares polynomial of `order` through (x_j, y_j). The abscissae
// are centred on their mean and scaled to [-1, 1] first, so that the monomial Gram matrix stays
// well conditioned (below about 1e3 up to order 5); then the normal equations, in fixed-size
// storage (no allocation: this runs once per sample), solved by Cholesky, lose at most about
// 1e-13 relative. Higher orders take Householder QR of the Vandermonde matrix.
double local_fit_at_zero(const double* x, const double* y, int n, int order) {
  // Repeated epochs (ties) carry less information: at most distinct - 1 for the order.
  int distinct = n > 0 ? 1 : 0;
  for (int j = 1; j < n; ++j) distinct += x[j] > x[j - 1];
  order = std::min(order, distinct - 1);
  double centre = 0.0;
  for (int j = 0; j < n; ++j) centre += x[j];
  centre /= n;
  double scale = 0.0;
  for (int j = 0; j < n; ++j) scale = std::max(scale, std::abs(x[j] - centre));
  if (scale == 0.0) scale = 1.0;
  const double u0 = -centre / scale;  // where x = 0 lands
  constexpr int kMaxNormalOrder = 5;
  if (order <= kMaxNormalOrder) {
    using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxNormalOrder + 1,
                              kMaxNormalOrder + 1>;
    using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxNormalOrder + 1, 1>;
    double moments[2 * kMaxNormalOrder + 1] = {};
    Vec b = Vec::Zero(order + 1);
    for (int j = 0; j < n; ++j) {
      const double u = (x[j] - centre) / scale;
      double p = 1.0;
      for (int k = 0; k <= 2 * order; ++k) {
        moments[k] += p;
        if (k <= order) b(k) += p * y[j];
        p *= u;
      }
    }
    Mat G(order + 1, order + 1);
    for (int r = 0; r <= order; ++r) {
      for (int c = 0; c <= order; ++c) G(r, c) = moments[r + c];
    }
    const Vec coef = G.llt().solve(b);
    double value = 0.0;
    for (int k = order; k >= 0; --k) value = value * u0 + coef(k);  // Horner
    return value;
  }
  Eigen::MatrixXd A(n, order + 1);
  Eigen::VectorXd b(n);
  for (int j = 0; j < n; ++j) {
    const double u = (x[j] - centre) / scale;
    double p = 1.0;
    for (int c = 0; c <= order; ++c) {
      A(j, c) = p;
      p *= u;
    }
    b(j) = y[j];
  }
  const Eigen::VectorXd coef = A.householderQr().solve(b);
  double value = 0.0;
  for (int k = order; k >= 0; --k) value = value * u0 + coef(k);
  return value;
}

// Samples with data: finite t and y.
std::vector<std::size_t> data_indices(const std::vector<double>& t, const std::vector<double>& y) {
  std::vector<std::size_t> out;
  out.reserve(t.size());
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (std::isfinite(t[i]) && std::isfinite(y[i])) out.push_back(i);
  }
  return out;
}

void check_time_axis(const std::vector<double>& t, const std::vector<double>& y,
                     const std::vector<char>* exclude) {
  if (t.size() != y.size()) {
    throw std::invalid_argument(
        fmt::format("Savitzky-Golay: t has {} samples, y has {}", t.size(), y.size()));
  }
  if (exclude && !exclude->empty() && exclude->size() != t.size()) {
    throw std::invalid_argument(
        fmt::format("Savitzky-Golay: exclude has {} entries, t has {}", exclude->size(), t.size()));
  }
  double previous = -std::numeric_limits<double>::infinity();
  std::size_t previous_index = 0;
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i])) continue;
    if (t[i] < previous) {
      throw std::invalid_argument(fmt::format(
          "Savitzky-Golay: t[{}] = {:.17g} is before t[{}] = {:.17g}: the finite t must be "
          "non-decreasing",
          i, t[i], previous_index, previous));
    }
    previous = t[i];
    previous_index = i;
  }
}

// Half-open ranges [begin, end) into the data-index list, split where a step exceeds
// max_gap_factor x the median positive step.
std::vector<std::pair<std::size_t, std::size_t>> split_segments(
    const std::vector<double>& t, const std::vector<std::size_t>& data, double max_gap_factor) {
  std::vector<std::pair<std::size_t, std::size_t>> segments;
  if (data.empty()) return segments;
  std::vector<double> steps;
  steps.reserve(data.size());
  for (std::size_t k = 1; k < data.size(); ++k) steps.push_back(t[data[k]] - t[data[k - 1]]);
  // The median of the positive steps (ties, repeated epochs, say nothing about the cadence);
  // with none, nothing splits.
  double median_step = std::numeric_limits<double>::infinity();
  std::vector<double> sorted;
  sorted.reserve(steps.size());
  for (double s : steps) {
    if (s > 0.0) sorted.push_back(s);
  }
  if (!sorted.empty()) {
    const std::size_t mid = sorted.size() / 2;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(mid),
                     sorted.end());
    median_step = sorted[mid];
    if (sorted.size() % 2 == 0) {
      median_step = 0.5 * (median_step +
                           *std::max_element(sorted.begin(),
                                             sorted.begin() + static_cast<std::ptrdiff_t>(mid)));
    }
  }
  std::size_t begin = 0;
  for (std::size_t k = 1; k < data.size(); ++k) {
    if (steps[k - 1] > max_gap_factor * median_step) {
      segments.emplace_back(begin, k);
      begin = k;
    }
  }
  segments.emplace_back(begin, data.size());
  return segments;
}

struct BaselineFit {
  std::vector<double> value;  // per input sample; NaN without data
  // Per input sample: non-excluded samples in its segment (0 without data).
  std::vector<std::size_t> segment_fit_count;
};

BaselineFit fit_baseline(const std::vector<double>& t, const std::vector<double>& y,
                         const std::vector<char>& exclude, const SavitzkyGolayOptions& options) {
  throw_if_invalid(options);
  check_time_axis(t, y, &exclude);
  BaselineFit out;
  out.value.assign(t.size(), kNaN);
  out.segment_fit_count.assign(t.size(), 0);
  const std::vector<std::size_t> data = data_indices(t, y);
  const auto segments = split_segments(t, data, options.max_gap_factor);
  const auto window = static_cast<std::size_t>(options.window);
  const std::size_t half = window / 2;
  std::vector<std::size_t> fit;  // data positions of the non-excluded samples of the segment
  for (const auto& [begin, end] : segments) {
    fit.clear();
    for (std::size_t k = begin; k < end; ++k) {
      if (exclude.empty() || !exclude[data[k]]) fit.push_back(k);
    }
    const std::size_t m = fit.size();
    for (std::size_t k = begin; k < end; ++k) out.segment_fit_count[data[k]] = m;
    if (m == 0) continue;
    const std::size_t w = std::min(window, m);
    // A short segment allows only order m - 1 (an interpolating polynomial at most).
    const int order = static_cast<int>(std::min<std::size_t>(options.order, w - 1));
    // Every sample's fit is independent of the others: parallel and still deterministic.
    tbb::parallel_for(tbb::blocked_range<std::size_t>(begin, end, 512),
                      [&](const tbb::blocked_range<std::size_t>& range) {
                        std::vector<double> x(w);
                        std::vector<double> v(w);
                        // Non-excluded samples before sample k in the segment.
                        auto before = static_cast<std::size_t>(
                            std::lower_bound(fit.begin(), fit.end(), range.begin()) - fit.begin());
                        for (std::size_t k = range.begin(); k < range.end(); ++k) {
                          while (before < m && fit[before] < k) ++before;
                          // Centred on k (k itself at position `half` when it is not excluded),
                          // clamped at the ends.
                          const std::size_t start =
                              std::min(before >= half ? before - half : std::size_t{0}, m - w);
                          const double t_k = t[data[k]];
                          for (std::size_t j = 0; j < w; ++j) {
                            const std::size_t i = data[fit[start + j]];
                            x[j] = t[i] - t_k;
                            v[j] = y[i];
                          }
                          out.value[data[k]] =
                              local_fit_at_zero(x.data(), v.data(), static_cast<int>(w), order);
                        }
                      });
  }
  return out;
}

}  // namespace

std::vector<std::string> SavitzkyGolayOptions::validate() const {
  std::vector<std::string> problems;
  if (window < 3) problems.push_back(fmt::format("window = {}: must be >= 3", window));
  if (window % 2 == 0) problems.push_back(fmt::format("window = {}: must be odd", window));
  if (order < 0) problems.push_back(fmt::format("order = {}: must be >= 0", order));
  if (order >= window) {
    problems.push_back(fmt::format("order = {}: must be < window = {}", order, window));
  }
  if (!(max_gap_factor >= 1.0)) {
    problems.push_back(fmt::format("max_gap_factor = {}: must be >= 1", max_gap_factor));
  }
  return problems;
}

std::vector<double> savitzky_golay_weights(int window, int order, int position) {
  if (window < 1 || order < 0 || order >= window || position < 0 || position >= window) {
    throw std::invalid_argument(fmt::format(
        "savitzky_golay_weights: window = {}, order = {}, position = {}: need window >= 1, "
        "0 <= order < window, 0 <= position < window",
        window, order, position));
  }
  // Row `position` of the hat matrix V (V^T V)^-1 V^T, V the Vandermonde matrix of the window:
  // the weights that evaluate the fitted polynomial at that sample. Abscissae scaled to [-1, 1].
  const double c = 0.5 * (window - 1);
  const double scale = c > 0.0 ? c : 1.0;
  Eigen::MatrixXd V(window, order + 1);
  for (int j = 0; j < window; ++j) {
    const double u = (j - c) / scale;
    double p = 1.0;
    for (int k = 0; k <= order; ++k) {
      V(j, k) = p;
      p *= u;
    }
  }
  const Eigen::MatrixXd pinv =
      V.householderQr().solve(Eigen::MatrixXd::Identity(window, window));  // (order+1) x window
  const Eigen::VectorXd weights = V.row(position) * pinv;
  return std::vector<double>(weights.data(), weights.data() + weights.size());
}

std::vector<double> savitzky_golay_smooth(const std::vector<double>& y, int window, int order) {
  SavitzkyGolayOptions options;
  options.window = window;
  options.order = order;
  throw_if_invalid(options);
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (!std::isfinite(y[i])) {
      throw std::invalid_argument(fmt::format(
          "savitzky_golay_smooth: y[{}] = {} is not finite (use the overload with a time axis "
          "for missing samples)",
          i, y[i]));
    }
  }
  const int n = static_cast<int>(y.size());
  std::vector<double> out(y.size(), kNaN);
  if (n == 0) return out;
  const int w = std::min(window, n);
  const int ord = std::min(order, w - 1);
  const int half = w / 2;
  auto apply = [&](const std::vector<double>& weights, int start) {
    double s = 0.0;
    for (int j = 0; j < w; ++j) s += weights[j] * y[start + j];
    return s;
  };
  // Ends: the polynomial through the first (last) w samples at each of them.
  const int first_interior = w < window ? n : half;
  const int last_interior = w < window ? -1 : n - 1 - half;
  for (int i = 0; i < std::min(first_interior, n); ++i) {
    out[i] = apply(savitzky_golay_weights(w, ord, i), 0);
  }
  for (int i = std::max(last_interior + 1, first_interior); i < n; ++i) {
    out[i] = apply(savitzky_golay_weights(w, ord, i - (n - w)), n - w);
  }
  if (first_interior <= last_interior) {
    const std::vector<double> centre = savitzky_golay_weights(w, ord, half);
    for (int i = first_interior; i <= last_interior; ++i) out[i] = apply(centre, i - half);
  }
  return out;
}

std::vector<double> savitzky_golay_smooth(const std::vector<double>& t,
                                          const std::vector<double>& y,
                                          const SavitzkyGolayOptions& options) {
  return fit_baseline(t, y, {}, options).value;
}

std::vector<double> savitzky_golay_baseline(const std::vector<double>& t,
                                            const std::vector<double>& y,
                                            const std::vector<char>& exclude,
                                            const SavitzkyGolayOptions& options) {
  return fit_baseline(t, y, exclude, options).value;
}

DetrendedPrecision sg_detrended_sd(const std::vector<double>& t, const std::vector<double>& y,
                                   const std::vector<char>& exclude,
                                   const SavitzkyGolayOptions& options) {
  const BaselineFit fit = fit_baseline(t, y, exclude, options);
  DetrendedPrecision out;
  out.window = options.window;
  out.order = options.order;
  std::vector<double> residual;
  residual.reserve(t.size());
  std::size_t n_no_data = 0;
  std::size_t n_excluded = 0;
  std::size_t n_short = 0;
  const auto window = static_cast<std::size_t>(options.window);
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i]) || !std::isfinite(y[i])) {
      ++n_no_data;
    } else if (!exclude.empty() && exclude[i]) {
      ++n_excluded;
    } else if (fit.segment_fit_count[i] < window) {
      ++n_short;
    } else {
      residual.push_back(y[i] - fit.value[i]);
    }
  }
  out.n = residual.size();
  const std::string left_out = fmt::format(
      "{} of {} samples used; left out: {} without data, {} excluded, {} in segments shorter "
      "than the {}-sample window",
      out.n, t.size(), n_no_data, n_excluded, n_short, options.window);
  if (out.n < 2) {
    out.status = "failed";
    out.message = "too few residuals for an SD: " + left_out;
    return out;
  }
  double mean = 0.0;
  for (double r : residual) mean += r;
  mean /= static_cast<double>(out.n);
  double ss = 0.0;
  for (double r : residual) ss += (r - mean) * (r - mean);
  out.sd_m = std::sqrt(ss / static_cast<double>(out.n));
  out.status = "ok";
  out.message = left_out;
  return out;
}

}  // namespace xcal::registration
