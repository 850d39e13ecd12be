// Loads the geometry bundle of a campaign and the a-priori instrument geometry.
#include "lidar/world.hpp"

namespace xcal::lidar {

World load_world(const Campaign& campaign) {
  World world;
  world.body.ephemeris_ssb = read_ephemeris_csv(campaign.body.ephemeris_path);
  world.body.rotation = campaign.body.rotation;
  world.body.T_A_from_B = T_A_from_B(campaign.body.shape_frame_ypr_mdeg);
  world.body.cf_offset_B_m = campaign.body.cf_offset_m;
  world.body.shape_scale = campaign.body.shape_scale;
  world.spacecraft.ephemeris_body = read_ephemeris_csv(campaign.spacecraft.ephemeris_path);
  world.spacecraft.attitude = read_attitude_csv(campaign.spacecraft.attitude_path);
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
