// PlaneTarget (nanoflann KD-tree over the centred target points) and the robust point-to-plane
// ICP: IRLS in double with the small-angle linearisation about the current estimate, applied
// through the exponential map; normal equations reduced over fixed chunks in a fixed order so
// that the answer does not depend on the thread count. Equations: docs/registration.md.
#include "registration/icp.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "registration/kdtree.hpp"
#include "registration/robust_stats.hpp"

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
/// Points per chunk of every parallel loop: fixed, so that the partial sums (and therefore the
/// rounding of their total) are the same whatever the number of threads.
constexpr std::size_t kChunk = 4096;
/// 2 phi(0): the expected derivative of sign(u) under a unit Gaussian (L1 sandwich).
constexpr double kTwoPhi0 = 0.79788456080286536;

using detail::CloudAdaptor;
using detail::KdTree;

bool finite(const Eigen::Vector3d& v) { return v.allFinite(); }

template <class Body>
void for_each_chunk(std::size_t n, const Body& body) {
  const std::size_t num_chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, num_chunks, 1),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t c = range.begin(); c != range.end(); ++c) {
          body(c, c * kChunk, std::min(n, (c + 1) * kChunk));
        }
      },
      tbb::simple_partitioner());
}

std::string join(const std::vector<std::string>& items, const char* separator) {
  std::string out;
  for (std::size_t i = 0; i < items.size(); ++i) out += (i ? separator : "") + items[i];
  return out;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// PlaneTarget

struct PlaneTarget::Impl {
  Eigen::Vector3d centroid_A = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3d> points_A;
  std::vector<Eigen::Vector3d> normals_A;
  std::vector<Eigen::Vector3d> centred;
  CloudAdaptor adaptor;
  std::unique_ptr<KdTree> tree;
};

PlaneTarget::PlaneTarget(const dtm::VoxelDtm& target) : impl_(std::make_unique<Impl>()) {
  if (target.points_A.size() != target.normals_A.size()) {
    throw std::invalid_argument(fmt::format("PlaneTarget: {} points but {} normals",
                                            target.points_A.size(), target.normals_A.size()));
  }
  const std::size_t n = target.points_A.size();
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    if (!finite(target.points_A[i]) || !finite(target.normals_A[i])) {
      throw std::invalid_argument(fmt::format("PlaneTarget: point or normal {} is not finite", i));
    }
    sum += target.points_A[i];
  }
  impl_->points_A = target.points_A;
  impl_->normals_A = target.normals_A;
  if (n == 0) return;
  impl_->centroid_A = sum / static_cast<double>(n);
  impl_->centred.resize(n);
  for (std::size_t i = 0; i < n; ++i) impl_->centred[i] = target.points_A[i] - impl_->centroid_A;
  impl_->adaptor.points = &impl_->centred;
  // Leaf size 16: measured fastest single-nearest query on 2 M voxel points (bench_icp).
  impl_->tree =
      std::make_unique<KdTree>(3, impl_->adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(16));
}

PlaneTarget::~PlaneTarget() = default;
PlaneTarget::PlaneTarget(PlaneTarget&&) noexcept = default;
PlaneTarget& PlaneTarget::operator=(PlaneTarget&&) noexcept = default;

PlaneTarget::Neighbour PlaneTarget::nearest_centred(const Eigen::Vector3d& point_centred_m) const {
  Neighbour out;
  if (!impl_->tree || !finite(point_centred_m)) return out;
  std::size_t index = kNoIndex;
  double distance_sq = 0.0;
  nanoflann::KNNResultSet<double, std::size_t> result(1);
  result.init(&index, &distance_sq);
  impl_->tree->findNeighbors(result, point_centred_m.data(), nanoflann::SearchParams());
  if (result.size() == 0) return out;
  out.index = index;
  out.distance_m = std::sqrt(distance_sq);
  return out;
}

PlaneTarget::Neighbour PlaneTarget::nearest(const Eigen::Vector3d& point_A) const {
  return nearest_centred(point_A - impl_->centroid_A);
}

double PlaneTarget::point_to_plane_m(const Eigen::Vector3d& point_A, std::size_t index) const {
  return impl_->normals_A[index].dot((point_A - impl_->centroid_A) - impl_->centred[index]);
}

std::size_t PlaneTarget::size() const { return impl_->points_A.size(); }
const Eigen::Vector3d& PlaneTarget::centroid_A() const { return impl_->centroid_A; }
const std::vector<Eigen::Vector3d>& PlaneTarget::points_A() const { return impl_->points_A; }
const std::vector<Eigen::Vector3d>& PlaneTarget::normals_A() const { return impl_->normals_A; }
const Eigen::Vector3d& PlaneTarget::point_centred(std::size_t index) const {
  return impl_->centred[index];
}

