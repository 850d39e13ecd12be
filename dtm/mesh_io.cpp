// Shape-model readers (OBJ, PLY, ICQ) and binary PLY writers. Files are read through a chunked
// buffer (no whole-file copy, no iostream per token): text with std::from_chars on the buffer,
// binary PLY record by record with memcpy, so that a 40-million-facet model loads in seconds.
#include "dtm/mesh_io.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string_view>

#include "dtm/mesh_checks.hpp"
#include "lidar/errors.hpp"
#include "lidar/io_util.hpp"
#include "lidar/spice/dsk.hpp"

namespace xcal::dtm {
namespace {

using lidar::InputError;

std::string line_where(std::size_t line) { return "line " + std::to_string(line); }
std::string byte_where(std::uint64_t byte) { return "byte " + std::to_string(byte); }

/// A file read in chunks: lines for text, byte ranges for binary. Keeps the byte offset and the
/// 1-based line number of what it handed out last, for error messages.
class ChunkedFile {
 public:
  explicit ChunkedFile(const std::string& path) : path_(path) {
    file_ = std::fopen(path.c_str(), "rb");
    if (file_ == nullptr)
      throw InputError(path, "", "cannot open: " + std::string(strerror(errno)));
    buffer_.resize(kChunk);
  }
  ~ChunkedFile() { std::fclose(file_); }
  ChunkedFile(const ChunkedFile&) = delete;
  ChunkedFile& operator=(const ChunkedFile&) = delete;

  const std::string& path() const { return path_; }
  std::size_t line() const { return line_; }
  std::uint64_t offset() const { return buffer_offset_ + begin_; }

  /// Next line without its terminator ("\n" or "\r\n"); false at the end of the file.
  bool next_line(std::string_view* out) {
    std::size_t scan_from = begin_;
    for (;;) {
      const char* start = buffer_.data() + scan_from;
      const void* nl = std::memchr(start, '\n', end_ - scan_from);
      if (nl != nullptr) {
        const std::size_t pos = static_cast<const char*>(nl) - buffer_.data();
        emit(pos, pos + 1, out);
        return true;
      }
      if (eof_) {
        if (begin_ == end_) return false;
        emit(end_, end_, out);
        return true;
      }
      const std::size_t scanned = end_ - begin_;
      refill(end_ - begin_ + 1);
      scan_from = begin_ + scanned;
    }
  }

  /// Pointer to the next n bytes, consumed; throws "truncated" when the file ends first.
  const char* take(std::size_t n, const char* what) {
    if (end_ - begin_ < n) {
      refill(n);
      if (end_ - begin_ < n)
        throw InputError(path_, byte_where(offset()),
                         std::string("truncated: file ends inside ") + what);
    }
    const char* p = buffer_.data() + begin_;
    begin_ += n;
    return p;
  }

  /// True when no byte is left.
  bool at_end() {
    if (begin_ < end_) return false;
    refill(1);
    return begin_ == end_;
  }

 private:
  static constexpr std::size_t kChunk = 8u << 20;

  void emit(std::size_t line_end, std::size_t next, std::string_view* out) {
    std::size_t e = line_end;
    if (e > begin_ && buffer_[e - 1] == '\r') --e;
    *out = std::string_view(buffer_.data() + begin_, e - begin_);
    begin_ = next;
    ++line_;
  }

  /// Makes at least `want` bytes available from begin_ if the file has them.
  void refill(std::size_t want) {
    if (begin_ > 0) {
      std::memmove(buffer_.data(), buffer_.data() + begin_, end_ - begin_);
      buffer_offset_ += begin_;
      end_ -= begin_;
      begin_ = 0;
    }
    if (want > buffer_.size()) buffer_.resize(std::max(want, 2 * buffer_.size()));
    while (!eof_ && end_ < want) {
      const std::size_t got = std::fread(buffer_.data() + end_, 1, buffer_.size() - end_, file_);
      end_ += got;
      if (got == 0) {
        if (std::ferror(file_)) throw InputError(path_, byte_where(offset() + end_), "read error");
        eof_ = true;
      }
    }
  }

