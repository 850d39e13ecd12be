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
#include <limits>
#include <set>

#include "lidar/errors.hpp"

namespace xcal::lidar::spice {
namespace {

constexpr std::size_t kRecordBytes = 1024;
constexpr double kMetresPerKm = 1000.0;
constexpr int kDskDescriptorSize = 24;
constexpr int kDlaDescriptorSize = 8;
// Bulk reads go in pieces of this size, each converted while in cache.
constexpr std::int64_t kChunkBytes = 1 << 20;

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

// Where the DAS bytes come from: memory (the fuzzer) or the file itself, so that a large DSK is
// read straight into the plate model's arrays, never held whole as bytes.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  virtual std::uint64_t size() const = 0;
  /// Copies n bytes at `offset` (checked by the caller to lie inside size()) to `out`.
  virtual void read(std::uint64_t offset, void* out, std::size_t n) = 0;
};

class MemorySource : public ByteSource {
 public:
  explicit MemorySource(const std::vector<unsigned char>& bytes) : bytes_(bytes) {}
  std::uint64_t size() const override { return bytes_.size(); }
  void read(std::uint64_t offset, void* out, std::size_t n) override {
    std::memcpy(out, bytes_.data() + offset, n);
  }

 private:
  const std::vector<unsigned char>& bytes_;
};

class FileSource : public ByteSource {
 public:
  explicit FileSource(const std::string& path) : in_(path, std::ios::binary), path_(path) {
    if (!in_) throw InputError(path, "", "cannot open the DSK file");
    in_.seekg(0, std::ios::end);
    size_ = static_cast<std::uint64_t>(in_.tellg());
  }
  std::uint64_t size() const override { return size_; }
  void read(std::uint64_t offset, void* out, std::size_t n) override {
    in_.seekg(static_cast<std::streamoff>(offset));
    in_.read(static_cast<char*>(out), static_cast<std::streamsize>(n));
    if (!in_) throw InputError(path_, "byte " + std::to_string(offset), "read failed");
  }

 private:
  std::ifstream in_;
  std::string path_;
  std::uint64_t size_ = 0;
};

class DasReader {
 public:
  DasReader(ByteSource* source, const std::string& path) : src_(source), path_(path) {
    if (src_->size() < kRecordBytes) {
      throw InputError(path, "byte " + std::to_string(src_->size()),
                       "truncated: a DAS needs its 1024-byte file record");
    }
    unsigned char record[kRecordBytes];
    src_->read(0, record, kRecordBytes);
    const std::string id = rtrim(std::string(reinterpret_cast<const char*>(record), 8));
    if (id.compare(0, 4, "DAS/") != 0) {
      throw InputError(path, "byte 0", "ID word '" + id + "' is not a DAS file's (DAS/DSK)");
    }
    if (id != "DAS/DSK") {
      throw InputError(path, "byte 0", "DAS file type '" + id + "' is not supported (DAS/DSK)");
    }
    const std::string fmt = rtrim(std::string(reinterpret_cast<const char*>(&record[84]), 8));
    if (fmt == "BIG-IEEE") {
      big_ = true;
    } else if (fmt != "LTL-IEEE") {
      throw InputError(path, "byte 84",
                       "binary file format '" + fmt + "' is not supported (BIG-IEEE or LTL-IEEE)");
    }
    const std::int32_t nresvr = i32_in(record, 68), ncomr = i32_in(record, 76);
    const std::size_t n_records = src_->size() / kRecordBytes;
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
      src_->read((dir - 1) * kRecordBytes, record, kRecordBytes);
      const std::int32_t next = i32_in(record, 4);
      int type = i32_in(record, 32);
      if (type < 1 || type > 3) {
        throw InputError(path, "record " + std::to_string(dir),
                         "directory: first cluster type " + std::to_string(type) + " not 1..3");
      }
      std::int64_t first = dir + 1;
      for (int k = 9; k < 256; ++k) {
        const std::int32_t count = i32_in(record, 4 * k);
        if (count == 0) break;
        if (k > 9) type = count > 0 ? type % 3 + 1 : (type + 1) % 3 + 1;
        const std::int64_t n = std::abs(static_cast<std::int64_t>(count));
        if (first + n - 1 > static_cast<std::int64_t>(n_records)) {
          throw InputError(path, "record " + std::to_string(dir),
                           "directory: a cluster of " + std::to_string(n) +
                               " records runs past the end of the file (truncated?)");
        }
        for (std::int64_t r = 0; r < n; ++r) records_[type - 1].push_back(first + r);
        first += n;
      }
      dir = next;
    }
  }

