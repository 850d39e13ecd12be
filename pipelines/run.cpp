// `xcal run` (SPEC section 9). The order of work, and why:
//  1. The campaign, the ephemerides and the DTMs: without them nothing can be calibrated.
//  2. Every OLA scan first: OLA is the reference. Its ray-traced residuals measure the
//     trajectory error at its epoch (a position offset and rate, N frame); its projected cloud
//     joins the registration target of the flash scans it brackets.
//  3. Every flash scan: pre-fit of the un-filtered telemetry channel (a-priori geometry), range
//     jumps and precision from that series; the trajectory corrected by the bracketing OLA
//     scans; raw pixels ray-traced and projected; outliers; ICP against the voxelised DTM +
//     OLA clouds; range bias and boresight from the grouped robust GLS of the line-of-sight
//     residuals (frames share a jitter); residuals against intensity and range; requirement.
//  4. Per instrument: the inverse-variance combination over its scans.
//  5. report.json, tables, clouds, hillshades, then report.html (scripts/report.py).
#include "pipelines/run.hpp"

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "dtm/mesh_io.hpp"
#include "dtm/ray_scene.hpp"
#include "dtm/voxel_dtm.hpp"
#include "lidar/campaign.hpp"
#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/telemetry.hpp"
#include "lidar/time.hpp"
#include "registration/calibration.hpp"
#include "registration/icp.hpp"
#include "registration/outliers.hpp"
#include "registration/range_jumps.hpp"
#include "registration/savitzky_golay.hpp"
#include "registration/statistics.hpp"

#ifndef XCAL_SCRIPTS_DIR
#define XCAL_SCRIPTS_DIR "scripts"
#endif

namespace xcal::pipelines {
namespace fs = std::filesystem;
using json = nlohmann::json;
using lidar::ShotStatus;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kRadToMdeg = 180.0e3 / lidar::kPi;

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// An earlier model run's ranges (NaN where it rejected the shot), as the guesses with which
// compute_ranges traces each chunk's first rays together (ray streams).
std::vector<double> model_ranges_m(const std::vector<lidar::RangeResult>& results) {
  std::vector<double> out(results.size());
  for (std::size_t i = 0; i < results.size(); ++i) out[i] = results[i].range_m;
  return out;
}

// Progress lines on stderr, only for a person at a terminal.
struct Progress {
  bool on = false;
  void say(const std::string& line) const {
    if (on) std::fprintf(stderr, "xcal run: %s\n", line.c_str());  // one call: whole lines
  }
};

// A JSON number, or null when it does not exist (report.json is strict JSON).
json num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

// Trajectory correction c(t) (N frame, metres) to add to the campaign's spacecraft trajectory,
// measured by an OLA scan: c(t) = c0 + c1 (t - t_mid) over the scan.
struct TrajectoryAnchor {
  std::string scan_id;
  double t_mid_s = 0.0;
  double t_begin_s = 0.0;
  double t_end_s = 0.0;
  Eigen::Vector3d c0_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d c1_m_s = Eigen::Vector3d::Zero();
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Zero();
};

// The correction at t: between two anchors a cubic Hermite on their values and rates (the
// trajectory error varies smoothly over hours); beyond the outermost anchor its own line.
void correction_at(const std::vector<TrajectoryAnchor>& anchors, double t, Eigen::Vector3d* c,
                   Eigen::Vector3d* c_dot) {
  *c = Eigen::Vector3d::Zero();
  *c_dot = Eigen::Vector3d::Zero();
  if (anchors.empty()) return;
  if (t <= anchors.front().t_mid_s || anchors.size() == 1) {
    const auto& a = t <= anchors.front().t_mid_s ? anchors.front() : anchors.back();
    *c = a.c0_m + a.c1_m_s * (t - a.t_mid_s);
    *c_dot = a.c1_m_s;
    return;
  }
  if (t >= anchors.back().t_mid_s) {
    const auto& a = anchors.back();
    *c = a.c0_m + a.c1_m_s * (t - a.t_mid_s);
    *c_dot = a.c1_m_s;
    return;
  }
  std::size_t k = 0;
  while (k + 1 < anchors.size() && anchors[k + 1].t_mid_s < t) ++k;
  const auto& a = anchors[k];
  const auto& b = anchors[k + 1];
  const double h = b.t_mid_s - a.t_mid_s;
  const double s = (t - a.t_mid_s) / h;
  const double h00 = 2 * s * s * s - 3 * s * s + 1, h10 = s * s * s - 2 * s * s + s;
  const double h01 = -2 * s * s * s + 3 * s * s, h11 = s * s * s - s * s;
  *c = h00 * a.c0_m + h10 * h * a.c1_m_s + h01 * b.c0_m + h11 * h * b.c1_m_s;
  const double d00 = (6 * s * s - 6 * s) / h, d10 = 3 * s * s - 4 * s + 1;
  const double d01 = (-6 * s * s + 6 * s) / h, d11 = 3 * s * s - 2 * s;
  *c_dot = d00 * a.c0_m + d10 * a.c1_m_s + d01 * b.c0_m + d11 * b.c1_m_s;
}

lidar::World corrected_world(const lidar::World& world,
                             const std::vector<TrajectoryAnchor>& anchors) {
  if (anchors.empty()) return world;
  lidar::World out = world;
  std::vector<lidar::StateSample> samples = world.spacecraft.ephemeris_body.samples();
  for (auto& s : samples) {
    Eigen::Vector3d c, c_dot;
    correction_at(anchors, s.t_tdb_s, &c, &c_dot);
    s.position_m += c;
    s.velocity_m_s += c_dot;
  }
  out.spacecraft.ephemeris_body = lidar::EphemerisTable(std::move(samples));
  return out;
}

// Rotation A -> N at an epoch (for normals and partials; angles, not positions).
Eigen::Matrix3d R_N_from_A(const lidar::World& world, double t) {
  return lidar::T_B_from_N(world.body.rotation, t).transpose() * world.body.T_A_from_B.transpose();
}

struct Counts {
  std::map<std::string, std::size_t> rejected;
  std::size_t n_shots = 0;
  std::size_t n_used = 0;
  void reject(ShotStatus s, std::size_t k = 1) { rejected[lidar::shot_status_name(s)] += k; }
  json to_json() const {
    json r = json::object();
    for (const char* key : {"no_return", "off_dtm", "outlier_5m", "statistical"}) r[key] = 0;
    for (const auto& [k, v] : rejected) r[k] = v;
    return r;
  }
};

// The indices of the decoded shots with a range; every other shot is counted by its reason.
std::vector<std::size_t> valid_shots(const lidar::ShotTable& shots, Counts* counts) {
  std::vector<std::size_t> valid;
  for (std::size_t i = 0; i < shots.size(); ++i) {
    if (shots.status[i] == ShotStatus::kValid) {
      valid.push_back(i);
    } else {
      counts->reject(shots.status[i]);
    }
  }
  return valid;
}

// An OLA cloud kept for the registration targets of the flash scans it brackets.
struct OlaCloud {
  double t_begin_s = 0.0, t_end_s = 0.0;
  std::vector<Eigen::Vector3d> points_A, normals_A;
};

struct ScanReport {
  json j;  // the scan's entry in report.json
  std::string instrument;
  bool ok = false;
  double bias_m = kNaN, bias_sigma_m = kNaN;
  Eigen::Vector2d boresight_mdeg{kNaN, kNaN}, boresight_sigma_mdeg{kNaN, kNaN};
  double sg_sd_m = kNaN;
  std::size_t jump_count = 0;
  double jump_size_m = kNaN, jump_size_sigma_m = kNaN;
  std::string summary_line;
};

// A scan that could not be calibrated: every key of SPEC section 9, null where no value exists,
// with the shots read and rejected so far.
json failed_scan(const lidar::ScanConfig& scan, const lidar::InstrumentConfig& inst,
                 const std::string& reason, const Counts& counts = Counts{}) {
  json j;
  j["id"] = scan.id;
  j["instrument"] = scan.instrument;
  j["kind"] = inst.kind == lidar::InstrumentKind::kFlash ? "flash" : "scanning";
  j["status"] = "failed";
  j["reason"] = reason;
  j["n_shots"] = counts.n_shots;
  j["n_used"] = 0;
  j["rejected"] = counts.to_json();
  j["range_to_surface_m"] = {{"min", nullptr}, {"max", nullptr}};
  j["prefit"] = {{"mean_m", nullptr}, {"sd_m", nullptr}};
  j["precision"] = {{"sg_sd_m", nullptr}, {"sg_window", 51}, {"sg_order", 3}};
  j["registration"] = {{"translation_m", {nullptr, nullptr, nullptr}},
                       {"rotation_mdeg", {nullptr, nullptr, nullptr}},
                       {"iterations", 0},
                       {"converged", false},
                       {"weak_directions", json::array()},
                       {"median_abs_point_to_plane_m", nullptr}};
  j["calibration"] = {{"range_bias_m", nullptr},
                      {"range_bias_sigma_m", nullptr},
                      {"boresight_mdeg", {nullptr, nullptr}},
                      {"boresight_sigma_mdeg", {nullptr, nullptr}}};
  j["range_jumps"] = {{"count", 0},
                      {"fraction", 0.0},
                      {"size_m", nullptr},
                      {"size_sigma_m", nullptr},
                      {"frames", json::array()}};
  j["requirement"] = {
      {"limit_3sigma_m", nullptr}, {"mean_error_ok", false}, {"variation_ok", false}};
  return j;
}

json registration_json(const registration::IcpResult& icp) {
  json j;
  // The translation of the scan's centroid (the rotation turns about it), not of the A origin
  // 250 m away, whose motion a tiny rotation would dominate.
  const Eigen::Vector3d c = icp.scan_centroid_target_m;
  const Eigen::Vector3d t = icp.T_target_from_scan * c - c;
  const Eigen::AngleAxisd aa(icp.T_target_from_scan.rotation());
  const Eigen::Vector3d rv = aa.angle() * aa.axis() * kRadToMdeg;
  j["translation_m"] = {num(t.x()), num(t.y()), num(t.z())};
  j["rotation_mdeg"] = {num(rv.x()), num(rv.y()), num(rv.z())};
  j["iterations"] = icp.iterations;
  j["converged"] = icp.termination == registration::Termination::kConverged;
  j["termination"] = registration::termination_name(icp.termination);
  j["message"] = icp.message;
  json weak = json::array();
  for (const auto& d : icp.weak_directions) {
    weak.push_back({d[0], d[1], d[2], d[3], d[4], d[5]});
  }
  j["weak_directions"] = weak;
  j["median_abs_point_to_plane_m"] = num(icp.median_abs_point_to_plane_m);
  j["num_correspondences"] = icp.num_correspondences;
  j["num_above_surface"] = icp.num_above;
  j["num_below_surface"] = icp.num_below;
  json sig = json::array();
  for (int k = 0; k < 6; ++k) sig.push_back(num(std::sqrt(icp.covariance(k, k))));
  j["sigma_rotation_rad_translation_m"] = sig;
  return j;
}

// A CSV row is formatted into a buffer with fmt ("{:.10g}" is printf's %.10g, what an ostream
// at setprecision(10) writes): iostream formatting cost ~1 s per flash scan's 0.5 M rows.
using CsvRow = std::function<void(fmt::memory_buffer&, std::size_t)>;

template <typename... Args>
void csv_append(fmt::memory_buffer& b, fmt::format_string<Args...> f, Args&&... args) {
  fmt::format_to(std::back_inserter(b), f, std::forward<Args>(args)...);
}

// Writes a CSV whole (temporary file, then rename).
void write_csv(const std::string& path, const std::string& header, std::size_t rows,
               const CsvRow& row) {
  lidar::write_file_atomically(path, [&](std::ostream& out) {
    fmt::memory_buffer b;
    b.append(header);
    b.push_back('\n');
    for (std::size_t i = 0; i < rows; ++i) {
      row(b, i);
      b.push_back('\n');
      if (b.size() > (1u << 20)) {
        out.write(b.data(), static_cast<std::streamsize>(b.size()));
        b.clear();
      }
    }
    out.write(b.data(), static_cast<std::streamsize>(b.size()));
  });
}

void write_bins_csv(const std::string& path, const std::vector<registration::BinStat>& bins) {
  write_csv(path, "lo,hi,n,median,mean,sd,p05,p95", bins.size(),
            [&](fmt::memory_buffer& o, std::size_t i) {
              const auto& b = bins[i];
              csv_append(o, "{:.10g},{:.10g},{},{:.10g},{:.10g},{:.10g},{:.10g},{:.10g}", b.lo,
                         b.hi, b.n, b.median, b.mean, b.sd, b.p05, b.p95);
            });
}

json bins_json(const std::vector<registration::BinStat>& bins) {
  json a = json::array();
  for (const auto& b : bins) {
    a.push_back({{"lo", num(b.lo)},
                 {"hi", num(b.hi)},
                 {"n", b.n},
                 {"median", num(b.median)},
                 {"mean", num(b.mean)},
                 {"sd", num(b.sd)},
                 {"p05", num(b.p05)},
                 {"p95", num(b.p95)}});
  }
  return a;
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

// Hillshade of the DTM under a cloud (rays cast straight down the map frame's up axis), written
// as an 8-bit PNG with its extent in map.json.
void write_hillshade(const std::string& dir, const MapFrame& map,
                     const std::vector<Eigen::Vector2d>& en, const dtm::RayScene& scene,
                     json* tables) {
  if (en.empty()) return;
  double e0 = en[0].x(), e1 = e0, n0 = en[0].y(), n1 = n0;
  for (const auto& p : en) {
    e0 = std::min(e0, p.x());
    e1 = std::max(e1, p.x());
    n0 = std::min(n0, p.y());
    n1 = std::max(n1, p.y());
  }
  const double margin = 0.1 * std::max({e1 - e0, n1 - n0, 5.0});
  e0 -= margin;
  e1 += margin;
  n0 -= margin;
  n1 += margin;
  const double cell = std::max(0.05, std::max(e1 - e0, n1 - n0) / 500.0);
  const int w = std::max(8, static_cast<int>(std::ceil((e1 - e0) / cell)));
  const int h = std::max(8, static_cast<int>(std::ceil((n1 - n0) / cell)));
  std::vector<Eigen::Vector3d> origins, dirs;
  origins.reserve(static_cast<std::size_t>(w) * h);
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      const double e = e0 + (c + 0.5) * cell;
      const double n = n1 - (r + 0.5) * cell;  // north up
      origins.push_back(map.origin_A + e * map.east_A + n * map.north_A + 200.0 * map.up_A);
      dirs.push_back(-map.up_A);
    }
  }
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  cv::Mat height(h, w, CV_64F, cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  double hmin = 1e300;
  for (int i = 0; i < w * h; ++i) {
    if (flags[static_cast<std::size_t>(i)]) {
      const double z = 200.0 - hits[static_cast<std::size_t>(i)].distance_m;
      height.at<double>(i / w, i % w) = z;
      hmin = std::min(hmin, z);
    }
  }
  for (int i = 0; i < w * h; ++i) {
    double& z = height.at<double>(i / w, i % w);
    if (!std::isfinite(z)) z = hmin;
  }
  cv::Mat gx, gy;
  cv::Sobel(height, gx, CV_64F, 1, 0, 3, 1.0 / (8.0 * cell));
  cv::Sobel(height, gy, CV_64F, 0, 1, 3, -1.0 / (8.0 * cell));  // rows run south
  // Lambertian shading, light from the north-west at 45 deg elevation.
  const Eigen::Vector3d light = Eigen::Vector3d(-1, 1, std::sqrt(2.0)).normalized();
  cv::Mat shade(h, w, CV_8U);
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      const Eigen::Vector3d nrm =
          Eigen::Vector3d(-gx.at<double>(r, c), -gy.at<double>(r, c), 1.0).normalized();
      shade.at<std::uint8_t>(r, c) =
          static_cast<std::uint8_t>(std::clamp(255.0 * std::max(0.0, nrm.dot(light)), 0.0, 255.0));
    }
  }
  const std::string png = dir + "/hillshade.png";
  const std::string tmp = dir + "/hillshade.tmp.png";
  if (!cv::imwrite(tmp, shade)) throw std::runtime_error("cannot write " + tmp);
  lidar::commit_temporary(tmp, png);
  json m = {{"e_min_m", e0},
            {"e_max_m", e0 + w * cell},
            {"n_min_m", n1 - h * cell},
            {"n_max_m", n1},
            {"cell_m", cell}};
  m["origin_A_m"] = {map.origin_A.x(), map.origin_A.y(), map.origin_A.z()};
  m["east_A"] = {map.east_A.x(), map.east_A.y(), map.east_A.z()};
  m["north_A"] = {map.north_A.x(), map.north_A.y(), map.north_A.z()};
  lidar::write_file_atomically(dir + "/map.json", [&](std::ostream& o) { o << m.dump(2); });
  (*tables)["hillshade"] = "hillshade.png";
  (*tables)["map"] = "map.json";
}