  std::string path_;
  std::FILE* file_ = nullptr;
  std::vector<char> buffer_;
  std::size_t begin_ = 0, end_ = 0;
  std::uint64_t buffer_offset_ = 0;
  std::size_t line_ = 0;
  bool eof_ = false;
};

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

void skip_spaces(const char*& p, const char* end) {
  while (p < end && is_space(*p)) ++p;
}

/// Next whitespace-delimited token; empty at the end of the line.
std::string_view next_token(const char*& p, const char* end) {
  skip_spaces(p, end);
  const char* s = p;
  while (p < end && !is_space(*p)) ++p;
  return std::string_view(s, p - s);
}

/// A decimal number, allowing a leading '+' and Fortran 'D' exponents (1.5D+02).
bool parse_double(std::string_view token, double* out) {
  if (token.empty()) return false;
  if (token.front() == '+') token.remove_prefix(1);
  const char* b = token.data();
  const char* e = b + token.size();
  auto [ptr, ec] = std::from_chars(b, e, *out);
  if (ec == std::errc() && ptr == e) return std::isfinite(*out);
  if (ec == std::errc() && ptr < e && (*ptr == 'D' || *ptr == 'd') && token.size() < 64) {
    char tmp[64];
    std::memcpy(tmp, b, token.size());
    tmp[ptr - b] = 'E';
    auto [p2, ec2] = std::from_chars(tmp, tmp + token.size(), *out);
    return ec2 == std::errc() && p2 == tmp + token.size() && std::isfinite(*out);
  }
  return false;
}

bool parse_int(std::string_view token, std::int64_t* out) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  if (token.empty()) return false;
  auto [ptr, ec] = std::from_chars(token.data(), token.data() + token.size(), *out);
  return ec == std::errc() && ptr == token.data() + token.size();
}

void check_units(double units_to_m) {
  if (!std::isfinite(units_to_m) || !(units_to_m > 0.0))
    throw std::invalid_argument("units_to_m = " + std::to_string(units_to_m) +
                                ": must be finite and > 0");
}

/// Fan-triangulates a polygon (corner 0 with each following pair); corners already resolved.
/// Facets with a repeated corner are dropped and counted.
void add_polygon(const std::uint32_t* corners, std::size_t n, TriangleMesh* mesh) {
  for (std::size_t k = 1; k + 1 < n; ++k) {
    const std::uint32_t a = corners[0], b = corners[k], c = corners[k + 1];
    if (a == b || b == c || a == c) {
      ++mesh->dropped_facets;
      continue;
    }
    mesh->facets.push_back({a, b, c});
  }
}

void finish(TriangleMesh* mesh, bool weld) {
  if (weld) weld_vertices(mesh);
}

std::string lower_extension(const std::string& path) {
  const std::size_t slash = path.find_last_of('/');
  const std::size_t dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string ext = path.substr(dot + 1);
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext;
}

// ---------------------------------------------------------------------------------------- PLY

enum class PlyType { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

bool ply_type_from(std::string_view name, PlyType* type) {
  static const std::pair<const char*, PlyType> kNames[] = {
      {"char", PlyType::kInt8},      {"int8", PlyType::kInt8},       {"uchar", PlyType::kUint8},
      {"uint8", PlyType::kUint8},    {"short", PlyType::kInt16},     {"int16", PlyType::kInt16},
      {"ushort", PlyType::kUint16},  {"uint16", PlyType::kUint16},   {"int", PlyType::kInt32},
      {"int32", PlyType::kInt32},    {"uint", PlyType::kUint32},     {"uint32", PlyType::kUint32},
      {"float", PlyType::kFloat32},  {"float32", PlyType::kFloat32}, {"double", PlyType::kFloat64},
      {"float64", PlyType::kFloat64}};
  for (const auto& [n, t] : kNames) {
    if (name == n) {
      *type = t;
      return true;
    }
  }
  return false;
}

std::size_t ply_size(PlyType t) {
  switch (t) {
    case PlyType::kInt8:
    case PlyType::kUint8:
      return 1;
    case PlyType::kInt16:
    case PlyType::kUint16:
      return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32:
      return 4;
    case PlyType::kFloat64:
      return 8;
  }
  return 0;
}

bool ply_is_integer(PlyType t) { return t != PlyType::kFloat32 && t != PlyType::kFloat64; }

struct PlyProperty {
  std::string name;
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;
  PlyType type = PlyType::kFloat32;
};

struct PlyElement {
  std::string name;
  std::uint64_t count = 0;
  std::vector<PlyProperty> properties;
  std::size_t header_line = 0;
};

enum class PlyFormat { kAscii, kBinaryLittle, kBinaryBig };

template <typename T>
T load_raw(const char* p, bool swap) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, p, sizeof(T));
  if (swap) std::reverse(bytes, bytes + sizeof(T));
  T v;
  std::memcpy(&v, bytes, sizeof(T));
  return v;
}

