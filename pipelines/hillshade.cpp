#include "pipelines/hillshade.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

#include "lidar/io_util.hpp"

namespace xcal::pipelines {

std::uint8_t hillshade_shade(double slope_east, double slope_north) {
  static const Eigen::Vector3d light = Eigen::Vector3d(-1, 1, std::sqrt(2.0)).normalized();
  const Eigen::Vector3d n = Eigen::Vector3d(-slope_east, -slope_north, 1.0).normalized();
  return static_cast<std::uint8_t>(std::clamp(255.0 * std::max(0.0, n.dot(light)), 0.0, 255.0));
}

void write_gray_png(const std::string& path, int width, int height, const std::uint8_t* pixels) {
  // cv::Mat over the caller's pixels: no copy (imwrite does not write through it).
  const cv::Mat img(height, width, CV_8U, const_cast<std::uint8_t*>(pixels));
  const std::string tmp = path.substr(0, path.size() - 4) + ".tmp.png";
  if (!cv::imwrite(tmp, img)) throw std::runtime_error("cannot write " + tmp);
  lidar::commit_temporary(tmp, path);
}

}  // namespace xcal::pipelines
