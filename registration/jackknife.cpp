#include "registration/jackknife.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>

#include "lidar/errors.hpp"

namespace xcal::registration {

std::vector<std::string> JackknifeOptions::validate() const {
  std::vector<std::string> e;
  if (blocks < 4) e.push_back(fmt::format("blocks = {}: must be >= 4", blocks));
  if (max_fold_iterations < 1)
    e.push_back(fmt::format("max_fold_iterations = {}: must be >= 1", max_fold_iterations));
  return e;
}

namespace {

// Row index where each block starts (blocks + 1 entries, the last = N), moved forward to the
// next change of group so that no group is split.
std::vector<Eigen::Index> block_starts(const GroupedLsqProblem& p, int blocks) {
  const Eigen::Index n = p.r.size();
  std::vector<Eigen::Index> starts;
  for (int b = 0; b < blocks; ++b) {
    Eigen::Index s = n * b / blocks;
    if (!p.group.empty()) {
      while (s > 0 && s < n &&
             p.group[static_cast<std::size_t>(s)] == p.group[static_cast<std::size_t>(s - 1)])
        ++s;
    }
    if (starts.empty() || s > starts.back()) starts.push_back(s);
  }
  starts.push_back(n);
  return starts;
}

GroupedLsqProblem without_rows(const GroupedLsqProblem& p, Eigen::Index begin, Eigen::Index end) {
  GroupedLsqProblem q;
  const Eigen::Index n = p.r.size(), m = n - (end - begin);
  q.J.resize(m, p.J.cols());
  q.r.resize(m);
  q.J.topRows(begin) = p.J.topRows(begin);
  q.J.bottomRows(n - end) = p.J.bottomRows(n - end);
  q.r.head(begin) = p.r.head(begin);
  q.r.tail(n - end) = p.r.tail(n - end);
  auto cut = [&](const std::vector<int>& v) {
    if (v.empty()) return v;
    std::vector<int> out(v.begin(), v.begin() + begin);
    out.insert(out.end(), v.begin() + end, v.end());
    return out;
  };
  q.group = cut(p.group);
  q.noise_class = cut(p.noise_class);
  q.parameter_names = p.parameter_names;
  return q;
}

// Only a converged leave-one-out solve is a leave-one-out estimate: one stopped at the iteration
// limit is wherever its last reweighting pass landed, which moved by 4.4e-5 m on 1e-9 changes of
// the input (quick's GNC-2 scan, fold 5 of 10: SPICE against table geometry) and made the
// jackknife sigma a matter of chance. Such a fold is left out like a failed one.
bool solved(const GroupedLsqResult& r) { return r.status == LsqStatus::kConverged; }

}  // namespace

JackknifeResult jackknife_covariance(const GroupedLsqProblem& problem, const GroupedLsqOptions& lsq,
                                     const JackknifeOptions& options) {
  lidar::throw_if_invalid("JackknifeOptions", options.validate());
  const Eigen::Index p = problem.J.cols();
  JackknifeResult out;
  out.covariance = Eigen::MatrixXd::Zero(p, p);
  const std::vector<Eigen::Index> starts = block_starts(problem, options.blocks);
  const std::size_t nb = starts.size() - 1;
  std::vector<Eigen::VectorXd> x(nb);
  std::vector<char> ok(nb, 0);
  GroupedLsqOptions fold = lsq;
  fold.max_iterations = std::max(lsq.max_iterations, options.max_fold_iterations);
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, nb, 1), [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t b = range.begin(); b != range.end(); ++b) {
          const GroupedLsqResult r =
              solve_grouped_lsq(without_rows(problem, starts[b], starts[b + 1]), fold);
          if (solved(r) && r.x.size() == p) {
            x[b] = r.x;
            ok[b] = 1;
          }
        }
      });
  Eigen::VectorXd mean = Eigen::VectorXd::Zero(p);
  for (std::size_t b = 0; b < nb; ++b) {
    if (!ok[b]) continue;
    mean += x[b];
    ++out.blocks_used;
  }
  out.ok = out.blocks_used >= std::max<int>(3, options.blocks - 1);
  if (out.blocks_used < 2) {
    out.message =
        fmt::format("jackknife: {} of {} leave-one-out solves succeeded", out.blocks_used, nb);
    out.ok = false;
    return out;
  }
  mean /= out.blocks_used;
  for (std::size_t b = 0; b < nb; ++b) {
    if (!ok[b]) continue;
    const Eigen::VectorXd d = x[b] - mean;
    out.covariance += d * d.transpose();
  }
  const double nu = out.blocks_used;
  out.covariance *= (nu - 1.0) / nu;
  out.message = fmt::format("jackknife over {} blocks ({} solved)", nb, out.blocks_used);
  return out;
}

}  // namespace xcal::registration