double load_binary(const char* p, PlyType t, bool swap) {
  switch (t) {
    case PlyType::kInt8:
      return static_cast<std::int8_t>(*p);
    case PlyType::kUint8:
      return static_cast<std::uint8_t>(*p);
    case PlyType::kInt16:
      return load_raw<std::int16_t>(p, swap);
    case PlyType::kUint16:
      return load_raw<std::uint16_t>(p, swap);
    case PlyType::kInt32:
      return load_raw<std::int32_t>(p, swap);
    case PlyType::kUint32:
      return load_raw<std::uint32_t>(p, swap);
    case PlyType::kFloat32:
      return load_raw<float>(p, swap);
    case PlyType::kFloat64:
      return load_raw<double>(p, swap);
  }
  return 0.0;
}

std::int64_t load_binary_int(const char* p, PlyType t, bool swap) {
  switch (t) {
    case PlyType::kInt8:
      return static_cast<std::int8_t>(*p);
    case PlyType::kUint8:
      return static_cast<std::uint8_t>(*p);
    case PlyType::kInt16:
      return load_raw<std::int16_t>(p, swap);
    case PlyType::kUint16:
      return load_raw<std::uint16_t>(p, swap);
    case PlyType::kInt32:
      return load_raw<std::int32_t>(p, swap);
    case PlyType::kUint32:
      return load_raw<std::uint32_t>(p, swap);
    default:
      return -1;  // float indices rejected at the header
  }
}

struct PlyHeader {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<PlyElement> elements;
  int vertex_element = -1, face_element = -1;
  int x = -1, y = -1, z = -1;  // property indices in the vertex element
  int face_list = -1;          // property index of vertex_indices in the face element
};

PlyHeader read_ply_header(ChunkedFile& in) {
  PlyHeader h;
  std::string_view line;
  const std::string& path = in.path();
  if (!in.next_line(&line) || line != "ply")
    throw InputError(path, line_where(1), "bad header: first line is not 'ply'");
  bool have_format = false, ended = false;
  while (in.next_line(&line)) {
    const char* p = line.data();
    const char* e = p + line.size();
    const std::string_view kw = next_token(p, e);
    const std::string where = line_where(in.line());
    if (kw.empty() || kw == "comment" || kw == "obj_info") continue;
    if (kw == "end_header") {
      ended = true;
      break;
    }
    if (kw == "format") {
      const std::string_view f = next_token(p, e);
      const std::string_view version = next_token(p, e);
      if (f == "ascii")
        h.format = PlyFormat::kAscii;
      else if (f == "binary_little_endian")
        h.format = PlyFormat::kBinaryLittle;
      else if (f == "binary_big_endian")
        h.format = PlyFormat::kBinaryBig;
      else
        throw InputError(path, where, "bad header: unknown format '" + std::string(f) + "'");
      if (version != "1.0")
        throw InputError(
            path, where,
            "bad header: format version '" + std::string(version) + "' (1.0 expected)");
      have_format = true;
    } else if (kw == "element") {
      PlyElement el;
      el.name = std::string(next_token(p, e));
      std::int64_t count = 0;
      if (el.name.empty() || !parse_int(next_token(p, e), &count) || count < 0)
        throw InputError(path, where, "bad header: 'element NAME COUNT' expected");
      el.count = static_cast<std::uint64_t>(count);
      el.header_line = in.line();
      h.elements.push_back(el);
    } else if (kw == "property") {
      if (h.elements.empty())
        throw InputError(path, where, "bad header: property before any element");
      PlyProperty prop;
      std::string_view t = next_token(p, e);
      if (t == "list") {
        prop.is_list = true;
        if (!ply_type_from(next_token(p, e), &prop.count_type) || !ply_is_integer(prop.count_type))
          throw InputError(path, where, "bad header: list count type must be an integer type");
        t = next_token(p, e);
      }
      if (!ply_type_from(t, &prop.type))
        throw InputError(path, where, "bad header: unknown property type '" + std::string(t) + "'");
      prop.name = std::string(next_token(p, e));
      if (prop.name.empty()) throw InputError(path, where, "bad header: property without a name");
      h.elements.back().properties.push_back(prop);
    } else {
      throw InputError(path, where, "bad header: unknown keyword '" + std::string(kw) + "'");
    }
  }
  if (!ended) throw InputError(path, line_where(in.line()), "bad header: no end_header");
  if (!have_format) throw InputError(path, line_where(in.line()), "bad header: no format line");
  for (std::size_t i = 0; i < h.elements.size(); ++i) {
    const PlyElement& el = h.elements[i];
    const std::string where = line_where(el.header_line);
    if (el.name == "vertex") {
      h.vertex_element = static_cast<int>(i);
      for (std::size_t k = 0; k < el.properties.size(); ++k) {
        const PlyProperty& pr = el.properties[k];
        int* slot = pr.name == "x" ? &h.x : pr.name == "y" ? &h.y : pr.name == "z" ? &h.z : nullptr;
        if (slot != nullptr) {
          if (pr.is_list)
            throw InputError(path, where, "bad header: vertex " + pr.name + " is a list");
          *slot = static_cast<int>(k);
        }
      }
      if (h.x < 0 || h.y < 0 || h.z < 0)
        throw InputError(path, where, "bad header: vertex element lacks x, y or z");
    } else if (el.name == "face") {
      h.face_element = static_cast<int>(i);
      for (std::size_t k = 0; k < el.properties.size(); ++k) {
        const PlyProperty& pr = el.properties[k];
        if (pr.is_list && (pr.name == "vertex_indices" || pr.name == "vertex_index")) {
          if (!ply_is_integer(pr.type))
            throw InputError(path, where, "bad header: vertex_indices must be integers");
          h.face_list = static_cast<int>(k);
        }
      }
      if (h.face_list < 0)
        throw InputError(path, where, "bad header: face element lacks a vertex_indices list");
    }
  }
  if (h.vertex_element < 0)
    throw InputError(path, line_where(in.line()), "bad header: no vertex element");
  return h;
}

