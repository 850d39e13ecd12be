// OLA Level 2: byte-exact record coding, the PDS4 label (writer and a small XML checker that
// needs no XML library), and the chunked, TBB-parallel decoder into a ShotTable.
#include "lidar/ola_l2.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <stdexcept>
#include <utility>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"

namespace xcal::lidar {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr float kNaNf = std::numeric_limits<float>::quiet_NaN();
/// Records decoded per read: 65536 x 186 B = 12 MiB, so the file's bytes never all sit in
/// memory at once (a 3.24 M-record file is 603 MB) while each read stays large.
constexpr std::size_t kRecordsPerChunk = 65536;

// 0-based byte offsets of the fields (the table's 1-based offsets minus one).
constexpr std::size_t kMet = 0, kMetOffset = 18, kUtc = 26, kEt = 50, kScanOlaTime = 58,
                      kPowerCycle = 66, kLaserSelection = 68, kScanMode = 70, kFlagStatus = 72,
                      kRange = 74, kAzimuth = 82, kElevation = 90, kIntensityT0 = 98,
                      kIntensityTrr = 106, kX = 114, kY = 122, kZ = 130, kElongitude = 138,
                      kLatitude = 146, kRadius = 154, kScx = 162, kScy = 170, kScz = 178;
constexpr std::size_t kMetLength = 18, kUtcLength = 24;

// Explicit little-endian loads and stores: correct on any host, a plain move on x86.
double load_f64(const std::uint8_t* p) {
  std::uint64_t u = 0;
  for (int i = 7; i >= 0; --i) u = (u << 8) | p[i];
  double d;
  std::memcpy(&d, &u, sizeof d);
  return d;
}
std::int16_t load_i16(const std::uint8_t* p) {
  return static_cast<std::int16_t>(static_cast<std::uint16_t>(p[0] | (p[1] << 8)));
}
void store_f64(std::uint8_t* p, double d) {
  std::uint64_t u;
  std::memcpy(&u, &d, sizeof u);
  for (int i = 0; i < 8; ++i) p[i] = static_cast<std::uint8_t>(u >> (8 * i));
}
void store_i16(std::uint8_t* p, std::int16_t v) {
  const auto u = static_cast<std::uint16_t>(v);
  p[0] = static_cast<std::uint8_t>(u & 0xff);
  p[1] = static_cast<std::uint8_t>(u >> 8);
}
void store_ascii(std::uint8_t* p, const std::string& s, std::size_t length, const char* name) {
  if (s.size() > length) {
    throw std::invalid_argument(std::string("encode_ola_record: ") + name + " \"" + s +
                                "\" is longer than " + std::to_string(length) + " characters");
  }
  std::memset(p, ' ', length);
  std::memcpy(p, s.data(), s.size());
}
std::string load_ascii(const std::uint8_t* p, std::size_t length) {
  std::string s(reinterpret_cast<const char*>(p), length);
  const auto nul = s.find('\0');
  if (nul != std::string::npos) s.resize(nul);
  while (!s.empty() && s.back() == ' ') s.pop_back();
  return s;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(const std::string& s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return "";
  return s.substr(first, s.find_last_not_of(" \t\r\n") - first + 1);
}

/// Reads exactly `size` bytes at `offset` (a loop: read() may return less).
bool read_exact(int fd, std::uint8_t* buffer, std::size_t size, std::uint64_t offset) {
  std::size_t done = 0;
  while (done < size) {
    const ssize_t got = ::pread(fd, buffer + done, size - done, static_cast<off_t>(offset + done));
    if (got < 0 && errno == EINTR) continue;
    if (got <= 0) return false;
    done += static_cast<std::size_t>(got);
  }
  return true;
}

/// An open file descriptor, closed on scope exit.
class FileDescriptor {
 public:
  explicit FileDescriptor(const std::string& path) : fd_(::open(path.c_str(), O_RDONLY)) {}
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  ~FileDescriptor() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }

 private:
  int fd_;
};

std::uint64_t file_size_or_throw(const std::string& path, const FileDescriptor& fd) {
  if (fd.get() < 0) throw InputError(path, "", std::string("cannot open: ") + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0 || !S_ISREG(st.st_mode)) {
    throw InputError(path, "", "not a regular file");
  }
  return static_cast<std::uint64_t>(st.st_size);
}

// --- a minimal XML reader for the label -----------------------------------------------------

/// Calls on_close(local_name, parent_local_name, text) for every element as it closes (text:
/// its own character data, trimmed, entities &lt; &gt; &amp; &quot; &apos; decoded). Skips the
/// prolog, comments, processing instructions and DOCTYPE; namespace prefixes are dropped.
template <typename OnOpen, typename OnClose>
void scan_xml(const std::string& label_path, const std::string& xml, OnOpen on_open,
              OnClose on_close) {
  struct Open {
    std::string name;
    std::string text;
  };
  std::vector<Open> stack;
  const auto local = [](const std::string& qname) {
    const auto colon = qname.find(':');
    return colon == std::string::npos ? qname : qname.substr(colon + 1);
  };
  const auto fail = [&](std::size_t at, const std::string& what) {
    throw InputError(label_path, "byte " + std::to_string(at), "malformed XML: " + what);
  };
  const auto decode = [](std::string s) {
    static const std::pair<const char*, char> kEntities[] = {
        {"&lt;", '<'}, {"&gt;", '>'}, {"&quot;", '"'}, {"&apos;", '\''}, {"&amp;", '&'}};
    for (const auto& [entity, ch] : kEntities) {
      for (std::size_t at = s.find(entity); at != std::string::npos; at = s.find(entity, at + 1)) {
        s.replace(at, std::strlen(entity), 1, ch);
      }
    }
    return s;
  };
  std::size_t pos = 0;
  const std::size_t n = xml.size();
  while (pos < n) {
    if (xml[pos] != '<') {
      const std::size_t next = xml.find('<', pos);
      const std::size_t end = next == std::string::npos ? n : next;
      if (!stack.empty()) stack.back().text.append(xml, pos, end - pos);
      pos = end;
      continue;
    }
    if (xml.compare(pos, 4, "<!--") == 0) {
      const std::size_t end = xml.find("-->", pos + 4);
      if (end == std::string::npos) fail(pos, "unterminated comment");
      pos = end + 3;
    } else if (xml.compare(pos, 9, "<![CDATA[") == 0) {
      const std::size_t end = xml.find("]]>", pos + 9);
      if (end == std::string::npos) fail(pos, "unterminated CDATA");
      if (!stack.empty()) stack.back().text.append(xml, pos + 9, end - pos - 9);
      pos = end + 3;
    } else if (xml.compare(pos, 2, "<?") == 0 || xml.compare(pos, 2, "<!") == 0) {
      const std::size_t end = xml.find('>', pos);
      if (end == std::string::npos) fail(pos, "unterminated declaration");
      pos = end + 1;
    } else if (xml.compare(pos, 2, "</") == 0) {
      const std::size_t end = xml.find('>', pos);
      if (end == std::string::npos) fail(pos, "unterminated end tag");
      const std::string name = local(trim(xml.substr(pos + 2, end - pos - 2)));
      if (stack.empty() || stack.back().name != name) {
        fail(pos, "end tag </" + name + "> does not close <" +
                      (stack.empty() ? std::string("nothing") : stack.back().name) + ">");
      }
      Open closing = std::move(stack.back());
      stack.pop_back();
      on_close(closing.name, stack.empty() ? std::string() : stack.back().name,
               decode(trim(closing.text)));
      pos = end + 1;
    } else {
      // A start tag; attribute values may hold '>' inside quotes.
      std::size_t end = pos + 1;
      char quote = 0;
      while (end < n && (quote != 0 || xml[end] != '>')) {
        if (quote == 0 && (xml[end] == '"' || xml[end] == '\'')) {
          quote = xml[end];
        } else if (quote != 0 && xml[end] == quote) {
          quote = 0;
        }
        ++end;
      }
      if (end >= n) fail(pos, "unterminated start tag");
      const bool self_closing = xml[end - 1] == '/';
      std::size_t name_end = pos + 1;
      while (name_end < end && !std::isspace(static_cast<unsigned char>(xml[name_end])) &&
             xml[name_end] != '/' && xml[name_end] != '>') {
        ++name_end;
      }
      const std::string name = local(xml.substr(pos + 1, name_end - pos - 1));
      if (name.empty()) fail(pos, "empty tag name");
      on_open(name, stack.empty() ? std::string() : stack.back().name);
      if (self_closing) {
        on_close(name, stack.empty() ? std::string() : stack.back().name, std::string());
      } else {
        stack.push_back({name, {}});
      }
      pos = end + 1;
    }
  }
  if (!stack.empty()) fail(n, "element <" + stack.back().name + "> is not closed");
}

bool parse_int(const std::string& s, long long& value) {
  if (s.empty()) return false;
  char* end = nullptr;
  errno = 0;
  value = std::strtoll(s.c_str(), &end, 10);
  return end == s.c_str() + s.size() && errno == 0;
}

std::string xml_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '&':
        out += "&amp;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

const char* field_description(const std::string& name) {
  static const std::pair<const char*, const char*> kDescriptions[] = {
      {"met", "Spacecraft clock string 1/SSSSSSSSSS.TTTTT of the shot."},
      {"met_offset", "Spacecraft clock ticks of the shot."},
      {"utc", "UTC of the shot, yyyy-dddThh:mm:ss.ssssss (day of year)."},
      {"et", "Emission epoch, TDB seconds past J2000 (SPICE ephemeris time)."},
      {"scan_ola_time", "OLA scan time."},
      {"power_cycle", "OLA power cycle counter."},
      {"laser_selection", "0 high-energy laser (HELT), 1 low-energy laser (LELT)."},
      {"scan_mode", "0 raster, 1 linear, 2 fixed."},
      {"flag_status",
       "0 valid, 1 valid with overflow, 2 no return, 3 missing; plus 100 with the demodulator "
       "on."},
      {"range", "Range to the surface."},
      {"azimuth", "Scan mirror azimuth."},
      {"elevation", "Scan mirror elevation."},
      {"intensity_t0", "Intensity of the outgoing pulse."},
      {"intensity_trr", "Intensity of the return."},
      {"x", "Spot position X, body-fixed frame (geometric)."},
      {"y", "Spot position Y, body-fixed frame (geometric)."},
      {"z", "Spot position Z, body-fixed frame (geometric)."},
      {"elongitude", "East longitude of the spot."},
      {"latitude", "Latitude of the spot."},
      {"radius", "Radius of the spot from the body centre."},
      {"scx", "Spacecraft position X, body-fixed frame, at et."},
      {"scy", "Spacecraft position Y, body-fixed frame, at et."},
      {"scz", "Spacecraft position Z, body-fixed frame, at et."}};
  for (const auto& [field, text] : kDescriptions) {
    if (name == field) return text;
  }
  return "";
}

std::string label_text(const std::string& data_path, const std::vector<OlaRecord>& records) {
  const std::string file_name = std::filesystem::path(data_path).filename().string();
  const std::string stem = std::filesystem::path(data_path).stem().string();
  const auto date_time = [](const char* tag, const std::string& utc) {
    if (utc.empty()) {
      return std::string("      <") + tag + " xsi:nil=\"true\" nilReason=\"missing\"/>\n";
    }
    return std::string("      <") + tag + ">" + xml_escape(utc) + "Z</" + tag + ">\n";
  };
  std::string x;
  x += "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  x += "<?xml-model href=\"https://pds.nasa.gov/pds4/pds/v1/PDS4_PDS_1B00.sch\" "
       "schematypens=\"http://purl.oclc.org/dsdl/schematron\"?>\n";
  x += "<Product_Observational xmlns=\"http://pds.nasa.gov/pds4/pds/v1\"\n"
       "    xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\"\n"
       "    xsi:schemaLocation=\"http://pds.nasa.gov/pds4/pds/v1 "
       "https://pds.nasa.gov/pds4/pds/v1/PDS4_PDS_1B00.xsd\">\n";
  x += "  <Identification_Area>\n";
  x += "    <logical_identifier>urn:nasa:pds:orex.ola:data_calibrated:" + xml_escape(lower(stem)) +
       "</logical_identifier>\n";
  x += "    <version_id>2.0</version_id>\n";
  x += "    <title>OSIRIS-REx OLA Level 2 science data: " + xml_escape(file_name) + "</title>\n";
  x += "    <information_model_version>1.11.0.0</information_model_version>\n";
  x += "    <product_class>Product_Observational</product_class>\n";
  x += "  </Identification_Area>\n";
  x += "  <Observation_Area>\n";
  x += "    <Time_Coordinates>\n";
  x += date_time("start_date_time", records.empty() ? std::string() : records.front().utc);
  x += date_time("stop_date_time", records.empty() ? std::string() : records.back().utc);
  x += "    </Time_Coordinates>\n";
  x += "    <Investigation_Area>\n"
       "      <name>Origins, Spectral Interpretation, Resource Identification, Security, "
       "Regolith Explorer</name>\n"
       "      <type>Mission</type>\n"
       "      <Internal_Reference>\n"
       "        <lid_reference>urn:nasa:pds:context:investigation:mission.orex</lid_reference>\n"
       "        <reference_type>data_to_investigation</reference_type>\n"
       "      </Internal_Reference>\n"
       "    </Investigation_Area>\n";
  x += "    <Observing_System>\n"
       "      <Observing_System_Component>\n"
       "        <name>OSIRIS-REx Laser Altimeter</name>\n"
       "        <type>Instrument</type>\n"
       "      </Observing_System_Component>\n"
       "    </Observing_System>\n";
  x += "    <Target_Identification>\n"
       "      <name>(101955) Bennu</name>\n"
       "      <type>Asteroid</type>\n"
       "    </Target_Identification>\n";
  x += "  </Observation_Area>\n";
  x += "  <File_Area_Observational>\n";
  x += "    <File>\n";
  x += "      <file_name>" + xml_escape(file_name) + "</file_name>\n";
  x += "      <records>" + std::to_string(records.size()) + "</records>\n";
  x += "    </File>\n";
  x += "    <Table_Binary>\n";
  x += "      <name>OLA Level 2 science records</name>\n";
  x += "      <offset unit=\"byte\">0</offset>\n";
  x += "      <records>" + std::to_string(records.size()) + "</records>\n";
  x += "      <Record_Binary>\n";
  x += "        <fields>" + std::to_string(ola_l2_layout().size()) + "</fields>\n";
  x += "        <groups>0</groups>\n";
  x += "        <record_length unit=\"byte\">" + std::to_string(kOlaRecordBytes) +
       "</record_length>\n";
  int number = 0;
  for (const OlaField& f : ola_l2_layout()) {
    x += "        <Field_Binary>\n";
    x += std::string("          <name>") + f.name + "</name>\n";
    x += "          <field_number>" + std::to_string(++number) + "</field_number>\n";
    x += "          <field_location unit=\"byte\">" + std::to_string(f.location) +
         "</field_location>\n";
    x += std::string("          <data_type>") + f.pds4_data_type + "</data_type>\n";
    x += "          <field_length unit=\"byte\">" + std::to_string(f.length) + "</field_length>\n";
    if (f.unit[0] != '\0') x += std::string("          <unit>") + f.unit + "</unit>\n";
    x += std::string("          <description>") + field_description(f.name) + "</description>\n";
    x += "        </Field_Binary>\n";
  }
  x += "      </Record_Binary>\n";
  x += "    </Table_Binary>\n";
  x += "  </File_Area_Observational>\n";
  x += "</Product_Observational>\n";
  return x;
}

}  // namespace