  // Byte offset of a 1-based logical address of type 2 (double) or 3 (integer).
  std::uint64_t offset_of(int type, std::int64_t address, const std::string& what) const {
    const int per_record = type == 2 ? 128 : 256;
    const int size = type == 2 ? 8 : 4;
    const std::int64_t r = (address - 1) / per_record;
    if (address < 1 || r >= static_cast<std::int64_t>(records_[type - 1].size())) {
      throw InputError(path_, what,
                       std::string(type == 2 ? "double" : "integer") + " address " +
                           std::to_string(address) + " is beyond the file's data (truncated?)");
    }
    const std::int64_t record = records_[type - 1][r];
    const std::uint64_t off = (record - 1) * kRecordBytes + ((address - 1) % per_record) * size;
    if (off + size > src_->size()) {
      throw InputError(path_, "record " + std::to_string(record),
                       "record beyond the end of the file (truncated)");
    }
    return off;
  }
  std::int64_t words(int type) const {
    return static_cast<std::int64_t>(records_[type - 1].size()) * (type == 2 ? 128 : 256);
  }
  std::int32_t integer(std::int64_t address, const std::string& what) const {
    std::int32_t v;
    bulk(3, address, 1, &v, what);
    return v;
  }
  double dp(std::int64_t address, const std::string& what) const {
    double v;
    bulk(2, address, 1, &v, what);
    return v;
  }
  // Words first..first+count-1 of type 2 (double) or 3 (integer) into `out`, native order, in
  // reads of runs of consecutive records (a cluster) of at most kChunkBytes; `each(chunk, n)`
  // sees every chunk right after its read (while it is in cache).
  template <typename T, typename Each>
  void bulk(int type, std::int64_t first, std::int64_t count, T* out, const std::string& what,
            Each&& each) const {
    const std::int64_t per_record = type == 2 ? 128 : 256;
    const std::int64_t max_words = kChunkBytes / static_cast<std::int64_t>(sizeof(T));
    const std::vector<std::int64_t>& records = records_[type - 1];
    std::int64_t done = 0;
    while (done < count) {
      const std::int64_t address = first + done;
      const std::uint64_t off = offset_of(type, address, what);
      std::int64_t r = (address - 1) / per_record;
      std::int64_t n = std::min(per_record - (address - 1) % per_record, count - done);
      while (done + n < count && n < max_words &&
             r + 1 < static_cast<std::int64_t>(records.size()) &&
             records[r + 1] == records[r] + 1) {
        ++r;
        n = std::min(n + per_record, count - done);
      }
      if (off + n * sizeof(T) > src_->size()) {
        throw InputError(path_, what, "data beyond the end of the file (truncated)");
      }
      src_->read(off, out + done, n * sizeof(T));
      if (big_ == host_is_little()) {
        for (std::int64_t k = 0; k < n; ++k) {
          unsigned char* b = reinterpret_cast<unsigned char*>(out + done + k);
          std::reverse(b, b + sizeof(T));
        }
      }
      each(out + done, n);
      done += n;
    }
  }
  template <typename T>
  void bulk(int type, std::int64_t first, std::int64_t count, T* out,
            const std::string& what) const {
    bulk(type, first, count, out, what, [](T*, std::int64_t) {});
  }

 private:
  std::int32_t i32_in(const unsigned char* record, std::size_t offset) const {
    unsigned char b[4];
    std::memcpy(b, record + offset, 4);
    if (big_ == host_is_little()) std::swap(b[0], b[3]), std::swap(b[1], b[2]);
    std::int32_t v;
    std::memcpy(&v, b, 4);
    return v;
  }

  ByteSource* src_;
  std::string path_;
  bool big_ = false;
  std::vector<std::int64_t> records_[3];
};

// Integer layout of a type 2 segment: NV, NP, NVXTOT, voxel grid extent (3), coarse scale,
// voxel-plate pointer and list sizes, vertex-plate list size, then the plates (3 per plate,
// 1-based). Double layout: the DSK descriptor, vertex bounds (6), voxel origin (3), voxel size,
// then the vertices (3 per vertex, km).
constexpr int kPlateOffset = 10;
constexpr int kVertexOffset = kDskDescriptorSize + 10;

// Where one type 2 segment's data lie, from its DLA and DSK descriptors (checked).
struct SegmentLayout {
  std::int64_t ibase = 0, dbase = 0, nv = 0, np = 0;
  int surface_id = 0, center_id = 0, frame_id = 0;
};

std::vector<SegmentLayout> segment_layouts(const DasReader& das, const std::string& path) {
  std::vector<SegmentLayout> out;
  std::int64_t descriptor = das.integer(2, "DLA header");
  std::set<std::int64_t> seen;
  while (descriptor != -1) {
    const std::string where = "segment " + std::to_string(out.size());
    if (!seen.insert(descriptor).second) throw InputError(path, where, "segment list loops");
    std::int32_t d[kDlaDescriptorSize];
    das.bulk(3, descriptor, kDlaDescriptorSize, d, where);
    const std::int64_t ibase = d[2], isize = d[3], dbase = d[4], dsize = d[5];
    if (dsize < kDskDescriptorSize || isize < 10 || ibase < 0 || dbase < 0) {
      throw InputError(path, where, "segment too small for a DSK descriptor and type 2 header");
    }
    SegmentLayout s;
    s.ibase = ibase;
    s.dbase = dbase;
    s.surface_id = static_cast<int>(das.dp(dbase + 1, where));
    s.center_id = static_cast<int>(das.dp(dbase + 2, where));
    const int data_type = static_cast<int>(das.dp(dbase + 4, where));
    s.frame_id = static_cast<int>(das.dp(dbase + 5, where));
    if (data_type != 2) {
      throw InputError(path, where + " (type " + std::to_string(data_type) + ")",
                       "DSK data type " + std::to_string(data_type) +
                           " is not supported (xcal reads type 2 plate models)");
    }
    s.nv = das.integer(ibase + 1, where);
    s.np = das.integer(ibase + 2, where);
    if (s.nv < 3 || s.np < 1 || kPlateOffset + 3 * s.np > isize ||
        kVertexOffset + 3 * s.nv > dsize || ibase + isize > das.words(3) ||
        dbase + dsize > das.words(2)) {
      throw InputError(path, where + " (type 2)",
                       "NV = " + std::to_string(s.nv) + ", NP = " + std::to_string(s.np) +
                           " do not fit the segment's " + std::to_string(isize) + " integers and " +
                           std::to_string(dsize) + " doubles");
    }
    out.push_back(s);
    descriptor = d[1];
  }
  return out;
}

