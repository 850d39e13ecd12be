#include "pipelines/limb_track.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <vector>

#include "lidar/io_util.hpp"
#include "pipelines/hillshade.hpp"

namespace xcal::pipelines {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
// The rays start this far beyond the largest vertex radius (a margin, not a physical length).
constexpr double kOutsideFactor = 1.5;

Eigen::Vector3d direction_of(double lon_rad, double lat_rad) {
  return {std::cos(lat_rad) * std::cos(lon_rad), std::cos(lat_rad) * std::sin(lon_rad),
          std::sin(lat_rad)};
}

double largest_radius_m(const dtm::RayScene& scene) {
  double r = 0.0;
  for (std::size_t m = 0; m < scene.num_meshes(); ++m) {
    for (const auto& v : scene.mesh(static_cast<int>(m)).vertices_m) r = std::max(r, v.norm());
  }
  return r;
}

}  // namespace

GlobalHillshade global_hillshade(const dtm::RayScene& scene, double cell_deg) {
  const int w = std::max(2, static_cast<int>(std::lround(360.0 / cell_deg)));
  const int h = std::max(2, static_cast<int>(std::lround(180.0 / cell_deg)));
  const double cell = 360.0 / w * kDeg;
  const double outside_m = kOutsideFactor * largest_radius_m(scene);
  std::vector<Eigen::Vector3d> origins, dirs;
  origins.reserve(static_cast<std::size_t>(w) * h);
  dirs.reserve(origins.capacity());
  for (int r = 0; r < h; ++r) {
    for (int c = 0; c < w; ++c) {
      const Eigen::Vector3d d = direction_of(-kPi + (c + 0.5) * cell, kPi / 2 - (r + 0.5) * cell);
      origins.push_back(outside_m * d);
      dirs.push_back(-d);
    }
  }
  std::vector<lidar::SurfaceHit> hits;
  std::vector<char> flags;
  scene.intersect_many(origins, dirs, &hits, &flags);
  cv::Mat radius(h, w, CV_64F, cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  double rmin = std::numeric_limits<double>::infinity();
  for (int i = 0; i < w * h; ++i) {
    if (!flags[static_cast<std::size_t>(i)]) continue;
    const double rad = outside_m - hits[static_cast<std::size_t>(i)].distance_m;
    radius.at<double>(i / w, i % w) = rad;
    rmin = std::min(rmin, rad);
  }
  if (!std::isfinite(rmin)) rmin = 0.0;
  for (int i = 0; i < w * h; ++i) {
    double& rad = radius.at<double>(i / w, i % w);
    if (!std::isfinite(rad)) rad = rmin;
  }
  // Slopes east and north in metres per metre (central differences; longitude wraps, the
  // poles' rows one-sided), then their shading.
  GlobalHillshade out;
  out.width = w;
  out.height = h;
  out.cell_deg = 360.0 / w;
  out.shade.resize(static_cast<std::size_t>(w) * h);
  for (int r = 0; r < h; ++r) {
    const double lat = kPi / 2 - (r + 0.5) * cell;
    const int rn = std::max(0, r - 1), rs = std::min(h - 1, r + 1);
    for (int c = 0; c < w; ++c) {
      const double rad = std::max(radius.at<double>(r, c), 1e-9);
      const double de_m = 2.0 * cell * rad * std::max(std::cos(lat), 1e-3);
      const double dn_m = (rs - rn) * cell * rad;
      const double ge =
          (radius.at<double>(r, (c + 1) % w) - radius.at<double>(r, (c + w - 1) % w)) / de_m;
      const double gn = (radius.at<double>(rn, c) - radius.at<double>(rs, c)) / dn_m;
      out.shade[static_cast<std::size_t>(r) * w + c] = hillshade_shade(ge, gn);
    }
  }
  return out;
}

void write_global_hillshade(const std::string& dir, const dtm::RayScene& scene, double cell_deg) {
  const GlobalHillshade g = global_hillshade(scene, cell_deg);
  write_gray_png(dir + "/limb_hillshade.png", g.width, g.height, g.shade.data());
  const nlohmann::json m = {{"lon_min_deg", -180.0},
                            {"lon_max_deg", 180.0},
                            {"lat_min_deg", -90.0},
                            {"lat_max_deg", 90.0},
                            {"cell_deg", g.cell_deg}};
  lidar::write_file_atomically(dir + "/limb_map.json", [&](std::ostream& o) { o << m.dump(2); });
}

}  // namespace xcal::pipelines