// The registered cloud, its point-to-plane distances, CSV + PLY + hillshade.
void write_registered(const std::string& dir, const std::vector<Eigen::Vector3d>& points_A,
                      const std::vector<double>& p2p, const dtm::RayScene& scene, json* tables) {
  const MapFrame map = map_frame_for(points_A);
  std::vector<Eigen::Vector2d> en(points_A.size());
  for (std::size_t i = 0; i < points_A.size(); ++i) en[i] = map.to_map(points_A[i]);
  write_csv(dir + "/registered.csv", "x_A_m,y_A_m,z_A_m,map_e_m,map_n_m,point_to_plane_m",
            points_A.size(), [&](fmt::memory_buffer& o, std::size_t i) {
              csv_append(o, "{:.12g},{:.12g},{:.12g},{:.8g},{:.8g},{:.8g}", points_A[i].x(),
                         points_A[i].y(), points_A[i].z(), en[i].x(), en[i].y(), p2p[i]);
            });
  std::vector<float> scalar(p2p.begin(), p2p.end());
  dtm::write_point_cloud_ply(dir + "/registered.ply", points_A, &scalar, "point_to_plane_m");
  (*tables)["registered_csv"] = "registered.csv";
  (*tables)["registered_ply"] = "registered.ply";
  write_hillshade(dir, map, en, scene, tables);
}

// The mesh hit most often (ties: the higher priority, i.e. the lower index).
int dominant_mesh(const std::vector<lidar::RangeResult>& rr) {
  std::map<int, std::size_t> count;
  for (const auto& r : rr) {
    if (r.status == ShotStatus::kValid) ++count[r.mesh];
  }
  int best = -1;
  std::size_t best_n = 0;
  for (const auto& [m, n] : count) {
    if (n > best_n) {
      best = m;
      best_n = n;
    }
  }
  return best;
}

Eigen::AlignedBox3d bounding_box(const std::vector<Eigen::Vector3d>& pts, double margin_m) {
  Eigen::AlignedBox3d box;
  for (const auto& p : pts) box.extend(p);
  if (!box.isEmpty()) {
    box.min().array() -= margin_m;
    box.max().array() += margin_m;
  }
  return box;
}

// Intensity classes of the flash noise model (DN bin edges).
int intensity_class(double dn) {
  static const double edges[] = {150, 250, 350, 450, 550, 700, 900, 1100};
  int c = 0;
  for (double e : edges) {
    if (dn >= e) ++c;
  }
  return c;
}

struct Context {
  const lidar::Campaign* campaign = nullptr;
  const lidar::World* world = nullptr;
  const dtm::RayScene* scene = nullptr;
  lidar::ModelOptions model;
  RunOptions options;
  Progress progress;
  // Seconds per stage, summed over the scans (two scans may run at once: the sum can exceed
  // the wall time).
  std::map<std::string, double>* stages = nullptr;
  mutable std::mutex stages_mutex;
  void stage(const std::string& name, Clock::time_point t0) const {
    const double s = seconds_since(t0);
    const std::lock_guard<std::mutex> lock(stages_mutex);
    (*stages)[name] += s;
  }
  // Per mesh, its facets on a coarse grid, built on first use: a registration target then
  // visits the facets near its region, not all 16 M of a tile. Scans run concurrently: the
  // first to ask builds it (under the lock; the grid is the same whoever builds it).
  mutable std::mutex facet_grids_mutex;
  mutable std::map<int, std::unique_ptr<dtm::FacetGrid>> facet_grids;
  const dtm::FacetGrid& facet_grid(int mesh) const {
    const std::lock_guard<std::mutex> lock(facet_grids_mutex);
    auto& g = facet_grids[mesh];
    if (!g) g = std::make_unique<dtm::FacetGrid>(scene->mesh(mesh));
    return *g;
  }
};

// The registration target of a region: the voxelised DTM of the mesh that most of the scan's
// rays hit (the priority rule already chose it per shot), plus the OLA clouds inside the region.
dtm::VoxelDtm build_target(const Context& ctx, int mesh, const Eigen::AlignedBox3d& roi,
                           const std::vector<const OlaCloud*>& clouds, double voxel_m = 0.10) {
  dtm::VoxelDtm target;
  target.voxel_m = voxel_m;
  if (mesh >= 0 && static_cast<std::size_t>(mesh) < ctx.scene->num_meshes()) {
    // One sample per voxel edge along a facet's longest side (samples <= 10 cm apart) reaches every
    // voxel a 20 cm DTM crosses by more than a sliver; 1.5 cost 2.8x the samples for those.
    dtm::VoxelDtmOptions voxel_options;
    voxel_options.voxel_m = voxel_m;
    voxel_options.samples_per_voxel = 1.0;
    target = dtm::voxelize_mesh(ctx.facet_grid(mesh), roi, voxel_options);
  }
  for (const OlaCloud* c : clouds) {
    std::vector<Eigen::Vector3d> p, n;
    for (std::size_t i = 0; i < c->points_A.size(); ++i) {
      if (roi.contains(c->points_A[i])) {
        p.push_back(c->points_A[i]);
        n.push_back(c->normals_A[i]);
      }
    }
    if (!p.empty()) dtm::merge_cloud(&target, p, n);
  }
  return target;
}