void check_face_size(std::int64_t n, const std::string& path, const std::string& where) {
  if (n < 3)
    throw InputError(path, where, "a face with " + std::to_string(n) + " vertices (3 or more)");
}

void read_ply_ascii(ChunkedFile& in, const PlyHeader& h, double units_to_m, TriangleMesh* mesh) {
  const std::string& path = in.path();
  std::vector<std::uint32_t> corners;
  std::string_view line;
  auto next_record = [&](const PlyElement& el, std::uint64_t i) {
    for (;;) {
      if (!in.next_line(&line))
        throw InputError(path, line_where(in.line() + 1),
                         "truncated: element '" + el.name + "' has " + std::to_string(i) +
                             " records, header says " + std::to_string(el.count));
      const char* p = line.data();
      skip_spaces(p, line.data() + line.size());
      if (p < line.data() + line.size()) return;  // blank lines carry no record
    }
  };
  for (std::size_t ei = 0; ei < h.elements.size(); ++ei) {
    const PlyElement& el = h.elements[ei];
    const bool is_vertex = static_cast<int>(ei) == h.vertex_element;
    const bool is_face = static_cast<int>(ei) == h.face_element;
    if (is_vertex) mesh->vertices_m.reserve(el.count);
    if (is_face) mesh->facets.reserve(el.count);
    for (std::uint64_t i = 0; i < el.count; ++i) {
      next_record(el, i);
      const char* p = line.data();
      const char* e = p + line.size();
      const std::string where = line_where(in.line());
      Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
      for (std::size_t k = 0; k < el.properties.size(); ++k) {
        const PlyProperty& pr = el.properties[k];
        std::int64_t n = 1;
        if (pr.is_list) {
          const std::string_view t = next_token(p, e);
          if (t.empty()) throw InputError(path, where, "truncated record: list count missing");
          if (!parse_int(t, &n) || n < 0)
            throw InputError(path, where, "non-numeric list count '" + std::string(t) + "'");
        }
        const bool face_list = is_face && static_cast<int>(k) == h.face_list;
        if (face_list) {
          check_face_size(n, path, where);
          corners.clear();
        }
        for (std::int64_t j = 0; j < n; ++j) {
          const std::string_view t = next_token(p, e);
          if (t.empty())
            throw InputError(path, where, "truncated record: property '" + pr.name + "' missing");
          double v = 0.0;
          if (face_list) {
            std::int64_t idx = 0;
            if (!parse_int(t, &idx))
              throw InputError(path, where, "non-numeric vertex index '" + std::string(t) + "'");
            if (idx < 0 || static_cast<std::uint64_t>(idx) >= mesh->vertices_m.size())
              throw InputError(path, where,
                               "vertex index " + std::to_string(idx) + " out of range (" +
                                   std::to_string(mesh->vertices_m.size()) + " vertices)");
            corners.push_back(static_cast<std::uint32_t>(idx));
          } else if (!parse_double(t, &v)) {
            throw InputError(
                path, where,
                "non-numeric value '" + std::string(t) + "' for property '" + pr.name + "'");
          }
          if (is_vertex) {
            if (static_cast<int>(k) == h.x) xyz.x() = v;
            if (static_cast<int>(k) == h.y) xyz.y() = v;
            if (static_cast<int>(k) == h.z) xyz.z() = v;
          }
        }
        if (face_list) add_polygon(corners.data(), corners.size(), mesh);
      }
      if (!next_token(p, e).empty())
        throw InputError(path, where, "more values than the element '" + el.name + "' declares");
      if (is_vertex) mesh->vertices_m.push_back(xyz * units_to_m);
    }
  }
  while (in.next_line(&line)) {
    const char* p = line.data();
    if (!next_token(p, line.data() + line.size()).empty())
      throw InputError(path, line_where(in.line()),
                       "more records than the header's element counts declare");
  }
}

