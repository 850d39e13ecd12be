// Flash LIDAR frames (GNC-1/GNC-2) in HDF5 (docs/formats.md): reading, writing, turning the
// frames into shots, the per-frame valid-return mask and spot finding, and the telemetry's
// un-filtered channel computed from the frames. HDF5 and OpenCV stay inside flash_frames.cpp.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "lidar/shots.hpp"

namespace xcal::lidar {

/// N frames of H x W pixels, row-major per frame (pixel (row, col) of frame k is element
/// (k * H + row) * W + col). Plain data: check with validate() before use.
struct FlashFrames {
  std::string instrument;
  int height = 32;                          ///< H, window rows (along +Y)
  int width = 32;                           ///< W, window columns (along +X)
  std::vector<double> t_emit_tdb_s;         ///< N, strictly increasing
  std::vector<float> range_m;               ///< N*H*W, NaN = no return
  std::vector<std::uint16_t> intensity_dn;  ///< N*H*W; ignored where there is no return
  std::vector<std::array<std::int32_t, 2>> window_origin_px;  ///< N x (u0, v0) in the array
  std::vector<std::int16_t> gain;                             ///< N, AGC gain setting
  std::vector<std::uint8_t> doe_mode;  ///< N: 0 full array, 1 four spot, 2 one spot

  std::size_t num_frames() const { return t_emit_tdb_s.size(); }
  std::size_t pixels_per_frame() const {
    return static_cast<std::size_t>(height) * static_cast<std::size_t>(width);
  }
  /// One message per broken rule (sizes, H*W in 1..65536, epochs finite and increasing).
  std::vector<std::string> validate() const;
};

/// Reads a flash-frames file. Accepts fixed- or variable-length string attributes, integer
/// attributes of any width and sign, chunked/compressed (deflate, shuffle) or contiguous
/// datasets, any float/integer storage width (converted by HDF5). Throws InputError(path,
/// "dataset /NAME" or "attribute NAME", ...) for a non-HDF5 or truncated file, a wrong format
/// or version, a missing dataset, a wrong rank, type class or shape, more than 2^22 frames or
/// 2^28 pixel samples, and a non-finite or non-increasing epoch (the message names the frame;
/// the epochs are checked before the pixels are read). Bad pixel values are not errors.
/// HDF5 calls of this module are serialised by one mutex (the Debian HDF5 is not thread-safe).
FlashFrames read_flash_frames(const std::string& path);

/// Writes `frames` whole or not at all (temporary file, then rename): root attributes format,
/// version = 1, instrument; the six datasets of docs/formats.md, chunked along frames.
/// deflate_level 1..9 compresses (with the shuffle filter); 0 writes contiguous, uncompressed
/// datasets. Throws std::invalid_argument when frames.validate() is not empty or the level is
/// outside 0..9; std::runtime_error when HDF5 cannot write.
void write_flash_frames(const std::string& path, const FlashFrames& frames, int deflate_level = 4);

/// Frames first .. last - 1 of `frames` (first <= last <= num_frames(), else
/// std::out_of_range), every per-frame and per-pixel array cut alike: a part of a scan.
FlashFrames frames_subset(const FlashFrames& frames, std::size_t first, std::size_t last);

/// The order in which the parts of one scan (`frames = [...]`, parts[k] read from paths[k])
/// follow each other: sorted by their first epoch. Throws InputError naming the file for parts
/// that name different instruments ("attribute instrument") or overlap in time ("dataset
/// /t_emit_tdb_s": a part starts at or before the end of the one before it). Window sizes may
/// differ (a limb-crossing scan keeps its parts apart).
std::vector<std::size_t> order_flash_parts(const std::vector<FlashFrames>& parts,
                                           const std::vector<std::string>& paths);

/// One scan's frames from several files (`frames = [...]`), merged in epoch order: the parts
/// sorted by their first epoch and concatenated. parts[k] was read from paths[k]. Throws
/// InputError naming the file for parts that name different instruments ("attribute
/// instrument") or overlap in time ("dataset /t_emit_tdb_s": the later part starts at or before
/// the end of the earlier one), and lidar::UnsupportedInput for parts of different window sizes
/// (one FlashFrames has one H x W). A single part is returned as it is.
FlashFrames merge_flash_frames(std::vector<FlashFrames> parts,
                               const std::vector<std::string>& paths);

/// A pixel sample is a valid return when its range is finite and > 0.
bool is_valid_return(float range_m);

/// One shot per pixel sample, frames x H x W in file order, lines of sight in the shared layout
/// (LosLayout::kShared): los(i) is flash_los_L at (u0 + col, v0 + row) with the instrument's
/// principal point and IFOV, bit for bit; los_table_L holds H x W entries per distinct window
/// origin, in order of first appearance (the table is 31 bytes a shot); NaN range ->
/// kNoReturn; negative, zero or infinite range -> kBadValue (range kept as read);
/// index = frame, pixel = row * W + col; intensity carried for every sample.
/// Throws std::invalid_argument when frames.validate() is not empty (or, beyond any file the
/// reader accepts, the table would need more than 2^32 lines of sight).
ShotTable flash_to_shots(const FlashFrames& frames, const InstrumentConfig& instrument);

/// 8-bit H x W mask of one frame (row-major): 255 where the pixel is a valid return, else 0.
std::vector<std::uint8_t> valid_return_mask(const FlashFrames& frames, std::size_t frame);

/// A connected group of valid returns (8-connectivity) in one frame, window pixel units.
struct FlashSpot {
  int col0 = 0, row0 = 0;     ///< bounding box top-left (window column, row)
  int width = 0, height = 0;  ///< bounding box size, pixels
  int area_px = 0;            ///< number of valid returns in the spot
  double centroid_col = 0.0;  ///< mean column of the spot's pixels
  double centroid_row = 0.0;  ///< mean row of the spot's pixels
};

/// The spots of one frame with at least min_area_px pixels, largest first (ties: top-left
/// first). One-spot mode gives one, four-spot mode up to four. Uses OpenCV's connected
/// components on valid_return_mask.
std::vector<FlashSpot> detect_spots(const FlashFrames& frames, std::size_t frame,
                                    int min_area_px = 1);

/// Per frame the mean range (m) of the valid returns whose intensity is >= threshold_dn;
/// NaN for a frame with none. This is the telemetry's un-filtered channel (docs/formats.md).
std::vector<double> unfiltered_channel(const FlashFrames& frames, double threshold_dn);

}  // namespace xcal::lidar