std::string scan_dir(const Context& ctx, const std::string& id) {
  const std::string d = ctx.options.out_dir + "/scans/" + id;
  fs::create_directories(d);
  return d;
}

// ---------------------------------------------------------------------------------------------
// OLA (scanning) scans.
// ---------------------------------------------------------------------------------------------
ScanReport process_scanning(const Context& ctx, const lidar::ScanConfig& scan,
                            const lidar::InstrumentConfig& inst,
                            std::vector<TrajectoryAnchor>* anchors, std::vector<OlaCloud>* clouds,
                            std::vector<std::string>* warnings) {
  ScanReport rep;
  rep.instrument = inst.name;
  auto t0 = Clock::now();
  lidar::OlaScan ola = lidar::read_ola_scan(scan.l2_paths, inst);
  for (const auto& w : ola.warnings) warnings->push_back(scan.id + ": " + w);
  ctx.stage("decode", t0);
  const lidar::ShotTable& shots = ola.shots;
  Counts counts;
  counts.n_shots = shots.size();
  const lidar::InstrumentGeometry geom = lidar::instrument_geometry(inst);

  const std::vector<std::size_t> valid = valid_shots(shots, &counts);
  if (valid.size() < 100) {
    rep.j = failed_scan(
        scan, inst,
        fmt::format("too few valid returns ({} of {} shots)", valid.size(), shots.size()), counts);
    return rep;
  }
  // OLA's residuals need no boresight partials (its calibration is the reference).
  lidar::ModelOptions ranges_only = ctx.model;
  ranges_only.compute_partials = false;
  ctx.progress.say(fmt::format("{}: ray tracing {} OLA shots", scan.id, valid.size()));
  t0 = Clock::now();
  std::vector<double> t(valid.size()), rho(valid.size());
  std::vector<Eigen::Vector3d> los(valid.size());
  for (std::size_t k = 0; k < valid.size(); ++k) {
    t[k] = shots.t_emit_tdb_s[valid[k]];
    rho[k] = shots.range_m[valid[k]];
    los[k] = shots.los(valid[k]);
  }
  std::vector<lidar::RangeResult> rr =
      lidar::compute_ranges(*ctx.world, geom, *ctx.scene, t, los, rho, ranges_only);
  ctx.stage("prefit", t0);

  // Pre-fit residuals; shots farther than 5 m from the model are outliers.
  std::vector<std::size_t> used;  // indices into valid
  std::vector<double> resid;
  double range_min = 1e300, range_max = -1e300, range_sum = 0;
  for (std::size_t k = 0; k < valid.size(); ++k) {
    if (rr[k].status != ShotStatus::kValid) {
      counts.reject(rr[k].status);
      continue;
    }
    const double r = rho[k] - rr[k].range_m;
    if (std::abs(r) > 5.0) {
      counts.reject(ShotStatus::kOutlier5m);
      continue;
    }
    used.push_back(k);
    resid.push_back(r);
    range_min = std::min(range_min, rr[k].range_m);
    range_max = std::max(range_max, rr[k].range_m);
    range_sum += rr[k].range_m;
  }
  counts.n_used = used.size();
  if (used.size() < 100) {
    rep.j = failed_scan(
        scan, inst,
        fmt::format("too few shots on the DTM ({} of {} valid)", used.size(), valid.size()),
        counts);
    return rep;
  }
  const double mean_range = range_sum / used.size();
  const registration::MeanSd prefit = registration::mean_sd(resid);
  std::vector<double> t_used(used.size());
  for (std::size_t i = 0; i < used.size(); ++i) t_used[i] = t[used[i]];
  // The shots of the precision statistics: blocks of 2000 consecutive shots (0.2 s at 10 kHz,
  // some 40 SG windows), every k-th, at most max_ola_precision_shots (a full-rate scan has
  // 3.24 M; all of them cost 39 M local SG fits on orbital-b for no better a number).
  std::vector<std::size_t> sel;  // indices into used
  {
    constexpr std::size_t kBlock = 2000;
    const std::size_t blocks = (used.size() + kBlock - 1) / kBlock;
    const std::size_t keep_blocks =
        std::max<std::size_t>(1, ctx.options.max_ola_precision_shots / kBlock);
    const std::size_t block_stride =
        std::max<std::size_t>(1, (blocks + keep_blocks - 1) / keep_blocks);
    for (std::size_t b = 0; b < blocks; b += block_stride)
      for (std::size_t i = b * kBlock; i < std::min(used.size(), (b + 1) * kBlock); ++i)
        sel.push_back(i);
  }
  // OLA shots of one scan line are 0.1 ms apart: the SG window runs over shot order, with
  // gaps (no-return runs and the skipped blocks) splitting segments.
  std::vector<double> t_sel(sel.size());
  registration::DetrendedPrecision prec_apriori;
  {
    std::vector<double> rs(sel.size());
    for (std::size_t r = 0; r < sel.size(); ++r) {
      t_sel[r] = t_used[sel[r]];
      rs[r] = resid[sel[r]];
    }
    prec_apriori = registration::sg_detrended_sd(t_sel, rs, std::vector<char>(rs.size(), 0));
  }

  // Trajectory correction: r = J c with J = -n/(n.u) for a position offset c(t) = c0 + c1 dt.
  t0 = Clock::now();
  const double t_begin = t_used.front(), t_end = t_used.back();
  const double t_mid = 0.5 * (t_begin + t_end);
  const std::size_t stride = std::max<std::size_t>(
      1, used.size() / std::max<std::size_t>(1, ctx.options.max_ola_fit_shots));
  // Gauss-Newton: the partials come from the DTM's facet normals, noisy at the facet scale,
  // so one linear step underestimates the lateral offset (errors in the regressors); re-tracing
  // with the corrected trajectory and solving again converges to the consistent solution.
  std::vector<std::size_t> fit_rows;  // indices into used
  for (std::size_t i = 0; i < used.size(); i += stride) fit_rows.push_back(i);
  std::vector<double> t_fit(fit_rows.size());
  std::vector<Eigen::Vector3d> los_fit(fit_rows.size());
  for (std::size_t r = 0; r < fit_rows.size(); ++r) {
    t_fit[r] = t[used[fit_rows[r]]];
    los_fit[r] = los[used[fit_rows[r]]];
  }
  std::vector<lidar::RangeResult> rr_fit(fit_rows.size());
  for (std::size_t r = 0; r < fit_rows.size(); ++r) rr_fit[r] = rr[used[fit_rows[r]]];
  const double dt_scale = std::max(1.0, 0.5 * (t_end - t_begin));
  TrajectoryAnchor anchor;
  anchor.scan_id = scan.id;
  anchor.t_begin_s = t_begin;
  anchor.t_end_s = t_end;
  anchor.t_mid_s = t_mid;
  registration::GroupedLsqResult fit;
  int gauss_newton = 0;
  for (; gauss_newton < 6; ++gauss_newton) {
    registration::GroupedLsqProblem lsq;
    lsq.J.resize(static_cast<Eigen::Index>(fit_rows.size()), 6);
    lsq.r.resize(static_cast<Eigen::Index>(fit_rows.size()));
    lsq.parameter_names = {"c0_x", "c0_y", "c0_z", "c1_x", "c1_y", "c1_z"};
    // Rows in parallel (two rotations per shot), then compacted in shot order.
    std::vector<char> keep(fit_rows.size(), 0);
    std::vector<Eigen::Vector3d> Jc(fit_rows.size());
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, fit_rows.size(), 1024),
        [&](const tbb::blocked_range<std::size_t>& range) {
          for (std::size_t r = range.begin(); r != range.end(); ++r) {
            if (rr_fit[r].status != ShotStatus::kValid) continue;
            const std::size_t k = used[fit_rows[r]];
            const Eigen::Vector3d n_N = R_N_from_A(*ctx.world, t[k]) * rr_fit[r].normal_A;
            const Eigen::Vector3d u_N =
                ctx.world->spacecraft.attitude.R_N_from_S(t[k]) * geom.R_S_from_L * los[k];
            const double nu = n_N.dot(u_N);
            const double res = rho[k] - rr_fit[r].range_m;
            if (std::abs(nu) < 1e-3 || std::abs(res) > 5.0) continue;
            Jc[r] = -n_N / nu;
            keep[r] = 1;
          }
        });
    std::size_t row = 0;
    for (std::size_t r = 0; r < fit_rows.size(); ++r) {
      if (!keep[r]) continue;
      const std::size_t k = used[fit_rows[r]];
      const double dt = (t[k] - t_mid) / dt_scale;
      lsq.J.row(static_cast<Eigen::Index>(row)) << Jc[r].transpose(), dt * Jc[r].transpose();
      lsq.r[static_cast<Eigen::Index>(row)] = rho[k] - rr_fit[r].range_m;
      ++row;
    }
    lsq.J.conservativeResize(static_cast<Eigen::Index>(row), 6);
    lsq.r.conservativeResize(static_cast<Eigen::Index>(row));
    fit = registration::solve_grouped_lsq(lsq);
    if (fit.status != registration::LsqStatus::kConverged &&
        fit.status != registration::LsqStatus::kMaxIterations) {
      break;
    }
    anchor.c0_m += fit.x.head<3>();
    anchor.c1_m_s += fit.x.tail<3>() / dt_scale;
    anchor.covariance = fit.covariance;
    if (fit.x.head<3>().norm() < 2e-4 && fit.x.tail<3>().norm() < 2e-4) break;
    const lidar::World world_k = corrected_world(*ctx.world, {anchor});
    rr_fit = lidar::compute_ranges(world_k, geom, *ctx.scene, t_fit, los_fit,
                                   model_ranges_m(rr_fit), ranges_only);
  }
  const bool traj_ok = fit.status == registration::LsqStatus::kConverged ||
                       fit.status == registration::LsqStatus::kMaxIterations;
  if (traj_ok) {
    anchors->push_back(anchor);
  } else {
    warnings->push_back(scan.id + ": trajectory correction not estimated: " + fit.message);
  }
  ctx.stage("trajectory", t0);

  // The OLA cloud (trajectory corrected) for the flash targets, and this scan's registration.
  t0 = Clock::now();
  const lidar::World world_c =
      corrected_world(*ctx.world, traj_ok ? std::vector<TrajectoryAnchor>{anchor}
                                          : std::vector<TrajectoryAnchor>{});
  // Precision after the trajectory correction. With the a-priori trajectory the terrain's
  // facet-to-facet slopes turn its 0.1-0.5 m error into shot-to-shot range scatter (dr = -n.c /
  // n.u varies with n at the DTM's 20 cm scale, far below the SG window's ~1 m at 10 kHz), which
  // is not the instrument's; re-tracing with the corrected trajectory removes it (docs/
  // pipeline.md, "OLA precision"). Without a correction the a-priori residuals are used.
  std::vector<double> resid_c = resid;
  registration::DetrendedPrecision prec = prec_apriori;
  if (traj_ok) {
    std::vector<Eigen::Vector3d> los_sel(sel.size());
    std::vector<double> rho_sel(sel.size());
    for (std::size_t r = 0; r < sel.size(); ++r) {
      los_sel[r] = los[used[sel[r]]];
      rho_sel[r] = rho[used[sel[r]]];
    }
    const std::vector<lidar::RangeResult> rr_c =
        lidar::compute_ranges(world_c, geom, *ctx.scene, t_sel, los_sel, rho_sel, ranges_only);
    resid_c.assign(used.size(), kNaN);
    std::vector<double> t_c, r_c;  // the re-traced shots still on the model, in shot order
    for (std::size_t r = 0; r < sel.size(); ++r) {
      const double v = rho[used[sel[r]]] - rr_c[r].range_m;
      if (rr_c[r].status != ShotStatus::kValid || std::abs(v) > 5.0) continue;
      resid_c[sel[r]] = v;
      t_c.push_back(t_sel[r]);
      r_c.push_back(v);
    }
    if (r_c.size() >= 100) {
      prec = registration::sg_detrended_sd(t_c, r_c, std::vector<char>(r_c.size(), 0));
    }
  }
  ctx.stage("precision", t0);
  t0 = Clock::now();
  const std::size_t cloud_stride = std::max<std::size_t>(1, used.size() / 200000);
  std::vector<double> tc, rc;
  std::vector<Eigen::Vector3d> lc, nc;
  for (std::size_t i = 0; i < used.size(); i += cloud_stride) {
    tc.push_back(t[used[i]]);
    rc.push_back(rho[used[i]]);
    lc.push_back(los[used[i]]);
    nc.push_back(rr[used[i]].normal_A);
  }
  const auto proj = lidar::project_ranges(world_c, geom, tc, lc, rc, ctx.model);
  OlaCloud cloud;
  cloud.t_begin_s = t_begin;
  cloud.t_end_s = t_end;
  for (std::size_t i = 0; i < proj.size(); ++i) {
    if (proj[i].status == ShotStatus::kValid) {
      cloud.points_A.push_back(proj[i].point_A);
      cloud.normals_A.push_back(nc[i]);
    }
  }
  // Registration of the OLA cloud against the DTM alone (a check of the trajectory correction:
  // after it, the OLA cloud should sit on the DTM).
  const std::size_t reg_stride = std::max<std::size_t>(1, cloud.points_A.size() / 20000);
  std::vector<Eigen::Vector3d> reg_pts;
  for (std::size_t i = 0; i < cloud.points_A.size(); i += reg_stride)
    reg_pts.push_back(cloud.points_A[i]);
  auto t_sub = Clock::now();
  // The check needs no 10 cm grid (that is the flash targets' resolution): a scan's whole
  // raster at 25 cm voxels costs a sixteenth of the facet samples, and 20000 points on it
  // measure an offset to well under a centimetre.
  const dtm::VoxelDtm target =
      build_target(ctx, dominant_mesh(rr), bounding_box(reg_pts, 5.0), {}, 0.25);
  ctx.stage("registration_target", t_sub);
  registration::IcpResult icp;
  std::vector<double> p2p;
  if (target.size() >= 100) {
    const registration::PlaneTarget plane(target);
    icp = registration::align(reg_pts, plane, Eigen::Isometry3d::Identity());
    std::vector<Eigen::Vector3d> moved(reg_pts.size());
    for (std::size_t i = 0; i < reg_pts.size(); ++i) moved[i] = icp.T_target_from_scan * reg_pts[i];
    p2p = registration::point_to_plane_distances(moved, plane);
  } else {
    icp.termination = registration::Termination::kTooFewPoints;
    icp.message = "no DTM under the scan";
    p2p.assign(reg_pts.size(), kNaN);
  }
  ctx.stage("registration", t0);
  clouds->push_back(std::move(cloud));

  // Outputs.
  t0 = Clock::now();
  const std::string dir = scan_dir(ctx, scan.id);
  json tables = json::object();
  const std::size_t pre_stride = std::max<std::size_t>(
      1, used.size() / std::max<std::size_t>(1, ctx.options.max_ola_prefit_rows));
  std::vector<std::size_t> rows;
  for (std::size_t i = 0; i < used.size(); i += pre_stride) rows.push_back(i);
  write_csv(dir + "/prefit.csv",
            "t_tdb_s,frame,range_m,residual_m,intensity_dn,jump,residual_corrected_m", rows.size(),
            [&](fmt::memory_buffer& o, std::size_t r) {
              const std::size_t i = rows[r];
              const std::size_t k = used[i];
              csv_append(o, "{:.16g},{},{:.10g},{:.10g},{:.10g},0,", t[k], shots.index[valid[k]],
                         rho[k], resid[i], static_cast<double>(shots.intensity_dn[valid[k]]));
              if (std::isfinite(resid_c[i])) csv_append(o, "{:.10g}", resid_c[i]);
            });
  tables["prefit"] = "prefit.csv";
  write_registered(dir, reg_pts, p2p, *ctx.scene, &tables);
  std::vector<double> intens(used.size()), rng(used.size());
  for (std::size_t i = 0; i < used.size(); ++i) {
    intens[i] = shots.intensity_dn[valid[used[i]]];
    rng[i] = rr[used[i]].range_m;
  }
  std::vector<double> range_edges;
  for (double e = std::floor(range_min / 5) * 5; e <= range_max + 5; e += 5)
    range_edges.push_back(e);
  const auto range_bins = registration::binned_stats(rng, resid_c, range_edges);
  write_bins_csv(dir + "/range_bins.csv", range_bins);
  tables["range_bins"] = "range_bins.csv";
  ctx.stage("outputs", t0);

  const auto req =
      registration::check_requirement(geom.range_bias_m, prec.sd_m, mean_range, inst.requirement);
  json j;
  j["id"] = scan.id;
  j["instrument"] = inst.name;
  j["kind"] = "scanning";
  j["status"] = "ok";
  j["n_shots"] = counts.n_shots;
  j["n_used"] = counts.n_used;
  j["rejected"] = counts.to_json();
  j["range_to_surface_m"] = {
      {"min", num(range_min)}, {"max", num(range_max)}, {"mean", num(mean_range)}};
  j["prefit"] = {{"mean_m", num(prefit.mean)}, {"sd_m", num(prefit.sd)}, {"n", prefit.n}};
  j["precision"] = {{"sg_sd_m", num(prec.sd_m)},
                    {"sg_window", prec.window ? prec.window : 51},
                    {"sg_order", prec.order ? prec.order : 3},
                    {"n", prec.n},
                    {"message", prec.message},
                    {"trajectory_corrected", traj_ok},
                    {"apriori_sg_sd_m", num(prec_apriori.sd_m)}};
  j["registration"] = registration_json(icp);
  json cal;
  cal["range_bias_m"] = geom.range_bias_m;
  cal["range_bias_sigma_m"] = 0.0;
  cal["boresight_mdeg"] = {inst.boresight_mdeg.x(), inst.boresight_mdeg.y()};
  cal["boresight_sigma_mdeg"] = {0.0, 0.0};
  if (traj_ok) {
    cal["trajectory_correction_m"] = {anchor.c0_m.x(), anchor.c0_m.y(), anchor.c0_m.z()};
    cal["trajectory_correction_rate_m_s"] = {anchor.c1_m_s.x(), anchor.c1_m_s.y(),
                                             anchor.c1_m_s.z()};
    cal["trajectory_correction_sigma_m"] = {std::sqrt(fit.covariance(0, 0)),
                                            std::sqrt(fit.covariance(1, 1)),
                                            std::sqrt(fit.covariance(2, 2))};
    cal["trajectory_correction_epoch_tdb_s"] = t_mid;
    cal["trajectory_correction_frame"] = "N";
  } else {
    cal["trajectory_correction_m"] = {nullptr, nullptr, nullptr};
  }
  cal["trajectory_fit"] = fit.message + fmt::format("; {} Gauss-Newton steps", gauss_newton + 1);
  j["calibration"] = cal;
  j["range_jumps"] = {{"count", 0},
                      {"fraction", 0.0},
                      {"size_m", nullptr},
                      {"size_sigma_m", nullptr},
                      {"frames", json::array()}};
  j["requirement"] = {{"limit_3sigma_m", num(req.limit_3sigma_m)},
                      {"mean_error_ok", req.mean_error_ok},
                      {"variation_ok", req.variation_ok}};
  j["residuals_vs_range"] = bins_json(range_bins);
  j["t_start_tdb_s"] = t_begin;
  j["t_end_tdb_s"] = t_end;
  j["utc_start"] = lidar::format_utc(lidar::tdb_s_to_utc(t_begin), 3);
  j["tables"] = tables;
  rep.j = j;
  rep.ok = true;
  rep.bias_m = geom.range_bias_m;
  rep.bias_sigma_m = 0.0;
  rep.boresight_mdeg = inst.boresight_mdeg;
  rep.boresight_sigma_mdeg = Eigen::Vector2d::Zero();
  rep.sg_sd_m = prec.sd_m;
  rep.summary_line = fmt::format(
      "{:<10} {:<7} ok     prefit {:+.3f} +- {:.3f} m  sg_sd {:.3f} m  "
      "trajectory correction [{:+.3f} {:+.3f} {:+.3f}] m",
      scan.id, inst.name, prefit.mean, prefit.sd, prec.sd_m, anchor.c0_m.x(), anchor.c0_m.y(),
      anchor.c0_m.z());
  return rep;
}