const std::vector<OlaField>& ola_l2_layout() {
  static const std::vector<OlaField> kLayout = {
      {"met", 1, 18, "ASCII_String", ""},
      {"met_offset", 19, 8, "IEEE754LSBDouble", ""},
      {"utc", 27, 24, "ASCII_String", ""},
      {"et", 51, 8, "IEEE754LSBDouble", "s"},
      {"scan_ola_time", 59, 8, "IEEE754LSBDouble", "s"},
      {"power_cycle", 67, 2, "SignedLSB2", ""},
      {"laser_selection", 69, 2, "SignedLSB2", ""},
      {"scan_mode", 71, 2, "SignedLSB2", ""},
      {"flag_status", 73, 2, "SignedLSB2", ""},
      {"range", 75, 8, "IEEE754LSBDouble", "mm"},
      {"azimuth", 83, 8, "IEEE754LSBDouble", "mrad"},
      {"elevation", 91, 8, "IEEE754LSBDouble", "mrad"},
      {"intensity_t0", 99, 8, "IEEE754LSBDouble", ""},
      {"intensity_trr", 107, 8, "IEEE754LSBDouble", ""},
      {"x", 115, 8, "IEEE754LSBDouble", "m"},
      {"y", 123, 8, "IEEE754LSBDouble", "m"},
      {"z", 131, 8, "IEEE754LSBDouble", "m"},
      {"elongitude", 139, 8, "IEEE754LSBDouble", "deg"},
      {"latitude", 147, 8, "IEEE754LSBDouble", "deg"},
      {"radius", 155, 8, "IEEE754LSBDouble", "km"},
      {"scx", 163, 8, "IEEE754LSBDouble", "m"},
      {"scy", 171, 8, "IEEE754LSBDouble", "m"},
      {"scz", 179, 8, "IEEE754LSBDouble", "m"},
  };
  return kLayout;
}

