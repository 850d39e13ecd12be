// `xcal simulate --spice`: the simulated geometry written as SPICE kernels (a PCK, an FK, an
// SCLK, an SPK and a CK) instead of tables, and the campaign turned into a SPICE campaign.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"

namespace xcal::pipelines {

/// The NAIF ids and frame names the simulator's kernels use.
struct SimSpiceIds {
  int body_id = 2101955;    ///< (101955) Bennu
  int spacecraft_id = -64;  ///< OSIRIS-REx
  int body_frame_id = 1502101;
  int spacecraft_frame_id = -64000;        ///< a CK frame; its CK id is the same number
  int first_instrument_frame_id = -64900;  ///< instrument k: this minus k
  std::string body_frame = "XCAL_SIM_BODY_FIXED";
  std::string spacecraft_frame = "XCAL_SIM_SPACECRAFT";
  std::string instrument_frame_prefix = "XCAL_SIM_";  ///< + the name, '-' as '_'
};

/// Writes OUT/kernels/sim.{tls,tpc,tf,tsc,bsp,bc} and the meta-kernel sim.tm loading them: the
/// built-in leap seconds (LSK), the body's rotation (PCK), the frames (FK: the
/// body-fixed PCK frame, the spacecraft's CK frame, one TK frame per instrument holding its
/// mount_q_L_to_S), a spacecraft clock (SCLK type 1, 65536 ticks per second of TDB), the body
/// wrt the SSB and the spacecraft wrt the body (SPK type 13 with a window of 2: the tables' own
/// cubic Hermite interpolants), and q_S_to_N (CK type 3, one interpolation interval, the
/// tables' slerp). Then points `campaign` at them: [spice] kernels = the meta-kernel, spice_id
/// and spice_frame in
/// place of the tables and rotation constants, each instrument's spice_frame. Adds the bytes
/// written to *bytes. Throws std::runtime_error when a file cannot be written.
void write_spice_geometry(const std::vector<lidar::StateSample>& body_ssb,
                          const std::vector<lidar::StateSample>& spacecraft_body,
                          const std::vector<lidar::AttitudeSample>& attitude,
                          const std::string& out_dir, lidar::Campaign* campaign,
                          std::uint64_t* bytes, const SimSpiceIds& ids = {});

/// Writes each of `campaign`'s DTMs as a DSK, OUT/kernels/<file stem>.bds (type 2; centre the
/// body, frame the body-fixed frame, surface ids 1, 2, ... in the DTMs' priority order; split
/// into segments past the toolkit's plate limit) holding the vertices the PLY/OBJ gives (the
/// km whose multiple of 1000 is each metre value: the same metres to the bit, as the simulator
/// writes only such metres), removes the PLY/OBJ (and OUT/dtm when that leaves it empty) and
/// points [[body.dtm]] at the DSKs. Adds the bytes written less those removed to *bytes.
void write_spice_dtms(const std::string& out_dir, lidar::Campaign* campaign, std::uint64_t* bytes,
                      const SimSpiceIds& ids = {});

}  // namespace xcal::pipelines