// ---------------------------------------------------------------------------------------------
// Flash scans.
// ---------------------------------------------------------------------------------------------
ScanReport process_flash(const Context& ctx, const lidar::ScanConfig& scan,
                         const lidar::InstrumentConfig& inst,
                         const std::vector<TrajectoryAnchor>& all_anchors,
                         const std::vector<OlaCloud>& clouds, std::vector<std::string>* warnings) {
  ScanReport rep;
  rep.instrument = inst.name;
  auto t0 = Clock::now();
  // Frames and telemetry, decoded in a child process with limits (isolated_decode.hpp): a file
  // that crashes libhdf5 fails this scan with an InputError, like any bad file.
  DecodedFlash decoded = decode_flash(scan.frames_path, scan.telemetry_path, ctx.options.decoder);
  const lidar::FlashFrames frames = std::move(decoded.frames);
  const lidar::ShotTable shots = lidar::flash_to_shots(frames, inst);
  std::vector<double> channel = lidar::unfiltered_channel(frames, inst.intensity_threshold_dn);
  std::string telemetry_note = "recomputed from the frames (no telemetry file)";
  if (scan.telemetry_path) {
    const auto rows = std::move(decoded.telemetry);
    const auto check =
        lidar::check_telemetry(frames, rows, inst.intensity_threshold_dn, 1e-3, 1e-6);
    if (!check.ok) {
      warnings->push_back(scan.id + ": telemetry disagrees with the frames: " + check.message);
    }
    if (rows.size() == frames.num_frames() && check.epoch_mismatches == 0) {
      for (std::size_t f = 0; f < rows.size(); ++f) channel[f] = rows[f].range_unfiltered_m;
      telemetry_note =
          "from " + fs::path(*scan.telemetry_path).filename().string() + " (" + check.message + ")";
    }
  }
  ctx.stage("decode", t0);
  const std::size_t nf = frames.num_frames();
  const std::size_t ppf = frames.pixels_per_frame();
  Counts counts;
  counts.n_shots = shots.size();
  const lidar::InstrumentGeometry geom0 = lidar::instrument_geometry(inst);

  // Pre-fit of the un-filtered channel (a-priori geometry, the campaign's trajectory).
  t0 = Clock::now();
  std::vector<double> tf(nf);
  std::vector<Eigen::Vector3d> losf(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    tf[f] = frames.t_emit_tdb_s[f];
    losf[f] = lidar::telemetry_los_L(frames, f, inst);
  }
  const auto rr_tel = lidar::compute_ranges(*ctx.world, geom0, *ctx.scene, tf, losf, ctx.model);
  std::vector<double> tel_resid(nf, kNaN), tel_intensity(nf, kNaN);
  for (std::size_t f = 0; f < nf; ++f) {
    if (rr_tel[f].status == ShotStatus::kValid && std::isfinite(channel[f])) {
      tel_resid[f] = channel[f] - rr_tel[f].range_m;
    }
    double s = 0;
    int n = 0;
    for (std::size_t p = 0; p < ppf; ++p) {
      const std::size_t i = f * ppf + p;
      if (lidar::is_valid_return(frames.range_m[i]) &&
          frames.intensity_dn[i] >= inst.intensity_threshold_dn) {
        s += frames.intensity_dn[i];
        ++n;
      }
    }
    if (n > 0) tel_intensity[f] = s / n;
  }
  std::size_t n_tel = 0;
  for (double r : tel_resid) n_tel += std::isfinite(r);
  ctx.stage("prefit", t0);
  if (n_tel < 60) {
    const std::size_t valid = valid_shots(shots, &counts).size();
    rep.j = failed_scan(scan, inst,
                        fmt::format("too few frames with returns on the DTM ({} of {} frames; "
                                    "{} valid pixel returns)",
                                    n_tel, nf, valid),
                        counts);
    return rep;
  }
  // Range jumps and precision from the frame series.
  t0 = Clock::now();
  const registration::RangeJumpResult jumps = registration::detect_range_jumps(tf, tel_resid);
  std::vector<char> is_jump(nf, 0);
  for (std::size_t f : jumps.frames) is_jump[f] = 1;
  const registration::DetrendedPrecision prec =
      registration::sg_detrended_sd(tf, tel_resid, is_jump);
  const registration::MeanSd prefit = registration::mean_sd(tel_resid);
  ctx.stage("jumps_precision", t0);

  // The trajectory corrected by the OLA scans bracketing this one (nearest before and after).
  const double t_begin = tf.front(), t_end = tf.back();
  std::vector<TrajectoryAnchor> anchors;
  const TrajectoryAnchor* before = nullptr;
  const TrajectoryAnchor* after = nullptr;
  for (const auto& a : all_anchors) {
    if (a.t_mid_s <= t_begin && (!before || a.t_mid_s > before->t_mid_s)) before = &a;
    if (a.t_mid_s >= t_end && (!after || a.t_mid_s < after->t_mid_s)) after = &a;
  }
  std::string bracket;
  if (before) {
    anchors.push_back(*before);
    bracket += before->scan_id;
  }
  if (after) {
    anchors.push_back(*after);
    bracket += (bracket.empty() ? "" : ", ") + after->scan_id;
  }
  if (anchors.empty()) {
    warnings->push_back(scan.id +
                        ": no OLA scan brackets it: bias and boresight are not relative to OLA");
  }
  const lidar::World world_c = corrected_world(*ctx.world, anchors);

  // Raw pixels: ray-traced residuals with partials (corrected trajectory, a-priori geometry).
  t0 = Clock::now();
  const std::vector<std::size_t> valid = valid_shots(shots, &counts);
  if (valid.size() < 100) {
    rep.j = failed_scan(scan, inst,
                        fmt::format("no returns: {} of {} pixel samples have a valid range "
                                    "(the frames are empty)",
                                    valid.size(), shots.size()),
                        counts);
    return rep;
  }
  std::vector<double> tp(valid.size()), rp(valid.size());
  std::vector<Eigen::Vector3d> lp(valid.size());
  for (std::size_t k = 0; k < valid.size(); ++k) {
    tp[k] = shots.t_emit_tdb_s[valid[k]];
    rp[k] = shots.range_m[valid[k]];
    lp[k] = shots.los(valid[k]);
  }
  ctx.progress.say(
      fmt::format("{}: ray tracing {} pixels of {} frames", scan.id, valid.size(), nf));
  // The detected jump frames' ranges less the telemetry's jump estimate, for the cloud, the
  // outlier filter and the fit: uncorrected, a jump frame's points lie 2.9 m under the terrain
  // and the statistical filter strips the longest fifth of them, which biased the jump size
  // measured on what was left by -0.25 m. The fit then refines the size (a parameter).
  const bool have_jumps = jumps.count > 0 && std::isfinite(jumps.size_m);
  const double jump0_m = have_jumps ? jumps.size_m : 0.0;
  std::vector<double> rp_fit = rp;
  for (std::size_t k = 0; k < valid.size(); ++k)
    if (is_jump[shots.index[valid[k]]]) rp_fit[k] -= jump0_m;
  lidar::InstrumentGeometry geom = geom0;
  std::vector<lidar::RangeResult> rr =
      lidar::compute_ranges(world_c, geom, *ctx.scene, tp, lp, rp, ctx.model);
  ctx.stage("pixels", t0);

  // Projected cloud, outliers (5 m from the terrain, statistical), registration.
  t0 = Clock::now();
  const auto proj = lidar::project_ranges(world_c, geom, tp, lp, rp_fit, ctx.model);
  std::vector<std::size_t> onmodel;  // indices into valid with a ray-traced and projected point
  std::vector<Eigen::Vector3d> pts;
  for (std::size_t k = 0; k < valid.size(); ++k) {
    if (rr[k].status != ShotStatus::kValid) {
      counts.reject(rr[k].status);
      continue;
    }
    if (proj[k].status != ShotStatus::kValid) {
      counts.reject(proj[k].status);
      continue;
    }
    onmodel.push_back(k);
    pts.push_back(proj[k].point_A);
  }
  std::vector<const OlaCloud*> near_clouds;
  for (const auto& c : clouds) {
    if (c.t_end_s >= t_begin - 3600.0 && c.t_begin_s <= t_end + 3600.0) near_clouds.push_back(&c);
  }
  auto t_sub = Clock::now();
  const dtm::VoxelDtm target =
      build_target(ctx, dominant_mesh(rr), bounding_box(pts, 3.0), near_clouds);
  ctx.stage("registration_target", t_sub);
  if (target.size() < 100 || pts.size() < 100) {
    rep.j = failed_scan(scan, inst,
                        fmt::format("degenerate: {} projected returns, {} DTM voxels under them",
                                    pts.size(), target.size()),
                        counts);
    return rep;
  }
  const registration::PlaneTarget plane(target);
  t_sub = Clock::now();
  const registration::OutlierResult outl = registration::remove_outliers(pts, plane);
  ctx.stage("outliers", t_sub);
  std::vector<std::size_t> kept;  // indices into onmodel
  std::vector<Eigen::Vector3d> kept_pts;
  for (std::size_t i = 0; i < onmodel.size(); ++i) {
    if (outl.status[i] == ShotStatus::kValid) {
      kept.push_back(i);
      kept_pts.push_back(pts[i]);
    } else {
      counts.reject(outl.status[i]);
    }
  }
  t_sub = Clock::now();
  // A flash scan is a narrow strip of metre-noise points: its rotation about the strip is weakly
  // constrained and the ICP may creep along it; 30 searches bound the cost, and the result says
  // whether it converged and which directions are weak.
  registration::IcpOptions icp_options;
  icp_options.max_iterations = 30;
  const std::size_t icp_stride =
      std::max<std::size_t>(1, (kept_pts.size() + ctx.options.max_flash_icp_points - 1) /
                                   ctx.options.max_flash_icp_points);
  std::vector<Eigen::Vector3d> icp_pts;
  for (std::size_t i = 0; i < kept_pts.size(); i += icp_stride) icp_pts.push_back(kept_pts[i]);
  registration::IcpResult icp =
      registration::align(icp_pts, plane, Eigen::Isometry3d::Identity(), icp_options);
  ctx.stage("icp", t_sub);
  std::vector<Eigen::Vector3d> moved(kept_pts.size());
  for (std::size_t i = 0; i < kept_pts.size(); ++i) moved[i] = icp.T_target_from_scan * kept_pts[i];
  const std::vector<double> p2p = registration::point_to_plane_distances(moved, plane);
  ctx.stage("registration", t0);

  // Range bias, boresight and the jump size: grouped robust GLS on the line-of-sight
  // residuals, a jump parameter on the detected jump frames (their frame-common jitter is
  // modelled like every frame's); outer passes re-trace with the updated boresight (the model
  // is nonlinear).
  t0 = Clock::now();
  registration::GroupedLsqResult fit;
  std::vector<double> prefit_pixel(valid.size(), kNaN), postfit_pixel(valid.size(), kNaN);
  std::vector<std::size_t> gls_rows;  // indices into valid
  for (std::size_t i : kept) {
    const std::size_t k = onmodel[i];
    prefit_pixel[k] = rp[k] - rr[k].range_m;
    gls_rows.push_back(k);
  }
  // Clock drift (eqs. 8-9): delta_clock = RTLT (b + a (2u + RTLT)), u = t_e - t_ref, so
  // d rho / d b = c/2 RTLT and d rho / d a = c/2 RTLT (2u + RTLT): a range scale, told from
  // the bias only by the spread of ranges over the scan (hence only when asked).
  bool clock_b = ctx.options.estimate_clock != "none";
  bool clock_a = ctx.options.estimate_clock == "quadratic";
  const Eigen::Index i_jump = 3;
  const Eigen::Index i_cb = have_jumps ? 4 : 3;
  const Eigen::Index i_ca = i_cb + (clock_b ? 1 : 0);
  Eigen::Index np = i_ca + (clock_a ? 1 : 0);
  std::string clock_note;
  // The clock columns in units that make them O(1) like the bias column (a range of ~700 m and
  // u of hundreds of seconds would otherwise look degenerate to the solver's eigenvalue test).
  double scale_b = 1.0, scale_a = 1.0;
  if (clock_b) {
    double sum = 0.0, umax = 0.0;
    std::size_t n = 0;
    for (std::size_t k : gls_rows) {
      if (rr[k].status != ShotStatus::kValid) continue;
      sum += rr[k].range_m;
      umax = std::max(umax, std::abs(2.0 * (tp[k] - geom0.clock.t_ref_s)));
      ++n;
    }
    scale_b = n > 0 && sum > 0.0 ? sum / n : 1.0;
    scale_a = scale_b * std::max(1.0, umax);
  }
  // Pass 0 linearises about the a-priori geometry; pass 1 about the updated boresight (the
  // bias enters linearly, so it stays at its a-priori value in the re-trace).
  lidar::InstrumentGeometry g = geom0;
  const int kMaxPasses = 5;
  for (int pass = 0; pass < kMaxPasses; ++pass) {
    registration::GroupedLsqProblem prob;
    prob.J.resize(static_cast<Eigen::Index>(gls_rows.size()), np);
    prob.r.resize(static_cast<Eigen::Index>(gls_rows.size()));
    prob.group.resize(gls_rows.size());
    prob.noise_class.resize(gls_rows.size());
    prob.parameter_names = {"range_bias", "boresight_dx", "boresight_dy"};
    if (have_jumps) prob.parameter_names.push_back("range_jump");
    if (clock_b) prob.parameter_names.push_back("clock_b");
    if (clock_a) prob.parameter_names.push_back("clock_a");
    std::size_t row = 0;
    std::vector<std::size_t> rows_ok;
    for (std::size_t k : gls_rows) {
      if (rr[k].status != ShotStatus::kValid || !std::isfinite(rr[k].d_range_d_dx_m_per_rad) ||
          !std::isfinite(rr[k].d_range_d_dy_m_per_rad)) {
        continue;
      }
      const auto ri = static_cast<Eigen::Index>(row);
      prob.J(ri, 0) = 1.0;
      prob.J(ri, 1) = rr[k].d_range_d_dx_m_per_rad;
      prob.J(ri, 2) = rr[k].d_range_d_dy_m_per_rad;
      if (have_jumps) prob.J(ri, i_jump) = is_jump[shots.index[valid[k]]] ? 1.0 : 0.0;
      const double rtlt = rr[k].tau_down_s + rr[k].tau_up_s;
      if (clock_b) prob.J(ri, i_cb) = 0.5 * lidar::kSpeedOfLight_m_s * rtlt / scale_b;
      if (clock_a) {
        const double u = tp[k] - geom0.clock.t_ref_s;
        prob.J(ri, i_ca) = 0.5 * lidar::kSpeedOfLight_m_s * rtlt * (2.0 * u + rtlt) / scale_a;
      }
      prob.r[ri] = rp_fit[k] - rr[k].range_m;
      prob.group[row] = static_cast<int>(shots.index[valid[k]]);
      prob.noise_class[row] = intensity_class(shots.intensity_dn[valid[k]]);
      rows_ok.push_back(k);
      ++row;
    }
    prob.J.conservativeResize(static_cast<Eigen::Index>(row), np);
    prob.r.conservativeResize(static_cast<Eigen::Index>(row));
    prob.group.resize(row);
    prob.noise_class.resize(row);
    // The flash returns short of the surface are a one-sided population (SPEC section 8):
    // fitted as a mixture component, so that they do not pull the bias toward the spacecraft.
    registration::GroupedLsqOptions lsq_options;
    lsq_options.near_side_outliers = true;
    fit = registration::solve_grouped_lsq(prob, lsq_options);
    if (fit.status == registration::LsqStatus::kDegenerate && (clock_b || clock_a) &&
        clock_note.empty()) {
      // The drift is a range scale: over one scan's few metres of range spread it is usually
      // inseparable from the bias. Said in the report, and the scan calibrated without it.
      clock_note = "not estimable from this scan: " + fit.message;
      clock_b = clock_a = false;
      np = have_jumps ? 4 : 3;
      pass = -1;  // start again without the clock columns
      continue;
    }
    if (fit.status == registration::LsqStatus::kDegenerate ||
        fit.status == registration::LsqStatus::kTooFewObservations) {
      break;
    }
    geom.range_bias_m = g.range_bias_m + fit.x[0];
    geom.boresight_rad = g.boresight_rad + fit.x.segment<2>(1);
    for (std::size_t r = 0; r < rows_ok.size(); ++r) {
      postfit_pixel[rows_ok[r]] = fit.postfit_m[static_cast<Eigen::Index>(r)];
    }
    // Converged when the boresight step is below 0.02 mdeg (a tenth of a typical sigma).
    if (fit.x.segment<2>(1).norm() * kRadToMdeg < 0.02) break;
    if (pass + 1 < kMaxPasses) {
      g.boresight_rad = geom.boresight_rad;
      std::vector<double> ts, guess;
      std::vector<Eigen::Vector3d> ls;
      for (std::size_t k : gls_rows) {
        ts.push_back(tp[k]);
        ls.push_back(lp[k]);
        guess.push_back(rr[k].range_m);
      }
      const auto rr2 = lidar::compute_ranges(world_c, g, *ctx.scene, ts, ls, guess, ctx.model);
      for (std::size_t r = 0; r < gls_rows.size(); ++r) rr[gls_rows[r]] = rr2[r];
    }
  }
  ctx.stage("estimation", t0);
  const bool fit_ok = fit.status == registration::LsqStatus::kConverged ||
                      fit.status == registration::LsqStatus::kMaxIterations;
  counts.n_used = fit_ok ? fit.num_used : 0;
  // The jump size: the telemetry's estimate plus the fit's refinement on the pixels; the
  // telemetry's alone when the fit failed.
  double jump_size_m = have_jumps ? jumps.size_m : kNaN;
  double jump_sigma_m = have_jumps ? jumps.size_sigma_m : kNaN;
  if (have_jumps && fit_ok && fit.x.size() == np && std::isfinite(fit.covariance(i_jump, i_jump))) {
    jump_size_m = jump0_m + fit.x[i_jump];
    jump_sigma_m = std::sqrt(fit.covariance(i_jump, i_jump));
  }
  // The clock: the campaign's terms plus the fit's increments (the model is linear in them, so
  // the outer passes, which keep the a-priori clock, need no update).
  json clock_json = {{"estimated", clock_b ? ctx.options.estimate_clock : std::string("none")},
                     {"asked", ctx.options.estimate_clock},
                     {"message", clock_note.empty() ? json(nullptr) : json(clock_note)},
                     {"a", geom0.clock.a},
                     {"b", geom0.clock.b},
                     {"c", geom0.clock.c},
                     {"t_ref", geom0.clock.t_ref_s},
                     {"a_sigma", nullptr},
                     {"b_sigma", nullptr}};
  if (fit_ok && fit.x.size() == np) {
    if (clock_b) {
      clock_json["b"] = geom0.clock.b + fit.x[i_cb] / scale_b;
      clock_json["b_sigma"] = num(std::sqrt(fit.covariance(i_cb, i_cb)) / scale_b);
    }
    if (clock_a) {
      clock_json["a"] = geom0.clock.a + fit.x[i_ca] / scale_a;
      clock_json["a_sigma"] = num(std::sqrt(fit.covariance(i_ca, i_ca)) / scale_a);
    }
  }
  // n_used + rejected == n_shots: pixels kept but not in the fit (no partial) are counted too.
  {
    std::size_t rejected_total = 0;
    for (const auto& [k, v] : counts.rejected) rejected_total += v;
    if (counts.n_used + rejected_total < counts.n_shots && fit_ok) {
      counts.rejected["no_partial"] += counts.n_shots - counts.n_used - rejected_total;
    }
  }

  double range_min = 1e300, range_max = -1e300, range_sum = 0;
  std::size_t range_n = 0;
  for (std::size_t f = 0; f < nf; ++f) {
    if (rr_tel[f].status == ShotStatus::kValid) {
      range_min = std::min(range_min, rr_tel[f].range_m);
      range_max = std::max(range_max, rr_tel[f].range_m);
      range_sum += rr_tel[f].range_m;
      ++range_n;
    }
  }
  const double mean_range = range_n ? range_sum / range_n : kNaN;
  const double bias = fit_ok ? geom.range_bias_m : kNaN;
  const double bias_sigma = fit_ok ? std::sqrt(fit.covariance(0, 0)) : kNaN;
  const Eigen::Vector2d bore_mdeg =
      fit_ok ? Eigen::Vector2d(geom.boresight_rad * kRadToMdeg) : Eigen::Vector2d(kNaN, kNaN);
  const Eigen::Vector2d bore_sigma_mdeg =
      fit_ok ? Eigen::Vector2d(std::sqrt(fit.covariance(1, 1)) * kRadToMdeg,
                               std::sqrt(fit.covariance(2, 2)) * kRadToMdeg)
             : Eigen::Vector2d(kNaN, kNaN);
  const auto req = registration::check_requirement(bias, prec.sd_m, mean_range, inst.requirement);

  // Residuals against intensity and range (post-fit pixel residuals: the noise, not the bias).
  std::vector<double> xi, xr, yres;
  for (std::size_t k = 0; k < valid.size(); ++k) {
    if (!std::isfinite(postfit_pixel[k])) continue;
    xi.push_back(shots.intensity_dn[valid[k]]);
    xr.push_back(rr[k].range_m);
    yres.push_back(postfit_pixel[k]);
  }
  std::vector<double> int_edges;
  for (double e = 0; e <= 1500; e += 100) int_edges.push_back(e);
  const auto int_bins = registration::binned_stats(xi, yres, int_edges);
  std::vector<double> range_edges;
  if (range_n) {
    for (double e = std::floor(range_min / 5) * 5; e <= range_max + 5; e += 5)
      range_edges.push_back(e);
  }
  const auto range_bins = registration::binned_stats(xr, yres, range_edges);

  // Outputs.
  t0 = Clock::now();
  const std::string dir = scan_dir(ctx, scan.id);
  json tables = json::object();
  write_csv(dir + "/prefit.csv", "t_tdb_s,frame,range_m,residual_m,intensity_dn,jump", nf,
            [&](fmt::memory_buffer& o, std::size_t f) {
              csv_append(o, "{:.16g},{},{:.10g},{:.10g},{:.10g},{}", tf[f], f, channel[f],
                         tel_resid[f], static_cast<double>(tel_intensity[f]), int(is_jump[f]));
            });
  tables["prefit"] = "prefit.csv";
  std::vector<ShotStatus> pixel_status(valid.size(), ShotStatus::kValid);
  for (std::size_t k = 0; k < valid.size(); ++k) {
    if (rr[k].status != ShotStatus::kValid) pixel_status[k] = rr[k].status;
  }
  for (std::size_t i = 0; i < onmodel.size(); ++i) pixel_status[onmodel[i]] = outl.status[i];
  write_csv(dir + "/pixels.csv",
            "t_tdb_s,frame,row,col,range_m,intensity_dn,prefit_residual_m,postfit_residual_m,"
            "jump,status",
            valid.size(), [&](fmt::memory_buffer& o, std::size_t k) {
              const std::size_t i = valid[k];
              const std::uint32_t f = shots.index[i];
              csv_append(o, "{:.16g},{},{},{},{:.10g},{:.10g},{:.10g},{:.10g},{},{}", tp[k], f,
                         shots.pixel[i] / frames.width, shots.pixel[i] % frames.width, rp[k],
                         static_cast<double>(shots.intensity_dn[i]), prefit_pixel[k],
                         postfit_pixel[k], int(is_jump[f]),
                         lidar::shot_status_name(pixel_status[k]));
            });
  tables["pixels"] = "pixels.csv";
  write_registered(dir, moved, p2p, *ctx.scene, &tables);
  write_bins_csv(dir + "/intensity_bins.csv", int_bins);
  write_bins_csv(dir + "/range_bins.csv", range_bins);
  tables["intensity_bins"] = "intensity_bins.csv";
  tables["range_bins"] = "range_bins.csv";
  ctx.stage("outputs", t0);

  json j;
  j["id"] = scan.id;
  j["instrument"] = inst.name;
  j["kind"] = "flash";
  j["status"] = fit_ok ? "ok" : "failed";
  if (!fit_ok) j["reason"] = "calibration fit: " + fit.message;
  j["n_shots"] = counts.n_shots;
  j["n_used"] = counts.n_used;
  j["rejected"] = counts.to_json();
  j["range_to_surface_m"] = {{"min", num(range_n ? range_min : kNaN)},
                             {"max", num(range_n ? range_max : kNaN)},
                             {"mean", num(mean_range)}};
  j["prefit"] = {{"mean_m", num(prefit.mean)},
                 {"sd_m", num(prefit.sd)},
                 {"n", prefit.n},
                 {"channel", telemetry_note}};
  j["precision"] = {{"sg_sd_m", num(prec.sd_m)},
                    {"sg_window", prec.window ? prec.window : 51},
                    {"sg_order", prec.order ? prec.order : 3},
                    {"n", prec.n},
                    {"message", prec.message}};
  j["registration"] = registration_json(icp);
  j["calibration"] = {
      {"range_bias_m", num(bias)},
      {"range_bias_sigma_m", num(bias_sigma)},
      {"boresight_mdeg", {num(bore_mdeg.x()), num(bore_mdeg.y())}},
      {"boresight_sigma_mdeg", {num(bore_sigma_mdeg.x()), num(bore_sigma_mdeg.y())}},
      {"frame_jitter_sd_m", num(fit.sigma_group_m)},
      {"outlier_fraction", num(fit.outlier_fraction)},
      {"outlier_mean_m", num(fit.outlier_mean_m)},
      {"fit", fit.message},
      {"clock", clock_json},
      {"trajectory_from", bracket}};
  json jf = json::array();
  for (std::size_t f : jumps.frames) jf.push_back(f);
  j["range_jumps"] = {{"count", jumps.count},
                      {"fraction", num(jumps.fraction)},
                      {"size_m", num(jumps.count ? jump_size_m : kNaN)},
                      {"size_sigma_m", num(jumps.count ? jump_sigma_m : kNaN)},
                      {"telemetry_size_m", num(jumps.count ? jumps.size_m : kNaN)},
                      {"telemetry_size_sigma_m", num(jumps.count ? jumps.size_sigma_m : kNaN)},
                      {"frames", jf},
                      {"message", jumps.message}};
  j["requirement"] = {{"limit_3sigma_m", num(req.limit_3sigma_m)},
                      {"mean_error_ok", req.mean_error_ok},
                      {"variation_ok", req.variation_ok}};
  j["residuals_vs_intensity"] = bins_json(int_bins);
  j["residuals_vs_range"] = bins_json(range_bins);
  j["t_start_tdb_s"] = t_begin;
  j["t_end_tdb_s"] = t_end;
  j["utc_start"] = lidar::format_utc(lidar::tdb_s_to_utc(t_begin), 3);
  j["n_frames"] = nf;
  j["tables"] = tables;
  rep.j = j;
  rep.ok = fit_ok;
  rep.bias_m = bias;
  rep.bias_sigma_m = bias_sigma;
  rep.boresight_mdeg = bore_mdeg;
  rep.boresight_sigma_mdeg = bore_sigma_mdeg;
  rep.sg_sd_m = prec.sd_m;
  rep.jump_count = jumps.count;
  rep.jump_size_m = jump_size_m;
  rep.jump_size_sigma_m = jump_sigma_m;
  rep.summary_line = fmt::format(
      "{:<10} {:<7} {:<6} bias {:+.3f} +- {:.3f} m  boresight [{:+.2f} {:+.2f}] +- [{:.2f} {:.2f}] "
      "mdeg  sg_sd {:.3f} m  jumps {}",
      scan.id, inst.name, fit_ok ? "ok" : "FAILED", bias, bias_sigma, bore_mdeg.x(), bore_mdeg.y(),
      bore_sigma_mdeg.x(), bore_sigma_mdeg.y(), prec.sd_m, jumps.count);
  return rep;
}

