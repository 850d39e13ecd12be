// The floor of a campaign's run, measured on the same machine in the same run as `xcal run`
// (bench run): the time to read and decode every scan's files (OLA Level 2 records, flash HDF5
// frames; as many scans at once as threads) and one raw Embree pass over every shot with a return
// (OLA records and flash pixel returns: the shots the prefit traces), each shot's first ray as
// plain Embree use traces it, rtcIntersect1M streams on every thread. It is not xcal's code path: a
// peer must not call what it is measured against (raw_embree_ray.hpp). The ray: from the instrument
// at emission along the boresight-corrected, aberrated line of sight, the body posed at emission
// plus the measured one-way light time (the model's first cast; the model then iterates, the floor
// does not).
#pragma once

#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>
#include <tbb/task_arena.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cstdint>
#include <exception>
#include <limits>
#include <string>
#include <vector>

#include "dtm/mesh_io.hpp"
#include "lidar/aberration.hpp"
#include "lidar/campaign.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/world.hpp"
#include "pipelines/bench/raw_embree_ray.hpp"

namespace xcal::pipelines {

/// What one raw pass over a campaign measured.
struct RawCampaignPass {
  bool ok = false;
  std::string message;         ///< why not ok
  std::size_t shots = 0;       ///< decoded shots (every OLA record, every flash pixel sample)
  std::size_t rays = 0;        ///< shots with a return: one ray each
  std::size_t hits = 0;        ///< rays that hit a mesh
  double read_decode_s = 0.0;  ///< reading and decoding the scans' files, a scan per thread
  double trace_s = 0.0;        ///< the rays through Embree (all threads)
  double scene_build_s = 0.0;  ///< the Embree scenes of the campaign's DTMs (not in trace_s)
};

namespace raw_pass_detail {

// Rays per rtcIntersect1M call: a block of consecutive shots (one scan line, one flash row).
constexpr std::size_t kStreamRays = 64;
constexpr double kSpeedOfLight_m_s = 299792458.0;

using Clock = std::chrono::steady_clock;

inline double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// The campaign's DTMs as one raw Embree scene (one geometry per mesh, medium build, no robust
// flag, vertices relative to `centre_A` in float as Embree takes them).
inline RTCScene raw_campaign_scene(RTCDevice device, const lidar::Campaign& campaign,
                                   Eigen::Vector3d* centre_A) {
  std::vector<dtm::TriangleMesh> meshes;
  Eigen::AlignedBox3d box;
  for (const auto& d : campaign.body.dtms) {
    meshes.push_back(dtm::read_mesh(d.path, d.units_to_m));
    for (const auto& v : meshes.back().vertices_m) box.extend(v);
  }
  *centre_A =
      box.isEmpty() ? Eigen::Vector3d(Eigen::Vector3d::Zero()) : Eigen::Vector3d(box.center());
  RTCScene scene = rtcNewScene(device);
  rtcSetSceneBuildQuality(scene, RTC_BUILD_QUALITY_MEDIUM);
  for (const auto& mesh : meshes) attach_raw_mesh(device, scene, mesh, *centre_A);
  rtcCommitScene(scene);
  return scene;
}

// One scan's shots with a return, decoded from its files.
struct ScanShots {
  std::vector<lidar::ShotTable> tables;  // one per file (flash) or per scan (OLA)
  std::size_t shots = 0;
};

inline ScanShots read_scan(const lidar::Campaign& campaign, const lidar::ScanConfig& scan) {
  ScanShots s;
  const lidar::InstrumentConfig& instrument = campaign.instrument(scan.instrument);
  if (!scan.l2_paths.empty()) {
    s.tables.push_back(lidar::read_ola_scan(scan.l2_paths, instrument).shots);
  }
  for (const auto& path : scan.frames_paths) {
    s.tables.push_back(lidar::flash_to_shots(lidar::read_flash_frames(path), instrument));
  }
  for (const auto& t : s.tables) s.shots += t.size();
  return s;
}

// Shot i's first ray in the A frame (origin relative to centre_A, float) as Embree takes it.
inline void fill_ray(const lidar::World& world, const lidar::InstrumentGeometry& geom,
                     const lidar::ShotTable& table, std::size_t i, const Eigen::Vector3d& centre_A,
                     RTCRayHit* rh) {
  const double t = table.t_emit_tdb_s[i];
  const Eigen::Matrix3d R_NS = world.spacecraft.attitude.R_N_from_S(t);
  const Eigen::Vector3d r_L =
      world.spacecraft.ephemeris_body.state(t).position_m + R_NS * geom.lever_arm_S_m;
  const Eigen::Vector3d V_L = world.body.ephemeris_ssb.state(t).velocity_m_s +
                              world.spacecraft.ephemeris_body.state(t).velocity_m_s;
  const Eigen::Vector3d los =
      lidar::apply_boresight(table.los(i), geom.boresight_rad.x(), geom.boresight_rad.y());
  const Eigen::Vector3d u_N =
      lidar::aberrate(R_NS * geom.R_S_from_L * los, V_L, lidar::Aberration::kRelativistic);
  const double t_bounce = t + table.range_m[i] / kSpeedOfLight_m_s;
  const Eigen::Matrix3d T_B_N = lidar::T_B_from_N(world.body.rotation, t_bounce);
  const Eigen::Vector3d origin_A =
      world.body.T_A_from_B * (T_B_N * r_L - world.body.cf_offset_B_m) / world.body.shape_scale -
      centre_A;
  const Eigen::Vector3d dir_A = world.body.T_A_from_B * (T_B_N * u_N);
  fill_raw_ray(origin_A, dir_A, rh);
}

// The table's rays with a return, filled ahead (not timed: xcal's model computes its geometry
// too, the floor is the tracing), then traced in streams of kStreamRays on all threads.
inline void trace_table(RTCScene scene, const lidar::World& world,
                        const lidar::InstrumentGeometry& geom, const lidar::ShotTable& table,
                        const Eigen::Vector3d& centre_A, RawCampaignPass* pass) {
  std::vector<std::size_t> with_return;
  with_return.reserve(table.size());
  for (std::size_t i = 0; i < table.size(); ++i) {
    if (table.status[i] == lidar::ShotStatus::kValid) with_return.push_back(i);
  }
  std::vector<RTCRayHit> rays(with_return.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, rays.size()),
                    [&](const tbb::blocked_range<std::size_t>& r) {
                      for (std::size_t k = r.begin(); k != r.end(); ++k)
                        fill_ray(world, geom, table, with_return[k], centre_A, &rays[k]);
                    });
  const std::size_t blocks = (rays.size() + kStreamRays - 1) / kStreamRays;
  const auto t0 = Clock::now();
  const std::size_t hits = tbb::parallel_reduce(
      tbb::blocked_range<std::size_t>(0, blocks), std::size_t{0},
      [&](const tbb::blocked_range<std::size_t>& r, std::size_t n) {
        RTCIntersectContext context;
        rtcInitIntersectContext(&context);
        for (std::size_t b = r.begin(); b != r.end(); ++b) {
          const std::size_t first = b * kStreamRays;
          const std::size_t count = std::min(kStreamRays, rays.size() - first);
          rtcIntersect1M(scene, &context, &rays[first], static_cast<unsigned>(count),
                         sizeof(RTCRayHit));
          for (std::size_t k = first; k < first + count; ++k)
            n += rays[k].hit.geomID != RTC_INVALID_GEOMETRY_ID;
        }
        return n;
      },
      [](std::size_t a, std::size_t b) { return a + b; });
  pass->trace_s += seconds_since(t0);
  pass->rays += rays.size();
  pass->hits += hits;
}

}  // namespace raw_pass_detail