// Segment `index`'s vertices (metres) and plates (0-based, plus `first_vertex`) straight into
// the given arrays, a chunk at a time and converted while the chunk is in cache: no per-plate
// allocation, no second pass over memory.
void read_segment(const DasReader& das, const SegmentLayout& s, std::size_t index,
                  const std::string& path, Eigen::Vector3d* vertices,
                  std::array<std::uint32_t, 3>* plates, std::uint32_t first_vertex) {
  static_assert(sizeof(Eigen::Vector3d) == 3 * sizeof(double));
  static_assert(sizeof(std::array<std::uint32_t, 3>) == 3 * sizeof(std::int32_t));
  const std::string where = "segment " + std::to_string(index);
  das.bulk(2, s.dbase + kVertexOffset + 1, 3 * s.nv, vertices->data(), where,
           [](double* v, std::int64_t n) {
             for (std::int64_t k = 0; k < n; ++k) v[k] *= kMetresPerKm;
           });
  std::int64_t done = 0;
  const std::int64_t nv = s.nv;
  das.bulk(3, s.ibase + kPlateOffset + 1, 3 * s.np, reinterpret_cast<std::int32_t*>(plates->data()),
           where, [&](std::int32_t* c, std::int64_t n) {
             for (std::int64_t k = 0; k < n; ++k) {
               const std::int32_t vi = c[k];
               if (vi < 1 || vi > nv) {
                 throw InputError(
                     path, where + ", plate " + std::to_string((done + k) / 3 + 1),
                     "vertex index " + std::to_string(vi) + " outside 1.." + std::to_string(nv));
               }
               c[k] = static_cast<std::int32_t>(static_cast<std::uint32_t>(vi - 1) + first_vertex);
             }
             done += n;
           });
}

std::vector<DskPlateModel> parse_das(ByteSource* source, const std::string& path) {
  const DasReader das(source, path);
  const std::vector<SegmentLayout> layouts = segment_layouts(das, path);
  std::vector<DskPlateModel> out;
  for (std::size_t i = 0; i < layouts.size(); ++i) {
    const SegmentLayout& s = layouts[i];
    DskPlateModel m;
    m.file = path;
    m.segment = static_cast<int>(i);
    m.surface_id = s.surface_id;
    m.center_id = s.center_id;
    m.frame_id = s.frame_id;
    m.vertices_m.resize(s.nv);
    m.plates.resize(s.np);
    read_segment(das, s, i, path, m.vertices_m.data(), m.plates.data(), 0);
    out.push_back(std::move(m));
  }
  return out;
}

}  // namespace

std::vector<DskPlateModel> parse_dsk(const std::vector<unsigned char>& bytes,
                                     const std::string& path) {
  MemorySource source(bytes);
  return parse_das(&source, path);
}

std::vector<DskPlateModel> read_dsk(const std::string& path) {
  FileSource source(path);
  return parse_das(&source, path);
}

DskPlateModel read_dsk_joined(const std::string& path) {
  FileSource source(path);
  const DasReader das(&source, path);
  const std::vector<SegmentLayout> layouts = segment_layouts(das, path);
  DskPlateModel m;
  m.file = path;
  std::int64_t nv = 0, np = 0;
  for (const SegmentLayout& s : layouts) nv += s.nv, np += s.np;
  if (nv > std::numeric_limits<std::uint32_t>::max()) {
    throw InputError(path, "",
                     std::to_string(nv) + " vertices in all: more than 32-bit indices hold");
  }
  if (!layouts.empty()) {
    m.surface_id = layouts.front().surface_id;
    m.center_id = layouts.front().center_id;
    m.frame_id = layouts.front().frame_id;
  }
  m.vertices_m.resize(nv);
  m.plates.resize(np);
  std::int64_t v = 0, p = 0;
  for (std::size_t i = 0; i < layouts.size(); ++i) {
    read_segment(das, layouts[i], i, path, m.vertices_m.data() + v, m.plates.data() + p,
                 static_cast<std::uint32_t>(v));
    v += layouts[i].nv;
    p += layouts[i].np;
  }
  return m;
}

}  // namespace xcal::lidar::spice