std::string html_escape(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '<':
        o += "&lt;";
        break;
      case '>':
        o += "&gt;";
        break;
      case '&':
        o += "&amp;";
        break;
      default:
        o += c;
    }
  }
  return o;
}

// When the figures cannot be made (no Python with matplotlib), report.html still exists: the
// summary as tables, and a line saying why the figures are missing.
void write_fallback_html(const std::string& path, const json& report, const std::string& why) {
  lidar::write_file_atomically(path, [&](std::ostream& o) {
    o << "<!DOCTYPE html><html><head><meta charset='utf-8'><title>xcal report "
      << html_escape(report.value("campaign", "")) << "</title></head><body>";
    o << "<h1>xcal calibration report: " << html_escape(report.value("campaign", "")) << "</h1>";
    o << "<p><b>Figures missing:</b> " << html_escape(why) << "</p><table border=1>";
    o << "<tr><th>scan</th><th>instrument</th><th>status</th><th>bias m</th><th>boresight "
         "mdeg</th><th>sg_sd m</th></tr>";
    for (const auto& s : report["scans"]) {
      o << "<tr><td>" << html_escape(s.value("id", "")) << "</td><td>"
        << html_escape(s.value("instrument", "")) << "</td><td>"
        << html_escape(s.value("status", "")) << "</td><td>"
        << s["calibration"]["range_bias_m"].dump() << "</td><td>"
        << s["calibration"]["boresight_mdeg"].dump() << "</td><td>"
        << s["precision"]["sg_sd_m"].dump() << "</td></tr>";
    }
    o << "</table></body></html>\n";
  });
}

}  // namespace