/// Reads the campaign at `toml` and measures its raw pass, scan by scan (one scan's shots in
/// memory at a time). Never throws: a failure is in the message.
inline RawCampaignPass raw_campaign_pass(const std::string& toml) {
  using namespace raw_pass_detail;
  RawCampaignPass pass;
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  try {
    const lidar::Campaign campaign = lidar::load_campaign(toml);
    const lidar::World world = lidar::load_world(campaign);
    device = rtcNewDevice("verbose=0");
    Eigen::Vector3d centre_A;
    auto t0 = Clock::now();
    scene = raw_campaign_scene(device, campaign, &centre_A);
    pass.scene_build_s = seconds_since(t0);
    // As many scans at once as there are threads (xcal decodes the scans of a pass
    // concurrently too; flash_frames.hpp serialises the HDF5 calls), then their rays.
    const std::size_t group =
        static_cast<std::size_t>(std::max(1, tbb::this_task_arena::max_concurrency()));
    const std::vector<lidar::ScanConfig>& scans = campaign.scans;
    for (std::size_t first = 0; first < scans.size(); first += group) {
      const std::size_t last = std::min(scans.size(), first + group);
      std::vector<ScanShots> shots(last - first);
      t0 = Clock::now();
      tbb::parallel_for(first, last,
                        [&](std::size_t k) { shots[k - first] = read_scan(campaign, scans[k]); });
      pass.read_decode_s += seconds_since(t0);
      for (std::size_t k = first; k < last; ++k) {
        pass.shots += shots[k - first].shots;
        const lidar::InstrumentGeometry geom =
            lidar::instrument_geometry(campaign.instrument(scans[k].instrument));
        for (const auto& table : shots[k - first].tables)
          trace_table(scene, world, geom, table, centre_A, &pass);
      }
    }
    pass.ok = true;
  } catch (const std::exception& e) {
    pass.message = e.what();
  }
  if (scene) rtcReleaseScene(scene);
  if (device) rtcReleaseDevice(device);
  return pass;
}

}  // namespace xcal::pipelines
