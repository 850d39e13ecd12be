#include "pipelines/scan_outputs.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <functional>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "dtm/mesh_io.hpp"
#include "lidar/io_util.hpp"
#include "pipelines/csv_fields.hpp"
#include "pipelines/hillshade.hpp"
#include "pipelines/limb_track.hpp"

namespace xcal::pipelines {

using json = nlohmann::json;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Rows are formatted into a buffer flushed to the file past this size.
constexpr std::size_t kFlushBytes = 1u << 20;

// A CSV row is formatted into a buffer: the per-shot tables' numbers with fixed decimals by
// their unit at integer speed (csv_fields.hpp), the small tables' with fmt ("{:.10g}" is
// printf's %.10g).
using CsvRow = std::function<void(fmt::memory_buffer&, std::size_t)>;

template <typename... Args>
void csv_append(fmt::memory_buffer& b, fmt::format_string<Args...> f, Args&&... args) {
  fmt::format_to(std::back_inserter(b), f, std::forward<Args>(args)...);
}

// The rows a CSV of `rows` data rows keeps: all of them, or with --tables summary every k-th
// (OutputSettings::summary_max_rows).
std::size_t kept_row_stride(const OutputSettings& o, std::size_t rows) {
  if (o.tables != TableSet::kSummary || rows <= o.summary_max_rows) return 1;
  return (rows + o.summary_max_rows - 1) / o.summary_max_rows;
}

// Writes the header and the kept rows; the time goes to the "outputs" stage (only the writing:
// the hillshade's ray tracing is a stage of its own).
void write_csv(const RunContext& ctx, const std::string& path, const std::string& header,
               std::size_t rows, const CsvRow& row) {
  StageTimer timer(ctx, "outputs");
  const std::size_t stride = kept_row_stride(ctx.settings.outputs, rows);
  lidar::write_file_atomically(path, [&](std::ostream& out) {
    fmt::memory_buffer b;
    if (stride > 1) {
      // scripts/report.py reads this line for the table's full size (its captions).
      csv_append(b, "# --tables summary: every {}-th of {} rows\n", stride, rows);
    }
    b.append(header);
    b.push_back('\n');
    for (std::size_t i = 0; i < rows; i += stride) {
      row(b, i);
      b.push_back('\n');
      if (b.size() > kFlushBytes) {
        out.write(b.data(), static_cast<std::streamsize>(b.size()));
        b.clear();
      }
    }
    out.write(b.data(), static_cast<std::streamsize>(b.size()));
  });
}

void write_bins_csv(const RunContext& ctx, const std::string& path,
                    const std::vector<registration::BinStat>& bins) {
  write_csv(ctx, path, "lo,hi,n,median,mean,sd,p05,p95", bins.size(),
            [&](fmt::memory_buffer& o, std::size_t i) {
              const auto& b = bins[i];
              csv_append(o, "{:.10g},{:.10g},{},{:.10g},{:.10g},{:.10g},{:.10g},{:.10g}", b.lo,
                         b.hi, b.n, b.median, b.mean, b.sd, b.p05, b.p95);
            });
}

// Local map plane at the centre of a cloud: up radial, east = z x up, north = up x east.
struct MapFrame {
  Eigen::Vector3d origin_A, east_A, north_A, up_A;
  Eigen::Vector2d to_map(const Eigen::Vector3d& p) const {
    const Eigen::Vector3d d = p - origin_A;
    return {d.dot(east_A), d.dot(north_A)};
  }
};

MapFrame map_frame_for(const std::vector<Eigen::Vector3d>& points_A) {
  MapFrame m;
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& p : points_A) c += p;
  c /= std::max<std::size_t>(1, points_A.size());
  m.origin_A = c;
  m.up_A = c.norm() > 0 ? c.normalized() : Eigen::Vector3d::UnitZ();
  Eigen::Vector3d e = Eigen::Vector3d::UnitZ().cross(m.up_A);
  if (e.norm() < 1e-6) e = Eigen::Vector3d::UnitX();
  m.east_A = e.normalized();
  m.north_A = m.up_A.cross(m.east_A);
  return m;
}

// The hillshade's grid: the points' extent plus a margin, square cells.
struct MapGrid {
  double e0, n1, cell;
  int w, h;
};