std::vector<std::string> RunOptions::validate() const {
  std::vector<std::string> errors;
  if (campaign_path.empty()) errors.push_back("campaign_path is empty: name a campaign.toml");
  if (out_dir.empty()) errors.push_back("out_dir is empty: name an output folder");
  if (threads < 0) errors.push_back("threads = " + std::to_string(threads) + ": must be >= 0");
  if (max_ola_fit_shots < 100) {
    errors.push_back("max_ola_fit_shots = " + std::to_string(max_ola_fit_shots) +
                     ": must be >= 100");
  }
  if (max_ola_precision_shots < 1000) {
    errors.push_back("max_ola_precision_shots = " + std::to_string(max_ola_precision_shots) +
                     ": must be >= 1000");
  }
  if (estimate_clock != "none" && estimate_clock != "linear" && estimate_clock != "quadratic") {
    errors.push_back("estimate_clock = '" + estimate_clock +
                     "': must be one of none, linear, quadratic");
  }
  if (max_flash_icp_points < 1000) {
    errors.push_back("max_flash_icp_points = " + std::to_string(max_flash_icp_points) +
                     ": must be >= 1000");
  }
  for (auto& e : decoder.validate()) errors.push_back(std::move(e));
  return errors;
}

RunSummary run_campaign(const RunOptions& options) {
  const auto errors = options.validate();
  if (!errors.empty()) {
    std::string all;
    for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
    throw std::invalid_argument("run options: " + all);
  }
  const auto t_run = Clock::now();
  std::unique_ptr<tbb::global_control> threads;
  if (options.threads > 0) {
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                    static_cast<std::size_t>(options.threads));
  }
  RunSummary summary;
  std::map<std::string, double> stages;
  Context ctx;
  ctx.options = options;
  ctx.progress.on = options.progress && ::isatty(2);
  ctx.stages = &stages;

  auto t0 = Clock::now();
  const lidar::Campaign campaign = lidar::load_campaign(options.campaign_path);
  const lidar::World world = lidar::load_world(campaign);
  stages["campaign"] = seconds_since(t0);
  t0 = Clock::now();
  std::vector<dtm::TriangleMesh> meshes;
  for (const auto& d : campaign.body.dtms) {
    ctx.progress.say("reading " + d.path);
    meshes.push_back(dtm::read_mesh(d.path, d.units_to_m));
  }
  const dtm::RayScene scene(std::move(meshes));
  stages["dtm"] = seconds_since(t0);
  ctx.campaign = &campaign;
  ctx.world = &world;
  ctx.scene = &scene;

  fs::create_directories(options.out_dir + "/scans");
  std::vector<TrajectoryAnchor> anchors;
  std::vector<OlaCloud> clouds;
  std::vector<ScanReport> reports(campaign.scans.size());
  // OLA first (reference, trajectory), then the flash scans, which use every OLA scan's cloud
  // and trajectory correction. Within a pass the scans are independent and run concurrently
  // (a scan has long serial stretches: table building, CSV writing, the trajectory fit), each
  // isolated so that a thread waiting inside one scan's parallel loops does not start another
  // scan (at most one scan per thread in memory). Each scan writes only its own outcome; the
  // outcomes are merged in the campaign's scan order, so nothing depends on which finished first
  // or on the thread count.
  struct ScanOutcome {
    std::vector<TrajectoryAnchor> anchors;
    std::vector<OlaCloud> clouds;
    std::vector<std::string> warnings, errors;
    int exit_status = 0;
  };
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<std::size_t> todo;
    for (std::size_t s = 0; s < campaign.scans.size(); ++s) {
      const bool scanning = campaign.instrument(campaign.scans[s].instrument).kind ==
                            lidar::InstrumentKind::kScanning;
      if ((pass == 0) == scanning) todo.push_back(s);
    }
    std::vector<ScanOutcome> outcomes(todo.size());
    auto process = [&](std::size_t i) {
      const std::size_t s = todo[i];
      const auto& scan = campaign.scans[s];
      const auto& inst = campaign.instrument(scan.instrument);
      ScanOutcome& out = outcomes[i];
      ctx.progress.say(fmt::format("scan {} ({}/{})", scan.id, s + 1, campaign.scans.size()));
      try {
        reports[s] =
            pass == 0 ? process_scanning(ctx, scan, inst, &out.anchors, &out.clouds, &out.warnings)
                      : process_flash(ctx, scan, inst, anchors, clouds, &out.warnings);
      } catch (const lidar::InputError& e) {
        out.errors.push_back(e.what());
        out.exit_status = 2;
        reports[s].j = failed_scan(scan, inst, std::string("bad input: ") + e.what());
        reports[s].instrument = inst.name;
      } catch (const std::exception& e) {
        out.errors.push_back(scan.id + ": internal failure: " + e.what());
        out.exit_status = 1;
        reports[s].j = failed_scan(scan, inst, std::string("internal failure: ") + e.what());
        reports[s].instrument = inst.name;
      }
      if (reports[s].summary_line.empty()) {
        reports[s].summary_line = fmt::format("{:<10} {:<7} FAILED {}", scan.id, inst.name,
                                              reports[s].j.value("reason", ""));
      }
    };
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, todo.size(), 1),
        [&](const tbb::blocked_range<std::size_t>& range) {
          for (std::size_t i = range.begin(); i != range.end(); ++i)
            tbb::this_task_arena::isolate([&] { process(i); });
        },
        tbb::simple_partitioner());
    for (auto& out : outcomes) {
      for (auto& a : out.anchors) anchors.push_back(std::move(a));
      for (auto& c : out.clouds) clouds.push_back(std::move(c));
      for (auto& w : out.warnings) summary.warnings.push_back(std::move(w));
      for (auto& e : out.errors) summary.errors.push_back(std::move(e));
      if (out.exit_status == 2) summary.exit_status = 2;
      if (out.exit_status == 1 && summary.exit_status == 0) summary.exit_status = 1;
    }
    std::sort(
        anchors.begin(), anchors.end(),
        [](const TrajectoryAnchor& a, const TrajectoryAnchor& b) { return a.t_mid_s < b.t_mid_s; });
  }

  // Per instrument: the combination over its scans.
  json instruments = json::array();
  std::vector<std::string> inst_lines;
  for (const auto& inst : campaign.instruments) {
    json ji;
    ji["name"] = inst.name;
    ji["kind"] = inst.kind == lidar::InstrumentKind::kFlash ? "flash" : "scanning";
    std::vector<double> b, bs, dx, dxs, dy, dys, sg, jsize, jsig;
    std::size_t jumps = 0, nscans = 0;
    for (const auto& r : reports) {
      if (r.instrument != inst.name) continue;
      ++nscans;
      if (!r.ok) continue;
      b.push_back(r.bias_m);
      bs.push_back(r.bias_sigma_m);
      dx.push_back(r.boresight_mdeg.x());
      dxs.push_back(r.boresight_sigma_mdeg.x());
      dy.push_back(r.boresight_mdeg.y());
      dys.push_back(r.boresight_sigma_mdeg.y());
      if (std::isfinite(r.sg_sd_m)) sg.push_back(r.sg_sd_m);
      jumps += r.jump_count;
      if (r.jump_count > 0 && std::isfinite(r.jump_size_m)) {
        jsize.push_back(r.jump_size_m);
        jsig.push_back(std::max(1e-6, r.jump_size_sigma_m));
      }
    }
    if (inst.kind == lidar::InstrumentKind::kScanning) {
      ji["range_bias_m"] = inst.range_bias_m;
      ji["range_bias_sigma_m"] = 0.0;
      ji["boresight_mdeg"] = {inst.boresight_mdeg.x(), inst.boresight_mdeg.y()};
      ji["boresight_sigma_mdeg"] = {0.0, 0.0};
      ji["reference"] = true;
    } else if (!b.empty()) {
      const auto cb = registration::combine_estimates(b, bs);
      const auto cx = registration::combine_estimates(dx, dxs);
      const auto cy = registration::combine_estimates(dy, dys);
      ji["range_bias_m"] = num(cb.value);
      ji["range_bias_sigma_m"] = num(cb.sigma);
      ji["boresight_mdeg"] = {num(cx.value), num(cy.value)};
      ji["boresight_sigma_mdeg"] = {num(cx.sigma), num(cy.sigma)};
      ji["chi2_per_dof"] = {num(cb.chi2_per_dof), num(cx.chi2_per_dof), num(cy.chi2_per_dof)};
    } else {
      ji["range_bias_m"] = nullptr;
      ji["range_bias_sigma_m"] = nullptr;
      ji["boresight_mdeg"] = {nullptr, nullptr};
      ji["boresight_sigma_mdeg"] = {nullptr, nullptr};
    }
    ji["sg_sd_m_max"] = sg.empty() ? json(nullptr) : json(*std::max_element(sg.begin(), sg.end()));
    registration::WeightedMean cj;
    if (!jsize.empty()) cj = registration::combine_estimates(jsize, jsig);
    ji["range_jumps"] = {
        {"count", jumps}, {"size_m", num(cj.value)}, {"size_sigma_m", num(cj.sigma)}};
    ji["n_scans"] = nscans;
    ji["n_scans_ok"] = b.size();
    instruments.push_back(ji);
    inst_lines.push_back(fmt::format("{:<7} bias {} m  boresight {} mdeg  sg_sd_max {} m  jumps {}",
                                     inst.name, ji["range_bias_m"].dump(),
                                     ji["boresight_mdeg"].dump(), ji["sg_sd_m_max"].dump(), jumps));
  }

  json report;
  report["format"] = "xcal-report";
  report["version"] = 1;
  report["xcal_version"] = XCAL_VERSION;
  report["campaign"] = campaign.name;
  report["campaign_path"] = fs::absolute(options.campaign_path).string();
  report["body"] = campaign.body.name;
  report["scans"] = json::array();
  for (const auto& r : reports) report["scans"].push_back(r.j);
  report["instruments"] = instruments;
  report["warnings"] = summary.warnings;
  report["errors"] = summary.errors;
  report["model"] = {{"aberration", "relativistic"}, {"tolerance_s", ctx.model.tolerance_s}};

  if (!options.truth_path.empty()) {
    std::ifstream in(options.truth_path);
    if (!in) throw lidar::InputError(options.truth_path, "", "cannot open the truth file");
    json truth;
    try {
      truth = json::parse(in);
    } catch (const std::exception& e) {
      throw lidar::InputError(options.truth_path, "", std::string("not JSON: ") + e.what());
    }
    json cmp = json::object();
    for (const auto& ji : instruments) {
      const std::string name = ji["name"];
      if (!truth.contains("instruments") || !truth["instruments"].contains(name)) continue;
      const json& ti = truth["instruments"][name];
      json c;
      c["range_bias_m"] = {{"estimate", ji["range_bias_m"]},
                           {"truth", ti.value("range_bias_m", 0.0)}};
      if (ji["range_bias_m"].is_number()) {
        c["range_bias_m"]["error"] =
            ji["range_bias_m"].get<double>() - ti.value("range_bias_m", 0.0);
      }
      if (ti.contains("boresight_mdeg")) {
        c["boresight_mdeg"] = {{"estimate", ji["boresight_mdeg"]}, {"truth", ti["boresight_mdeg"]}};
        if (ji["boresight_mdeg"][0].is_number()) {
          c["boresight_mdeg"]["error"] = {
              ji["boresight_mdeg"][0].get<double>() - ti["boresight_mdeg"][0].get<double>(),
              ji["boresight_mdeg"][1].get<double>() - ti["boresight_mdeg"][1].get<double>()};
        }
      }
      cmp[name] = c;
    }
    json scans_cmp = json::object();
    if (truth.contains("scans")) {
      for (const auto& s : report["scans"]) {
        const std::string id = s["id"];
        if (!truth["scans"].contains(id)) continue;
        scans_cmp[id] = {{"noise_sd_m", truth["scans"][id].value("noise_sd_m", kNaN)},
                         {"sg_sd_m", s["precision"]["sg_sd_m"]}};
      }
    }
    report["truth_comparison"] = {{"instruments", cmp}, {"scans", scans_cmp}};
  }

  stages["total_before_report"] = seconds_since(t_run);
  report["stages_s"] = stages;
  summary.report_json = options.out_dir + "/report.json";
  lidar::write_file_atomically(summary.report_json,
                               [&](std::ostream& o) { o << report.dump(2) << "\n"; });

  // report.html: figures by scripts/report.py (Debian's Python with matplotlib).
  summary.report_html = options.out_dir + "/report.html";
  t0 = Clock::now();
  std::string why;
  if (options.figures) {
    const char* env = std::getenv("XCAL_SCRIPTS_DIR");
    const std::string script = std::string(env ? env : XCAL_SCRIPTS_DIR) + "/report.py";
    const std::string python = "/usr/bin/python3";
    if (!fs::exists(script)) {
      why = "the plotting script " + script + " is missing";
    } else if (!fs::exists(python)) {
      why = python + " is missing (install python3-matplotlib)";
    } else {
      ctx.progress.say("figures and report.html");
      const std::string cmd = "'" + python + "' '" + script + "' '" + options.out_dir + "'" +
                              " > '" + options.out_dir + "/report_log.txt' 2>&1";
      const int rc = std::system(cmd.c_str());
      if (rc != 0 || !fs::exists(summary.report_html)) {
        why = "scripts/report.py failed (see report_log.txt in the output folder)";
      }
    }
  } else {
    why = "figures were switched off";
  }
  if (!why.empty()) {
    summary.warnings.push_back("report.html without figures: " + why);
    write_fallback_html(summary.report_html, report, why);
  }
  stages["report"] = seconds_since(t0);

  std::ostringstream table;
  table << "scan       instr.  status\n";
  for (const auto& r : reports) table << r.summary_line << "\n";
  table << "\n";
  for (const auto& l : inst_lines) table << l << "\n";
  table << fmt::format("\n{} scans in {:.1f} s\n", reports.size(), seconds_since(t_run));
  summary.summary_table = table.str();
  return summary;
}

}  // namespace xcal::pipelines