std::vector<double> point_to_plane_distances(const std::vector<Eigen::Vector3d>& points_A,
                                             const PlaneTarget& target) {
  std::vector<double> out(points_A.size(), kNaN);
  for_each_chunk(points_A.size(), [&](std::size_t, std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      const Eigen::Vector3d centred = points_A[i] - target.centroid_A();
      const PlaneTarget::Neighbour nn = target.nearest_centred(centred);
      if (nn.index == PlaneTarget::kNoIndex) continue;
      out[i] = target.normals_A()[nn.index].dot(centred - target.point_centred(nn.index));
    }
  });
  return out;
}

// ---------------------------------------------------------------------------------------------
// Options and names

const char* estimator_name(Estimator estimator) {
  switch (estimator) {
    case Estimator::kL1:
      return "l1";
    case Estimator::kHuber:
      return "huber";
    case Estimator::kCauchy:
      return "cauchy";
    case Estimator::kGemanMcClure:
      return "geman_mcclure";
    case Estimator::kWelsch:
      return "welsch";
    case Estimator::kTukey:
      return "tukey";
  }
  return "unknown";
}

double default_tuning_k(Estimator estimator) {
  // 95 % asymptotic efficiency under Gaussian residuals (computed by numerical integration of
  // E[psi']^2 / E[psi^2]; the Geman-McClure value is ours, the others the textbook ones).
  switch (estimator) {
    case Estimator::kL1:
      return 0.0;
    case Estimator::kHuber:
      return 1.345;
    case Estimator::kCauchy:
      return 2.3849;
    case Estimator::kGemanMcClure:
      return 3.787;
    case Estimator::kWelsch:
      return 2.9846;
    case Estimator::kTukey:
      return 4.6851;
  }
  return 0.0;
}

const char* termination_name(Termination termination) {
  switch (termination) {
    case Termination::kConverged:
      return "converged";
    case Termination::kMaxIterations:
      return "max_iterations";
    case Termination::kTooFewPoints:
      return "too_few_points";
    case Termination::kDegenerate:
      return "degenerate";
  }
  return "unknown";
}

std::vector<std::string> IcpOptions::validate() const {
  std::vector<std::string> errors;
  auto positive = [&](const char* name, double value) {
    if (!(value > 0.0) || !std::isfinite(value)) {
      errors.push_back(fmt::format("{} = {}: must be > 0 and finite", name, value));
    }
  };
  positive("weight_floor_m", weight_floor_m);
  positive("max_correspondence_m", max_correspondence_m);
  positive("translation_tol_m", translation_tol_m);
  positive("rotation_tol_rad", rotation_tol_rad);
  if (!(step_sigma_fraction >= 0.0) || !std::isfinite(step_sigma_fraction)) {
    errors.push_back(
        fmt::format("step_sigma_fraction = {}: must be >= 0 and finite", step_sigma_fraction));
  }
  if (!(scale_m >= 0.0) || !std::isfinite(scale_m)) {
    errors.push_back(fmt::format("scale_m = {}: must be >= 0 (0: robust estimate)", scale_m));
  }
  if (!(tuning_k >= 0.0) || !std::isfinite(tuning_k)) {
    errors.push_back(fmt::format("tuning_k = {}: must be >= 0 (0: the default)", tuning_k));
  }
  if (max_iterations < 1) {
    errors.push_back(fmt::format("max_iterations = {}: must be >= 1", max_iterations));
  }
  if (reweighting_passes < 1) {
    errors.push_back(fmt::format("reweighting_passes = {}: must be >= 1", reweighting_passes));
  }
  if (min_correspondences < 6) {
    errors.push_back(
        fmt::format("min_correspondences = {}: must be >= 6 (6 unknowns)", min_correspondences));
  }
  if (!(prior_sigma_translation_m >= 0.0) || !std::isfinite(prior_sigma_translation_m)) {
    errors.push_back(fmt::format("prior_sigma_translation_m = {}: must be >= 0 (0: no prior)",
                                 prior_sigma_translation_m));
  }
  if (!(prior_sigma_rotation_rad >= 0.0) || !std::isfinite(prior_sigma_rotation_rad)) {
    errors.push_back(fmt::format("prior_sigma_rotation_rad = {}: must be >= 0 (0: no prior)",
                                 prior_sigma_rotation_rad));
  }
  if (!(weak_ratio > 0.0 && weak_ratio < 1.0)) {
    errors.push_back(fmt::format("weak_ratio = {}: must be in (0, 1)", weak_ratio));
  }
  if (!(degenerate_ratio > 0.0 && degenerate_ratio <= weak_ratio)) {
    errors.push_back(fmt::format("degenerate_ratio = {}: must be in (0, weak_ratio = {}]",
                                 degenerate_ratio, weak_ratio));
  }
  const int e = static_cast<int>(estimator);
  if (e < 0 || e > static_cast<int>(Estimator::kTukey)) {
    errors.push_back(fmt::format("estimator = {}: not an Estimator", e));
  }
  return errors;
}

