// Loads the geometry bundle of a campaign and the a-priori instrument geometry.
#include "lidar/world.hpp"

#include <algorithm>
#include <limits>

#include "lidar/errors.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "lidar/spice_tables.hpp"

namespace xcal::lidar {

namespace {

// The span the SPK tables are resampled over: where the spacecraft's state (SPK or table) and a
// body table beside it have data, so that no table is larger than a shot can use. The CK is not
// clipped in: a shot with a state but no pointing is rejected as no_pointing, not as
// outside_ephemeris.
EtSpan ephemeris_span(const Campaign& c, const World& w) {
  EtSpan s{-std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity()};
  auto clip = [&s](double begin, double end) {
    s.begin_s = std::max(s.begin_s, begin);
    s.end_s = std::min(s.end_s, end);
  };
  if (c.spacecraft.spice_id) {
    const EtSpan h = spk_hull(*c.kernels, *c.spacecraft.spice_id);
    clip(h.begin_s, h.end_s);
  } else {
    clip(w.spacecraft.ephemeris_body.t_begin_s(), w.spacecraft.ephemeris_body.t_end_s());
  }
  if (!c.body.spice_id) clip(w.body.ephemeris_ssb.t_begin_s(), w.body.ephemeris_ssb.t_end_s());
  if (s.empty()) {
    throw InputError(c.path, "",
                     "the spacecraft's SPK coverage and the body's ephemeris do not overlap");
  }
  return s;
}

}  // namespace

Eigen::Matrix3d R_N_from_A(const World& world, double t_tdb_s) {
  return T_B_from_N(world.body.rotation, t_tdb_s).transpose() * world.body.T_A_from_B.transpose();
}

World load_world(const Campaign& campaign) {
  World world;
  const BodyConfig& body = campaign.body;
  const SpacecraftConfig& sc = campaign.spacecraft;
  if (!body.spice_id) world.body.ephemeris_ssb = read_ephemeris_csv(body.ephemeris_path);
  if (!sc.spice_id) world.spacecraft.ephemeris_body = read_ephemeris_csv(sc.ephemeris_path);
  if (!sc.spice_frame) world.spacecraft.attitude = read_attitude_csv(sc.attitude_path);
  if (campaign.kernels && (body.spice_id || sc.spice_id || sc.spice_frame)) {
    const spice::KernelSet& k = *campaign.kernels;
    const EtSpan span = ephemeris_span(campaign, world);
    if (body.spice_id) world.body.ephemeris_ssb = tabulate_spk(k, *body.spice_id, 0, span);
    if (sc.spice_id) {
      if (!body.spice_id) {
        throw InputError(campaign.path, "key spacecraft.spice_id",
                         "needs body.spice_id: the spacecraft's state is taken wrt the body's "
                         "SPK id");
      }
      world.spacecraft.ephemeris_body = tabulate_spk(k, *sc.spice_id, *body.spice_id, span);
    }
    if (sc.spice_frame) {
      const EtSpan ck = ck_hull(k, *sc.spice_frame);
      const EtSpan both{std::max(ck.begin_s, span.begin_s), std::min(ck.end_s, span.end_s)};
      if (both.empty()) {
        throw InputError(campaign.path, "key spacecraft.spice_frame",
                         "the CK pointing of " + *sc.spice_frame +
                             " does not overlap the spacecraft's ephemeris");
      }
      world.spacecraft.attitude = tabulate_ck(k, *sc.spice_frame, both);
      world.spacecraft.attitude_uncovered = ShotStatus::kNoPointing;
    }
  }
  world.body.rotation = body.rotation;
  world.body.T_A_from_B = T_A_from_B(body.shape_frame_ypr_mdeg);
  world.body.cf_offset_B_m = body.cf_offset_m;
  world.body.shape_scale = body.shape_scale;
  return world;
}

InstrumentGeometry instrument_geometry(const InstrumentConfig& config) {
  InstrumentGeometry g;
  g.R_S_from_L = rotation_from_wxyz(config.mount_q_L_to_S.normalized());
  g.lever_arm_S_m = config.lever_arm_m;
  g.clock = config.clock;
  g.range_bias_m = config.range_bias_m;
  g.boresight_rad = config.boresight_mdeg * kMdegToRad;
  return g;
}

}  // namespace xcal::lidar