void encode_ola_record(const OlaRecord& r, std::uint8_t* out) {
  store_ascii(out + kMet, r.met, kMetLength, "met");
  store_f64(out + kMetOffset, r.met_offset);
  store_ascii(out + kUtc, r.utc, kUtcLength, "utc");
  store_f64(out + kEt, r.et);
  store_f64(out + kScanOlaTime, r.scan_ola_time);
  store_i16(out + kPowerCycle, r.power_cycle);
  store_i16(out + kLaserSelection, r.laser_selection);
  store_i16(out + kScanMode, r.scan_mode);
  store_i16(out + kFlagStatus, r.flag_status);
  store_f64(out + kRange, r.range_mm);
  store_f64(out + kAzimuth, r.azimuth_mrad);
  store_f64(out + kElevation, r.elevation_mrad);
  store_f64(out + kIntensityT0, r.intensity_t0);
  store_f64(out + kIntensityTrr, r.intensity_trr);
  store_f64(out + kX, r.x_m);
  store_f64(out + kY, r.y_m);
  store_f64(out + kZ, r.z_m);
  store_f64(out + kElongitude, r.elongitude_deg);
  store_f64(out + kLatitude, r.latitude_deg);
  store_f64(out + kRadius, r.radius_km);
  store_f64(out + kScx, r.scx_m);
  store_f64(out + kScy, r.scy_m);
  store_f64(out + kScz, r.scz_m);
}

