// One shot table for both kinds of LIDAR: what the decoders produce and the models consume.
// Structure of arrays so that big scans stay lean: 51 bytes a shot with a line of sight per shot
// (OLA: 3.24 million shots a lasing period), 31 bytes a shot for flash frames, whose pixels share
// one table of lines of sight per window origin (7.4 million shots a 12-minute scan).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"

namespace xcal::lidar {

/// Why a shot is not used. Every shot read has exactly one status; kept + rejected == read.
enum class ShotStatus : std::uint8_t {
  kValid = 0,
  kNoReturn,          ///< flash NaN range; OLA flag 2
  kMissing,           ///< OLA flag 3
  kBadValue,          ///< negative, infinite or otherwise impossible range or angle
  kTruncated,         ///< partial OLA record at the end of a file
  kOutsideEphemeris,  ///< epoch outside the ephemeris or attitude span
  kOffDtm,            ///< the ray misses every DTM
  kNotConverged,      ///< light-time iteration did not converge
  kOutlier5m,         ///< more than 5 m from the terrain
  kStatistical,       ///< statistical outlier (k nearest neighbours, n sigma)
  kBelowThreshold,    ///< flash return below the intensity threshold (where a step uses it)
  kNoPointing,        ///< epoch outside the CK coverage or in a gap between its intervals
  kCount
};

/// Asks Linux to back an allocated buffer that nothing has touched yet with transparent huge
/// pages (2 MiB); buffers under 8 MiB and other systems are left alone. Why: on a virtual
/// machine the first touch of fresh 4 KiB pages can cost more than all the decoding of a flash
/// shot table, far more than with 2 MiB pages (docs/performance.md, decoders); where THP is in
/// "madvise" mode only an madvise gets them. A hint: a refusal or another kernel setting
/// changes the speed, never the contents.
void advise_huge_pages(const void* data, std::size_t bytes);

/// Stable snake_case names used in report.json ("no_return", "off_dtm", "outlier_5m", ...).
const char* shot_status_name(ShotStatus status);
constexpr std::size_t kShotStatusCount = static_cast<std::size_t>(ShotStatus::kCount);

/// Where a table keeps its lines of sight (see ShotTable::los).
enum class LosLayout : std::uint8_t {
  kPerShot,  ///< los_L, one per shot (OLA: every shot has its own scan angles)
  kShared,   ///< los_id per shot into los_table_L (flash: one entry per window origin and pixel)
};

struct ShotTable {
  std::string instrument;
  InstrumentKind kind = InstrumentKind::kScanning;
  std::vector<double> t_emit_tdb_s;  ///< emission epoch (TDB s past J2000)
  std::vector<double> range_m;       ///< observed range; NaN where there is no return
  /// Unit lines of sight, L frame (nominal mounting), in one of two layouts: read them with
  /// los(i). Per shot: los_L has one per shot, los_id and los_table_L are empty. Shared: los_L
  /// is empty and shot i looks along los_table_L[los_id[i]]. Why shared: a flash pixel's line
  /// of sight depends on its window origin alone (a handful per scan), so 4 bytes of id replace
  /// 24 of vector, and a fresh 12-minute flash table is 228 MB instead of 376 MB to first-touch
  /// (which on this project's VM costs more than the decoding, see advise_huge_pages).
  std::vector<Eigen::Vector3d> los_L;
  std::vector<std::uint32_t> los_id;
  std::vector<Eigen::Vector3d> los_table_L;
  std::vector<float> intensity_dn;   ///< flash intensity; OLA intensity_trr
  std::vector<std::uint32_t> index;  ///< flash: frame index; OLA: record index in the scan
  std::vector<std::uint16_t> pixel;  ///< flash: row * W + col in the window; OLA: 0
  std::vector<ShotStatus> status;

  std::size_t size() const { return t_emit_tdb_s.size(); }
  LosLayout los_layout() const { return los_id.empty() ? LosLayout::kPerShot : LosLayout::kShared; }
  /// Line of sight of shot i, whatever the layout. Precondition: i < size() and validate() is
  /// empty (not checked here: this is the models' inner loop).
  const Eigen::Vector3d& los(std::size_t i) const {
    return los_id.empty() ? los_L[i] : los_table_L[los_id[i]];
  }
  /// One message per broken rule, e.g. "range_m has 3 entries: must be size() = 4". Checks every
  /// column's length against size(), that a table uses one layout, and, for the shared layout,
  /// that every los_id is inside los_table_L (O(n); the first bad id is named).
  std::vector<std::string> validate() const;
  /// Heap bytes of the columns (their capacities) and the shared line-of-sight table.
  std::size_t memory_bytes() const;
  /// Reserves n shots in every column the layout uses (los_L or los_id). On Linux, large
  /// columns are advised into transparent huge pages before anything touches them: reserve
  /// before the first resize or push_back of a big table (a hint; the contents never depend on
  /// it).
  void reserve(std::size_t n, LosLayout layout = LosLayout::kPerShot);
  /// Appends a shot with its own line of sight (the per-shot layout).
  void push_back(double t_emit_tdb_s, double range_m, const Eigen::Vector3d& los_L,
                 float intensity_dn, std::uint32_t index, std::uint16_t pixel, ShotStatus status);
  /// Counts per status (indexed by ShotStatus).
  std::array<std::size_t, kShotStatusCount> count_by_status() const;
};

}  // namespace xcal::lidar
