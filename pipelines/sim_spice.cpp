// The simulated tables as SPICE kernels (docs/simulate.md, docs/spice.md).
#include "pipelines/sim_spice.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"
#include "dtm/mesh_io.hpp"
#include "lidar/spice/daf_writer.hpp"
#include "lidar/spice/dsk_writer.hpp"
#include "lidar/spice/time_kernels.hpp"

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;

constexpr int kJ2000 = 1;
// SCLK type 1 with fields (4294967296, 65536): 65536 ticks per count of the first field, which
// the single rate record makes one TDB second.
constexpr double kTicksPerSecond = 65536.0;
constexpr double kPartitionEndTicks = 4294967296.0 * 65536.0;
// Window 2 of SPK type 13: the cubic Hermite interpolant of the two bracketing states, which is
// the ephemeris table's own interpolant.
constexpr int kHermiteWindow = 2;

std::string num(double v) {
  char b[40];
  std::snprintf(b, sizeof b, "%.17g", v);
  std::string s(b);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  return s;
}

std::uint64_t size_of(const std::string& path) {
  std::error_code ec;
  const auto n = fs::file_size(path, ec);
  return ec ? 0 : static_cast<std::uint64_t>(n);
}

void write_text(const std::string& path, const std::string& text) {
  lidar::write_file_atomically(path, [&](std::ostream& o) { o << text; });
}

std::string frame_name_of(const SimSpiceIds& ids, const std::string& instrument) {
  std::string s = ids.instrument_frame_prefix;
  for (const char ch : instrument) {
    s += (std::isalnum(static_cast<unsigned char>(ch))
              ? static_cast<char>(std::toupper(static_cast<unsigned char>(ch)))
              : '_');
  }
  return s;
}

std::string pck_text(const lidar::BodyConfig& body, const SimSpiceIds& ids) {
  const lidar::BodyRotationModel& r = body.rotation;
  const std::string b = "BODY" + std::to_string(ids.body_id);
  std::ostringstream o;
  o << "KPL/PCK\n\nxcal simulate: the body's IAU rotation (deg, deg per Julian century, deg per "
       "day).\n\n\\begindata\n"
    << "NAIF_BODY_NAME += ( '" << body.name << "' )\nNAIF_BODY_CODE += ( " << ids.body_id
    << " )\n"
    << b << "_POLE_RA = ( " << num(r.pole_ra_deg) << " " << num(r.pole_ra_rate_deg_cy) << " "
    << num(r.pole_ra_accel_deg_cy2) << " )\n"
    << b << "_POLE_DEC = ( " << num(r.pole_dec_deg) << " " << num(r.pole_dec_rate_deg_cy) << " "
    << num(r.pole_dec_accel_deg_cy2) << " )\n"
    << b << "_PM = ( " << num(r.pm_w0_deg) << " " << num(r.pm_rate_deg_day) << " "
    << num(r.pm_accel_deg_day2) << " )\n\\begintext\n";
  return o.str();
}

std::string fk_text(const lidar::Campaign& c, const SimSpiceIds& ids) {
  std::ostringstream o;
  o << "KPL/FK\n\nxcal simulate: the body-fixed frame, the spacecraft frame (CK) and one TK "
       "frame per instrument (TK coordinates to spacecraft coordinates: mount_q_L_to_S).\n\n"
       "\\begindata\n";
  const std::string bf = std::to_string(ids.body_frame_id);
  o << "FRAME_" << ids.body_frame << " = " << bf << "\nFRAME_" << bf << "_NAME = '"
    << ids.body_frame << "'\nFRAME_" << bf << "_CLASS = 2\nFRAME_" << bf
    << "_CLASS_ID = " << ids.body_id << "\nFRAME_" << bf << "_CENTER = " << ids.body_id
    << "\n\n";
  const std::string sf = std::to_string(ids.spacecraft_frame_id);
  o << "FRAME_" << ids.spacecraft_frame << " = " << sf << "\nFRAME_" << sf << "_NAME = '"
    << ids.spacecraft_frame << "'\nFRAME_" << sf << "_CLASS = 3\nFRAME_" << sf
    << "_CLASS_ID = " << sf << "\nFRAME_" << sf << "_CENTER = " << ids.spacecraft_id << "\nCK_"
    << sf << "_SCLK = " << ids.spacecraft_id << "\nCK_" << sf << "_SPK = " << ids.spacecraft_id
    << "\n\n";
  for (std::size_t k = 0; k < c.instruments.size(); ++k) {
    const lidar::InstrumentConfig& inst = c.instruments[k];
    const std::string name = frame_name_of(ids, inst.name);
    const std::string id = std::to_string(ids.first_instrument_frame_id - static_cast<int>(k) - 1);
    const Eigen::Vector4d q = inst.mount_q_L_to_S.normalized();
    o << "FRAME_" << name << " = " << id << "\nFRAME_" << id << "_NAME = '" << name
      << "'\nFRAME_" << id << "_CLASS = 4\nFRAME_" << id << "_CLASS_ID = " << id << "\nFRAME_"
      << id << "_CENTER = " << ids.spacecraft_id << "\nTKFRAME_" << id << "_RELATIVE = '"
      << ids.spacecraft_frame << "'\nTKFRAME_" << id << "_SPEC = 'QUATERNION'\nTKFRAME_" << id
      << "_Q = ( " << num(q[0]) << " " << num(q[1]) << " " << num(q[2]) << " " << num(q[3])
      << " )\n\n";
  }
  o << "\\begintext\n";
  return o.str();
}