void read_ply_binary(ChunkedFile& in, const PlyHeader& h, double units_to_m, bool swap,
                     TriangleMesh* mesh) {
  const std::string& path = in.path();
  std::vector<std::uint32_t> corners;
  for (std::size_t ei = 0; ei < h.elements.size(); ++ei) {
    const PlyElement& el = h.elements[ei];
    const bool is_vertex = static_cast<int>(ei) == h.vertex_element;
    const bool is_face = static_cast<int>(ei) == h.face_element;
    bool fixed = true;
    std::size_t record_size = 0;
    std::vector<std::size_t> offsets;
    for (const PlyProperty& pr : el.properties) {
      offsets.push_back(record_size);
      if (pr.is_list) fixed = false;
      record_size += ply_size(pr.type);
    }
    const std::string what = "element '" + el.name + "'";
    if (is_vertex) {
      mesh->vertices_m.reserve(el.count);
      if (!fixed) {
        throw InputError(path, line_where(el.header_line),
                         "bad header: list properties in the vertex element are not supported");
      }
      const PlyType tx = el.properties[h.x].type, ty = el.properties[h.y].type,
                    tz = el.properties[h.z].type;
      const std::size_t ox = offsets[h.x], oy = offsets[h.y], oz = offsets[h.z];
      for (std::uint64_t i = 0; i < el.count; ++i) {
        const std::uint64_t at = in.offset();
        const char* r = in.take(record_size, what.c_str());
        const Eigen::Vector3d v(load_binary(r + ox, tx, swap), load_binary(r + oy, ty, swap),
                                load_binary(r + oz, tz, swap));
        if (!v.allFinite())
          throw InputError(path, byte_where(at), "vertex " + std::to_string(i) + " not finite");
        mesh->vertices_m.push_back(v * units_to_m);
      }
      continue;
    }
    if (fixed) {
      // Skipped element of fixed-size records: consume in large pieces.
      std::uint64_t left = el.count * record_size;
      while (left > 0) {
        const std::size_t piece = static_cast<std::size_t>(std::min<std::uint64_t>(left, 1u << 20));
        in.take(piece, what.c_str());
        left -= piece;
      }
      continue;
    }
    if (is_face) mesh->facets.reserve(el.count);
    for (std::uint64_t i = 0; i < el.count; ++i) {
      const std::uint64_t record_at = in.offset();
      for (std::size_t k = 0; k < el.properties.size(); ++k) {
        const PlyProperty& pr = el.properties[k];
        if (!pr.is_list) {
          in.take(ply_size(pr.type), what.c_str());
          continue;
        }
        const std::int64_t n =
            load_binary_int(in.take(ply_size(pr.count_type), what.c_str()), pr.count_type, swap);
        if (n < 0)
          throw InputError(path, byte_where(record_at), "negative list count " + std::to_string(n));
        const std::size_t isz = ply_size(pr.type);
        const char* data = in.take(static_cast<std::size_t>(n) * isz, what.c_str());
        if (!(is_face && static_cast<int>(k) == h.face_list)) continue;
        check_face_size(n, path, byte_where(record_at));
        corners.resize(static_cast<std::size_t>(n));
        for (std::int64_t j = 0; j < n; ++j) {
          const std::int64_t idx = load_binary_int(data + j * isz, pr.type, swap);
          if (idx < 0 || static_cast<std::uint64_t>(idx) >= mesh->vertices_m.size())
            throw InputError(path, byte_where(record_at),
                             "face " + std::to_string(i) + ": vertex index " + std::to_string(idx) +
                                 " out of range (" + std::to_string(mesh->vertices_m.size()) +
                                 " vertices)");
          corners[j] = static_cast<std::uint32_t>(idx);
        }
        add_polygon(corners.data(), corners.size(), mesh);
      }
    }
  }
  if (!in.at_end())
    throw InputError(path, byte_where(in.offset()),
                     "more data than the header's element counts declare");
}