// ---------------------------------------------------------------------------------------------
// ICP

namespace {

/// IRLS weight w(r) = psi(r) / r and psi'(r) of one residual (raw units; see Estimator).
struct RobustFunction {
  Estimator estimator;
  double floor_m;
  double ks_m;  ///< k s: the scale of u = r / (k s); unused by L1
  double s_m;   ///< s, for the L1 sandwich

  double weight(double r) const {
    if (estimator == Estimator::kL1) return 1.0 / std::max(std::abs(r), floor_m);
    const double u = r / ks_m;
    const double u2 = u * u;
    switch (estimator) {
      case Estimator::kHuber:
        return std::abs(u) <= 1.0 ? 1.0 : 1.0 / std::abs(u);
      case Estimator::kCauchy:
        return 1.0 / (1.0 + u2);
      case Estimator::kGemanMcClure:
        return 1.0 / ((1.0 + u2) * (1.0 + u2));
      case Estimator::kWelsch:
        return std::exp(-u2);
      case Estimator::kTukey:
        return u2 < 1.0 ? (1.0 - u2) * (1.0 - u2) : 0.0;
      default:
        return 0.0;
    }
  }
  /// d psi / d r, with psi(r) = w(r) r; for L1 the Gaussian expectation 2 phi(0) / s of the
  /// derivative of sign(r) (its derivative is a delta), the usual L1 asymptotics.
  double psi_prime(double r) const {
    if (estimator == Estimator::kL1) return kTwoPhi0 / s_m;
    const double u = r / ks_m;
    const double u2 = u * u;
    switch (estimator) {
      case Estimator::kHuber:
        return std::abs(u) <= 1.0 ? 1.0 : 0.0;
      case Estimator::kCauchy:
        return (1.0 - u2) / ((1.0 + u2) * (1.0 + u2));
      case Estimator::kGemanMcClure:
        return (1.0 - 3.0 * u2) / std::pow(1.0 + u2, 3);
      case Estimator::kWelsch:
        return std::exp(-u2) * (1.0 - 2.0 * u2);
      case Estimator::kTukey:
        return u2 < 1.0 ? (1.0 - u2) * (1.0 - 5.0 * u2) : 0.0;
      default:
        return 0.0;
    }
  }
  double psi(double r) const {
    if (estimator == Estimator::kL1) return r / std::max(std::abs(r), floor_m);
    return weight(r) * r;
  }
};

struct Partial {
  Matrix6d H = Matrix6d::Zero();
  Vector6d g = Vector6d::Zero();
  Matrix6d B = Matrix6d::Zero();
  std::size_t count = 0;
};

/// Pseudo-inverse of a symmetric positive semi-definite matrix, dropping eigenvalues below
/// `relative` times the largest.
Matrix6d pseudo_inverse(const Matrix6d& m, double relative) {
  Eigen::SelfAdjointEigenSolver<Matrix6d> eig(0.5 * (m + m.transpose()));
  const double max_ev = eig.eigenvalues().maxCoeff();
  Matrix6d out = Matrix6d::Zero();
  if (!(max_ev > 0.0)) return out;
  for (int k = 0; k < 6; ++k) {
    const double ev = eig.eigenvalues()(k);
    if (ev > relative * max_ev) {
      out += eig.eigenvectors().col(k) * eig.eigenvectors().col(k).transpose() / ev;
    }
  }
  return out;
}

std::string vec3(const Eigen::Vector3d& v) {
  return fmt::format("({:.2f},{:.2f},{:.2f})", v.x(), v.y(), v.z());
}

/// A direction of the scaled parameter space [dt; L w] in words.
std::string describe_direction(const Vector6d& v_scaled) {
  const Eigen::Vector3d t = v_scaled.head<3>();
  const Eigen::Vector3d w = v_scaled.tail<3>();
  if (t.norm() >= 0.9) return "translation along " + vec3(t.normalized());
  if (w.norm() >= 0.9) return "rotation about " + vec3(w.normalized());
  return "translation along " + vec3(t.normalized()) + " coupled with rotation about " +
         vec3(w.normalized());
}

/// Point indices in Morton (Z-curve) order of 0.5 m cells: consecutive KD-tree queries then
/// walk the same branches, which keeps the tree in cache (several times faster on scans
/// stored in random order). A fixed permutation, so the chunking stays thread-independent.
std::vector<std::size_t> spatial_order(const std::vector<Eigen::Vector3d>& points) {
  constexpr double kCell_m = 0.5;
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  for (const Eigen::Vector3d& p : points) {
    if (finite(p)) lo = lo.cwiseMin(p);
  }
  auto spread = [](std::uint64_t v) {  // 21 bits -> every third bit of 63
    v &= 0x1fffff;
    v = (v | v << 32) & 0x1f00000000ffffULL;
    v = (v | v << 16) & 0x1f0000ff0000ffULL;
    v = (v | v << 8) & 0x100f00f00f00f00fULL;
    v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
    v = (v | v << 2) & 0x1249249249249249ULL;
    return v;
  };
  std::vector<std::pair<std::uint64_t, std::size_t>> keyed(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    std::uint64_t key = std::numeric_limits<std::uint64_t>::max();
    if (finite(points[i])) {
      const Eigen::Vector3d q = ((points[i] - lo) / kCell_m).cwiseMin(2097151.0);
      key = spread(std::uint64_t(q.x())) | spread(std::uint64_t(q.y())) << 1 |
            spread(std::uint64_t(q.z())) << 2;
    }
    keyed[i] = {key, i};
  }
  std::sort(keyed.begin(), keyed.end());
  std::vector<std::size_t> order(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) order[i] = keyed[i].second;
  return order;
}

/// The scan about its centroid and the alignment's state. The scan is centred on its own
/// centroid (scan frame): p~ = p - c_s. The state is R and m = R c_s + t - c_t, the aligned
/// centroid in the centred target frame, so that the left update about the aligned centroid is
/// simply R <- exp(w) R, m <- m + dt.
struct AlignState {
  std::size_t n = 0;
  Eigen::Vector3d c_scan = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3d> p_centred;
  /// Rotations are scaled by the scan's RMS radius L, so that all six unknowns are metres of
  /// displacement: conditioning of the solve and the weak-direction test both use this.
  double L = 1.0;
  std::vector<std::size_t> order;  ///< spatial_order of p_centred
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d m = Eigen::Vector3d::Zero();
  Eigen::Matrix3d R0 = Eigen::Matrix3d::Identity();  ///< the initial guess (the prior's centre)
  Eigen::Vector3d m0 = Eigen::Vector3d::Zero();
  std::vector<std::size_t> pair;  ///< target index per point, kNoIndex without
  std::vector<double> r;          ///< residual per paired point
  std::vector<Partial> partial;   ///< per chunk
  std::vector<double> abs_r;      ///< scratch for the scale
  /// The prior's information in the scaled unknowns [dt; L w] (zero where there is no prior).
  Vector6d prior_info = Vector6d::Zero();
  bool with_prior = false;
  RobustFunction base{Estimator::kL1, 0.0, 0.0, 0.0};  ///< the estimator, without its scale
  double k = 0.0;                                      ///< its tuning constant (units of s)
};

/// The number of finite scan points and their centroid.
std::size_t finite_centroid(const std::vector<Eigen::Vector3d>& points, Eigen::Vector3d* c) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  std::size_t num_finite = 0;
  for (const Eigen::Vector3d& p : points) {
    if (finite(p)) {
      sum += p;
      ++num_finite;
    }
  }
  *c = num_finite ? Eigen::Vector3d(sum / static_cast<double>(num_finite)) : sum;
  return num_finite;
}

