// Outlier removal before registration: far from the terrain (Euclidean nearest target point),
// then the statistical filter (mean distance to the k nearest scan neighbours, as PCL's
// StatisticalOutlierRemoval but in double with 64-bit indices). Rules: docs/registration.md.
#include "registration/outliers.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "registration/kdtree.hpp"
#include "registration/robust_stats.hpp"

namespace xcal::registration {
namespace {

constexpr std::size_t kChunk = 4096;

using detail::CloudAdaptor;
using detail::KdTree;

template <class Body>
void for_each_chunk(std::size_t n, const Body& body) {
  const std::size_t num_chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, num_chunks, 1),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t c = range.begin(); c != range.end(); ++c) {
          body(c * kChunk, std::min(n, (c + 1) * kChunk));
        }
      },
      tbb::simple_partitioner());
}

}  // namespace

std::vector<std::string> OutlierOptions::validate() const {
  std::vector<std::string> errors;
  if (!(max_distance_to_terrain_m > 0.0) || !std::isfinite(max_distance_to_terrain_m)) {
    errors.push_back(fmt::format("max_distance_to_terrain_m = {}: must be > 0 and finite",
                                 max_distance_to_terrain_m));
  }
  if (statistical_k < 1) {
    errors.push_back(fmt::format("statistical_k = {}: must be >= 1", statistical_k));
  }
  if (!(statistical_sigma > 0.0) || !std::isfinite(statistical_sigma)) {
    errors.push_back(
        fmt::format("statistical_sigma = {}: must be > 0 and finite", statistical_sigma));
  }
  return errors;
}

namespace {

void check_inputs(const std::vector<Eigen::Vector3d>& points_A, const OutlierOptions& options,
                  const std::vector<double>& max_distance_m) {
  if (max_distance_m.size() != points_A.size()) {
    throw std::invalid_argument(fmt::format("remove_outliers: {} points but {} gates",
                                            points_A.size(), max_distance_m.size()));
  }
  for (std::size_t i = 0; i < max_distance_m.size(); ++i) {
    if (!(max_distance_m[i] > 0.0) || !std::isfinite(max_distance_m[i])) {
      throw std::invalid_argument(fmt::format(
          "remove_outliers: gate {} = {}: must be > 0 and finite", i, max_distance_m[i]));
    }
  }
  const std::vector<std::string> errors = options.validate();
  if (!errors.empty()) {
    std::string text;
    for (const std::string& e : errors) text += (text.empty() ? "" : "; ") + e;
    throw std::invalid_argument("OutlierOptions: " + text);
  }
}

// Step 1: farther than max_distance_to_terrain_m from every target point (an empty target
// is far from everything).
void mark_far(const std::vector<Eigen::Vector3d>& points_A, const PlaneTarget& target,
              const std::vector<double>& max_distance_m, OutlierResult* result) {
  const std::size_t n = points_A.size();
  for_each_chunk(n, [&](std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      if (!points_A[i].allFinite()) {
        result->status[i] = lidar::ShotStatus::kBadValue;
        continue;
      }
      const PlaneTarget::Neighbour nn = target.nearest(points_A[i]);
      if (nn.index == PlaneTarget::kNoIndex || nn.distance_m > max_distance_m[i]) {
        result->status[i] = lidar::ShotStatus::kOutlier5m;
      }
    }
  });
}

// Step 2: the statistical filter on the survivors (mean distance to their k nearest neighbours
// beyond mean + statistical_sigma SD of those means).
void mark_statistical(const std::vector<Eigen::Vector3d>& points_A, const OutlierOptions& options,
                      OutlierResult* result) {
  const std::size_t n = points_A.size();
  std::vector<std::size_t> survivors;
  survivors.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (result->status[i] == lidar::ShotStatus::kValid) survivors.push_back(i);
  }
  const std::size_t m = survivors.size();
  const std::size_t k = std::min<std::size_t>(options.statistical_k, m > 0 ? m - 1 : 0);
  if (options.statistical && k >= 1 && m >= 3) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (std::size_t i : survivors) sum += points_A[i];
    const Eigen::Vector3d centroid = sum / static_cast<double>(m);
    std::vector<Eigen::Vector3d> centred(m);
    for (std::size_t j = 0; j < m; ++j) centred[j] = points_A[survivors[j]] - centroid;
    CloudAdaptor adaptor{&centred};
    const KdTree tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(16));

    std::vector<double> mean_distance(m, 0.0);
    for_each_chunk(m, [&](std::size_t begin, std::size_t end) {
      std::vector<std::size_t> index(k + 1);
      std::vector<double> distance_sq(k + 1);
      for (std::size_t j = begin; j < end; ++j) {
        nanoflann::KNNResultSet<double, std::size_t> knn(k + 1);
        knn.init(index.data(), distance_sq.data());
        tree.findNeighbors(knn, centred[j].data(), nanoflann::SearchParams());
        // The k + 1 nearest include the point itself (distance 0, or a duplicate's 0): drop
        // the nearest one so that exactly k neighbours count.
        double total = 0.0;
        for (std::size_t q = 1; q < knn.size(); ++q) total += std::sqrt(distance_sq[q]);
        mean_distance[j] = total / static_cast<double>(knn.size() - 1);
      }
    });
    // Mean and sample standard deviation of the per-point means, summed in input order.
    double total = 0.0;
    for (double d : mean_distance) total += d;
    const double mean = total / static_cast<double>(m);
    double ss = 0.0;
    for (double d : mean_distance) ss += (d - mean) * (d - mean);
    const double sd = std::sqrt(ss / static_cast<double>(m - 1));
    result->statistical_threshold_m = mean + options.statistical_sigma * sd;
    for (std::size_t j = 0; j < m; ++j) {
      if (mean_distance[j] > result->statistical_threshold_m) {
        result->status[survivors[j]] = lidar::ShotStatus::kStatistical;
      }
    }
  }
}