// ------------------------------------------------------------------------------------ writers

void put_bytes(std::string& buf, const void* p, std::size_t n) {
  buf.append(static_cast<const char*>(p), n);
}

bool host_is_little_endian() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

template <typename T>
void put_le(std::string& buf, T v) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, &v, sizeof(T));
  if (!host_is_little_endian()) std::reverse(bytes, bytes + sizeof(T));
  put_bytes(buf, bytes, sizeof(T));
}

bool is_ply_identifier(const std::string& s) {
  if (s.empty()) return false;
  for (char c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_')) return false;
  return true;
}

}  // namespace

TriangleMesh read_obj(const std::string& path, double units_to_m, bool weld) {
  check_units(units_to_m);
  ChunkedFile in(path);
  TriangleMesh mesh;
  mesh.source = path;
  std::vector<std::uint32_t> corners;
  std::int64_t max_index = -1;
  std::size_t max_index_line = 0;
  std::string_view line;
  while (in.next_line(&line)) {
    const char* p = line.data();
    const char* e = p + line.size();
    const std::string_view kw = next_token(p, e);
    if (kw.empty() || kw.front() == '#') continue;
    if (kw == "v") {
      Eigen::Vector3d v;
      for (int k = 0; k < 3; ++k) {
        const std::string_view t = next_token(p, e);
        if (t.empty())
          throw InputError(path, line_where(in.line()), "vertex with fewer than 3 coordinates");
        if (!parse_double(t, &v[k]))
          throw InputError(path, line_where(in.line()),
                           "non-numeric vertex coordinate '" + std::string(t) + "'");
      }
      mesh.vertices_m.push_back(v * units_to_m);
    } else if (kw == "f") {
      corners.clear();
      for (std::string_view t = next_token(p, e); !t.empty(); t = next_token(p, e)) {
        const std::string_view idx_text = t.substr(0, t.find('/'));
        std::int64_t idx = 0;
        if (!parse_int(idx_text, &idx))
          throw InputError(path, line_where(in.line()),
                           "non-numeric facet index '" + std::string(t) + "'");
        if (idx == 0) throw InputError(path, line_where(in.line()), "facet index 0 (1-based)");
        // Negative indices count back from the last vertex read so far.
        const std::int64_t resolved =
            idx > 0 ? idx - 1 : static_cast<std::int64_t>(mesh.vertices_m.size()) + idx;
        if (resolved < 0 || resolved > std::numeric_limits<std::uint32_t>::max() - 1)
          throw InputError(path, line_where(in.line()),
                           "facet index " + std::to_string(idx) + " out of range (" +
                               std::to_string(mesh.vertices_m.size()) + " vertices so far)");
        if (resolved > max_index) {
          max_index = resolved;
          max_index_line = in.line();
        }
        corners.push_back(static_cast<std::uint32_t>(resolved));
      }
      check_face_size(static_cast<std::int64_t>(corners.size()), path, line_where(in.line()));
      add_polygon(corners.data(), corners.size(), &mesh);
    }
    // vn, vt, g, o, s, usemtl, mtllib, l, p: nothing a shape model needs.
  }
  if (max_index >= static_cast<std::int64_t>(mesh.vertices_m.size()))
    throw InputError(path, line_where(max_index_line),
                     "facet index " + std::to_string(max_index + 1) + " out of range (" +
                         std::to_string(mesh.vertices_m.size()) + " vertices in the file)");
  if (mesh.vertices_m.empty()) throw InputError(path, line_where(in.line()), "no vertices");
  finish(&mesh, weld);
  return mesh;
}

TriangleMesh read_ply(const std::string& path, double units_to_m, bool weld) {
  check_units(units_to_m);
  ChunkedFile in(path);
  const PlyHeader h = read_ply_header(in);
  TriangleMesh mesh;
  mesh.source = path;
  if (h.format == PlyFormat::kAscii) {
    read_ply_ascii(in, h, units_to_m, &mesh);
  } else {
    const bool file_little = h.format == PlyFormat::kBinaryLittle;
    read_ply_binary(in, h, units_to_m, file_little != host_is_little_endian(), &mesh);
  }
  finish(&mesh, weld);
  return mesh;
}