/// The state at the initial guess: the centred scan, its scale L and order, the prior.
AlignState start_state(const std::vector<Eigen::Vector3d>& scan_points_A, const PlaneTarget& target,
                       const Eigen::Isometry3d& T_initial, const Eigen::Vector3d& c_scan,
                       std::size_t num_finite, const IcpOptions& options) {
  AlignState st;
  st.n = scan_points_A.size();
  st.c_scan = c_scan;
  st.p_centred.resize(st.n);
  double sum_r2 = 0.0;
  for (std::size_t i = 0; i < st.n; ++i) {
    st.p_centred[i] = scan_points_A[i] - c_scan;
    if (finite(st.p_centred[i])) sum_r2 += st.p_centred[i].squaredNorm();
  }
  st.L = std::max(std::sqrt(sum_r2 / static_cast<double>(num_finite)), 1e-3);
  st.order = spatial_order(st.p_centred);
  st.R = T_initial.linear();
  st.m = T_initial * c_scan - target.centroid_A();
  st.R0 = st.R;
  st.m0 = st.m;
  st.base = RobustFunction{options.estimator, options.weight_floor_m, 0.0, 0.0};
  st.k = options.tuning_k > 0.0 ? options.tuning_k : default_tuning_k(options.estimator);
  const std::size_t num_chunks = (st.n + kChunk - 1) / kChunk;
  st.pair.assign(st.n, PlaneTarget::kNoIndex);
  st.r.assign(st.n, kNaN);
  st.partial.resize(num_chunks);
  st.abs_r.reserve(st.n);
  if (options.prior_sigma_translation_m > 0.0) {
    st.prior_info.head<3>().setConstant(
        1.0 / (options.prior_sigma_translation_m * options.prior_sigma_translation_m));
  }
  if (options.prior_sigma_rotation_rad > 0.0) {
    const double s_scaled = st.L * options.prior_sigma_rotation_rad;
    st.prior_info.tail<3>().setConstant(1.0 / (s_scaled * s_scaled));
  }
  st.with_prior = st.prior_info.maxCoeff() > 0.0;
  return st;
}

