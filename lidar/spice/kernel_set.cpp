// Kernel loading and the geometry of NAIF's spkgeo, spkezr, pxform and sxform, written from the
// NAIF Required Reading documents ("SPK", "CK", "Frames", "PCK", "Kernel") and checked against
// the toolkit's own answers (tests/lidar/spice_*_test.cpp).
#include "lidar/spice/kernel_set.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "lidar/errors.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar::spice {
namespace {

namespace fs = std::filesystem;

constexpr double kC_km_s = kSpeedOfLight_m_s / 1000.0;
constexpr double kSecondsPerKmOfLight = 1.0 / kC_km_s;
constexpr double kMetresPerKm = 1000.0;
constexpr double kDeg = M_PI / 180.0;
constexpr double kSecondsPerCentury = kSecondsPerDay * kDaysPerJulianCentury;
// Mean obliquity of the ecliptic at J2000 (IAU 1976), SPICE's ECLIPJ2000.
constexpr double kObliquityJ2000_rad = 84381.448 / 3600.0 * kDeg;
constexpr int kJ2000 = 1;
constexpr int kEclipJ2000 = 17;
// No body (NAIF ids are within +-2^31 but never this one): a chain walked to its root.
constexpr int kNoBody = -2147483647 - 1;
// Deepest frame chain and meta-kernel nesting accepted before calling it a loop.
constexpr int kMaxFrameDepth = 64;
constexpr int kMaxMetaDepth = 8;
// Converged Newtonian light time: iterations at most (SPICE's limit is of the same order) and
// the step, in seconds, of the observer acceleration and aberration-rate differences.
constexpr int kMaxCnIterations = 10;
constexpr double kRateStep_s = 1.0;
// Converged Newtonian light time stops when a step changes it by less than this fraction (the
// double resolution of a light time).
constexpr double kCnRelativeTolerance = 1e-16;

std::string upper_trim(const std::string& s) {
  std::string out;
  for (char c : s)
    if (!std::isspace(static_cast<unsigned char>(c)))
      out += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return out;
}

std::string name_upper(std::string s) {
  while (!s.empty() && s.back() == ' ') s.pop_back();
  std::size_t b = 0;
  while (b < s.size() && s[b] == ' ') ++b;
  s = s.substr(b);
  for (char& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return s;
}

std::string et_text(double et) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.6f", et);
  return buf;
}

// SPICE's frame rotations [angle]_axis (coordinates in the rotated frame) and their derivative.
Eigen::Matrix3d frame_rotation(int axis, double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  if (axis == 1) {
    r << 1, 0, 0, 0, c, s, 0, -s, c;
  } else if (axis == 2) {
    r << c, 0, -s, 0, 1, 0, s, 0, c;
  } else {
    r << c, s, 0, -s, c, 0, 0, 0, 1;
  }
  return r;
}
Eigen::Matrix3d frame_rotation_rate(int axis, double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  if (axis == 1) {
    r << 0, 0, 0, 0, -s, c, 0, -c, -s;
  } else if (axis == 2) {
    r << -s, 0, -c, 0, 0, 0, c, 0, -s;
  } else {
    r << -s, c, 0, -c, -s, 0, 0, 0, 0;
  }
  return r;
}

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d m;
  m << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
  return m;
}

// Stellar aberration of an apparent position p for an observer moving at v (km/s), first order
// in v/c as SPICE's stelab: p turned by asin(|u x v/c|) about u x v/c.
Eigen::Vector3d stellar_aberration(const Eigen::Vector3d& p, const Eigen::Vector3d& v) {
  const double n = p.norm();
  if (n == 0.0) return p;
  const Eigen::Vector3d h = (p / n).cross(v / kC_km_s);
  const double s = h.norm();
  if (s == 0.0) return p;
  return Eigen::AngleAxisd(std::asin(std::min(s, 1.0)), h / s) * p;
}

std::string read_head(const std::string& path, std::size_t n) {
  std::ifstream in(path, std::ios::binary);
  std::string head(n, '\0');
  in.read(&head[0], static_cast<std::streamsize>(n));
  head.resize(static_cast<std::size_t>(in.gcount()));
  return head;
}

// Every refresh of every KernelSet gets its own number, so that a per-thread cache entry never
// outlives the kernels it was made from (nor matches a later set at the same address).
std::uint64_t next_generation() {
  static std::atomic<std::uint64_t> counter{0};
  return ++counter;
}

}  // namespace

Aberration parse_aberration(const std::string& text) {
  const std::string s = upper_trim(text);
  static const std::pair<const char*, Aberration> kNames[] = {
      {"NONE", Aberration::kNone},  {"LT", Aberration::kLt},    {"LT+S", Aberration::kLtS},
      {"CN", Aberration::kCn},      {"CN+S", Aberration::kCnS}, {"XLT", Aberration::kXlt},
      {"XLT+S", Aberration::kXltS}, {"XCN", Aberration::kXcn},  {"XCN+S", Aberration::kXcnS}};
  for (const auto& [name, value] : kNames)
    if (s == name) return value;
  throw std::invalid_argument("aberration correction \"" + text +
                              "\" is not one of NONE, LT, LT+S, CN, CN+S, XLT, XLT+S, XCN, XCN+S");
}

void KernelSet::load(const std::string& path) { load_one(path, 0); }