OlaRecord decode_ola_record(const std::uint8_t* in) {
  OlaRecord r;
  r.met = load_ascii(in + kMet, kMetLength);
  r.met_offset = load_f64(in + kMetOffset);
  r.utc = load_ascii(in + kUtc, kUtcLength);
  r.et = load_f64(in + kEt);
  r.scan_ola_time = load_f64(in + kScanOlaTime);
  r.power_cycle = load_i16(in + kPowerCycle);
  r.laser_selection = load_i16(in + kLaserSelection);
  r.scan_mode = load_i16(in + kScanMode);
  r.flag_status = load_i16(in + kFlagStatus);
  r.range_mm = load_f64(in + kRange);
  r.azimuth_mrad = load_f64(in + kAzimuth);
  r.elevation_mrad = load_f64(in + kElevation);
  r.intensity_t0 = load_f64(in + kIntensityT0);
  r.intensity_trr = load_f64(in + kIntensityTrr);
  r.x_m = load_f64(in + kX);
  r.y_m = load_f64(in + kY);
  r.z_m = load_f64(in + kZ);
  r.elongitude_deg = load_f64(in + kElongitude);
  r.latitude_deg = load_f64(in + kLatitude);
  r.radius_km = load_f64(in + kRadius);
  r.scx_m = load_f64(in + kScx);
  r.scy_m = load_f64(in + kScy);
  r.scz_m = load_f64(in + kScz);
  return r;
}