/// Nearest target sample of every point at the current transform, within the cut; returns the
/// number of pairs.
std::size_t search_pairs(const PlaneTarget& target, const IcpOptions& options, AlignState* st) {
  std::vector<std::size_t> counts(st->partial.size(), 0);
  for_each_chunk(st->n, [&](std::size_t c, std::size_t begin, std::size_t end) {
    std::size_t count = 0;
    for (std::size_t o = begin; o < end; ++o) {
      const std::size_t i = st->order[o];
      st->pair[i] = PlaneTarget::kNoIndex;
      if (!finite(st->p_centred[i])) continue;
      const PlaneTarget::Neighbour nn = target.nearest_centred(st->R * st->p_centred[i] + st->m);
      if (nn.index != PlaneTarget::kNoIndex && nn.distance_m <= options.max_correspondence_m) {
        st->pair[i] = nn.index;
        ++count;
      }
    }
    counts[c] = count;
  });
  std::size_t total = 0;
  for (std::size_t c : counts) total += c;
  return total;
}

/// Residuals r = n . (R p~ + m - q~) of the current pairs; returns the robust function at the
/// scale s and the median |r|.
std::pair<RobustFunction, double> update_residuals(const PlaneTarget& target,
                                                   const IcpOptions& options, AlignState* st) {
  const auto& normals = target.normals_A();
  for_each_chunk(st->n, [&](std::size_t, std::size_t begin, std::size_t end) {
    for (std::size_t o = begin; o < end; ++o) {
      const std::size_t i = st->order[o];
      const std::size_t j = st->pair[i];
      st->r[i] = j == PlaneTarget::kNoIndex
                     ? kNaN
                     : normals[j].dot(st->R * st->p_centred[i] + st->m - target.point_centred(j));
    }
  });
  st->abs_r.clear();
  for (std::size_t i = 0; i < st->n; ++i) {
    if (st->pair[i] != PlaneTarget::kNoIndex) st->abs_r.push_back(std::abs(st->r[i]));
  }
  const double mad = median_in_place(st->abs_r);
  const double s = options.scale_m > 0.0 ? options.scale_m : kMadToSd * mad;
  // A perfect fit (s = 0) would make u infinite: keep the scale above the L1 floor's tiny
  // fraction so that weights stay finite and the result stays exact.
  RobustFunction f = st->base;
  f.s_m = std::max(s, 1e-6 * options.weight_floor_m);
  f.ks_m = st->k * f.s_m;
  return std::make_pair(f, mad);
}

/// Chunked normal equations in the scaled unknowns x = [dt; L w]: J = [n, (a x n) / L],
/// a = R p~ (the point about the aligned centroid); H = sum w J J^T, g = sum w J r, or
/// (sandwich) A = sum psi' J J^T in H and B = sum psi^2 J J^T.
Partial accumulate(const PlaneTarget& target, const RobustFunction& f, bool sandwich,
                   AlignState* st) {
  const auto& normals = target.normals_A();
  for_each_chunk(st->n, [&](std::size_t c, std::size_t begin, std::size_t end) {
    Partial part;
    for (std::size_t o = begin; o < end; ++o) {
      const std::size_t i = st->order[o];
      const std::size_t j = st->pair[i];
      if (j == PlaneTarget::kNoIndex) continue;
      Vector6d J;
      J.head<3>() = normals[j];
      J.tail<3>() = (st->R * st->p_centred[i]).cross(normals[j]) / st->L;
      const double r = st->r[i];
      const double w = sandwich ? f.psi_prime(r) : f.weight(r);
      part.H.selfadjointView<Eigen::Upper>().rankUpdate(J, w);
      if (sandwich) {
        const double psi = f.psi(r);
        part.B.selfadjointView<Eigen::Upper>().rankUpdate(J, psi * psi);
      } else {
        part.g += w * r * J;
      }
      ++part.count;
    }
    st->partial[c] = part;
  });
  Partial total;
  for (const Partial& part : st->partial) {  // fixed order: thread-count independent
    total.H += part.H;
    total.g += part.g;
    total.B += part.B;
    total.count += part.count;
  }
  total.H = total.H.selfadjointView<Eigen::Upper>();
  total.B = total.B.selfadjointView<Eigen::Upper>();
  return total;
}