MapGrid map_grid(const std::vector<Eigen::Vector2d>& en, const HillshadeSettings& s) {
  double e0 = en[0].x(), e1 = e0, n0 = en[0].y(), n1 = n0;
  for (const auto& p : en) {
    e0 = std::min(e0, p.x());
    e1 = std::max(e1, p.x());
    n0 = std::min(n0, p.y());
    n1 = std::max(n1, p.y());
  }
  const double margin = s.margin_fraction * std::max({e1 - e0, n1 - n0, s.min_extent_m});
  e0 -= margin;
  e1 += margin;
  n0 -= margin;
  n1 += margin;
  MapGrid g;
  g.cell = std::max(s.min_cell_m, std::max(e1 - e0, n1 - n0) / s.max_cells);
  g.w = std::max(s.min_cells, static_cast<int>(std::ceil((e1 - e0) / g.cell)));
  g.h = std::max(s.min_cells, static_cast<int>(std::ceil((n1 - n0) / g.cell)));
  g.e0 = e0;
  g.n1 = n1;
  return g;
}

// Heights above the ray origins' plane of the DTM under each cell (rays straight down the up
// axis); cells without a hit take the lowest height.
cv::Mat height_map(const MapFrame& map, const MapGrid& g, const dtm::RayScene& scene,
                   double origin_height_m) {
  std::vector<Eigen::Vector3d> origins, dirs;
  origins.reserve(static_cast<std::size_t>(g.w) * g.h);
  for (int r = 0; r < g.h; ++r) {
    for (int c = 0; c < g.w; ++c) {
      const double e = g.e0 + (c + 0.5) * g.cell;
      const double n = g.n1 - (r + 0.5) * g.cell;  // north up
      origins.push_back(map.origin_A + e * map.east_A + n * map.north_A +
                        origin_height_m * map.up_A);
      dirs.push_back(-map.up_A);
    }
  }
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  cv::Mat height(g.h, g.w, CV_64F, cv::Scalar(kNaN));
  double hmin = 1e300;
  for (int i = 0; i < g.w * g.h; ++i) {
    if (flags[static_cast<std::size_t>(i)]) {
      const double z = origin_height_m - hits[static_cast<std::size_t>(i)].distance_m;
      height.at<double>(i / g.w, i % g.w) = z;
      hmin = std::min(hmin, z);
    }
  }
  for (int i = 0; i < g.w * g.h; ++i) {
    double& z = height.at<double>(i / g.w, i % g.w);
    if (!std::isfinite(z)) z = hmin;
  }
  return height;
}

// The shading of a height map (hillshade_shade).
cv::Mat shade(const cv::Mat& height, double cell_m) {
  cv::Mat gx, gy;
  cv::Sobel(height, gx, CV_64F, 1, 0, 3, 1.0 / (8.0 * cell_m));
  cv::Sobel(height, gy, CV_64F, 0, 1, 3, -1.0 / (8.0 * cell_m));  // rows run south
  cv::Mat out(height.rows, height.cols, CV_8U);
  for (int r = 0; r < height.rows; ++r) {
    for (int c = 0; c < height.cols; ++c) {
      out.at<std::uint8_t>(r, c) = hillshade_shade(gx.at<double>(r, c), gy.at<double>(r, c));
    }
  }
  return out;
}

// Hillshade of the DTM under a cloud as an 8-bit PNG, with its extent in map.json.
void write_hillshade(const std::string& dir, const MapFrame& map,
                     const std::vector<Eigen::Vector2d>& en, const RunContext& ctx, json* tables) {
  if (en.empty()) return;
  const MapGrid g = map_grid(en, ctx.settings.hillshade);
  StageTimer timer(ctx, "hillshade");
  const cv::Mat img =
      shade(height_map(map, g, *ctx.scene, ctx.settings.hillshade.origin_height_m), g.cell);
  write_gray_png(dir + "/hillshade.png", img.cols, img.rows, img.ptr<std::uint8_t>());
  json m = {{"e_min_m", g.e0},
            {"e_max_m", g.e0 + g.w * g.cell},
            {"n_min_m", g.n1 - g.h * g.cell},
            {"n_max_m", g.n1},
            {"cell_m", g.cell}};
  m["origin_A_m"] = {map.origin_A.x(), map.origin_A.y(), map.origin_A.z()};
  m["east_A"] = {map.east_A.x(), map.east_A.y(), map.east_A.z()};
  m["north_A"] = {map.north_A.x(), map.north_A.y(), map.north_A.z()};
  lidar::write_file_atomically(dir + "/map.json", [&](std::ostream& o) { o << m.dump(2); });
  (*tables)["hillshade"] = "hillshade.png";
  (*tables)["map"] = "map.json";
}

