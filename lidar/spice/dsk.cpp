// DAS layout: 1024-byte records; record 1 is the file record (ID word "DAS/DSK", internal name,
// reserved/comment record and character counts, binary format); after the reserved and comment
// records come directory records, each listing the logical address ranges of the three data
// types (character, double, integer) and the sizes of the clusters of records that follow it,
// the type of each cluster cycling char -> double -> int by the sign of its count. A DSK is a
// DLA (doubly linked list of segments) inside the DAS: integer word 1 the format code, words 2
// and 3 the first and last segment descriptors (8 integers: back and forward links, then base
// and size of the segment's integer, double and character data).
#include "lidar/spice/dsk.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <set>

#include "lidar/errors.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr std::size_t kRecordBytes = 1024;
constexpr double kMetresPerKm = 1000.0;
constexpr int kDskDescriptorSize = 24;
constexpr int kDlaDescriptorSize = 8;

bool host_is_little() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

std::string rtrim(std::string s) {
  while (!s.empty() && (s.back() == ' ' || s.back() == '\0')) s.pop_back();
  return s;
}

class DasReader {
 public:
  DasReader(const std::vector<unsigned char>& bytes, const std::string& path)
      : bytes_(bytes), path_(path) {
    if (bytes.size() < kRecordBytes) {
      throw InputError(path, "byte " + std::to_string(bytes.size()),
                       "truncated: a DAS needs its 1024-byte file record");
    }
    const std::string id = rtrim(std::string(reinterpret_cast<const char*>(bytes.data()), 8));
    if (id.compare(0, 4, "DAS/") != 0) {
      throw InputError(path, "byte 0", "ID word '" + id + "' is not a DAS file's (DAS/DSK)");
    }
    if (id != "DAS/DSK") {
      throw InputError(path, "byte 0", "DAS file type '" + id + "' is not supported (DAS/DSK)");
    }
    const std::string fmt = rtrim(std::string(reinterpret_cast<const char*>(&bytes[84]), 8));
    if (fmt == "BIG-IEEE") {
      big_ = true;
    } else if (fmt != "LTL-IEEE") {
      throw InputError(path, "byte 84",
                       "binary file format '" + fmt + "' is not supported (BIG-IEEE or LTL-IEEE)");
    }
    const std::int32_t nresvr = i32_at(68), ncomr = i32_at(76);
    const std::size_t n_records = bytes.size() / kRecordBytes;
    if (nresvr < 0 || ncomr < 0 || static_cast<std::size_t>(nresvr) + ncomr + 2 > n_records) {
      throw InputError(path, "byte 68", "reserved/comment record counts leave no directory");
    }
    // Walk the directory records, mapping each cluster to its records.
    std::int64_t dir = 2 + nresvr + ncomr;
    std::size_t visited = 0;
    while (dir != 0) {
      if (dir < 2 || static_cast<std::size_t>(dir) > n_records || ++visited > n_records) {
        throw InputError(path, "record " + std::to_string(dir),
                         "directory record outside the file or looping (truncated?)");
      }
      const std::size_t base = (dir - 1) * kRecordBytes;
      const std::int32_t next = i32_at(base + 4);
      int type = i32_at(base + 32);
      if (type < 1 || type > 3) {
        throw InputError(path, "record " + std::to_string(dir),
                         "directory: first cluster type " + std::to_string(type) + " not 1..3");
      }
      std::int64_t record = dir + 1;
      for (int k = 9; k < 256; ++k) {
        const std::int32_t count = i32_at(base + 4 * k);
        if (count == 0) break;
        if (k > 9) type = count > 0 ? type % 3 + 1 : (type + 1) % 3 + 1;
        const std::int64_t n = std::abs(static_cast<std::int64_t>(count));
        if (record + n - 1 > static_cast<std::int64_t>(n_records)) {
          throw InputError(path, "record " + std::to_string(dir),
                           "directory: a cluster of " + std::to_string(n) +
                               " records runs past the end of the file (truncated?)");
        }
        for (std::int64_t r = 0; r < n; ++r) records_[type - 1].push_back(record + r);
        record += n;
      }
      dir = next;
    }
  }

  std::int32_t i32_at(std::size_t offset) const {
    unsigned char b[4];
    std::memcpy(b, &bytes_[offset], 4);
    if (big_ == host_is_little()) std::swap(b[0], b[3]), std::swap(b[1], b[2]);
    std::int32_t v;
    std::memcpy(&v, b, 4);
    return v;
  }