/// The data's information at the current pairs (the sandwich A B^-1 A, scaled unknowns).
Matrix6d data_information(const PlaneTarget& target, const RobustFunction& f, AlignState* st) {
  const Partial sums = accumulate(target, f, true, st);
  const Matrix6d info = sums.H * pseudo_inverse(sums.B, 1e-12) * sums.H;
  return Matrix6d(0.5 * (info + info.transpose()));
}

/// The state's departure from the initial guess in the scaled unknowns (the prior's residual).
Vector6d departure(const AlignState& st) {
  Vector6d d;
  d.head<3>() = st.m - st.m0;
  const Eigen::AngleAxisd aa(st.R * st.R0.transpose());
  d.tail<3>() = st.L * aa.angle() * aa.axis();
  return d;
}

/// The prior's weight in the IRLS system's own units: the IRLS matrix is the data information
/// times k = tr(H) / tr(information) (for L1, about (pi/2) s^2 E[w]); 0 without a prior.
double prior_weight(const PlaneTarget& target, const IcpOptions& options, AlignState* st) {
  if (!st->with_prior) return 0.0;
  const RobustFunction f = update_residuals(target, options, st).first;
  const double tr_info = data_information(target, f, st).trace();
  const double tr_h = accumulate(target, f, false, st).H.trace();
  return tr_info > 0.0 ? tr_h / tr_info : 0.0;
}

/// The motion of one iteration's IRLS passes.
struct IrlsMotion {
  Eigen::Vector3d translation_m = Eigen::Vector3d::Zero();
  double rotation_rad = 0.0;
  Vector6d step_scaled = Vector6d::Zero();  ///< the passes' steps summed, scaled unknowns
};

/// reweighting_passes IRLS solves with the pairs fixed, each applied to (R, m).
IrlsMotion irls_passes(const PlaneTarget& target, const IcpOptions& options, double k_prior,
                       AlignState* st) {
  IrlsMotion motion;
  for (int pass = 0; pass < options.reweighting_passes; ++pass) {
    const RobustFunction f = update_residuals(target, options, st).first;
    Partial total = accumulate(target, f, false, st);
    // MAP with the Gaussian prior about the initial guess: a direction the data see less
    // well than the prior stays within the prior instead of wandering on a biased pull.
    if (st->with_prior) {
      total.H += k_prior * Matrix6d(st->prior_info.asDiagonal());
      total.g += k_prior * st->prior_info.cwiseProduct(departure(*st));
    }
    // Solve H x = -g on the observable subspace only: an unobservable direction (a flat
    // plane's in-plane translation) stays at the initial guess instead of drifting.
    Eigen::SelfAdjointEigenSolver<Matrix6d> eig(total.H);
    const double max_ev = eig.eigenvalues().maxCoeff();
    if (!(max_ev > 0.0)) break;
    Vector6d x = Vector6d::Zero();
    for (int e = 0; e < 6; ++e) {
      const double ev = eig.eigenvalues()(e);
      if (ev > options.degenerate_ratio * max_ev) {
        const Vector6d v = eig.eigenvectors().col(e);
        x -= v * (v.dot(total.g) / ev);
      }
    }
    const Eigen::Vector3d dt = x.head<3>();
    const Eigen::Vector3d w = x.tail<3>() / st->L;
    // Exponential map: a proper rotation whatever the step.
    const double angle = w.norm();
    const Eigen::Matrix3d dR = angle > 0.0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix()
                                           : Eigen::Matrix3d::Identity();
    st->R = dR * st->R;
    st->m += dt;
    motion.translation_m += dt;
    motion.rotation_rad += angle;
    motion.step_scaled += x;
  }
  return motion;
}

/// The covariance and information at the final pairs (scaled unknowns in, A units out); returns
/// the scaled information. Sandwich covariance of an M-estimator: C = A^-1 B A^-1, A = sum
/// psi'(r) J J^T, B = sum psi(r)^2 J J^T; information = A B^-1 A; with a prior the posterior.
Matrix6d record_covariance(const PlaneTarget& target, const RobustFunction& f,
                           const IcpOptions& options, AlignState* st, IcpResult* result) {
  const Matrix6d info_scaled = data_information(target, f, st);
  const Matrix6d cov_scaled =
      st->with_prior ? pseudo_inverse(info_scaled + Matrix6d(st->prior_info.asDiagonal()), 1e-15)
                     : pseudo_inverse(info_scaled, options.degenerate_ratio);
  Vector6d unscale;  // x = S^-1 x_scaled with S = diag(1, 1, 1, L, L, L)
  unscale << 1.0, 1.0, 1.0, 1.0 / st->L, 1.0 / st->L, 1.0 / st->L;
  result->covariance = unscale.asDiagonal() * cov_scaled * unscale.asDiagonal();
  result->information =
      unscale.cwiseInverse().asDiagonal() * info_scaled * unscale.cwiseInverse().asDiagonal();
  return info_scaled;
}

