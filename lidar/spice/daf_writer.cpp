// The layout read by lidar/spice/daf.cpp: file record, one summary record (record 2) and its
// name record (record 3), then the arrays' doubles from word 385 on, every directory of 100
// epochs that the SPK and CK type descriptions call for.
#include "lidar/spice/daf_writer.hpp"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/io_util.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr std::size_t kRecordBytes = 1024;
constexpr int kSummaryDoubles = 5;  // ND = 2 doubles + NI = 6 integers packed in 3
constexpr int kMaxArrays = (125 - 3) / kSummaryDoubles;
constexpr int kDirectoryStep = 100;
// The FTP validation string of DAF file records: the bytes a text-mode transfer would damage.
constexpr char kFtp[] = "FTPSTR:\r:\n:\r\n:\r\x00:\x81:\x10\xce:ENDFTP";

bool host_is_little() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

void put_i32(std::vector<unsigned char>* out, std::size_t at, std::int32_t v, bool big) {
  unsigned char b[4];
  std::memcpy(b, &v, 4);
  if (big == host_is_little()) std::reverse(b, b + 4);
  std::memcpy(&(*out)[at], b, 4);
}

void put_f64(std::vector<unsigned char>* out, std::size_t at, double v, bool big) {
  unsigned char b[8];
  std::memcpy(b, &v, 8);
  if (big == host_is_little()) std::reverse(b, b + 8);
  std::memcpy(&(*out)[at], b, 8);
}

void put_text(std::vector<unsigned char>* out, std::size_t at, const std::string& s,
              std::size_t width) {
  for (std::size_t k = 0; k < width; ++k) (*out)[at + k] = k < s.size() ? s[k] : ' ';
}

void append_directory(const std::vector<double>& epochs, std::vector<double>* data) {
  for (std::size_t k = kDirectoryStep; k < epochs.size(); k += kDirectoryStep)
    data->push_back(epochs[k - 1]);
}

DafArray discrete(int type, int target, int center, int frame, const std::vector<double>& epochs,
                  const std::vector<Eigen::Matrix<double, 6, 1>>& states, int trailer) {
  if (epochs.size() != states.size() || epochs.size() < 2) {
    throw std::invalid_argument("SPK type " + std::to_string(type) +
                                ": need as many states as epochs, at least 2");
  }
  DafArray a;
  a.d = {epochs.front(), epochs.back()};
  a.i = {target, center, frame, type};
  a.name = "xcal type " + std::to_string(type);
  for (const auto& s : states) a.data.insert(a.data.end(), s.data(), s.data() + 6);
  a.data.insert(a.data.end(), epochs.begin(), epochs.end());
  append_directory(epochs, &a.data);
  a.data.push_back(trailer);
  a.data.push_back(static_cast<double>(epochs.size()));
  return a;
}

}  // namespace

void write_daf(const std::string& path, const std::string& id_word,
               const std::vector<DafArray>& arrays, bool big, const std::string& internal_name) {
  if (arrays.size() > static_cast<std::size_t>(kMaxArrays)) {
    throw std::invalid_argument("write_daf: at most " + std::to_string(kMaxArrays) + " arrays");
  }
  std::size_t words = 0;
  for (const DafArray& a : arrays) words += a.data.size();
  const std::size_t first_word = 3 * 128 + 1;
  const std::size_t total_words = first_word - 1 + words;
  const std::size_t records = (total_words * 8 + kRecordBytes - 1) / kRecordBytes;
  std::vector<unsigned char> out(records * kRecordBytes, 0);
  put_text(&out, 0, id_word, 8);
  put_i32(&out, 8, 2, big);
  put_i32(&out, 12, 6, big);
  put_text(&out, 16, internal_name, 60);
  put_i32(&out, 76, 2, big);
  put_i32(&out, 80, 2, big);
  put_i32(&out, 84, static_cast<std::int32_t>(total_words + 1), big);
  put_text(&out, 88, big ? "BIG-IEEE" : "LTL-IEEE", 8);
  std::memcpy(&out[699], kFtp, sizeof kFtp - 1);
  const std::size_t summary = kRecordBytes, names = 2 * kRecordBytes;
  put_f64(&out, summary, 0.0, big);
  put_f64(&out, summary + 8, 0.0, big);
  put_f64(&out, summary + 16, static_cast<double>(arrays.size()), big);
  std::size_t word = first_word;
  for (std::size_t k = 0; k < arrays.size(); ++k) {
    const DafArray& a = arrays[k];
    const std::size_t at = summary + 24 + k * kSummaryDoubles * 8;
    put_f64(&out, at, a.d[0], big);
    put_f64(&out, at + 8, a.d[1], big);
    for (int j = 0; j < 4; ++j) put_i32(&out, at + 16 + 4 * j, a.i[j], big);
    put_i32(&out, at + 32, static_cast<std::int32_t>(word), big);
    put_i32(&out, at + 36, static_cast<std::int32_t>(word + a.data.size() - 1), big);
    put_text(&out, names + k * kSummaryDoubles * 8, a.name, kSummaryDoubles * 8);
    for (std::size_t j = 0; j < a.data.size(); ++j)
      put_f64(&out, (word - 1 + j) * 8, a.data[j], big);
    word += a.data.size();
  }
  write_file_atomically(
      path,
      [&](std::ostream& o) {
        o.write(reinterpret_cast<const char*>(out.data()),
                static_cast<std::streamsize>(out.size()));
      },
      /*binary=*/true);
}