// The registered cloud, its point-to-plane distances, CSV + PLY + hillshade.
void write_registered(const std::string& dir, const RegistrationCheck& reg, const RunContext& ctx,
                      json* tables) {
  const auto& points_A = reg.points_A;
  const auto& p2p = reg.point_to_plane_m;
  const MapFrame map = map_frame_for(points_A);
  std::vector<Eigen::Vector2d> en(points_A.size());
  for (std::size_t i = 0; i < points_A.size(); ++i) en[i] = map.to_map(points_A[i]);
  write_csv(ctx, dir + "/registered.csv", "x_A_m,y_A_m,z_A_m,map_e_m,map_n_m,point_to_plane_m",
            points_A.size(), [&](fmt::memory_buffer& o, std::size_t i) {
              CsvFields(o)
                  .fixed(points_A[i].x(), kMetreDecimals)
                  .fixed(points_A[i].y(), kMetreDecimals)
                  .fixed(points_A[i].z(), kMetreDecimals)
                  .fixed(en[i].x(), kMetreDecimals)
                  .fixed(en[i].y(), kMetreDecimals)
                  .fixed(p2p[i], kMetreDecimals);
            });
  (*tables)["registered_csv"] = "registered.csv";
  if (ctx.settings.outputs.tables == TableSet::kAll) {  // for CloudCompare and the like only
    StageTimer timer(ctx, "outputs");
    std::vector<float> scalar(p2p.begin(), p2p.end());
    dtm::write_point_cloud_ply(dir + "/registered.ply", points_A, &scalar, "point_to_plane_m");
    (*tables)["registered_ply"] = "registered.ply";
  }
  write_hillshade(dir, map, en, ctx, tables);
}

std::string scan_dir(const RunContext& ctx, const std::string& id) {
  const std::string d = ctx.out_dir + "/scans/" + id;
  std::filesystem::create_directories(d);
  return d;
}

}  // namespace

json write_scan_outputs(const RunContext& ctx, const OlaScanResult& r) {
  const std::string dir = scan_dir(ctx, r.header.id);
  json tables = json::object();
  const OlaPrefitRows& p = r.prefit_rows;
  write_csv(ctx, dir + "/prefit.csv",
            "t_tdb_s,frame,range_m,residual_m,intensity_dn,jump,residual_corrected_m",
            p.t_tdb_s.size(), [&](fmt::memory_buffer& o, std::size_t i) {
              CsvFields(o)
                  .fixed(p.t_tdb_s[i], kEpochDecimals)
                  .integer(p.record[i])
                  .fixed(p.range_m[i], kMetreDecimals)
                  .fixed(p.residual_m[i], kMetreDecimals)
                  .fixed(p.intensity_dn[i], kDnDecimals)
                  .integer(0)
                  .fixed_or_empty(p.residual_corrected_m[i], kMetreDecimals);
            });
  tables["prefit"] = "prefit.csv";
  if (r.header.registration) write_registered(dir, *r.header.registration, ctx, &tables);
  write_bins_csv(ctx, dir + "/range_bins.csv", r.header.bins.range);
  tables["range_bins"] = "range_bins.csv";
  return tables;
}