/// The weak directions into `result` (vectors, ratios, held flags) and in words; returns
/// whether the problem is degenerate.
bool record_weak_directions(const Matrix6d& info_scaled, const IcpOptions& options,
                            const AlignState& st, IcpResult* result,
                            std::vector<std::string>* weak_words) {
  Eigen::SelfAdjointEigenSolver<Matrix6d> eig(info_scaled);
  const double max_ev = eig.eigenvalues().maxCoeff();
  Vector6d unscale;
  unscale << 1.0, 1.0, 1.0, 1.0 / st.L, 1.0 / st.L, 1.0 / st.L;
  bool degenerate = !(max_ev > 0.0);
  auto add_weak = [&](const Vector6d& v_scaled, double ratio, bool is_held,
                      const std::string& words) {
    // Sign convention: the largest component positive, so that reports read the same.
    Eigen::Index largest = 0;
    v_scaled.cwiseAbs().maxCoeff(&largest);
    const Vector6d v_s = v_scaled(largest) < 0.0 ? Vector6d(-v_scaled) : v_scaled;
    result->weak_directions.push_back((unscale.asDiagonal() * v_s).normalized());
    result->weak_ratios.push_back(std::max(ratio, 0.0));
    result->weak_held.push_back(is_held);
    weak_words->push_back(describe_direction(v_s.normalized()) + " " + words);
  };
  if (st.with_prior && max_ev > 0.0) {
    // The directions the prior dominates: the generalised eigenproblem I v = lambda P v, i.e.
    // the eigenvectors w of P^-1/2 I P^-1/2 (v = P^-1/2 w): lambda < 1 where the data's
    // information is below the prior's. (Eigenvectors of I alone mix the well-seen height with
    // a trace of the tightly known rotation and would all read as held.)
    const Vector6d p_floor = st.prior_info.cwiseMax(1e-12 * st.prior_info.maxCoeff());
    const Vector6d p_inv_sqrt = p_floor.cwiseSqrt().cwiseInverse();
    const Matrix6d M = p_inv_sqrt.asDiagonal() * info_scaled * p_inv_sqrt.asDiagonal();
    Eigen::SelfAdjointEigenSolver<Matrix6d> geig(0.5 * (M + M.transpose()));
    for (int e = 0; e < 6; ++e) {  // ascending: the prior's strongest hold first
      const double lambda = geig.eigenvalues()(e);
      if (!(lambda < 1.0)) break;
      const Vector6d v = (p_inv_sqrt.asDiagonal() * geig.eigenvectors().col(e)).normalized();
      add_weak(v, lambda, true,
               fmt::format("held at the prior (the data see it less well: data / prior "
                           "information {:.1e})",
                           std::max(lambda, 0.0)));
    }
  } else {
    for (int e = 0; e < 6 && max_ev > 0.0; ++e) {  // eigenvalues ascending: weakest first
      const double ratio = eig.eigenvalues()(e) / max_ev;
      if (ratio >= options.weak_ratio) break;
      if (ratio < options.degenerate_ratio) degenerate = true;
      add_weak(eig.eigenvectors().col(e), ratio, false,
               fmt::format("{} (relative information {:.1e})",
                           ratio < options.degenerate_ratio ? "unobservable" : "weakly constrained",
                           std::max(ratio, 0.0)));
    }
  }
  return degenerate;
}

/// Whether the iteration's step is below options.step_sigma_fraction of the transform's current
/// sigma: sqrt(x^T I x) with I the posterior information (data and prior) at the iteration's
/// pairs, in the scaled unknowns. It ends the limit cycle of pairs changing samples between
/// iterations, whose steps on a flash strip stay above the absolute tolerances in the directions
/// held at the prior (sigmas of 0.02 rad) while moving nothing that matters.
bool step_within_sigma_fraction(const PlaneTarget& target, const IcpOptions& options,
                                const IrlsMotion& motion, AlignState* st) {
  if (!(options.step_sigma_fraction > 0.0)) return false;
  const RobustFunction f = update_residuals(target, options, st).first;
  Matrix6d info = data_information(target, f, st);
  if (st->with_prior) info += Matrix6d(st->prior_info.asDiagonal());
  const double z2 = motion.step_scaled.dot(info * motion.step_scaled);
  return std::isfinite(z2) && z2 < options.step_sigma_fraction * options.step_sigma_fraction;
}

