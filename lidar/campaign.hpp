// The campaign file (docs/formats.md) read into typed structs. Every rule is checked on reading:
// unknown keys, missing keys or files, wrong types, bad units, non-unit quaternions each throw
// InputError naming the file, the key and the line.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lidar/frames.hpp"

namespace xcal::lidar {

namespace spice {
class KernelSet;
}

enum class InstrumentKind { kScanning, kFlash };

/// drift(t) = a (t - t_ref)^2 + b (t - t_ref) + c: the clock's offset from spacecraft time.
struct ClockModel {
  double a = 0.0;
  double b = 0.0;
  double c = 0.0;
  double t_ref_s = 0.0;
  double drift_s(double t_tdb_s) const;
  /// drift(t + dt) - drift(t), formed without adding dt into t.
  double delta_s(double t_tdb_s, double dt_s) const;
};

/// The instrument requirement: |error| <= fixed_m + fraction_of_range * range, at `sigma`.
struct Requirement {
  double fixed_m = 0.10;
  double fraction_of_range = 0.01;
  double sigma = 3.0;
};

struct InstrumentConfig {
  std::string name;
  InstrumentKind kind = InstrumentKind::kScanning;
  /// From the file, or from `spice_frame` (R_S_from_L of the kernels) when that is given.
  Eigen::Vector4d mount_q_L_to_S = Eigen::Vector4d(1, 0, 0, 0);
  std::optional<std::string> spice_frame;  ///< L is this SPICE frame (+Z boresight)
  Eigen::Vector3d lever_arm_m = Eigen::Vector3d::Zero();  ///< L origin in S
  double range_bias_m = 0.0;                              ///< a-priori bias
  Eigen::Vector2d boresight_mdeg = Eigen::Vector2d::Zero();  ///< a-priori correction (dx, dy)
  ClockModel clock;
  Requirement requirement;
  // Flash only (ignored, and refused in the file, for scanning instruments).
  int array_width_px = 128;
  int array_height_px = 128;
  Eigen::Vector2d principal_point_px = Eigen::Vector2d(63.5, 63.5);
  double ifov_rad = 0.818e-3;
  double intensity_threshold_dn = 500.0;
};

struct DtmConfig {
  std::string path;  ///< absolute (resolved against the campaign folder)
  double units_to_m = 1.0;  ///< "m" -> 1, "km" -> 1000
  std::string units = "m";
};

struct BodyConfig {
  std::string name;
  std::string ephemeris_path;  ///< absolute; body centre of mass wrt SSB, N frame (empty: SPICE)
  std::optional<int> spice_id;  ///< instead of `ephemeris`: the body's SPK id (state wrt SSB)
  /// Instead of pole_* / pm_*: the B frame, a PCK frame of the kernels. `rotation` then holds the
  /// PCK's constants (quadratic terms included).
  std::optional<std::string> spice_frame;
  BodyRotationModel rotation;
  Eigen::Vector3d shape_frame_ypr_mdeg = Eigen::Vector3d::Zero();  ///< T_B^A, 3-2-1
  Eigen::Vector3d cf_offset_m = Eigen::Vector3d::Zero();            ///< R_CF, B frame
  double shape_scale = 1.0;                                         ///< sigma
  std::vector<DtmConfig> dtms;  ///< priority order: the first a ray hits wins
};

struct SpacecraftConfig {
  std::string ephemeris_path;  ///< absolute; s/c centre of mass wrt body centre of mass, N
  std::string attitude_path;   ///< absolute; q_S_to_N
  std::optional<int> spice_id;             ///< instead of `ephemeris`: the spacecraft's SPK id
  std::optional<std::string> spice_frame;  ///< instead of `attitude`: S, from the CKs and FK
  /// 1-sigma attitude knowledge error per axis (microradians), constant over a scan and
  /// independent between scans; optional `attitude_sigma_urad`, default 0, must be >= 0.
  double attitude_sigma_urad = 0.0;
};

/// What a scan is for (`activity`).
enum class ScanActivity { kCrossCalibration, kLimbCrossing };
/// "cross-calibration" / "limb-crossing".
const char* scan_activity_name(ScanActivity activity);

struct ScanConfig {
  std::string id;
  std::string instrument;               ///< name of an [[instrument]]
  ScanActivity activity = ScanActivity::kCrossCalibration;
  std::vector<std::string> l2_paths;    ///< scanning: OLA Level 2 files, absolute, in order
  /// flash: HDF5 frames files, absolute, as listed (`frames` is one path or a list; the files
  /// are merged in epoch order into one scan, lidar::merge_flash_frames).
  std::vector<std::string> frames_paths;
  std::optional<std::string> telemetry_path;  ///< flash, optional
};

struct Campaign {
  std::string path;  ///< the campaign.toml read
  std::string directory;  ///< its folder (paths in the file are relative to it)
  std::string name;
  BodyConfig body;
  SpacecraftConfig spacecraft;
  std::vector<InstrumentConfig> instruments;
  std::vector<ScanConfig> scans;
  /// `[spice] kernels`: absolute paths in load order (empty: a campaign of tables only), and the
  /// kernels loaded from them while the file was read.
  std::vector<std::string> spice_kernels;
  std::shared_ptr<const spice::KernelSet> kernels;

  /// The instrument called `name`; throws std::out_of_range when there is none.
  const InstrumentConfig& instrument(const std::string& name) const;
};

/// Reads and checks a campaign.toml. Epoch-valued keys (clock t_ref) accept TDB seconds or UTC
/// strings (with the leap seconds of an LSK among the kernels, if any). Relative paths are
/// resolved against the file's folder and must exist. `[spice] kernels` are loaded here, and
/// every SPICE key is checked against them (an id without SPK data, a frame no kernel defines or
/// of the wrong class, an instrument frame that does not reach S through fixed frames), and an
/// instrument's `spice_frame` resolved into its mount_q_L_to_S.
/// Throws InputError("campaign.toml", "key K (line L)", what is wrong); a bad kernel throws the
/// kernel reader's InputError naming the kernel file and place.
Campaign load_campaign(const std::string& path);

/// Writes a campaign back as TOML (paths written relative to the folder of `path`), whole or
/// not at all. What load_campaign reads back equals `campaign` (the simulator uses it).
void write_campaign(const std::string& path, const Campaign& campaign);

}  // namespace xcal::lidar