std::string sclk_text(int spacecraft_id, double et0) {
  const std::string n = std::to_string(-spacecraft_id);
  std::ostringstream o;
  o << "KPL/SCLK\n\nxcal simulate: a clock counting TDB seconds (65536 ticks each) from ET "
    << num(et0) << ".\n\n\\begindata\n"
    << "SCLK_KERNEL_ID = ( @2000-01-01/12:00 )\n"
    << "SCLK_DATA_TYPE_" << n << " = ( 1 )\n"
    << "SCLK01_TIME_SYSTEM_" << n << " = ( 1 )\n"
    << "SCLK01_N_FIELDS_" << n << " = ( 2 )\n"
    << "SCLK01_MODULI_" << n << " = ( 4294967296 65536 )\n"
    << "SCLK01_OFFSETS_" << n << " = ( 0 0 )\n"
    << "SCLK01_OUTPUT_DELIM_" << n << " = ( 2 )\n"
    << "SCLK_PARTITION_START_" << n << " = ( 0.0 )\n"
    << "SCLK_PARTITION_END_" << n << " = ( " << num(kPartitionEndTicks) << " )\n"
    << "SCLK01_COEFFICIENTS_" << n << " = ( 0.0 " << num(et0) << " 1.0 )\n\\begintext\n";
  return o.str();
}

using StateKm = Eigen::Matrix<double, 6, 1>;

lidar::spice::DafArray spk_of(int target, int center,
                              const std::vector<lidar::StateSample>& samples) {
  std::vector<double> epochs;
  std::vector<StateKm> states;
  for (const lidar::StateSample& s : samples) {
    epochs.push_back(s.t_tdb_s);
    StateKm x;
    x << s.position_m / 1000.0, s.velocity_m_s / 1000.0;
    states.push_back(x);
  }
  return lidar::spice::spk_type13(target, center, kJ2000, epochs, states, kHermiteWindow);
}

// CK type 3 of q_S_to_N: each record the C-matrix R_S_from_N as a SPICE quaternion, with the
// table's angular velocity (the slerp rate of the interval starting there) in J2000.
lidar::spice::DafArray ck_of(int ck_id, const std::vector<lidar::AttitudeSample>& samples,
                             double et0) {
  const lidar::AttitudeTable table(samples);
  std::vector<double> ticks;
  std::vector<Eigen::Vector4d> quaternions;
  std::vector<Eigen::Vector3d> av;
  std::size_t hint = 0;
  for (const lidar::AttitudeSample& s : table.samples()) {
    const lidar::AttitudeState a = table.state(s.t_tdb_s, hint);
    hint = a.interval;
    ticks.push_back((s.t_tdb_s - et0) * kTicksPerSecond);
    quaternions.push_back(lidar::wxyz_from_rotation(a.R_N_from_S.transpose()));
    av.push_back(a.R_N_from_S * a.omega_S_rad_s);
  }
  return lidar::spice::ck_type3(ck_id, kJ2000, ticks, quaternions, av, {ticks.front()});
}

}  // namespace

