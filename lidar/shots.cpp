// The shot table's small helpers.
#include "lidar/shots.hpp"

#if defined(__linux__)
#include <sys/mman.h>
#include <unistd.h>
#endif

#include <cstdint>
#include <string>
#include <vector>

namespace xcal::lidar {
namespace {

/// Below this a buffer has few 4 KiB pages and the madvise call is not worth making.
constexpr std::size_t kHugePageAdviceBytes = std::size_t{8} << 20;

template <typename T>
void advise_column(const std::vector<T>& column) {
  advise_huge_pages(column.data(), column.capacity() * sizeof(T));
}

}  // namespace

void advise_huge_pages(const void* data, std::size_t bytes) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  if (data == nullptr || bytes < kHugePageAdviceBytes) return;
  const long page_bytes = ::sysconf(_SC_PAGESIZE);
  if (page_bytes <= 0) return;
  const auto page = static_cast<std::uintptr_t>(page_bytes);
  const auto begin = reinterpret_cast<std::uintptr_t>(data);
  const std::uintptr_t first = (begin + page - 1) / page * page;  // whole pages inside only
  const std::uintptr_t last = (begin + bytes) / page * page;
  if (last > first) ::madvise(reinterpret_cast<void*>(first), last - first, MADV_HUGEPAGE);
#else
  (void)data;
  (void)bytes;
#endif
}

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
    case ShotStatus::kNoPointing:
      return "no_pointing";
    case ShotStatus::kCount:
      break;
  }
  return "unknown";
}

std::vector<std::string> ShotTable::validate() const {
  std::vector<std::string> errors;
  const std::size_t n = size();
  const auto check = [&](const char* name, std::size_t entries, std::size_t expected) {
    if (entries != expected) {
      errors.push_back(std::string(name) + " has " + std::to_string(entries) +
                       " entries: must be size() = " + std::to_string(expected));
    }
  };
  check("range_m", range_m.size(), n);
  check("intensity_dn", intensity_dn.size(), n);
  check("index", index.size(), n);
  check("pixel", pixel.size(), n);
  check("status", status.size(), n);
  if (los_layout() == LosLayout::kPerShot) {
    check("los_L", los_L.size(), n);
    if (!los_table_L.empty()) {
      errors.push_back("los_table_L has " + std::to_string(los_table_L.size()) +
                       " entries but los_id is empty: a shared table needs one id per shot");
    }
  } else {
    check("los_id", los_id.size(), n);
    if (!los_L.empty()) {
      errors.push_back("los_L has " + std::to_string(los_L.size()) + " entries and los_id " +
                       std::to_string(los_id.size()) +
                       ": a table keeps its lines of sight per shot or shared, not both");
    }
    for (std::size_t i = 0; i < los_id.size(); ++i) {
      if (los_id[i] >= los_table_L.size()) {
        errors.push_back("los_id[" + std::to_string(i) + "] = " + std::to_string(los_id[i]) +
                         ": must be < los_table_L.size() = " + std::to_string(los_table_L.size()));
        break;  // one is enough to say the table is broken
      }
    }
  }
  return errors;
}

std::size_t ShotTable::memory_bytes() const {
  return t_emit_tdb_s.capacity() * sizeof(double) + range_m.capacity() * sizeof(double) +
         los_L.capacity() * sizeof(Eigen::Vector3d) + los_id.capacity() * sizeof(std::uint32_t) +
         los_table_L.capacity() * sizeof(Eigen::Vector3d) +
         intensity_dn.capacity() * sizeof(float) + index.capacity() * sizeof(std::uint32_t) +
         pixel.capacity() * sizeof(std::uint16_t) + status.capacity() * sizeof(ShotStatus);
}

void ShotTable::reserve(std::size_t n, LosLayout layout) {
  t_emit_tdb_s.reserve(n);
  range_m.reserve(n);
  if (layout == LosLayout::kPerShot) {
    los_L.reserve(n);
  } else {
    los_id.reserve(n);
  }
  intensity_dn.reserve(n);
  index.reserve(n);
  pixel.reserve(n);
  status.reserve(n);
  advise_column(t_emit_tdb_s);
  advise_column(range_m);
  advise_column(los_L);
  advise_column(los_id);
  advise_column(intensity_dn);
  advise_column(index);
  advise_column(pixel);
  advise_column(status);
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