void tally(OutlierResult* result) {
  for (lidar::ShotStatus s : result->status) {
    switch (s) {
      case lidar::ShotStatus::kValid:
        ++result->num_kept;
        break;
      case lidar::ShotStatus::kOutlier5m:
        ++result->num_far;
        break;
      case lidar::ShotStatus::kStatistical:
        ++result->num_statistical;
        break;
      default:
        ++result->num_bad;
        break;
    }
  }
}

}  // namespace

OutlierResult remove_outliers(const std::vector<Eigen::Vector3d>& points_A,
                              const PlaneTarget& target, const OutlierOptions& options) {
  return remove_outliers(points_A, target, options,
                         std::vector<double>(points_A.size(), options.max_distance_to_terrain_m));
}

OutlierResult remove_outliers(const std::vector<Eigen::Vector3d>& points_A,
                              const PlaneTarget& target, const OutlierOptions& options,
                              const std::vector<double>& max_distance_m) {
  check_inputs(points_A, options, max_distance_m);
  OutlierResult result;
  result.status.assign(points_A.size(), lidar::ShotStatus::kValid);
  mark_far(points_A, target, max_distance_m, &result);
  mark_statistical(points_A, options, &result);
  tally(&result);
  return result;
}

std::vector<std::string> NoiseScaledGateOptions::validate() const {
  std::vector<std::string> errors;
  if (!(base_m > 0.0) || !std::isfinite(base_m))
    errors.push_back(fmt::format("base_m = {}: must be > 0 and finite", base_m));
  if (!(sigma_multiple > 0.0) || !std::isfinite(sigma_multiple))
    errors.push_back(fmt::format("sigma_multiple = {}: must be > 0 and finite", sigma_multiple));
  return errors;
}

std::vector<double> noise_scaled_gates(const std::vector<double>& residual_m,
                                       const std::vector<int>& noise_class,
                                       const NoiseScaledGateOptions& options) {
  lidar::throw_if_invalid("NoiseScaledGateOptions", options.validate());
  if (residual_m.size() != noise_class.size()) {
    throw std::invalid_argument(fmt::format("noise_scaled_gates: {} residuals but {} classes",
                                            residual_m.size(), noise_class.size()));
  }
  std::vector<double> finite;
  int num_classes = 0;
  for (std::size_t i = 0; i < residual_m.size(); ++i) {
    if (noise_class[i] < 0)
      throw std::invalid_argument(fmt::format("noise_scaled_gates: class {} < 0", noise_class[i]));
    num_classes = std::max(num_classes, noise_class[i] + 1);
    if (std::isfinite(residual_m[i])) finite.push_back(residual_m[i]);
  }
  const double centre = finite.empty() ? 0.0 : median_in_place(finite);
  std::vector<std::vector<double>> by_class(static_cast<std::size_t>(num_classes));
  for (std::size_t i = 0; i < residual_m.size(); ++i) {
    if (std::isfinite(residual_m[i]))
      by_class[static_cast<std::size_t>(noise_class[i])].push_back(residual_m[i] - centre);
  }
  std::vector<double> gate_of_class(by_class.size(), options.base_m);
  for (std::size_t c = 0; c < by_class.size(); ++c) {
    if (by_class[c].empty()) continue;
    const double sd = mad_sd_about_zero_in_place(by_class[c]);
    if (std::isfinite(sd)) gate_of_class[c] = std::max(options.base_m, options.sigma_multiple * sd);
  }
  std::vector<double> gates(residual_m.size(), options.base_m);
  for (std::size_t i = 0; i < residual_m.size(); ++i) {
    if (std::isfinite(residual_m[i]))
      gates[i] = gate_of_class[static_cast<std::size_t>(noise_class[i])];
  }
  return gates;
}

std::vector<Eigen::Vector3d> kept_points(const std::vector<Eigen::Vector3d>& points_A,
                                         const OutlierResult& result) {
  if (points_A.size() != result.status.size()) {
    throw std::invalid_argument(fmt::format("kept_points: {} points but {} statuses",
                                            points_A.size(), result.status.size()));
  }
  std::vector<Eigen::Vector3d> out;
  out.reserve(result.num_kept);
  for (std::size_t i = 0; i < points_A.size(); ++i) {
    if (result.status[i] == lidar::ShotStatus::kValid) out.push_back(points_A[i]);
  }
  return out;
}

}  // namespace xcal::registration
