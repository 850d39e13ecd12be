// OSIRIS-REx OLA Level 2 science records (docs/formats.md): the 186-byte little-endian record,
// its PDS4 XML label (written and checked), and a memory-lean decoder of one or more files
// straight into a ShotTable.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "lidar/shots.hpp"

namespace xcal::lidar {

constexpr std::size_t kOlaRecordBytes = 186;

/// One OLA Level 2 record, every field, in the file's units.
struct OlaRecord {
  std::string met;             ///< ASCII 18, "1/SSSSSSSSSS.TTTTT" (informational)
  double met_offset = 0.0;     ///< s/c ticks
  std::string utc;             ///< ASCII 24, "yyyy-dddThh:mm:ss.ssssss" (informational)
  double et = 0.0;             ///< TDB s past J2000: the emission epoch
  double scan_ola_time = 0.0;  ///< s
  std::int16_t power_cycle = 0;
  std::int16_t laser_selection = 0;  ///< 0 HELT, 1 LELT
  std::int16_t scan_mode = 0;        ///< 0 raster, 1 linear, 2 fixed
  std::int16_t flag_status = 0;      ///< 0/1 valid, 2 no return, 3 missing; +100 demodulator on
  double range_mm = 0.0;
  double azimuth_mrad = 0.0;
  double elevation_mrad = 0.0;
  double intensity_t0 = 0.0;               ///< DN
  double intensity_trr = 0.0;              ///< DN
  double x_m = 0.0, y_m = 0.0, z_m = 0.0;  ///< spot position, B frame (no light time)
  double elongitude_deg = 0.0;
  double latitude_deg = 0.0;
  double radius_km = 0.0;
  double scx_m = 0.0, scy_m = 0.0, scz_m = 0.0;  ///< spacecraft position, B frame, at et
};

/// One field of the record layout: its PDS4 name, 1-based byte location, length and type.
struct OlaField {
  const char* name;
  int location;                ///< 1-based, as PDS4 field_location
  int length;                  ///< bytes
  const char* pds4_data_type;  ///< ASCII_String, IEEE754LSBDouble or SignedLSB2
  const char* unit;            ///< PDS4 unit, "" when none
};

/// The 23 fields in record order (docs/formats.md).
const std::vector<OlaField>& ola_l2_layout();

/// Writes one record into out[0..186). ASCII fields are space-padded; throws
/// std::invalid_argument when met is longer than 18 or utc longer than 24 characters.
void encode_ola_record(const OlaRecord& record, std::uint8_t* out);
/// Decodes one record from in[0..186); ASCII fields lose their trailing spaces and NULs.
/// Never fails: any bytes give some record.
OlaRecord decode_ola_record(const std::uint8_t* in);

/// The label path beside a data file: the extension replaced by ".xml" ("a/ola.dat" ->
/// "a/ola.xml"; appended when the name has none).
std::string ola_label_path(const std::string& l2_path);

/// Writes the records (whole or not at all) and, when write_label, the PDS4 label beside it
/// (Product_Observational with one Table_Binary of Field_Binary elements).
void write_ola_l2(const std::string& path, const std::vector<OlaRecord>& records,
                  bool write_label = true);

/// Checks a PDS4 label against ola_l2_layout(). Reads, under File_Area_Observational /
/// Table_Binary: `offset` (must be 0), Record_Binary/`record_length` (must be 186) and every
/// Field_Binary's `name` (case-insensitive) and `field_location`. Other elements are ignored.
/// Throws InputError(label_path, "field NAME" or "record_length", ...) on a mismatch.
void check_ola_label(const std::string& label_path);

/// Full records [first, first + count) of one file (clipped to the complete records), for
/// cross-checks on the few shots that need them. Throws InputError when the file cannot be read.
std::vector<OlaRecord> read_ola_records(const std::string& path, std::size_t first,
                                        std::size_t count);

/// Where one file's records sit in a scan's shot table.
struct OlaFileSpan {
  std::string path;
  std::size_t first_shot = 0;  ///< index of its first record's shot
  std::size_t records = 0;     ///< complete records
  bool truncated = false;      ///< a partial record followed (one extra kTruncated shot)
  bool label_checked = false;  ///< a label was present and agreed
};

/// A decoded scan. Shots hold everything the models use; for cross-checks the L2 spot
/// position is kept per shot as float (B frame, metres; 0 where the record has none); the
/// rest of a record (spacecraft position, longitude, ...) is read on demand with
/// read_ola_records(files[f].path, shot - files[f].first_shot, n). About 63 bytes a shot.
struct OlaScan {
  ShotTable shots;
  std::vector<Eigen::Vector3f> spot_B_m;  ///< per shot: L2 x, y, z (NaN for a truncated shot)
  std::vector<OlaFileSpan> files;
  std::vector<std::string> warnings;  ///< e.g. a partial record at a file's end
  /// Heap bytes held (capacities), for the memory budget.
  std::size_t memory_bytes() const;
};

/// Decodes the files in list order as one scan (index = record index within the scan).
/// flag 0, 1, 100, 101 with a finite range > 0 and finite angles -> kValid (else kBadValue);
/// 2, 102 -> kNoReturn; 3, 103 -> kMissing; any other flag or a non-finite et -> kBadValue.
/// range mm -> m (NaN for no-return and missing shots); los = scanning_los_L(az, el);
/// intensity = intensity_trr. A file whose size is not a multiple of 186 keeps its complete
/// records; the partial one is a kTruncated shot and a warning naming the file and the 0-based
/// byte where it starts. Throws InputError when a file cannot be read, when a finite et is
/// below the previous finite et (names the file and its 0-based record), and when a label
/// beside a file disagrees with the layout (check_ola_label). Decodes in parallel (TBB) with
/// results independent of the thread count.
OlaScan read_ola_scan(const std::vector<std::string>& l2_paths, const InstrumentConfig& instrument);

}  // namespace xcal::lidar