void write_spice_geometry(const std::vector<lidar::StateSample>& body_ssb,
                          const std::vector<lidar::StateSample>& spacecraft_body,
                          const std::vector<lidar::AttitudeSample>& attitude,
                          const std::string& out_dir, lidar::Campaign* campaign,
                          std::uint64_t* bytes, const SimSpiceIds& ids) {
  if (attitude.size() < 2 || body_ssb.size() < 2 || spacecraft_body.size() < 2) {
    throw std::invalid_argument("write_spice_geometry: every table needs two samples or more");
  }
  const std::string dir = out_dir + "/kernels";
  fs::create_directories(dir);
  // The clock starts on a whole second before the first pointing.
  const double et0 = std::floor(attitude.front().t_tdb_s);
  const std::string lsk = dir + "/sim.tls", pck = dir + "/sim.tpc", fk = dir + "/sim.tf",
                    sclk = dir + "/sim.tsc", spk = dir + "/sim.bsp", ck = dir + "/sim.bc",
                    meta = dir + "/sim.tm";
  write_text(lsk, lidar::spice::LeapSeconds().lsk_text());
  write_text(pck, pck_text(campaign->body, ids));
  write_text(fk, fk_text(*campaign, ids));
  write_text(sclk, sclk_text(ids.spacecraft_id, et0));
  lidar::spice::write_daf(spk, "DAF/SPK",
                          {spk_of(ids.body_id, 0, body_ssb),
                           spk_of(ids.spacecraft_id, ids.body_id, spacecraft_body)});
  lidar::spice::write_daf(ck, "DAF/CK", {ck_of(ids.spacecraft_frame_id, attitude, et0)});
  // The meta-kernel names the others relative to itself through a path symbol (xcal takes
  // relative names from the meta-kernel's folder; the toolkit from the working directory, so
  // run it from OUT/kernels or edit PATH_VALUES).
  std::string mk =
      "KPL/MK\n\nxcal simulate: every kernel of the campaign, in load order.\n\n\\begindata\n"
      "PATH_VALUES = ( '.' )\nPATH_SYMBOLS = ( 'K' )\nKERNELS_TO_LOAD = (";
  for (const std::string& f : {lsk, pck, fk, sclk, spk, ck})
    mk += "\n  '$K/" + fs::path(f).filename().string() + "'";
  mk += " )\n\\begintext\n";
  write_text(meta, mk);
  for (const std::string& f : {lsk, pck, fk, sclk, spk, ck, meta}) *bytes += size_of(f);

  campaign->spice_kernels = {meta};
  campaign->body.ephemeris_path.clear();
  campaign->body.spice_id = ids.body_id;
  campaign->body.spice_frame = ids.body_frame;
  campaign->spacecraft.ephemeris_path.clear();
  campaign->spacecraft.attitude_path.clear();
  campaign->spacecraft.spice_id = ids.spacecraft_id;
  campaign->spacecraft.spice_frame = ids.spacecraft_frame;
  for (lidar::InstrumentConfig& inst : campaign->instruments)
    inst.spice_frame = frame_name_of(ids, inst.name);
}

void write_spice_dtms(const std::string& out_dir, lidar::Campaign* campaign, std::uint64_t* bytes,
                      const SimSpiceIds& ids) {
  const std::string dir = out_dir + "/kernels";
  fs::create_directories(dir);
  int surface = 0;
  for (lidar::DtmConfig& d : campaign->body.dtms) {
    // Unwelded: the DSK keeps the file's vertices as they are; xcal run welds either the same.
    dtm::TriangleMesh mesh = dtm::read_mesh(d.path, d.units_to_m, /*weld=*/false);
    lidar::spice::DskPlateModel model;
    model.surface_id = ++surface;
    model.center_id = ids.body_id;
    model.frame_id = ids.body_frame_id;
    model.vertices_m = std::move(mesh.vertices_m);
    model.plates = std::move(mesh.facets);
    const std::string path = dir + "/" + fs::path(d.path).stem().string() + ".bds";
    lidar::spice::DskWriteOptions options;
    options.internal_name = "xcal simulate: " + fs::path(d.path).filename().string();
    lidar::spice::write_dsk(path, lidar::spice::split_dsk_segments(std::move(model)), options);
    *bytes += size_of(path);
    *bytes -= std::min(*bytes, size_of(d.path));
    fs::remove(d.path);
    d.path = path;
    d.units = "km";  // what the campaign reader sets for a DSK: the file gives its own unit
    d.units_to_m = 1000.0;
  }
  std::error_code ec;
  if (fs::is_empty(out_dir + "/dtm", ec)) fs::remove(out_dir + "/dtm", ec);
}

}  // namespace xcal::pipelines
