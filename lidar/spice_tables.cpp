// Resampling SPICE kernels into the tables the measurement models evaluate.
#include "lidar/spice_tables.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <set>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"

namespace xcal::lidar {

std::vector<std::string> SpiceTableOptions::validate() const {
  std::vector<std::string> e;
  if (!(position_tolerance_m > 0.0)) e.push_back("position_tolerance_m must be > 0");
  if (!(min_step_s > 0.0)) e.push_back("min_step_s must be > 0");
  if (!(initial_step_s >= min_step_s)) e.push_back("initial_step_s must be >= min_step_s");
  if (!(max_sample_turn_rad > 0.0 && max_sample_turn_rad < 3.0))
    e.push_back("max_sample_turn_rad must be in (0, 3)");
  return e;
}

namespace {

std::string kernel_list(const spice::KernelSet& kernels) {
  std::string s;
  for (const std::string& f : kernels.loaded_files()) s += (s.empty() ? "" : ", ") + f;
  return s.empty() ? "no kernels" : s;
}

// One state from the kernels, or false where they have none.
bool kernel_state(const spice::KernelSet& k, int target, int observer, double et,
                  StateSample* out) {
  const spice::StateResult r = k.state(target, observer, et);
  if (!r.ok()) return false;
  out->t_tdb_s = et;
  out->position_m = r.position_m;
  out->velocity_m_s = r.velocity_m_s;
  return true;
}

// The cubic Hermite interpolant of two samples at t (EphemerisTable's basis).
Eigen::Vector3d hermite(const StateSample& a, const StateSample& b, double t) {
  const double h = b.t_tdb_s - a.t_tdb_s, s = t - a.t_tdb_s;
  const Eigen::Vector3d dp = b.position_m - a.position_m;
  const Eigen::Vector3d c2 = (3.0 * dp / h - 2.0 * a.velocity_m_s - b.velocity_m_s) / h;
  const Eigen::Vector3d c3 = (-2.0 * dp / h + a.velocity_m_s + b.velocity_m_s) / (h * h);
  return a.position_m + s * (a.velocity_m_s + s * (c2 + s * c3));
}

// Appends the samples after `a` up to and including `b`, halving [a, b] until the quarter points
// agree with the kernels.
void refine(const spice::KernelSet& k, int target, int observer, const StateSample& a,
            const StateSample& b, const SpiceTableOptions& o, std::vector<StateSample>* out) {
  struct Piece {
    StateSample a, b;
  };
  std::vector<Piece> stack{{a, b}};  // last in, first out: pieces come off in time order
  while (!stack.empty()) {
    const Piece p = stack.back();
    stack.pop_back();
    const double h = p.b.t_tdb_s - p.a.t_tdb_s;
    const double rounding =
        8.0 * std::numeric_limits<double>::epsilon() * p.a.position_m.norm();
    const double tolerance = o.position_tolerance_m + rounding;
    bool good = true;
    StateSample mid;
    bool have_mid = false;
    for (const double f : {0.5, 0.25, 0.75}) {
      StateSample q;
      const double t = p.a.t_tdb_s + f * h;
      if (!kernel_state(k, target, observer, t, &q)) {
        good = false;  // cannot happen inside a covered piece; split to be safe
        break;
      }
      if (f == 0.5) {
        mid = q;
        have_mid = true;
      }
      if ((hermite(p.a, p.b, t) - q.position_m).norm() > tolerance) {
        good = false;
        break;
      }
    }
    if (good || h / 2.0 < o.min_step_s || !have_mid) {
      out->push_back(p.b);
      continue;
    }
    stack.push_back({mid, p.b});
    stack.push_back({p.a, mid});
  }
}

}  // namespace

EtSpan spk_hull(const spice::KernelSet& kernels, int target) {
  EtSpan s{std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity()};
  for (const spice::SpkSegment& seg : kernels.spk_segments()) {
    if (seg.target() != target) continue;
    s.begin_s = std::min(s.begin_s, seg.start_et());
    s.end_s = std::max(s.end_s, seg.end_et());
  }
  return s;
}

EtSpan ck_hull(const spice::KernelSet& kernels, const std::string& frame) {
  EtSpan s{std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity()};
  const auto cks = kernels.ck_frames_below(frame);
  if (cks.empty() || cks.front().sclk_id == 0) return s;
  for (const spice::CkSegment& seg : kernels.ck_segments()) {
    if (seg.instrument() != cks.front().class_id) continue;
    s.begin_s = std::min(s.begin_s, kernels.ticks_to_et(cks.front().sclk_id, seg.start_ticks()));
    s.end_s = std::max(s.end_s, kernels.ticks_to_et(cks.front().sclk_id, seg.end_ticks()));
  }
  return s;
}

EphemerisTable tabulate_spk(const spice::KernelSet& k, int target, int observer,
                            const EtSpan& span, const SpiceTableOptions& o) {
  throw_if_invalid("SpiceTableOptions", o.validate());
  // Coverage changes only where a segment starts or ends: between two such epochs the kernels
  // either cover every epoch or none.
  std::set<double> cuts{span.begin_s, span.end_s};
  for (const spice::SpkSegment& seg : k.spk_segments()) {
    for (const double t : {seg.start_et(), seg.end_et()})
      if (t > span.begin_s && t < span.end_s) cuts.insert(t);
  }
  // The target's own discrete states as samples too: where its segment interpolates only two
  // states at a time (type 13 with a window of 2, as xcal simulate --spice writes) the table is
  // then that segment exactly, and elsewhere it costs a few samples more.
  for (const spice::SpkSegment& seg : k.spk_segments()) {
    if (seg.target() != target) continue;
    for (const double t : seg.state_epochs())
      if (t > span.begin_s && t < span.end_s) cuts.insert(t);
  }
  std::vector<StateSample> samples;
  std::vector<CoverageGap> gaps;
  bool in_gap = false;
  const std::vector<double> c(cuts.begin(), cuts.end());
  for (std::size_t i = 0; i + 1 < c.size(); ++i) {
    StateSample probe;
    if (!kernel_state(k, target, observer, 0.5 * (c[i] + c[i + 1]), &probe)) {
      in_gap = !samples.empty();
      continue;
    }
    StateSample a;
    if (!kernel_state(k, target, observer, c[i], &a)) continue;  // an open end: none here
    if (samples.empty() || samples.back().t_tdb_s < a.t_tdb_s) {
      if (in_gap) gaps.push_back({samples.back().t_tdb_s, a.t_tdb_s});
      samples.push_back(a);
    }
    in_gap = false;
    const double length = c[i + 1] - c[i];
    const int steps = static_cast<int>(std::ceil(length / o.initial_step_s));
    for (int s = 1; s <= steps; ++s) {
      const double t = s == steps ? c[i + 1] : c[i] + length * s / steps;
      StateSample b;
      if (!kernel_state(k, target, observer, t, &b)) break;
      const StateSample from = samples.back();
      refine(k, target, observer, from, b, o, &samples);
    }
  }
  if (samples.size() < 2) {
    throw InputError(kernel_list(k), "",
                     "no SPK data give the state of " + std::to_string(target) + " wrt " +
                         std::to_string(observer) + " over ET " + std::to_string(span.begin_s) +
                         " .. " + std::to_string(span.end_s));
  }
  return EphemerisTable(std::move(samples), std::move(gaps));
}

AttitudeTable tabulate_ck(const spice::KernelSet& k, const std::string& frame, const EtSpan& span,
                          const SpiceTableOptions& o) {
  throw_if_invalid("SpiceTableOptions", o.validate());
  std::vector<double> epochs{span.begin_s, span.end_s};
  for (const spice::KernelSet::FrameInfo& ck : k.ck_frames_below(frame)) {
    for (const spice::CkSegment& seg : k.ck_segments()) {
      if (seg.instrument() != ck.class_id) continue;
      for (const double ticks : seg.sample_ticks()) {
        const double et = k.ticks_to_et(ck.sclk_id, ticks);
        if (et >= span.begin_s && et <= span.end_s) epochs.push_back(et);
      }
    }
  }
  std::sort(epochs.begin(), epochs.end());
  epochs.erase(std::unique(epochs.begin(), epochs.end()), epochs.end());

  auto pointing = [&](double et, AttitudeSample* out) {
    const spice::RotationResult r = k.rotation(frame, "J2000", et);
    if (!r.ok()) return false;
    out->t_tdb_s = et;
    out->q_wxyz = wxyz_from_rotation(r.R_to_from);
    return true;
  };
  std::vector<AttitudeSample> samples;
  std::vector<CoverageGap> gaps;
  for (std::size_t i = 0; i < epochs.size(); ++i) {
    AttitudeSample s;
    if (!pointing(epochs[i], &s)) continue;
    if (!samples.empty()) {
      const AttitudeSample prev = samples.back();
      AttitudeSample mid;
      if (!pointing(0.5 * (prev.t_tdb_s + s.t_tdb_s), &mid)) {
        gaps.push_back({prev.t_tdb_s, s.t_tdb_s});
      } else {
        // A long constant-rate arc: samples between, so that slerp keeps to it.
        const double turn = 2.0 * std::acos(std::min(1.0, std::abs(prev.q_wxyz.dot(s.q_wxyz))));
        const int pieces = static_cast<int>(std::ceil(turn / o.max_sample_turn_rad));
        for (int p = 1; p < pieces; ++p) {
          AttitudeSample between;
          if (pointing(prev.t_tdb_s + (s.t_tdb_s - prev.t_tdb_s) * p / pieces, &between))
            samples.push_back(between);
        }
      }
    }
    samples.push_back(s);
  }
  if (samples.size() < 2) {
    throw InputError(kernel_list(k), "",
                     "no CK pointing for frame " + frame + " over ET " +
                         std::to_string(span.begin_s) + " .. " + std::to_string(span.end_s));
  }
  return AttitudeTable(std::move(samples), std::move(gaps));
}

}  // namespace xcal::lidar