void KernelSet::load_one(const std::string& path, int depth) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw InputError(path, "", "kernel file not found");
  const std::string head = read_head(path, 8);
  if (head.compare(0, 4, "DAF/") == 0) {
    const DafFile daf = DafFile::read(path);
    if (daf.id_word() == "DAF/SPK") {
      for (const DafSummary& s : daf.summaries()) spk_.emplace_back(daf, s);
    } else if (daf.id_word() == "DAF/CK") {
      for (const DafSummary& s : daf.summaries()) ck_.emplace_back(daf, s);
    } else {
      throw InputError(path, "byte 0",
                       "DAF kind '" + daf.id_word() +
                           "' is not supported (SPK and CK; binary PCKs are not read)");
    }
  } else if (head.compare(0, 4, "DAS/") == 0) {
    for (DskPlateModel& m : read_dsk(path)) dsk_.push_back(std::move(m));
  } else {
    KernelPool text;
    text.load_file(path);
    if (text.has("KERNELS_TO_LOAD")) {
      files_.push_back(path);
      load_meta(path, text, depth);
      return;
    }
    pool_.load_file(path);
  }
  files_.push_back(path);
  refresh();
}

void KernelSet::load_meta(const std::string& path, const KernelPool& meta, int depth) {
  if (depth >= kMaxMetaDepth) {
    throw InputError(path, "variable KERNELS_TO_LOAD",
                     "meta-kernels nest deeper than " + std::to_string(kMaxMetaDepth) +
                         " levels (a meta-kernel loading itself?)");
  }
  std::vector<std::string> symbols, values;
  if (meta.has("PATH_SYMBOLS")) symbols = meta.joined_strings("PATH_SYMBOLS", "+");
  if (meta.has("PATH_VALUES")) values = meta.joined_strings("PATH_VALUES", "+");
  if (symbols.size() != values.size()) {
    throw InputError(path, "variable PATH_SYMBOLS",
                     std::to_string(symbols.size()) + " symbols but " +
                         std::to_string(values.size()) + " PATH_VALUES");
  }
  const PoolVariable* var = meta.find("KERNELS_TO_LOAD");
  const fs::path folder = fs::path(path).parent_path();
  const std::vector<std::string> kernels = meta.joined_strings("KERNELS_TO_LOAD", "+");
  for (std::size_t k = 0; k < kernels.size(); ++k) {
    std::string name = kernels[k];
    // $SYMBOL substitution, longest symbols first so that $KK is not read as $K.
    std::vector<std::size_t> order(symbols.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::sort(order.begin(), order.end(),
              [&](std::size_t a, std::size_t b) { return symbols[a].size() > symbols[b].size(); });
    for (std::size_t pos = name.find('$'); pos != std::string::npos; pos = name.find('$', pos)) {
      bool replaced = false;
      for (std::size_t i : order) {
        if (name.compare(pos + 1, symbols[i].size(), symbols[i]) == 0) {
          name.replace(pos, symbols[i].size() + 1, values[i]);
          pos += values[i].size();
          replaced = true;
          break;
        }
      }
      if (!replaced) {
        throw InputError(path,
                         "line " + std::to_string(var->line) + ", KERNELS_TO_LOAD entry " +
                             std::to_string(k + 1),
                         "'" + kernels[k] + "' uses a symbol PATH_SYMBOLS does not define");
      }
    }
    // Relative names are taken from the meta-kernel's folder (SPICE takes them from the
    // working directory; a campaign is run from anywhere).
    fs::path p(name);
    if (p.is_relative()) p = folder / p;
    std::error_code ec;
    if (!fs::is_regular_file(p, ec)) {
      throw InputError(
          path,
          "line " + std::to_string(var->line) + ", KERNELS_TO_LOAD entry " + std::to_string(k + 1),
          "names a missing kernel file '" + name + "' (" + p.lexically_normal().string() + ")");
    }
    const std::string resolved = p.lexically_normal().string();
    const std::string head = read_head(resolved, 8);
    if (head.compare(0, 4, "DAF/") != 0 && head.compare(0, 4, "DAS/") != 0) {
      KernelPool text;
      text.load_file(resolved);
      if (text.has("KERNELS_TO_LOAD")) {
        files_.push_back(resolved);
        load_meta(resolved, text, depth + 1);
        continue;
      }
    }
    load_one(resolved, depth + 1);
  }
}

void KernelSet::refresh() {
  generation_ = next_generation();
  if (pool_.has("DELTET/DELTA_AT")) lsk_ = LeapSeconds::from_pool(pool_);
  sclks_.clear();
  for (const std::string& name : pool_.names_with_prefix("SCLK_DATA_TYPE_")) {
    const std::string n = name.substr(15);
    if (n.empty() || !std::all_of(n.begin(), n.end(), ::isdigit)) continue;
    const int id = -std::atoi(n.c_str());
    sclks_.emplace(id, Sclk::from_pool(pool_, id));
  }
  frames_.clear();
  frame_ids_.clear();
  frame_ids_["J2000"] = kJ2000;
  frame_ids_["ECLIPJ2000"] = kEclipJ2000;
  for (const std::string& name : pool_.names_with_prefix("FRAME_")) {
    if (name.size() < 12 || name.compare(name.size() - 5, 5, "_NAME") != 0) continue;
    const std::string mid = name.substr(6, name.size() - 11);
    char* end = nullptr;
    const long id = std::strtol(mid.c_str(), &end, 10);
    if (mid.empty() || *end != '\0') continue;
    const PoolVariable* v = pool_.find(name);
    FrameDef f;
    f.id = static_cast<int>(id);
    f.file = v->file;
    f.line = v->line;
    if (!v->is_string || v->strings.empty()) {
      throw InputError(v->file, "line " + std::to_string(v->line) + ", variable " + name,
                       "a frame name must be a string");
    }
    f.name = name_upper(v->strings.front());
    const std::string prefix = "FRAME_" + mid + "_";
    f.frame_class = static_cast<int>(pool_.numbers(prefix + "CLASS").front());
    f.class_id = static_cast<int>(pool_.numbers(prefix + "CLASS_ID").front());
    const PoolVariable* center = pool_.find(prefix + "CENTER");
    if (center != nullptr && !center->is_string && !center->numbers.empty()) {
      f.center = static_cast<int>(center->numbers.front());
    } else if (center != nullptr && center->is_string && !center->strings.empty()) {
      f.center = body_id(center->strings.front()).value_or(0);
    }
    if (f.frame_class == 3) {
      const std::string key = "CK_" + std::to_string(f.class_id) + "_SCLK";
      const PoolVariable* sv = pool_.find(key);
      if (sv != nullptr && !sv->is_string && !sv->numbers.empty()) {
        f.has_ck_sclk = true;
        f.ck_sclk_id = static_cast<int>(sv->numbers.front());
      }
    }
    frame_ids_[f.name] = f.id;
    frames_[f.id] = f;
  }
  spk_by_target_.clear();
  for (int k = static_cast<int>(spk_.size()) - 1; k >= 0; --k)
    spk_by_target_[spk_[k].target()].push_back(k);
  ck_by_instrument_.clear();
  for (int k = static_cast<int>(ck_.size()) - 1; k >= 0; --k)
    ck_by_instrument_[ck_[k].instrument()].push_back(k);
}

std::optional<int> KernelSet::frame_id(const std::string& name) const {
  auto it = frame_ids_.find(name_upper(name));
  if (it != frame_ids_.end()) return it->second;
  if (frame_ids_.empty()) {  // nothing loaded yet: the built-in inertial frames
    const std::string n = name_upper(name);
    if (n == "J2000") return kJ2000;
    if (n == "ECLIPJ2000") return kEclipJ2000;
  }
  return std::nullopt;
}

std::optional<KernelSet::FrameInfo> KernelSet::frame_info(const std::string& name) const {
  const std::optional<int> id = frame_id(name);
  if (!id) return std::nullopt;
  FrameInfo info;
  info.id = *id;
  if (*id == kJ2000 || *id == kEclipJ2000) {
    info.name = *id == kJ2000 ? "J2000" : "ECLIPJ2000";
    info.frame_class = 1;
    info.class_id = *id;
    return info;
  }
  auto it = frames_.find(*id);
  if (it == frames_.end()) return std::nullopt;
  const FrameDef& f = it->second;
  info.name = f.name;
  info.frame_class = f.frame_class;
  info.class_id = f.class_id;
  info.center = f.center;
  info.sclk_id = f.has_ck_sclk ? f.ck_sclk_id : 0;
  info.file = f.file;
  info.line = f.line;
  return info;
}

std::vector<KernelSet::FrameInfo> KernelSet::ck_frames_below(const std::string& name) const {
  std::vector<FrameInfo> out;
  std::optional<FrameInfo> f = frame_info(name);
  // A chain longer than the frames defined loops (from_j2000 reports that with its place).
  for (std::size_t step = 0; f && step <= frames_.size() + 2; ++step) {
    if (f->frame_class == 4) {
      const TkChain chain = tk_chain(f->id);
      f = frame_name(chain.ids.back()) ? frame_info(*frame_name(chain.ids.back())) : std::nullopt;
      if (f && f->frame_class == 4) return out;  // the chain's anchor is undefined
      continue;
    }
    if (f->frame_class != 3) return out;
    out.push_back(*f);
    auto it = ck_by_instrument_.find(f->class_id);
    if (it == ck_by_instrument_.end() || it->second.empty()) return out;
    const std::optional<std::string> base = frame_name(ck_[it->second.front()].base_frame());
    f = base ? frame_info(*base) : std::nullopt;
  }
  return out;
}

std::optional<std::string> KernelSet::frame_name(int id) const {
  if (id == kJ2000) return std::string("J2000");
  if (id == kEclipJ2000) return std::string("ECLIPJ2000");
  auto it = frames_.find(id);
  if (it == frames_.end()) return std::nullopt;
  return it->second.name;
}

std::optional<int> KernelSet::body_id(const std::string& name) const {
  const std::string n = name_upper(name);
  if (pool_.has("NAIF_BODY_NAME") && pool_.has("NAIF_BODY_CODE")) {
    const PoolVariable* names = pool_.find("NAIF_BODY_NAME");
    const PoolVariable* codes = pool_.find("NAIF_BODY_CODE");
    if (names->is_string && !codes->is_string) {
      // The last assignment of a name wins, as in SPICE.
      for (std::size_t k = std::min(names->strings.size(), codes->numbers.size()); k-- > 0;)
        if (name_upper(names->strings[k]) == n) return static_cast<int>(codes->numbers[k]);
    }
  }
  static const std::pair<const char*, int> kBuiltin[] = {{"SOLAR SYSTEM BARYCENTER", 0},
                                                         {"SSB", 0},
                                                         {"SUN", 10},
                                                         {"MERCURY", 199},
                                                         {"VENUS", 299},
                                                         {"EARTH", 399},
                                                         {"MOON", 301},
                                                         {"EARTH BARYCENTER", 3},
                                                         {"MARS", 499}};
  for (const auto& [b, id] : kBuiltin)
    if (n == b) return id;
  char* end = nullptr;
  const long v = std::strtol(n.c_str(), &end, 10);
  if (!n.empty() && *end == '\0') return static_cast<int>(v);
  return std::nullopt;
}

const Sclk& KernelSet::sclk(int sclk_id) const {
  auto it = sclks_.find(sclk_id);
  if (it == sclks_.end()) {
    throw InputError("kernel pool", "SCLK " + std::to_string(sclk_id),
                     "no SCLK kernel for clock " + std::to_string(sclk_id) +
                         " is loaded (SCLK_DATA_TYPE_" + std::to_string(std::abs(sclk_id)) +
                         " is not set)");
  }
  return it->second;
}

bool KernelSet::chain(int body, double et, int stop_at, Chain* c, std::string* why) const {
  // Segment selection only: which segment gives each link (evaluated later, only as needed).
  c->size = 0;
  int b = body;
  while (c->size < kMaxChainLinks) {
    Link& link = c->links[c->size++];
    link.body = b;
    link.segment = -1;
    if (b == stop_at) return true;
    link.segment = select_segment(b, et);
    if (link.segment < 0) return true;
    const SpkSegment& seg = spk_[link.segment];
    if (seg.frame() != kJ2000 && seg.frame() != kEclipJ2000) {
      *why = seg.file() + " segment " + std::to_string(seg.index()) + ": SPK frame " +
             std::to_string(seg.frame()) + " is not supported (J2000 or ECLIPJ2000)";
      return false;
    }
    b = seg.center();
  }
  *why = "SPK centres of body " + std::to_string(body) + " form a loop or a chain of more than " +
         std::to_string(kMaxChainLinks) + " links";
  return false;
}

int KernelSet::select_segment(int body, double et) const {
  // A per-thread cache of the last choice for a body, valid over the epochs where no segment of
  // higher priority covers (shots come in time order: most lookups skip the search).
  struct Entry {
    const KernelSet* owner = nullptr;
    std::uint64_t generation = 0;
    int body = 0;
    int segment = -1;
    double lo = 0.0, hi = -1.0;  // valid for lo <= et <= hi
  };
  constexpr unsigned kCacheSize = 16;
  thread_local Entry cache[kCacheSize];
  Entry& e = cache[(static_cast<unsigned>(body) * 2654435761u) >> 28];
  if (e.owner == this && e.generation == generation_ && e.body == body && et >= e.lo &&
      et <= e.hi) {
    return e.segment;
  }
  auto it = spk_by_target_.find(body);
  if (it == spk_by_target_.end()) return -1;
  // The winner and the span around et that no higher-priority segment reaches.
  double lo = -std::numeric_limits<double>::infinity(), hi = -lo;
  for (int k : it->second) {
    const SpkSegment& seg = spk_[k];
    if (seg.covers(et)) {
      e = {this, generation_, body, k, std::max(lo, seg.start_et()), std::min(hi, seg.end_et())};
      return k;
    }
    if (seg.end_et() < et) lo = std::max(lo, std::nextafter(seg.end_et(), hi));
    if (seg.start_et() > et) hi = std::min(hi, std::nextafter(seg.start_et(), lo));
  }
  return -1;
}

StateKm KernelSet::link_state(const Link& link, double et) const {
  const SpkSegment& seg = spk_[link.segment];
  StateKm s = seg.state(et);
  if (seg.frame() == kEclipJ2000) {
    const Eigen::Matrix3d R = frame_rotation(1, kObliquityJ2000_rad).transpose();
    s.head<3>() = R * s.head<3>().eval();
    s.tail<3>() = R * s.tail<3>().eval();
  }
  return s;
}

StateResult KernelSet::relative_km(int target, int observer, double et_t, double et_o,
                                   StateKm* out) const {
  StateResult r;
  Chain ct, co;
  std::string why;
  if (!chain(target, et_t, et_t == et_o ? observer : kNoBody, &ct, &why)) {
    r.status = SpiceStatus::kUnsupported;
    r.message = why;
    return r;
  }
  if (et_t == et_o) {  // the observer on the target's own chain: no second chain to walk
    for (int i = 0; i < ct.size; ++i) {
      if (ct.links[i].body != observer) continue;
      StateKm t = StateKm::Zero();
      for (int k = 0; k < i; ++k) t += link_state(ct.links[k], et_t);
      *out = t;
      return r;
    }
  }
  if (!chain(observer, et_o, kNoBody, &co, &why)) {
    r.status = SpiceStatus::kUnsupported;
    r.message = why;
    return r;
  }
  // The lowest common body of both chains (the SSB when the epochs differ, so that the common
  // body's own motion between them is counted). Only the links below it are evaluated and
  // summed, so that no large state of a distant centre enters a small difference.
  for (int i = 0; i < ct.size; ++i) {
    if (et_t != et_o && ct.links[i].body != 0) continue;
    for (int j = 0; j < co.size; ++j) {
      if (ct.links[i].body != co.links[j].body) continue;
      StateKm t = StateKm::Zero(), o = StateKm::Zero();
      for (int k = 0; k < i; ++k) t += link_state(ct.links[k], et_t);
      for (int k = 0; k < j; ++k) o += link_state(co.links[k], et_o);
      *out = t - o;
      return r;
    }
  }
  r.status = SpiceStatus::kOutsideEphemeris;
  r.message = "no loaded SPK data chain body " + std::to_string(target) + " (reaches " +
              std::to_string(ct.links[ct.size - 1].body) + ") and body " +
              std::to_string(observer) + " (reaches " + std::to_string(co.links[co.size - 1].body) +
              ") at ET " + et_text(et_t);
  return r;
}

StateResult KernelSet::state(int target, int observer, double et) const {
  StateKm s;
  StateResult r;
  // The common case, a target whose segment is given relative to the observer in J2000: the
  // chain has one link (what relative_km would find, without walking it).
  const int direct = select_segment(target, et);
  if (direct >= 0 && spk_[direct].center() == observer && spk_[direct].frame() == kJ2000) {
    s = spk_[direct].state(et);
  } else {
    r = relative_km(target, observer, et, et, &s);
    if (!r.ok()) return r;
  }
  r.position_m = s.head<3>() * kMetresPerKm;
  r.velocity_m_s = s.tail<3>() * kMetresPerKm;
  r.light_time_s = s.head<3>().norm() * kSecondsPerKmOfLight;
  return r;
}

StateResult KernelSet::state(int target, int observer, double et, const std::string& frame) const {
  if (frame == "J2000") return state(target, observer, et);
  StateKm s;
  StateResult r = relative_km(target, observer, et, et, &s);
  if (!r.ok()) return r;
  if (name_upper(frame) != "J2000") {
    const RotationResult rot = rotation("J2000", frame, et);
    if (!rot.ok()) {
      r.status = rot.status;
      r.message = rot.message;
      return r;
    }
    s = rot.state_transform * s;
  }
  r.position_m = s.head<3>() * kMetresPerKm;
  r.velocity_m_s = s.tail<3>() * kMetresPerKm;
  r.light_time_s = s.head<3>().norm() * kSecondsPerKmOfLight;
  return r;
}

StateResult KernelSet::state_corrected(int target, int observer, const std::string& frame,
                                       Aberration correction, double et) const {
  if (correction == Aberration::kNone) return state(target, observer, et, frame);
  StateResult r;
  const auto fid = frame_id(frame);
  if (!fid || (*fid != kJ2000 && *fid != kEclipJ2000)) {
    r.status = SpiceStatus::kUnsupported;
    r.message =
        "aberration-corrected states are evaluated in inertial frames (J2000, "
        "ECLIPJ2000), not in '" +
        frame + "'";
    return r;
  }
  const bool xmit = correction == Aberration::kXlt || correction == Aberration::kXltS ||
                    correction == Aberration::kXcn || correction == Aberration::kXcnS;
  const bool converged = correction == Aberration::kCn || correction == Aberration::kCnS ||
                         correction == Aberration::kXcn || correction == Aberration::kXcnS;
  const bool stellar = correction == Aberration::kLtS || correction == Aberration::kCnS ||
                       correction == Aberration::kXltS || correction == Aberration::kXcnS;
  const double sign = xmit ? 1.0 : -1.0;
  StateKm obs, targ;
  r = relative_km(observer, 0, et, et, &obs);
  if (!r.ok()) return r;
  r = relative_km(target, 0, et, et, &targ);
  if (!r.ok()) return r;
  double lt = (targ.head<3>() - obs.head<3>()).norm() / kC_km_s;
  const int iterations = converged ? kMaxCnIterations : 1;
  for (int i = 0; i < iterations; ++i) {
    r = relative_km(target, 0, et + sign * lt, et + sign * lt, &targ);
    if (!r.ok()) return r;
    const double next = (targ.head<3>() - obs.head<3>()).norm() / kC_km_s;
    const bool done = std::abs(next - lt) <= kCnRelativeTolerance * next;
    lt = next;
    if (done) break;
  }
  const Eigen::Vector3d p = targ.head<3>() - obs.head<3>();
  const Eigen::Vector3d u = p.normalized();
  // Rate of the light time: c dlt/dt = u . (v_target (1 -+ dlt) - v_observer).
  const double du = u.dot(targ.tail<3>() - obs.tail<3>()) / kC_km_s;
  const double ut = u.dot(targ.tail<3>()) / kC_km_s;
  const double dlt = xmit ? du / (1.0 - ut) : du / (1.0 + ut);
  Eigen::Vector3d v = targ.tail<3>() * (1.0 + sign * dlt) - obs.tail<3>();
  Eigen::Vector3d pos = p;
  if (stellar) {
    // Transmission aberration uses the observer velocity's opposite (SPICE's stlabx).
    const Eigen::Vector3d vo =
        xmit ? Eigen::Vector3d(-obs.tail<3>()) : Eigen::Vector3d(obs.tail<3>());
    StateKm before, after;
    StateResult ra = relative_km(observer, 0, et - kRateStep_s, et - kRateStep_s, &before);
    StateResult rb = relative_km(observer, 0, et + kRateStep_s, et + kRateStep_s, &after);
    if (!ra.ok() || !rb.ok()) return ra.ok() ? rb : ra;
    const Eigen::Vector3d acc =
        (xmit ? -1.0 : 1.0) * (after.tail<3>() - before.tail<3>()) / (2.0 * kRateStep_s);
    pos = stellar_aberration(p, vo);
    const Eigen::Vector3d c_plus =
        stellar_aberration(p + v * kRateStep_s, vo + acc * kRateStep_s) - (p + v * kRateStep_s);
    const Eigen::Vector3d c_minus =
        stellar_aberration(p - v * kRateStep_s, vo - acc * kRateStep_s) - (p - v * kRateStep_s);
    v += (c_plus - c_minus) / (2.0 * kRateStep_s);
  }
  if (*fid == kEclipJ2000) {
    const Eigen::Matrix3d R = frame_rotation(1, kObliquityJ2000_rad);
    pos = R * pos;
    v = R * v;
  }
  r.position_m = pos * kMetresPerKm;
  r.velocity_m_s = v * kMetresPerKm;
  r.light_time_s = lt;
  return r;
}

RotationResult KernelSet::rotation(const std::string& from, const std::string& to,
                                   double et) const {
  RotationResult r;
  const auto a = frame_id(from), b = frame_id(to);
  if (!a || !b) {
    r.status = SpiceStatus::kUnknownName;
    r.message = "frame '" + (!a ? from : to) + "' is not defined by any loaded kernel";
    return r;
  }
  return rotation(*a, *b, et);
}

namespace {

// The result of a rotation and its rate, built in one place (one write of each element).
RotationResult rotation_result(const Eigen::Matrix3d& R, const Eigen::Matrix3d& dR) {
  RotationResult r;
  r.R_to_from = R;
  r.state_transform << R, Eigen::Matrix3d::Zero(), dR, R;
  return r;
}

}  // namespace

RotationResult KernelSet::rotation(int from, int to, double et) const {
  if (from != to && from != kJ2000 && to != kJ2000) {
    // Two frames joined by TK links below a common frame (a mount and its spacecraft, two
    // mounts): a constant rotation that needs no CK or PCK data at the epoch, as in SPICE.
    const TkChain a = tk_chain(from), b = tk_chain(to);
    for (std::size_t i = 0; i < a.ids.size(); ++i) {
      for (std::size_t j = 0; j < b.ids.size(); ++j) {
        if (a.ids[i] != b.ids[j]) continue;
        // from -> common -> to, with X_from_common = M_from_anchor(X) M_from_anchor(common)^T.
        const Eigen::Matrix3d from_common = a.M_from_anchor[0] * a.M_from_anchor[i].transpose();
        const Eigen::Matrix3d to_common = b.M_from_anchor[0] * b.M_from_anchor[j].transpose();
        return rotation_result(to_common * from_common.transpose(), Eigen::Matrix3d::Zero());
      }
    }
  }
  auto failed_rotation = [](const Transform& t) {
    RotationResult r;
    r.status = t.status;
    r.message = t.message;
    return r;
  };
  // The common per-shot questions (to or from J2000) evaluate one frame, not two.
  const Transform a = from == kJ2000 ? Transform() : from_j2000(from, et, 0);
  if (a.status != SpiceStatus::kOk) return failed_rotation(a);
  if (to == kJ2000) return rotation_result(a.M.transpose(), a.dM.transpose());
  const Transform b = from_j2000(to, et, 0);
  if (b.status != SpiceStatus::kOk) return failed_rotation(b);
  if (from == kJ2000) return rotation_result(b.M, b.dM);
  return rotation_result(b.M * a.M.transpose(), b.dM * a.M.transpose() + b.M * a.dM.transpose());
}

KernelSet::Transform KernelSet::from_j2000(int id, double et, int depth) const {
  Transform t;
  if (id == kJ2000) return t;
  if (id == kEclipJ2000) {
    t.M = frame_rotation(1, kObliquityJ2000_rad);
    return t;
  }
  auto it = frames_.find(id);
  if (it == frames_.end()) {
    t.status = SpiceStatus::kUnknownName;
    t.message = "frame id " + std::to_string(id) + " is not defined by any loaded kernel";
    return t;
  }
  const FrameDef& f = it->second;
  if (depth > kMaxFrameDepth) {
    throw InputError(f.file, "line " + std::to_string(f.line) + ", frame " + f.name,
                     "the frame chain loops (a TK or CK frame is, through its RELATIVE or base "
                     "frames, relative to itself)");
  }
  switch (f.frame_class) {
    case 2:
      return pck_from_j2000(f, et);
    case 3:
      return ck_from_j2000(f, et, depth);
    case 4:
      return tk_from_relative(f, et, depth);
    default:
      break;
  }
  t.status = SpiceStatus::kUnsupported;
  const std::string kind = f.frame_class == 5   ? "dynamic frame"
                           : f.frame_class == 1 ? "inertial frame other than J2000/ECLIPJ2000"
                           : f.frame_class == 6 ? "switch frame"
                                                : "frame";
  t.message = f.file + ":line " + std::to_string(f.line) + ": " + kind + " " + f.name + " (class " +
              std::to_string(f.frame_class) + ") is not supported (classes 2 PCK, 3 CK, 4 TK)";
  return t;
}

bool KernelSet::tk_step(const FrameDef& f, Eigen::Matrix3d* M_out, int* relative_id,
                        Transform* unknown) const {
  auto key = [&](const std::string& suffix) {
    const std::string by_id = "TKFRAME_" + std::to_string(f.id) + "_" + suffix;
    if (pool_.has(by_id)) return by_id;
    return "TKFRAME_" + f.name + "_" + suffix;
  };
  const std::string where = "line " + std::to_string(f.line) + ", TK frame " + f.name;
  auto need = [&](const std::string& name) {
    if (!pool_.has(name)) throw InputError(f.file, where, name + " is not set by any kernel");
    return name;
  };
  const std::string rel_name = pool_.strings(need(key("RELATIVE"))).front();
  const std::string spec = name_upper(pool_.strings(need(key("SPEC"))).front());
  Eigen::Matrix3d M;  // TK coordinates from RELATIVE coordinates
  if (spec == "MATRIX") {
    const std::vector<double>& m = pool_.numbers(need(key("MATRIX")), 9);
    Eigen::Matrix3d tk_to_rel;  // written column by column
    for (int c = 0; c < 3; ++c)
      for (int row = 0; row < 3; ++row) tk_to_rel(row, c) = m[3 * c + row];
    M = tk_to_rel.transpose();
  } else if (spec == "QUATERNION") {
    const std::vector<double>& q = pool_.numbers(need(key("Q")), 4);
    M = spice_quaternion_to_matrix(q[0], q[1], q[2], q[3]).transpose();
  } else if (spec == "ANGLES") {
    const std::vector<double>& ang = pool_.numbers(need(key("ANGLES")), 3);
    const std::vector<double>& axes = pool_.numbers(need(key("AXES")), 3);
    const std::string units = name_upper(pool_.strings(need(key("UNITS"))).front());
    double scale = 0.0;
    if (units == "RADIANS") scale = 1.0;
    if (units == "DEGREES") scale = kDeg;
    if (units == "ARCMINUTES") scale = kDeg / 60.0;
    if (units == "ARCSECONDS") scale = kDeg / 3600.0;
    if (units == "HOURANGLE") scale = 15.0 * kDeg;
    if (units == "MINUTEANGLE") scale = 15.0 * kDeg / 60.0;
    if (units == "SECONDANGLE") scale = 15.0 * kDeg / 3600.0;
    if (scale == 0.0) throw InputError(f.file, where, "angle units '" + units + "' unknown");
    M.setIdentity();
    for (int k = 0; k < 3; ++k) {
      const int axis = static_cast<int>(axes[k]);
      if (axis < 1 || axis > 3) throw InputError(f.file, where, "axis not 1, 2 or 3");
      // The angles turn RELATIVE into the TK frame's axes' opposite way: TK coordinates are
      // [-a3]_x3 [-a2]_x2 [-a1]_x1 of RELATIVE ones (checked with the toolkit's pxform).
      M = frame_rotation(axis, -ang[k] * scale) * M;
    }
  } else {
    throw InputError(
        f.file, where,
        "TK frame specification '" + spec + "' is not supported (MATRIX, ANGLES or QUATERNION)");
  }
  const auto rel = frame_id(rel_name);
  if (!rel) {
    unknown->status = SpiceStatus::kUnknownName;
    unknown->message =
        "TK frame " + f.name + " is relative to '" + rel_name + "', which no loaded kernel defines";
    return false;
  }
  *M_out = M;
  *relative_id = *rel;
  return true;
}

KernelSet::Transform KernelSet::tk_from_relative(const FrameDef& f, double et, int depth) const {
  Transform t;
  Eigen::Matrix3d M;
  int rel = 0;
  if (!tk_step(f, &M, &rel, &t)) return t;
  Transform parent = from_j2000(rel, et, depth + 1);
  if (parent.status != SpiceStatus::kOk) return parent;
  parent.M = M * parent.M;
  parent.dM = M * parent.dM;
  return parent;
}

KernelSet::TkChain KernelSet::tk_chain(int id) const {
  // Up the TK links to the first frame that is not a TK frame, each step's matrix composed.
  TkChain c;
  c.ids.push_back(id);
  c.M_from_anchor.push_back(Eigen::Matrix3d::Identity());
  for (int depth = 0;; ++depth) {
    auto it = frames_.find(c.ids.back());
    if (it == frames_.end() || it->second.frame_class != 4) break;
    if (depth > kMaxFrameDepth) {
      throw InputError(it->second.file,
                       "line " + std::to_string(it->second.line) + ", frame " + it->second.name,
                       "the frame chain loops (a TK frame is, through its RELATIVE frames, "
                       "relative to itself)");
    }
    Eigen::Matrix3d M;
    int rel = 0;
    Transform unknown;
    if (!tk_step(it->second, &M, &rel, &unknown)) break;
    // Every earlier entry's matrix gains this step: X_from_rel = X_from_this * this_from_rel.
    for (Eigen::Matrix3d& m : c.M_from_anchor) m = m * M;
    c.ids.push_back(rel);
    c.M_from_anchor.push_back(Eigen::Matrix3d::Identity());
  }
  return c;
}

KernelSet::Transform KernelSet::pck_from_j2000(const FrameDef& f, double et) const {
  const std::string b = "BODY" + std::to_string(f.class_id);
  const std::string where = "line " + std::to_string(f.line) + ", PCK frame " + f.name;
  for (const char* nut : {"_NUT_PREC_RA", "_NUT_PREC_DEC", "_NUT_PREC_PM"}) {
    if (pool_.has(b + nut)) {
      const PoolVariable* v = pool_.find(b + nut);
      throw InputError(v->file, "line " + std::to_string(v->line) + ", variable " + b + nut,
                       "nutation-precession terms are not supported (frame " + f.name + ")");
    }
  }
  if (pool_.has(b + "_CONSTANTS_REF_FRAME")) {
    throw InputError(f.file, where, b + "_CONSTANTS_REF_FRAME is not supported (J2000 only)");
  }
  auto poly = [&](const std::string& suffix) {
    if (!pool_.has(b + suffix)) {
      throw InputError(f.file, where, b + suffix + " is not set by any kernel (load the PCK)");
    }
    std::vector<double> c = pool_.numbers(b + suffix);
    c.resize(3, 0.0);
    return c;
  };
  const std::vector<double> ra = poly("_POLE_RA"), dec = poly("_POLE_DEC"), pm = poly("_PM");
  // The toolkit's own order of operations (its tisbod): Horner in days and centuries, degrees
  // to radians, then W reduced as x - 2 pi floor(x / 2 pi). W is ~1e7 degrees, so another order
  // differs by an ulp of W (3e-11 rad).
  const double d = et / kSecondsPerDay, T = et / kSecondsPerCentury;
  const double a = (ra[0] + T * (ra[1] + T * ra[2])) * kDeg;
  const double da = (ra[1] + 2 * ra[2] * T) / kSecondsPerCentury * kDeg;
  const double de = (dec[0] + T * (dec[1] + T * dec[2])) * kDeg;
  const double dde = (dec[1] + 2 * dec[2] * T) / kSecondsPerCentury * kDeg;
  const double w_full = (pm[0] + d * (pm[1] + d * pm[2])) * kDeg;
  const double w = w_full - 2.0 * M_PI * std::floor(w_full / (2.0 * M_PI));
  const double dw = (pm[1] + 2 * pm[2] * d) / kSecondsPerDay * kDeg;
  // Body-fixed from J2000: [W]_3 [pi/2 - dec]_1 [pi/2 + ra]_3.
  const Eigen::Matrix3d R3w = frame_rotation(3, w), R1 = frame_rotation(1, M_PI / 2 - de),
                        R3a = frame_rotation(3, M_PI / 2 + a);
  Transform t;
  t.M = R3w * R1 * R3a;
  t.dM = frame_rotation_rate(3, w) * dw * R1 * R3a -
         R3w * frame_rotation_rate(1, M_PI / 2 - de) * dde * R3a +
         R3w * R1 * frame_rotation_rate(3, M_PI / 2 + a) * da;
  return t;
}

KernelSet::Transform KernelSet::ck_from_j2000(const FrameDef& f, double et, int depth) const {
  auto sclk = sclks_.find(f.ck_sclk_id);
  if (!f.has_ck_sclk || sclk == sclks_.end()) {
    const std::string key = "CK_" + std::to_string(f.class_id) + "_SCLK";
    const std::string where = "line " + std::to_string(f.line) + ", CK frame " + f.name;
    if (!pool_.has(key)) {
      throw InputError(
          f.file, where,
          key + " is not set: the CK frame has no spacecraft clock to read its CK with");
    }
    const int sclk_id = static_cast<int>(pool_.numbers(key).front());
    throw InputError(f.file, where,
                     key + " = " + std::to_string(sclk_id) + ", but no SCLK kernel for clock " +
                         std::to_string(sclk_id) + " is loaded");
  }
  const double ticks = sclk->second.et_to_ticks(et, lsk_);
  Transform t;
  auto it = ck_by_instrument_.find(f.class_id);
  if (it != ck_by_instrument_.end()) {
    for (int k : it->second) {
      const CkPointing p = ck_[k].pointing(ticks);
      if (!p.found) continue;
      // The CK frame turns at av (base coordinates): dC/dt = -C [av]x.
      const Eigen::Matrix3d dC = -p.C_ck_from_base * skew(p.av_base_rad_s);
      if (ck_[k].base_frame() == kJ2000) {
        t.M = p.C_ck_from_base;
        t.dM = dC;
        return t;
      }
      Transform base = from_j2000(ck_[k].base_frame(), et, depth + 1);
      if (base.status != SpiceStatus::kOk) return base;
      t.M = p.C_ck_from_base * base.M;
      t.dM = dC * base.M + p.C_ck_from_base * base.dM;
      return t;
    }
  }
  t.status = SpiceStatus::kNoPointing;
  t.message = "no CK pointing for frame " + f.name + " (CK id " + std::to_string(f.class_id) +
              ") at ET " + et_text(et) +
              ": outside the loaded CK segments or in a gap between "
              "their interpolation intervals";
  return t;
}

RotationResult fixed_rotation(const KernelSet& k, const std::string& from, const std::string& to) {
  double et = 0.0;
  const std::vector<KernelSet::FrameInfo> cks = k.ck_frames_below(to);
  if (!cks.empty() && cks.front().sclk_id != 0) {
    for (const CkSegment& seg : k.ck_segments()) {
      if (seg.instrument() != cks.front().class_id) continue;
      const std::vector<double> ticks = seg.sample_ticks();
      if (ticks.empty()) continue;
      et = k.ticks_to_et(cks.front().sclk_id, ticks.front());
      break;
    }
  }
  return k.rotation(from, to, et);
}

}  // namespace xcal::lidar::spice
