// A small DAF writer: SPK segments of types 2, 9 and 13 and CK type 3 segments, in either byte
// order. For test and benchmark kernels now, and for `xcal simulate --spice` later.
#pragma once

#include <Eigen/Core>
#include <array>
#include <string>
#include <vector>

namespace xcal::lidar::spice {

/// One array of an ND = 2, NI = 6 DAF (SPK or CK): the summary's doubles and first four
/// integers (the writer fills in the two addresses), its name and its data.
struct DafArray {
  std::array<double, 2> d{};
  std::array<int, 4> i{};
  std::string name;
  std::vector<double> data;
};

/// Writes `arrays` as a DAF of kind `id_word` ("DAF/SPK" or "DAF/CK"). Throws
/// std::invalid_argument for more arrays than one summary record holds (24) and
/// lidar::InputError when the file cannot be written.
void write_daf(const std::string& path, const std::string& id_word,
               const std::vector<DafArray>& arrays, bool big_endian = false,
               const std::string& internal_name = "xcal");

/// SPK type 13 (Hermite, unequal steps): states (km, km/s) at increasing epochs (ET), window of
/// `window` states (2..28).
DafArray spk_type13(int target, int center, int frame, const std::vector<double>& epochs,
                    const std::vector<Eigen::Matrix<double, 6, 1>>& states, int window);
/// SPK type 9 (Lagrange, unequal steps), `degree` + 1 states per window.
DafArray spk_type9(int target, int center, int frame, const std::vector<double>& epochs,
                   const std::vector<Eigen::Matrix<double, 6, 1>>& states, int degree);
/// SPK type 2 (Chebyshev position): record k covers [init + k len, init + (k+1) len];
/// coefficients[k] holds x, y, z coefficient lists of one common length (km).
DafArray spk_type2(int target, int center, int frame, double init_et, double interval_s,
                   const std::vector<std::array<std::vector<double>, 3>>& coefficients);
/// CK type 3 with angular velocity: SPICE quaternions (w, x, y, z) of the C-matrix (base ->
/// instrument), av (rad/s, base coordinates) at increasing encoded SCLK times, and the times
/// at which interpolation intervals start (the first must be times.front()).
DafArray ck_type3(int instrument, int base_frame, const std::vector<double>& ticks,
                  const std::vector<Eigen::Vector4d>& quaternions,
                  const std::vector<Eigen::Vector3d>& av_rad_s,
                  const std::vector<double>& interval_starts);

}  // namespace xcal::lidar::spice