std::string ola_label_path(const std::string& l2_path) {
  std::filesystem::path p(l2_path);
  p.replace_extension(".xml");
  return p.string();
}

void write_ola_l2(const std::string& path, const std::vector<OlaRecord>& records,
                  bool write_label) {
  // Encode everything first so that a bad record (over-long met) leaves no file behind.
  write_file_atomically(
      path,
      [&](std::ostream& out) {
        std::vector<std::uint8_t> buffer(kOlaRecordBytes * 4096);
        std::size_t filled = 0;
        for (const OlaRecord& r : records) {
          encode_ola_record(r, buffer.data() + filled);
          filled += kOlaRecordBytes;
          if (filled == buffer.size()) {
            out.write(reinterpret_cast<const char*>(buffer.data()),
                      static_cast<std::streamsize>(filled));
            filled = 0;
          }
        }
        out.write(reinterpret_cast<const char*>(buffer.data()),
                  static_cast<std::streamsize>(filled));
      },
      /*binary=*/true);
  if (write_label) {
    const std::string text = label_text(path, records);
    write_file_atomically(ola_label_path(path), [&](std::ostream& out) { out << text; });
  }
}

void check_ola_label(const std::string& label_path) {
  std::string xml;
  {
    FileDescriptor fd(label_path);
    const std::uint64_t size = file_size_or_throw(label_path, fd);
    if (size > (64u << 20)) throw InputError(label_path, "", "label larger than 64 MiB");
    xml.resize(size);
    if (size > 0 && !read_exact(fd.get(), reinterpret_cast<std::uint8_t*>(xml.data()), size, 0)) {
      throw InputError(label_path, "", "read error");
    }
  }
  struct LabelField {
    std::string name;
    std::string location;
    bool has_location = false;
  };
  std::vector<LabelField> fields;
  LabelField current;
  int tables_seen = 0;    // only the first Table_Binary is read
  bool in_table = false;  // inside the first Table_Binary
  std::string record_length, offset;
  bool have_record_length = false, have_offset = false;
  scan_xml(
      label_path, xml,
      [&](const std::string& name, const std::string&) {
        if (name == "Table_Binary" && ++tables_seen == 1) in_table = true;
        if (in_table && name == "Field_Binary") current = LabelField{};
      },
      [&](const std::string& name, const std::string& parent, const std::string& text) {
        if (!in_table) return;
        if (name == "Table_Binary") {
          in_table = false;
        } else if (name == "offset" && parent == "Table_Binary") {
          offset = text;
          have_offset = true;
        } else if (name == "record_length" && parent == "Record_Binary" && !have_record_length) {
          record_length = text;
          have_record_length = true;
        } else if (name == "name" && parent == "Field_Binary") {
          current.name = text;
        } else if (name == "field_location" && parent == "Field_Binary") {
          current.location = text;
          current.has_location = true;
        } else if (name == "Field_Binary") {
          fields.push_back(current);
        }
      });
  if (tables_seen == 0) {
    throw InputError(label_path, "Table_Binary", "the label describes no binary table");
  }
  long long value = 0;
  if (have_offset && (!parse_int(offset, value) || value != 0)) {
    throw InputError(label_path, "offset",
                     "table offset \"" + offset + "\" bytes: xcal reads OLA tables at offset 0");
  }
  if (!have_record_length) {
    throw InputError(label_path, "record_length", "missing under Record_Binary");
  }
  if (!parse_int(record_length, value) || value != static_cast<long long>(kOlaRecordBytes)) {
    throw InputError(label_path, "record_length",
                     "is \"" + record_length + "\", the OLA Level 2 layout has 186 bytes");
  }
  for (const OlaField& expected : ola_l2_layout()) {
    const std::string where = std::string("field ") + expected.name;
    const auto by_name = std::find_if(fields.begin(), fields.end(), [&](const LabelField& f) {
      return lower(f.name) == expected.name;
    });
    if (by_name != fields.end()) {
      if (!by_name->has_location || !parse_int(by_name->location, value) ||
          value != expected.location) {
        throw InputError(label_path, where,
                         "field_location \"" + by_name->location +
                             "\", the OLA Level 2 layout "
                             "has " +
                             std::to_string(expected.location));
      }
      continue;
    }
    const auto by_location = std::find_if(fields.begin(), fields.end(), [&](const LabelField& f) {
      return f.has_location && parse_int(f.location, value) && value == expected.location;
    });
    if (by_location != fields.end()) {
      throw InputError(label_path, where,
                       "the label names the field at byte " + std::to_string(expected.location) +
                           " \"" + by_location->name + "\", the OLA Level 2 layout has \"" +
                           expected.name + "\"");
    }
    throw InputError(label_path, where, "missing from the label");
  }
}