/// The termination and the message.
void record_termination(bool degenerate, bool converged, double mad, const RobustFunction& f,
                        const std::vector<std::string>& weak_words, std::size_t n,
                        const IcpOptions& options, IcpResult* result) {
  const std::string summary = fmt::format(
      "{} of {} points paired within {} m, median |point-to-plane| {:.3f} m, scale {:.3f} m "
      "({}), {} above / {} below the surface",
      result->num_correspondences, n, options.max_correspondence_m, mad, f.s_m,
      estimator_name(options.estimator), result->num_above, result->num_below);
  const std::string weak = weak_words.empty() ? "" : "; " + join(weak_words, "; ");
  if (degenerate) {
    result->termination = Termination::kDegenerate;
    result->message = fmt::format(
        "degenerate after {} iterations: the terrain does not constrain every direction (those "
        "listed stay at the initial guess, their covariance is not meaningful); {}{}",
        result->iterations, summary, weak);
  } else if (converged) {
    result->termination = Termination::kConverged;
    result->message =
        fmt::format("converged after {} iterations: {}{}", result->iterations, summary, weak);
  } else {
    result->termination = Termination::kMaxIterations;
    result->message = fmt::format(
        "not converged after {} iterations (last step above {} m / {} rad and {} of its "
        "sigma): {}{}",
        result->iterations, options.translation_tol_m, options.rotation_tol_rad,
        options.step_sigma_fraction, summary, weak);
  }
}

}  // namespace

IcpResult align(const std::vector<Eigen::Vector3d>& scan_points_A, const PlaneTarget& target,
                const Eigen::Isometry3d& T_target_from_scan_initial, const IcpOptions& options) {
  const std::vector<std::string> errors = options.validate();
  if (!errors.empty()) throw std::invalid_argument("IcpOptions: " + join(errors, "; "));

  const std::size_t n = scan_points_A.size();
  IcpResult result;
  result.T_target_from_scan = T_target_from_scan_initial;
  result.residuals_m.assign(n, kNaN);
  Eigen::Vector3d c_scan;
  const std::size_t num_finite = finite_centroid(scan_points_A, &c_scan);
  if (num_finite < options.min_correspondences || target.empty()) {
    result.termination = Termination::kTooFewPoints;
    result.message = fmt::format(
        "too few points: {} finite scan points and {} target points (need at least {} pairs)",
        num_finite, target.size(), options.min_correspondences);
    return result;
  }
  AlignState st =
      start_state(scan_points_A, target, T_target_from_scan_initial, c_scan, num_finite, options);

  // The iterations: pairs, then IRLS passes with the pairs fixed, until the motion is small.
  bool converged = false;
  bool too_few = false;
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    result.num_correspondences = search_pairs(target, options, &st);
    result.iterations = iteration + 1;
    if (result.num_correspondences < options.min_correspondences) {
      too_few = true;
      break;
    }
    const double k_prior = prior_weight(target, options, &st);
    const IrlsMotion motion = irls_passes(target, options, k_prior, &st);
    if (motion.translation_m.norm() < options.translation_tol_m &&
        motion.rotation_rad < options.rotation_tol_rad) {
      converged = true;
      break;
    }
    if (step_within_sigma_fraction(target, options, motion, &st)) {
      converged = true;
      break;
    }
  }

  // Final state: pairs, residuals and statistics at the final transform.
  Eigen::Quaterniond q(st.R);
  q.normalize();
  st.R = q.toRotationMatrix();
  result.T_target_from_scan.linear() = st.R;
  result.T_target_from_scan.translation() = st.m + target.centroid_A() - st.R * c_scan;
  result.scan_centroid_target_m = st.m + target.centroid_A();
  if (!too_few) result.num_correspondences = search_pairs(target, options, &st);
  if (result.num_correspondences < options.min_correspondences) {
    result.termination = Termination::kTooFewPoints;
    result.message = fmt::format(
        "too few points: {} of {} scan points paired within {} m of the target after {} "
        "iterations (need {}); check the initial transform and the target's extent",
        result.num_correspondences, n, options.max_correspondence_m, result.iterations,
        options.min_correspondences);
    return result;
  }
  const auto [f, mad] = update_residuals(target, options, &st);
  result.residual_scale_m = f.s_m;
  result.median_abs_point_to_plane_m = mad;
  for (std::size_t i = 0; i < n; ++i) {
    if (st.pair[i] == PlaneTarget::kNoIndex) continue;
    result.residuals_m[i] = st.r[i];
    if (st.r[i] > 0.0) ++result.num_above;
    if (st.r[i] < 0.0) ++result.num_below;
  }
  const Matrix6d info_scaled = record_covariance(target, f, options, &st, &result);
  std::vector<std::string> weak_words;
  const bool degenerate = record_weak_directions(info_scaled, options, st, &result, &weak_words);
  record_termination(degenerate, converged, mad, f, weak_words, n, options, &result);
  return result;
}

}  // namespace xcal::registration
