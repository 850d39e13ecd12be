// libFuzzer target: bytes -> a DAF (first byte even: SPK/CK segments decoded and evaluated) or
// a DAS (first byte odd: DSK type 2 plates) -> lidar/spice readers. Only InputError may escape;
// plates must index existing vertices.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <vector>

#include "lidar/errors.hpp"
#include "lidar/spice/daf.hpp"
#include "lidar/spice/daf_writer.hpp"
#include "lidar/spice/dsk.hpp"
#include "pipelines/fuzz/fuzz_common.hpp"

namespace {

using namespace xcal::lidar;
using namespace xcal::lidar::spice;

// A tetrahedron as a little-endian DAS/DSK: file record, one directory record, one double and
// one integer cluster (the layout read by lidar/spice/dsk.cpp).
std::vector<unsigned char> tiny_dsk() {
  std::vector<unsigned char> b(4 * 1024, 0);
  auto put_i = [&](std::size_t at, std::int32_t v) { std::memcpy(&b[at], &v, 4); };
  auto put_d = [&](std::size_t at, double v) { std::memcpy(&b[at], &v, 8); };
  std::memcpy(&b[0], "DAS/DSK ", 8);
  std::memcpy(&b[84], "LTL-IEEE", 8);
  const std::vector<double> verts = {0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1};
  const std::vector<std::int32_t> plates = {1, 3, 2, 1, 2, 4, 2, 3, 4, 1, 4, 3};
  const int ndp = 24 + 10 + static_cast<int>(verts.size());
  const int nint_seg = 10 + static_cast<int>(plates.size());
  const int nint = 3 + 8 + nint_seg;
  // Directory (record 2): ranges then clusters: 1 double record, 1 integer record.
  const std::size_t dir = 1024;
  put_i(dir + 16, 1), put_i(dir + 20, ndp), put_i(dir + 24, 1), put_i(dir + 28, nint);
  put_i(dir + 32, 2), put_i(dir + 36, 1), put_i(dir + 40, 1);
  const std::size_t dp = 2048, ip = 3072;
  put_d(dp + 0, 1), put_d(dp + 8, 499), put_d(dp + 16, 2), put_d(dp + 24, 2), put_d(dp + 32, 10013);
  for (std::size_t k = 0; k < verts.size(); ++k) put_d(dp + 8 * (34 + k), verts[k]);
  put_i(ip, 1000000), put_i(ip + 4, 4), put_i(ip + 8, 4);
  const std::int32_t desc[8] = {-1, -1, 11, nint_seg, 0, ndp, 0, 0};
  for (int k = 0; k < 8; ++k) put_i(ip + 4 * (3 + k), desc[k]);
  const std::int32_t head[10] = {4, 4, 1, 1, 1, 1, 1, 1, 1, 0};
  for (int k = 0; k < 10; ++k) put_i(ip + 4 * (11 + k), head[k]);
  for (std::size_t k = 0; k < plates.size(); ++k) put_i(ip + 4 * (21 + k), plates[k]);
  return b;
}

void make_seeds(const std::string& dir) {
  const std::string& tmp = xcal::fuzz::scratch_dir();
  std::vector<double> epochs;
  std::vector<Eigen::Matrix<double, 6, 1>> states;
  for (int k = 0; k < 120; ++k) {
    epochs.push_back(10.0 * k + (k % 3));
    Eigen::Matrix<double, 6, 1> s;
    s << std::cos(0.01 * k), std::sin(0.01 * k), 0.1 * k, -0.001, 0.001, 0.01;
    states.push_back(s);
  }
  std::vector<std::array<std::vector<double>, 3>> cheb(
      2, {std::vector<double>{1, 2, 3}, {0, 1, 0}, {0, 0, 1}});
  std::vector<double> ticks;
  std::vector<Eigen::Vector4d> q;
  std::vector<Eigen::Vector3d> av;
  for (int k = 0; k < 30; ++k) {
    ticks.push_back(5.0 * k);
    q.emplace_back(std::cos(0.01 * k), std::sin(0.01 * k), 0, 0);
    av.emplace_back(0.004, 0, 0);
  }
  for (bool big : {false, true}) {
    const std::string suffix = big ? "_big" : "";
    write_daf(tmp + "/seed.bsp", "DAF/SPK",
              {spk_type13(-1, 10, 1, epochs, states, 4), spk_type9(-2, 10, 1, epochs, states, 5),
               spk_type2(-3, 10, 1, 0.0, 100.0, cheb)},
              big);
    std::string bytes = std::string(1, '\0') + xcal::fuzz::read_file(tmp + "/seed.bsp");
    xcal::fuzz::write_file(dir + "/spk" + suffix,
                           reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
    write_daf(tmp + "/seed.bc", "DAF/CK", {ck_type3(-9000, 1, ticks, q, av, {0.0, 75.0})}, big);
    bytes = std::string(1, '\0') + xcal::fuzz::read_file(tmp + "/seed.bc");
    xcal::fuzz::write_file(dir + "/ck" + suffix,
                           reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
  }
  std::vector<unsigned char> dsk = tiny_dsk();
  dsk.insert(dsk.begin(), 1);
  xcal::fuzz::write_file(dir + "/dsk", dsk.data(), dsk.size());
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  xcal::fuzz::make_seeds_if_requested(make_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  std::vector<unsigned char> bytes(data + 1, data + size);
  try {
    if (data[0] & 1u) {
      for (const DskPlateModel& m : parse_dsk(bytes, "fuzz.bds"))
        for (const auto& p : m.plates)
          for (std::uint32_t v : p)
            if (v >= m.vertices_m.size()) __builtin_trap();
      return 0;
    }
    const DafFile daf = DafFile::parse(std::move(bytes), "fuzz.daf");
    for (const DafSummary& s : daf.summaries()) {
      if (daf.id_word() == "DAF/SPK") {
        const SpkSegment seg(daf, s);
        const double a = seg.start_et(), b = seg.end_et();
        for (double et : {a, b, 0.5 * (a + b), a + 0.37 * (b - a)}) (void)seg.state(et);
      } else if (daf.id_word() == "DAF/CK") {
        const CkSegment seg(daf, s);
        const double a = seg.start_ticks(), b = seg.end_ticks();
        for (double t : {a, b, 0.5 * (a + b), a + 0.37 * (b - a)}) (void)seg.pointing(t);
      }
    }
  } catch (const InputError&) {
  }
  return 0;
}