  // Byte offset of a 1-based logical address of type 2 (double) or 3 (integer).
  std::size_t offset_of(int type, std::int64_t address, const std::string& what) const {
    const int per_record = type == 2 ? 128 : 256;
    const int size = type == 2 ? 8 : 4;
    const std::int64_t r = (address - 1) / per_record;
    if (address < 1 || r >= static_cast<std::int64_t>(records_[type - 1].size())) {
      throw InputError(path_, what,
                       std::string(type == 2 ? "double" : "integer") + " address " +
                           std::to_string(address) + " is beyond the file's data (truncated?)");
    }
    const std::int64_t record = records_[type - 1][r];
    const std::size_t off = (record - 1) * kRecordBytes + ((address - 1) % per_record) * size;
    if (off + size > bytes_.size()) {
      throw InputError(path_, "record " + std::to_string(record),
                       "record beyond the end of the file (truncated)");
    }
    return off;
  }
  std::int64_t words(int type) const {
    return static_cast<std::int64_t>(records_[type - 1].size()) * (type == 2 ? 128 : 256);
  }
  std::int32_t integer(std::int64_t address, const std::string& what) const {
    return i32_at(offset_of(3, address, what));
  }
  // Words first..first+count-1 of type 2 (double) or 3 (integer), native order, a record's run
  // at a time.
  template <typename T>
  void bulk(int type, std::int64_t first, std::int64_t count, T* out,
            const std::string& what) const {
    const int per_record = type == 2 ? 128 : 256;
    std::int64_t done = 0;
    while (done < count) {
      const std::int64_t address = first + done;
      const std::size_t off = offset_of(type, address, what);
      const std::int64_t in_record = per_record - (address - 1) % per_record;
      const std::int64_t n = std::min(in_record, count - done);
      if (off + n * sizeof(T) > bytes_.size()) {
        throw InputError(path_, what, "data beyond the end of the file (truncated)");
      }
      std::memcpy(out + done, &bytes_[off], n * sizeof(T));
      if (big_ == host_is_little()) {
        for (std::int64_t k = 0; k < n; ++k) {
          unsigned char* b = reinterpret_cast<unsigned char*>(out + done + k);
          std::reverse(b, b + sizeof(T));
        }
      }
      done += n;
    }
  }
  double dp(std::int64_t address, const std::string& what) const {
    unsigned char b[8];
    std::memcpy(b, &bytes_[offset_of(2, address, what)], 8);
    if (big_ == host_is_little()) std::reverse(b, b + 8);
    double v;
    std::memcpy(&v, b, 8);
    return v;
  }

 private:
  const std::vector<unsigned char>& bytes_;
  std::string path_;
  bool big_ = false;
  std::vector<std::int64_t> records_[3];
};

}  // namespace

std::vector<DskPlateModel> parse_dsk(const std::vector<unsigned char>& bytes,
                                     const std::string& path) {
  const DasReader das(bytes, path);
  std::vector<DskPlateModel> out;
  std::int64_t descriptor = das.integer(2, "DLA header");
  std::set<std::int64_t> seen;
  while (descriptor != -1) {
    const int index = static_cast<int>(out.size());
    const std::string where = "segment " + std::to_string(index);
    if (!seen.insert(descriptor).second) throw InputError(path, where, "segment list loops");
    std::int32_t d[kDlaDescriptorSize];
    for (int k = 0; k < kDlaDescriptorSize; ++k) d[k] = das.integer(descriptor + k, where);
    const std::int64_t ibase = d[2], isize = d[3], dbase = d[4], dsize = d[5];
    if (dsize < kDskDescriptorSize || isize < 10 || ibase < 0 || dbase < 0) {
      throw InputError(path, where, "segment too small for a DSK descriptor and type 2 header");
    }
    DskPlateModel m;
    m.file = path;
    m.segment = index;
    m.surface_id = static_cast<int>(das.dp(dbase + 1, where));
    m.center_id = static_cast<int>(das.dp(dbase + 2, where));
    const int data_type = static_cast<int>(das.dp(dbase + 4, where));
    m.frame_id = static_cast<int>(das.dp(dbase + 5, where));
    if (data_type != 2) {
      throw InputError(path, where + " (type " + std::to_string(data_type) + ")",
                       "DSK data type " + std::to_string(data_type) +
                           " is not supported (xcal reads type 2 plate models)");
    }
    const std::int64_t nv = das.integer(ibase + 1, where), np = das.integer(ibase + 2, where);
    // Integer layout: NV, NP, NVXTOT, voxel grid extent (3), coarse scale, voxel-plate pointer
    // and list sizes, vertex-plate list size, then the plates (3 per plate, 1-based).
    constexpr int kPlateOffset = 10;
    // Double layout after the DSK descriptor: vertex bounds (6), voxel origin (3), voxel size,
    // then the vertices (3 per vertex, km).
    constexpr int kVertexOffset = kDskDescriptorSize + 10;
    if (nv < 3 || np < 1 || kPlateOffset + 3 * np > isize || kVertexOffset + 3 * nv > dsize ||
        ibase + isize > das.words(3) || dbase + dsize > das.words(2)) {
      throw InputError(path, where + " (type 2)",
                       "NV = " + std::to_string(nv) + ", NP = " + std::to_string(np) +
                           " do not fit the segment's " + std::to_string(isize) + " integers and " +
                           std::to_string(dsize) + " doubles");
    }
    std::vector<double> xyz(3 * nv);
    das.bulk(2, dbase + kVertexOffset + 1, 3 * nv, xyz.data(), where);
    m.vertices_m.resize(nv);
    for (std::int64_t v = 0; v < nv; ++v)
      m.vertices_m[v] = Eigen::Vector3d(xyz[3 * v], xyz[3 * v + 1], xyz[3 * v + 2]) * kMetresPerKm;
    std::vector<std::int32_t> corners(3 * np);
    das.bulk(3, ibase + kPlateOffset + 1, 3 * np, corners.data(), where);
    m.plates.resize(np);
    for (std::int64_t p = 0; p < np; ++p) {
      for (int c = 0; c < 3; ++c) {
        const std::int32_t vi = corners[3 * p + c];
        if (vi < 1 || vi > nv) {
          throw InputError(
              path, where + ", plate " + std::to_string(p + 1),
              "vertex index " + std::to_string(vi) + " outside 1.." + std::to_string(nv));
        }
        m.plates[p][c] = static_cast<std::uint32_t>(vi - 1);
      }
    }
    out.push_back(std::move(m));
    descriptor = d[1];
  }
  return out;
}

std::vector<DskPlateModel> read_dsk(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "", "cannot open the DSK file");
  const std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)),
                                         std::istreambuf_iterator<char>());
  return parse_dsk(bytes, path);
}

}  // namespace xcal::lidar::spice