std::vector<OlaRecord> read_ola_records(const std::string& path, std::size_t first,
                                        std::size_t count) {
  FileDescriptor fd(path);
  const std::uint64_t size = file_size_or_throw(path, fd);
  const std::uint64_t complete = size / kOlaRecordBytes;
  std::vector<OlaRecord> records;
  if (first >= complete) return records;
  const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(count, complete - first));
  std::vector<std::uint8_t> buffer(n * kOlaRecordBytes);
  if (n > 0 && !read_exact(fd.get(), buffer.data(), buffer.size(), first * kOlaRecordBytes)) {
    throw InputError(path, "record " + std::to_string(first), "read error");
  }
  records.reserve(n);
  for (std::size_t i = 0; i < n; ++i)
    records.push_back(decode_ola_record(&buffer[i * kOlaRecordBytes]));
  return records;
}

std::size_t OlaScan::memory_bytes() const {
  std::size_t bytes = shots.memory_bytes() + spot_B_m.capacity() * sizeof(Eigen::Vector3f);
  for (const auto& f : files) bytes += sizeof f + f.path.capacity();
  for (const auto& w : warnings) bytes += sizeof w + w.capacity();
  return bytes;
}

namespace {

// Pass 1 of read_ola_scan: each file's span of shots (its labels checked where present), so that
// the table is allocated once. Returns the file sizes.
std::vector<std::uint64_t> span_files(const std::vector<std::string>& l2_paths, OlaScan* scan) {
  std::vector<std::uint64_t> sizes;
  std::size_t total = 0;
  for (const std::string& path : l2_paths) {
    FileDescriptor fd(path);
    const std::uint64_t size = file_size_or_throw(path, fd);
    OlaFileSpan span;
    span.path = path;
    span.first_shot = total;
    span.records = static_cast<std::size_t>(size / kOlaRecordBytes);
    span.truncated = size % kOlaRecordBytes != 0;
    const std::string label = ola_label_path(path);
    std::error_code ec;
    if (label != path && std::filesystem::exists(label, ec)) {
      check_ola_label(label);
      span.label_checked = true;
    }
    total += span.records + (span.truncated ? 1 : 0);
    if (total > std::numeric_limits<std::uint32_t>::max()) {
      throw InputError(path, "", "more than 2^32 records in one scan");
    }
    sizes.push_back(size);
    scan->files.push_back(std::move(span));
  }
  return sizes;
}

// The shot table sized for every span (a truncated file's partial record is one more shot).
void allocate_shots(OlaScan* scan) {
  const OlaFileSpan* last = scan->files.empty() ? nullptr : &scan->files.back();
  const std::size_t total = last ? last->first_shot + last->records + (last->truncated ? 1 : 0) : 0;
  ShotTable& s = scan->shots;
  s.t_emit_tdb_s.resize(total);
  s.range_m.resize(total);
  s.los_L.resize(total);
  s.intensity_dn.resize(total);
  s.index.resize(total);
  s.pixel.assign(total, 0);
  s.status.resize(total);
  scan->spot_B_m.resize(total);
}

// A record's status from its flag (docs/formats.md: 0/1/100/101 a return, 2/102 none, 3/103
// missing), its range and angles and its epoch.
ShotStatus ola_shot_status(std::int16_t flag, double range_mm, bool angles_ok, double et) {
  ShotStatus status = ShotStatus::kBadValue;
  switch (flag) {
    case 0:
    case 1:
    case 100:
    case 101:
      status = (std::isfinite(range_mm) && range_mm > 0.0 && angles_ok) ? ShotStatus::kValid
                                                                        : ShotStatus::kBadValue;
      break;
    case 2:
    case 102:
      status = ShotStatus::kNoReturn;
      break;
    case 3:
    case 103:
      status = ShotStatus::kMissing;
      break;
    default:
      status = ShotStatus::kBadValue;
  }
  if (!std::isfinite(et)) status = ShotStatus::kBadValue;
  return status;
}

// One record's bytes into shot k.
void decode_shot(const std::uint8_t* rec, std::size_t k, OlaScan* scan) {
  ShotTable& s = scan->shots;
  const double et = load_f64(rec + kEt);
  const std::int16_t flag = load_i16(rec + kFlagStatus);
  const double range_mm = load_f64(rec + kRange);
  const double az_mrad = load_f64(rec + kAzimuth);
  const double el_mrad = load_f64(rec + kElevation);
  const bool angles_ok = std::isfinite(az_mrad) && std::isfinite(el_mrad);
  const bool no_range = flag == 2 || flag == 102 || flag == 3 || flag == 103;
  s.t_emit_tdb_s[k] = et;
  s.range_m[k] = no_range ? kNaN : range_mm * 1e-3;
  s.los_L[k] =
      angles_ok ? scanning_los_L(az_mrad * 1e-3, el_mrad * 1e-3) : Eigen::Vector3d::Constant(kNaN);
  s.intensity_dn[k] = static_cast<float>(load_f64(rec + kIntensityTrr));
  s.index[k] = static_cast<std::uint32_t>(k);
  s.status[k] = ola_shot_status(flag, range_mm, angles_ok, et);
  scan->spot_B_m[k] = Eigen::Vector3f(static_cast<float>(load_f64(rec + kX)),
                                      static_cast<float>(load_f64(rec + kY)),
                                      static_cast<float>(load_f64(rec + kZ)));
}

// Pass 2 for one file: one chunk read at a time, the records of a chunk in parallel. Every shot
// is written by exactly one task from its own bytes: independent of the thread count.
void decode_file(const OlaFileSpan& span, std::vector<std::uint8_t>* buffer, OlaScan* scan) {
  FileDescriptor fd(span.path);
  if (fd.get() < 0) throw InputError(span.path, "", "cannot open (vanished?)");
  for (std::size_t first = 0; first < span.records; first += kRecordsPerChunk) {
    const std::size_t count = std::min(kRecordsPerChunk, span.records - first);
    buffer->resize(count * kOlaRecordBytes);
    if (!read_exact(fd.get(), buffer->data(), buffer->size(), first * kOlaRecordBytes)) {
      throw InputError(span.path, "record " + std::to_string(first),
                       "read error (file shrank while reading?)");
    }
    const std::size_t shot0 = span.first_shot + first;
    const std::uint8_t* bytes = buffer->data();
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, count, 2048),
                      [&](const tbb::blocked_range<std::size_t>& block) {
                        for (std::size_t i = block.begin(); i != block.end(); ++i) {
                          decode_shot(bytes + i * kOlaRecordBytes, shot0 + i, scan);
                        }
                      });
  }
}

