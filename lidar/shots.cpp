// The shot table's small helpers.
#include "lidar/shots.hpp"

namespace xcal::lidar {

const char* shot_status_name(ShotStatus status) {
  switch (status) {
    case ShotStatus::kValid:
      return "valid";
    case ShotStatus::kNoReturn:
      return "no_return";
    case ShotStatus::kMissing:
      return "missing";
    case ShotStatus::kBadValue:
      return "bad_value";
    case ShotStatus::kTruncated:
      return "truncated";
    case ShotStatus::kOutsideEphemeris:
      return "outside_ephemeris";
    case ShotStatus::kOffDtm:
      return "off_dtm";
    case ShotStatus::kNotConverged:
      return "not_converged";
    case ShotStatus::kOutlier5m:
      return "outlier_5m";
    case ShotStatus::kStatistical:
      return "statistical";
    case ShotStatus::kBelowThreshold:
      return "below_threshold";
    case ShotStatus::kCount:
      break;
  }
  return "unknown";
}

void ShotTable::reserve(std::size_t n) {
  t_emit_tdb_s.reserve(n);
  range_m.reserve(n);
  los_L.reserve(n);
  intensity_dn.reserve(n);
  index.reserve(n);
  pixel.reserve(n);
  status.reserve(n);
}

void ShotTable::push_back(double t, double range, const Eigen::Vector3d& los, float intensity,
                          std::uint32_t idx, std::uint16_t px, ShotStatus st) {
  t_emit_tdb_s.push_back(t);
  range_m.push_back(range);
  los_L.push_back(los);
  intensity_dn.push_back(intensity);
  index.push_back(idx);
  pixel.push_back(px);
  status.push_back(st);
}

std::array<std::size_t, kShotStatusCount> ShotTable::count_by_status() const {
  std::array<std::size_t, kShotStatusCount> counts{};
  for (ShotStatus s : status) ++counts[static_cast<std::size_t>(s)];
  return counts;
}

}  // namespace xcal::lidar