TriangleMesh read_icq(const std::string& path, double units_to_m, bool weld) {
  check_units(units_to_m);
  ChunkedFile in(path);
  std::string_view line;
  std::int64_t q = 0;
  for (;;) {
    if (!in.next_line(&line)) throw InputError(path, line_where(in.line() + 1), "truncated: no q");
    const char* p = line.data();
    const std::string_view t = next_token(p, line.data() + line.size());
    if (t.empty()) continue;
    if (!parse_int(t, &q) || q < 1 || q > 20000)
      throw InputError(
          path, line_where(in.line()),
          "first line must be the grid size q (1..20000), got '" + std::string(t) + "'");
    break;
  }
  const std::size_t side = static_cast<std::size_t>(q) + 1;
  const std::size_t n = 6 * side * side;
  TriangleMesh mesh;
  mesh.source = path;
  mesh.vertices_m.reserve(n);
  while (mesh.vertices_m.size() < n) {
    if (!in.next_line(&line))
      throw InputError(path, line_where(in.line() + 1),
                       "truncated: " + std::to_string(mesh.vertices_m.size()) + " of " +
                           std::to_string(n) + " vertex lines for q = " + std::to_string(q));
    const char* p = line.data();
    const char* e = p + line.size();
    skip_spaces(p, e);
    if (p == e) continue;
    Eigen::Vector3d v;
    for (int k = 0; k < 3; ++k) {
      const std::string_view t = next_token(p, e);
      if (t.empty())
        throw InputError(path, line_where(in.line()), "vertex line with fewer than 3 values");
      if (!parse_double(t, &v[k]))
        throw InputError(path, line_where(in.line()), "non-numeric value '" + std::string(t) + "'");
    }
    const std::string_view albedo = next_token(p, e);
    double ignored = 0.0;
    if (!albedo.empty() && !parse_double(albedo, &ignored))
      throw InputError(path, line_where(in.line()),
                       "non-numeric albedo '" + std::string(albedo) + "'");
    if (!next_token(p, e).empty())
      throw InputError(path, line_where(in.line()), "more than 4 values on a vertex line");
    mesh.vertices_m.push_back(v * units_to_m);
  }
  while (in.next_line(&line)) {
    const char* p = line.data();
    if (!next_token(p, line.data() + line.size()).empty())
      throw InputError(path, line_where(in.line()),
                       "more vertex lines than 6 (q+1)^2 = " + std::to_string(n));
  }
  // Vertex (i, j) of face f is line f (q+1)^2 + j (q+1) + i (i fastest). The winding that the
  // grid's (i, j) axes give depends on the face's layout, so each face's winding is chosen by
  // the sign of its volume contribution about the body's centroid (outward: positive).
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& v : mesh.vertices_m) centroid += v;
  centroid /= static_cast<double>(n);
  const auto id = [&](std::size_t f, std::size_t i, std::size_t j) {
    return static_cast<std::uint32_t>(f * side * side + j * side + i);
  };
  mesh.facets.reserve(12 * static_cast<std::size_t>(q) * q);
  for (std::size_t f = 0; f < 6; ++f) {
    const std::size_t first = mesh.facets.size();
    double volume6 = 0.0;
    for (std::size_t j = 0; j < static_cast<std::size_t>(q); ++j) {
      for (std::size_t i = 0; i < static_cast<std::size_t>(q); ++i) {
        const std::uint32_t quad[4] = {id(f, i, j), id(f, i + 1, j), id(f, i + 1, j + 1),
                                       id(f, i, j + 1)};
        const std::array<std::uint32_t, 3> tris[2] = {{quad[0], quad[1], quad[2]},
                                                      {quad[0], quad[2], quad[3]}};
        for (const auto& t : tris) {
          const Eigen::Vector3d a = mesh.vertices_m[t[0]] - centroid;
          const Eigen::Vector3d b = mesh.vertices_m[t[1]] - centroid;
          const Eigen::Vector3d c = mesh.vertices_m[t[2]] - centroid;
          volume6 += a.dot(b.cross(c));
          mesh.facets.push_back(t);
        }
      }
    }
    if (volume6 < 0.0) {
      for (std::size_t k = first; k < mesh.facets.size(); ++k)
        std::swap(mesh.facets[k][1], mesh.facets[k][2]);
    }
  }
  finish(&mesh, weld);
  return mesh;
}