namespace {

// A limb-crossing scan's tables: its frames, its crossings and a decimated pixel sample.
json write_limb_outputs(const RunContext& ctx, const std::string& dir, const LimbAnalysis& a) {
  json tables = json::object();
  const LimbFrameRows& f = a.frame_rows;
  write_csv(ctx, dir + "/limb_frames.csv",
            "t_tdb_s,file,width,gain,n_valid,n_predicted,centre_hit,mean_intensity_dn,"
            "centre_lon_deg,centre_lat_deg,centre_incidence_deg",
            f.t_tdb_s.size(), [&](fmt::memory_buffer& o, std::size_t i) {
              csv_append(o, "{:.16g},{},{},{},{},{},{},{:.10g},", f.t_tdb_s[i], f.part[i],
                         f.width[i], f.gain[i], f.n_valid[i], f.n_predicted[i], f.centre_hit[i],
                         f.mean_intensity_dn[i]);
              // Off the body: empty fields, as NaN is written elsewhere in the tables.
              if (std::isfinite(f.centre_lon_deg[i])) {
                csv_append(o, "{:.8g},{:.8g},{:.6g}", f.centre_lon_deg[i], f.centre_lat_deg[i],
                           f.centre_incidence_deg[i]);
              } else {
                csv_append(o, ",,");
              }
            });
  tables["limb_frames"] = "limb_frames.csv";
  {
    StageTimer timer(ctx, "hillshade");
    write_global_hillshade(dir, *ctx.scene, ctx.settings.limb.track_map_cell_deg);
  }
  tables["limb_hillshade"] = "limb_hillshade.png";
  tables["limb_map"] = "limb_map.json";
  const LimbPixelRows& p = a.pixel_rows;
  write_csv(ctx, dir + "/limb_pixels.csv",
            "t_tdb_s,incidence_deg,model_range_m,residual_m,intensity_dn,gain,predicted_hit,"
            "observed_return",
            p.t_tdb_s.size(), [&](fmt::memory_buffer& o, std::size_t k) {
              CsvFields(o)
                  .fixed(p.t_tdb_s[k], kEpochDecimals)
                  .fixed(p.incidence_deg[k], kDegreeDecimals)
                  .fixed(p.model_range_m[k], kMetreDecimals)
                  .fixed(p.residual_m[k], kMetreDecimals)
                  .fixed(p.intensity_dn[k], kDnDecimals)
                  .integer(p.gain[k])
                  .integer(p.predicted_hit[k])
                  .integer(p.observed_return[k]);
            });
  tables["limb_pixels"] = "limb_pixels.csv";
  write_csv(ctx, dir + "/limb_crossings.csv",
            "kind,t_predicted_tdb_s,t_observed_tdb_s,sigma_s,pointing_offset_mdeg,frames_used",
            a.crossings.size(), [&](fmt::memory_buffer& o, std::size_t k) {
              const LimbCrossing& c = a.crossings[k];
              csv_append(o, "{},{:.16g},{:.16g},{:.6g},{:.6g},{}", c.kind, c.t_predicted_tdb_s,
                         c.t_observed_tdb_s, c.sigma_s, c.pointing_offset_mdeg, c.frames_used);
            });
  tables["limb_crossings"] = "limb_crossings.csv";
  return tables;
}

}  // namespace

json write_scan_outputs(const RunContext& ctx, const FlashScanResult& r) {
  const std::string dir = scan_dir(ctx, r.header.id);
  if (r.limb) return write_limb_outputs(ctx, dir, *r.limb);
  json tables = json::object();
  const FlashFrameRows& f = r.frame_rows;
  write_csv(ctx, dir + "/prefit.csv", "t_tdb_s,frame,range_m,residual_m,intensity_dn,jump",
            f.t_tdb_s.size(), [&](fmt::memory_buffer& o, std::size_t i) {
              CsvFields(o)
                  .fixed(f.t_tdb_s[i], kEpochDecimals)
                  .integer(static_cast<long long>(i))
                  .fixed(f.channel_m[i], kMetreDecimals)
                  .fixed(f.residual_m[i], kMetreDecimals)
                  .fixed(f.intensity_dn[i], kDnDecimals)
                  .integer(int(f.jump[i]));
            });
  tables["prefit"] = "prefit.csv";
  const FlashPixelRows& p = r.pixel_rows;
  write_csv(ctx, dir + "/pixels.csv",
            "t_tdb_s,frame,row,col,range_m,intensity_dn,prefit_residual_m,postfit_residual_m,"
            "jump,status",
            p.t_tdb_s.size(), [&](fmt::memory_buffer& o, std::size_t k) {
              CsvFields(o)
                  .fixed(p.t_tdb_s[k], kEpochDecimals)
                  .integer(p.frame[k])
                  .integer(p.row[k])
                  .integer(p.col[k])
                  .fixed(p.range_m[k], kMetreDecimals)
                  .fixed(p.intensity_dn[k], kDnDecimals)
                  .fixed(p.prefit_residual_m[k], kMetreDecimals)
                  .fixed(p.postfit_residual_m[k], kMetreDecimals)
                  .integer(int(p.jump[k]))
                  .text(lidar::shot_status_name(p.status[k]));
            });
  tables["pixels"] = "pixels.csv";
  if (r.header.registration) write_registered(dir, *r.header.registration, ctx, &tables);
  write_bins_csv(ctx, dir + "/intensity_bins.csv", r.header.bins.intensity);
  write_bins_csv(ctx, dir + "/range_bins.csv", r.header.bins.range);
  tables["intensity_bins"] = "intensity_bins.csv";
  tables["range_bins"] = "range_bins.csv";
  return tables;
}

}  // namespace xcal::pipelines