DafArray spk_type13(int target, int center, int frame, const std::vector<double>& epochs,
                    const std::vector<Eigen::Matrix<double, 6, 1>>& states, int window) {
  return discrete(13, target, center, frame, epochs, states, window - 1);
}

DafArray spk_type9(int target, int center, int frame, const std::vector<double>& epochs,
                   const std::vector<Eigen::Matrix<double, 6, 1>>& states, int degree) {
  return discrete(9, target, center, frame, epochs, states, degree);
}

DafArray spk_type2(int target, int center, int frame, double init_et, double interval_s,
                   const std::vector<std::array<std::vector<double>, 3>>& coefficients) {
  if (coefficients.empty() || coefficients.front()[0].empty()) {
    throw std::invalid_argument("SPK type 2: no records");
  }
  const std::size_t n = coefficients.front()[0].size();
  DafArray a;
  a.d = {init_et, init_et + interval_s * static_cast<double>(coefficients.size())};
  a.i = {target, center, frame, 2};
  a.name = "xcal type 2";
  for (std::size_t k = 0; k < coefficients.size(); ++k) {
    a.data.push_back(init_et + (static_cast<double>(k) + 0.5) * interval_s);
    a.data.push_back(0.5 * interval_s);
    for (const auto& axis : coefficients[k]) {
      if (axis.size() != n) throw std::invalid_argument("SPK type 2: ragged coefficients");
      a.data.insert(a.data.end(), axis.begin(), axis.end());
    }
  }
  a.data.push_back(init_et);
  a.data.push_back(interval_s);
  a.data.push_back(static_cast<double>(2 + 3 * n));
  a.data.push_back(static_cast<double>(coefficients.size()));
  return a;
}

DafArray ck_type3(int instrument, int base_frame, const std::vector<double>& ticks,
                  const std::vector<Eigen::Vector4d>& quaternions,
                  const std::vector<Eigen::Vector3d>& av_rad_s,
                  const std::vector<double>& interval_starts) {
  if (ticks.size() != quaternions.size() || ticks.size() != av_rad_s.size() || ticks.empty() ||
      interval_starts.empty() || interval_starts.front() != ticks.front()) {
    throw std::invalid_argument("CK type 3: inconsistent records or interval starts");
  }
  DafArray a;
  a.d = {ticks.front(), ticks.back()};
  a.i = {instrument, base_frame, 3, 1};
  a.name = "xcal CK type 3";
  for (std::size_t k = 0; k < ticks.size(); ++k) {
    a.data.insert(a.data.end(), quaternions[k].data(), quaternions[k].data() + 4);
    a.data.insert(a.data.end(), av_rad_s[k].data(), av_rad_s[k].data() + 3);
  }
  a.data.insert(a.data.end(), ticks.begin(), ticks.end());
  append_directory(ticks, &a.data);
  a.data.insert(a.data.end(), interval_starts.begin(), interval_starts.end());
  append_directory(interval_starts, &a.data);
  a.data.push_back(static_cast<double>(interval_starts.size()));
  a.data.push_back(static_cast<double>(ticks.size()));
  return a;
}

}  // namespace xcal::lidar::spice