// ---------------------------------------------------------------------------------------- DSK
// A SPICE DSK (type 2 plate model segments, read by lidar/spice): the file gives its own unit
// (km, converted to metres by the reader), so units_to_m does not apply. Every segment's plates
// join one mesh.
namespace {
TriangleMesh read_dsk_mesh(const std::string& path, bool weld) {
  TriangleMesh mesh;
  mesh.source = path;
  lidar::spice::DskPlateModel joined = lidar::spice::read_dsk_joined(path);
  mesh.vertices_m = std::move(joined.vertices_m);
  mesh.facets = std::move(joined.plates);
  finish(&mesh, weld);
  return mesh;
}
}  // namespace

TriangleMesh read_mesh(const std::string& path, double units_to_m, bool weld) {
  const std::string ext = lower_extension(path);
  if (ext == "bds") return read_dsk_mesh(path, weld);
  if (ext == "obj") return read_obj(path, units_to_m, weld);
  if (ext == "ply") return read_ply(path, units_to_m, weld);
  if (ext == "icq" || ext == "txt") return read_icq(path, units_to_m, weld);
  throw InputError(
      path, "",
      "unknown shape-model extension '." + ext + "' (expected .obj, .ply, .icq, .txt or .bds)");
}

void write_ply(const std::string& path, const TriangleMesh& mesh) {
  for (const auto& f : mesh.facets)
    for (std::uint32_t v : f)
      if (v >= mesh.vertices_m.size())
        throw std::invalid_argument("write_ply: facet index out of range");
  lidar::write_file_atomically(
      path,
      [&](std::ostream& out) {
        out << "ply\nformat binary_little_endian 1.0\ncomment xcal triangle mesh, metres\n"
            << "element vertex " << mesh.vertices_m.size() << "\n"
            << "property double x\nproperty double y\nproperty double z\n"
            << "element face " << mesh.facets.size() << "\n"
            << "property list uchar uint vertex_indices\nend_header\n";
        std::string buf;
        constexpr std::size_t kFlush = 4u << 20;
        buf.reserve(kFlush + 64);
        for (const auto& v : mesh.vertices_m) {
          put_le(buf, v.x());
          put_le(buf, v.y());
          put_le(buf, v.z());
          if (buf.size() >= kFlush) {
            out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
            buf.clear();
          }
        }
        for (const auto& f : mesh.facets) {
          buf.push_back(3);
          put_le(buf, f[0]);
          put_le(buf, f[1]);
          put_le(buf, f[2]);
          if (buf.size() >= kFlush) {
            out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
            buf.clear();
          }
        }
        out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
      },
      true);
}

void write_point_cloud_ply(const std::string& path, const std::vector<Eigen::Vector3d>& points,
                           const std::vector<float>* scalar, const std::string& scalar_name,
                           const std::vector<std::array<std::uint8_t, 3>>* rgb) {
  if (scalar != nullptr && scalar->size() != points.size())
    throw std::invalid_argument("write_point_cloud_ply: scalar size " +
                                std::to_string(scalar->size()) + " != points size " +
                                std::to_string(points.size()));
  if (rgb != nullptr && rgb->size() != points.size())
    throw std::invalid_argument("write_point_cloud_ply: rgb size " + std::to_string(rgb->size()) +
                                " != points size " + std::to_string(points.size()));
  if (scalar != nullptr && !is_ply_identifier(scalar_name))
    throw std::invalid_argument("write_point_cloud_ply: scalar name '" + scalar_name +
                                "' is not a PLY identifier ([A-Za-z0-9_]+)");
  lidar::write_file_atomically(
      path,
      [&](std::ostream& out) {
        out << "ply\nformat binary_little_endian 1.0\ncomment xcal point cloud, metres\n"
            << "element vertex " << points.size() << "\n"
            << "property double x\nproperty double y\nproperty double z\n";
        if (scalar != nullptr) out << "property float " << scalar_name << "\n";
        if (rgb != nullptr)
          out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
        out << "end_header\n";
        std::string buf;
        constexpr std::size_t kFlush = 4u << 20;
        buf.reserve(kFlush + 64);
        for (std::size_t i = 0; i < points.size(); ++i) {
          put_le(buf, points[i].x());
          put_le(buf, points[i].y());
          put_le(buf, points[i].z());
          if (scalar != nullptr) put_le(buf, (*scalar)[i]);
          if (rgb != nullptr) put_bytes(buf, (*rgb)[i].data(), 3);
          if (buf.size() >= kFlush) {
            out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
            buf.clear();
          }
        }
        out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
      },
      true);
}

}  // namespace xcal::dtm