// The partial record after a file's last complete one, kept as a kTruncated shot, and warned.
void mark_truncated(const OlaFileSpan& span, std::uint64_t size, OlaScan* scan) {
  ShotTable& s = scan->shots;
  const std::size_t k = span.first_shot + span.records;
  const std::uint64_t byte = static_cast<std::uint64_t>(span.records) * kOlaRecordBytes;
  s.t_emit_tdb_s[k] = kNaN;
  s.range_m[k] = kNaN;
  s.los_L[k] = Eigen::Vector3d::Constant(kNaN);
  s.intensity_dn[k] = kNaNf;
  s.index[k] = static_cast<std::uint32_t>(k);
  s.status[k] = ShotStatus::kTruncated;
  scan->spot_B_m[k] = Eigen::Vector3f::Constant(kNaNf);
  scan->warnings.push_back(span.path + ": partial record of " + std::to_string(size - byte) +
                           " bytes at byte " + std::to_string(byte) +
                           " (0-based) kept as a truncated shot");
}

// et must not decrease, within a file and across the files in list order.
void check_et_order(const OlaScan& scan) {
  double last_et = -std::numeric_limits<double>::infinity();
  std::size_t last_file = 0, last_record = 0;
  for (std::size_t f = 0; f < scan.files.size(); ++f) {
    const OlaFileSpan& span = scan.files[f];
    for (std::size_t r = 0; r < span.records; ++r) {
      const double et = scan.shots.t_emit_tdb_s[span.first_shot + r];
      if (!std::isfinite(et)) continue;
      if (et < last_et) {
        char buf[256];
        std::snprintf(buf, sizeof buf, "et %.17g is before %.17g of %s record %zu", et, last_et,
                      last_file == f ? "this file's" : scan.files[last_file].path.c_str(),
                      last_record);
        throw InputError(span.path, "record " + std::to_string(r), buf);
      }
      last_et = et;
      last_file = f;
      last_record = r;
    }
  }
}

}  // namespace

OlaScan read_ola_scan(const std::vector<std::string>& l2_paths,
                      const InstrumentConfig& instrument) {
  OlaScan scan;
  scan.shots.instrument = instrument.name;
  scan.shots.kind = InstrumentKind::kScanning;
  const std::vector<std::uint64_t> sizes = span_files(l2_paths, &scan);  // pass 1
  allocate_shots(&scan);
  std::vector<std::uint8_t> buffer;
  for (std::size_t f = 0; f < scan.files.size(); ++f) {  // pass 2
    decode_file(scan.files[f], &buffer, &scan);
    if (scan.files[f].truncated) mark_truncated(scan.files[f], sizes[f], &scan);
  }
  check_et_order(scan);
  return scan;
}

}  // namespace xcal::lidar
