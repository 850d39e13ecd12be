// Flash frames: the frames -> shots conversion, the valid-return mask, the OpenCV spot finder
// and the telemetry's un-filtered channel. Reading, writing, cutting and merging:
// flash_frames_io.cpp.
#include "lidar/flash_frames.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <utility>

#include "lidar/frames.hpp"

namespace xcal::lidar {
namespace {

/// flash_to_shots: frames per task (64 frames of 32x32 are 2 MB of shots; a 12-minute scan
/// makes some 110 tasks).
constexpr std::size_t kFramesPerShotChunk = 64;

}  // namespace

bool is_valid_return(float range_m) { return std::isfinite(range_m) && range_m > 0.0f; }

namespace {

// The distinct window origins in order of first appearance and each frame's origin number
// (serially, so the numbering and the table do not depend on the thread count; a window
// usually keeps its origin, hence the first test).
std::vector<std::array<std::int32_t, 2>> number_origins(const FlashFrames& frames,
                                                        std::vector<std::uint32_t>* origin_id) {
  const std::size_t n = frames.num_frames();
  origin_id->resize(n);
  std::vector<std::array<std::int32_t, 2>> origins;
  std::unordered_map<std::uint64_t, std::uint32_t> id_of;
  for (std::size_t k = 0; k < n; ++k) {
    const auto& origin = frames.window_origin_px[k];
    if (k > 0 && origin == frames.window_origin_px[k - 1]) {
      (*origin_id)[k] = (*origin_id)[k - 1];
      continue;
    }
    const std::uint64_t key = (std::uint64_t{static_cast<std::uint32_t>(origin[0])} << 32) |
                              static_cast<std::uint32_t>(origin[1]);
    const auto [it, inserted] = id_of.emplace(key, static_cast<std::uint32_t>(origins.size()));
    if (inserted) origins.push_back(origin);
    (*origin_id)[k] = it->second;
  }
  return origins;
}

// The shared line-of-sight table, H x W entries per origin: flash_los_L's own results, so every
// shot's line of sight is bit-identical to calling it per shot.
void fill_los_table(const FlashFrames& frames, const InstrumentConfig& instrument,
                    const std::vector<std::array<std::int32_t, 2>>& origins, ShotTable* shots) {
  const std::size_t per_frame = frames.pixels_per_frame();
  const int h = frames.height;
  const int w = frames.width;
  const double cx = instrument.principal_point_px.x();
  const double cy = instrument.principal_point_px.y();
  const double ifov = instrument.ifov_rad;
  shots->los_table_L.resize(origins.size() * per_frame);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, origins.size()),
                    [&](const tbb::blocked_range<std::size_t>& ids) {
                      for (std::size_t id = ids.begin(); id != ids.end(); ++id) {
                        Eigen::Vector3d* table = shots->los_table_L.data() + id * per_frame;
                        for (int r = 0; r < h; ++r) {
                          for (int c = 0; c < w; ++c) {
                            table[static_cast<std::size_t>(r) * w + c] =
                                flash_los_L(static_cast<double>(origins[id][0]) + c,
                                            static_cast<double>(origins[id][1]) + r, cx, cy, ifov);
                          }
                        }
                      }
                    });
}

// Every pixel sample as a shot, in fixed chunks of frames (simple_partitioner: the split depends
// on n only). Each shot is written by one task: the table does not depend on the thread count.
void fill_shots(const FlashFrames& frames, const std::vector<std::uint32_t>& origin_id,
                ShotTable* out) {
  ShotTable& shots = *out;
  const std::size_t n = frames.num_frames();
  const std::size_t per_frame = frames.pixels_per_frame();
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, n, kFramesPerShotChunk),
      [&](const tbb::blocked_range<std::size_t>& chunk) {
        for (std::size_t k = chunk.begin(); k != chunk.end(); ++k) {
          const std::size_t base = k * per_frame;
          const double t_emit = frames.t_emit_tdb_s[k];
          const auto frame_index = static_cast<std::uint32_t>(k);
          const auto los_base = static_cast<std::uint32_t>(origin_id[k] * per_frame);
          const float* range_in = frames.range_m.data() + base;
          const std::uint16_t* intensity_in = frames.intensity_dn.data() + base;
          double* t_out = shots.t_emit_tdb_s.data() + base;
          double* range_out = shots.range_m.data() + base;
          std::uint32_t* los_id_out = shots.los_id.data() + base;
          float* intensity_out = shots.intensity_dn.data() + base;
          std::uint32_t* index_out = shots.index.data() + base;
          std::uint16_t* pixel_out = shots.pixel.data() + base;
          ShotStatus* status_out = shots.status.data() + base;
          for (std::size_t p = 0; p < per_frame; ++p) {
            const float range = range_in[p];
            t_out[p] = t_emit;
            range_out[p] = static_cast<double>(range);
            los_id_out[p] = los_base + static_cast<std::uint32_t>(p);
            intensity_out[p] = static_cast<float>(intensity_in[p]);
            index_out[p] = frame_index;
            pixel_out[p] = static_cast<std::uint16_t>(p);
            status_out[p] = std::isnan(range)        ? ShotStatus::kNoReturn
                            : is_valid_return(range) ? ShotStatus::kValid
                                                     : ShotStatus::kBadValue;
          }
        }
      },
      tbb::simple_partitioner());
}

}  // namespace

