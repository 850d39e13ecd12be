// The geometry bundle the measurement models evaluate: the body's SSB ephemeris, rotation and
// shape-frame offset, the spacecraft's body-relative ephemeris and attitude (docs/conventions.md
// and docs/formats.md), and each LIDAR's mounting, lever arm, clock and a-priori corrections.
#pragma once

#include <Eigen/Core>

#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/frames.hpp"
#include "lidar/shots.hpp"

namespace xcal::lidar {

/// Where the body is and how it is turned. A vertex X (A frame, metres) of the shape model sits,
/// relative to the SSB, at R_b(t) + T_N_from_B(t) (cf_offset_B_m + shape_scale T_B_from_A X).
struct BodyGeometry {
  EphemerisTable ephemeris_ssb;  ///< body centre of mass wrt the SSB, N axes
  BodyRotationModel rotation;    ///< IAU model: T_B_from_N(t)
  Eigen::Matrix3d T_A_from_B = Eigen::Matrix3d::Identity();  ///< shape-frame offset (3-2-1)
  Eigen::Vector3d cf_offset_B_m = Eigen::Vector3d::Zero();   ///< R_CF, B frame
  double shape_scale = 1.0;                                  ///< sigma (true = sigma * A)
};

struct SpacecraftGeometry {
  EphemerisTable ephemeris_body;  ///< s/c centre of mass wrt the body centre of mass, N axes
  AttitudeTable attitude;         ///< q_S_to_N
  /// Why a shot the attitude does not cover is rejected: outside_ephemeris for a table,
  /// no_pointing for attitude from a CK.
  ShotStatus attitude_uncovered = ShotStatus::kOutsideEphemeris;
};

struct World {
  BodyGeometry body;
  SpacecraftGeometry spacecraft;
};

/// Reads the body and spacecraft tables named by the campaign (read_ephemeris_csv,
/// read_attitude_csv; they throw InputError naming the file and line) and copies the body's
/// rotation model, shape-frame offset, centre-of-figure offset and scale.
World load_world(const Campaign& campaign);

/// The rotation shape frame A -> N at an epoch (B from the body's rotation model, A from B by
/// the shape-frame offset): for normals and directions, never positions.
Eigen::Matrix3d R_N_from_A(const World& world, double t_tdb_s);

/// One LIDAR's fixed geometry and a-priori (or estimated) corrections.
struct InstrumentGeometry {
  Eigen::Matrix3d R_S_from_L = Eigen::Matrix3d::Identity();  ///< mounting L -> S
  Eigen::Vector3d lever_arm_S_m = Eigen::Vector3d::Zero();   ///< L origin in S (R_L)
  ClockModel clock;                                          ///< delta_clock = delta_s(t_e, RTLT)
  double range_bias_m = 0.0;                                 ///< b_L, added to the range
  Eigen::Vector2d boresight_rad{0.0, 0.0};                   ///< (dx, dy): los = Rx(dx) Ry(dy) u_L
};

/// The a-priori geometry of an instrument as the campaign states it (mdeg -> rad).
InstrumentGeometry instrument_geometry(const InstrumentConfig& config);

}  // namespace xcal::lidar