ShotTable flash_to_shots(const FlashFrames& frames, const InstrumentConfig& instrument) {
  const std::vector<std::string> errors = frames.validate();
  if (!errors.empty()) {
    throw std::invalid_argument("flash_to_shots: invalid frames: " + errors.front());
  }
  ShotTable shots;
  shots.instrument = instrument.name.empty() ? frames.instrument : instrument.name;
  shots.kind = InstrumentKind::kFlash;
  const std::size_t n = frames.num_frames();
  const std::size_t per_frame = frames.pixels_per_frame();
  const std::size_t total = n * per_frame;
  // One allocation per column, advised into huge pages before the resize first touches it:
  // the page faults of a fresh table, not the arithmetic, are the cost of this function (see
  // advise_huge_pages), hence also the shared line-of-sight layout (4 bytes a shot, not 24).
  shots.reserve(total, LosLayout::kShared);
  shots.t_emit_tdb_s.resize(total);
  shots.range_m.resize(total);
  shots.los_id.resize(total);
  shots.intensity_dn.resize(total);
  shots.index.resize(total);
  shots.pixel.resize(total);
  shots.status.resize(total);
  std::vector<std::uint32_t> origin_id;
  const std::vector<std::array<std::int32_t, 2>> origins = number_origins(frames, &origin_id);
  // los_id is 32-bit: at most one table entry per shot, so only a table of more than 2^32
  // shots with as many distinct pixels could overflow it (the reader refuses 2^28 samples).
  if (origins.size() * per_frame > std::numeric_limits<std::uint32_t>::max()) {
    throw std::invalid_argument("flash_to_shots: " + std::to_string(origins.size()) +
                                " window origins x " + std::to_string(per_frame) +
                                " pixels: more than 2^32 lines of sight");
  }
  fill_los_table(frames, instrument, origins, &shots);
  fill_shots(frames, origin_id, &shots);
  return shots;
}

std::vector<std::uint8_t> valid_return_mask(const FlashFrames& frames, std::size_t frame) {
  if (frame >= frames.num_frames()) {
    throw std::out_of_range("valid_return_mask: frame " + std::to_string(frame) + " of " +
                            std::to_string(frames.num_frames()));
  }
  const std::size_t per_frame = frames.pixels_per_frame();
  if (frames.range_m.size() < (frame + 1) * per_frame) {
    throw std::invalid_argument("valid_return_mask: range_m is shorter than N*H*W");
  }
  std::vector<std::uint8_t> mask(per_frame);
  const float* r = frames.range_m.data() + frame * per_frame;
  for (std::size_t p = 0; p < per_frame; ++p) mask[p] = is_valid_return(r[p]) ? 255 : 0;
  return mask;
}

std::vector<FlashSpot> detect_spots(const FlashFrames& frames, std::size_t frame, int min_area_px) {
  std::vector<std::uint8_t> mask = valid_return_mask(frames, frame);
  const cv::Mat image(frames.height, frames.width, CV_8U, mask.data());
  cv::Mat labels, stats, centroids;
  const int count = cv::connectedComponentsWithStats(image, labels, stats, centroids, 8, CV_32S);
  std::vector<FlashSpot> spots;
  for (int label = 1; label < count; ++label) {  // label 0 is the background
    FlashSpot s;
    s.col0 = stats.at<int>(label, cv::CC_STAT_LEFT);
    s.row0 = stats.at<int>(label, cv::CC_STAT_TOP);
    s.width = stats.at<int>(label, cv::CC_STAT_WIDTH);
    s.height = stats.at<int>(label, cv::CC_STAT_HEIGHT);
    s.area_px = stats.at<int>(label, cv::CC_STAT_AREA);
    s.centroid_col = centroids.at<double>(label, 0);
    s.centroid_row = centroids.at<double>(label, 1);
    if (s.area_px >= min_area_px) spots.push_back(s);
  }
  std::stable_sort(spots.begin(), spots.end(), [](const FlashSpot& a, const FlashSpot& b) {
    if (a.area_px != b.area_px) return a.area_px > b.area_px;
    if (a.row0 != b.row0) return a.row0 < b.row0;
    return a.col0 < b.col0;
  });
  return spots;
}

std::vector<double> unfiltered_channel(const FlashFrames& frames, double threshold_dn) {
  const std::vector<std::string> errors = frames.validate();
  if (!errors.empty()) {
    throw std::invalid_argument("unfiltered_channel: invalid frames: " + errors.front());
  }
  const std::size_t n = frames.num_frames();
  const std::size_t per_frame = frames.pixels_per_frame();
  std::vector<double> out(n, std::numeric_limits<double>::quiet_NaN());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, 256),
                    [&](const tbb::blocked_range<std::size_t>& block) {
                      for (std::size_t k = block.begin(); k != block.end(); ++k) {
                        double sum =
                            0.0;  // pixel order, in double: the same sum on any thread count
                        std::size_t used = 0;
                        for (std::size_t p = k * per_frame; p < (k + 1) * per_frame; ++p) {
                          if (is_valid_return(frames.range_m[p]) &&
                              static_cast<double>(frames.intensity_dn[p]) >= threshold_dn) {
                            sum += frames.range_m[p];
                            ++used;
                          }
                        }
                        if (used > 0) out[k] = sum / static_cast<double>(used);
                      }
                    });
  return out;
}

}  // namespace xcal::lidar
