// The campaign file (campaign.toml) read with toml++ into typed structs, every rule checked with
// the key and line in the message, and written back by hand (so that every float keeps its 17
// significant digits and the layout matches docs/formats.md).
#include "lidar/campaign.hpp"

#include <toml++/toml.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>

#include "lidar/errors.hpp"
#include "lidar/io_util.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {

double ClockModel::drift_s(double t_tdb_s) const {
  const double u = t_tdb_s - t_ref_s;
  return (a * u + b) * u + c;
}

double ClockModel::delta_s(double t_tdb_s, double dt_s) const {
  // a ((u + dt)^2 - u^2) + b dt = dt (a (2u + dt) + b): no large terms cancel.
  const double u = t_tdb_s - t_ref_s;
  return dt_s * (a * (2.0 * u + dt_s) + b);
}

const char* scan_activity_name(ScanActivity activity) {
  return activity == ScanActivity::kLimbCrossing ? "limb-crossing" : "cross-calibration";
}

const InstrumentConfig& Campaign::instrument(const std::string& name) const {
  for (const InstrumentConfig& i : instruments) {
    if (i.name == name) return i;
  }
  throw std::out_of_range("campaign " + path + " has no instrument \"" + name + "\"");
}

namespace {

namespace fs = std::filesystem;

constexpr double kQuaternionNormTolerance = 1e-6;
// A quaternion already unit to rounding is kept bit for bit (so that load(write(c)) == c).
constexpr double kQuaternionRenormaliseAbove = 1e-15;

std::string fmt17(double v) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.17g", v);
  return buffer;
}

const char* type_name(const toml::node& node) {
  switch (node.type()) {
    case toml::node_type::string:
      return "a string";
    case toml::node_type::integer:
      return "an integer";
    case toml::node_type::floating_point:
      return "a float";
    case toml::node_type::boolean:
      return "a boolean";
    case toml::node_type::array:
      return "an array";
    case toml::node_type::table:
      return "a table";
    case toml::node_type::date:
      return "a date";
    case toml::node_type::time:
      return "a time";
    case toml::node_type::date_time:
      return "a date-time";
    default:
      return "nothing";
  }
}

// Reads one campaign.toml: knows the file, its folder, and turns every broken rule into an
// InputError("path", "key K (line L)", ...).
class Reader {
 public:
  explicit Reader(std::string path) : path_(std::move(path)) {
    directory_ = fs::absolute(fs::path(path_)).parent_path().lexically_normal().string();
  }

  const std::string& path() const { return path_; }
  const std::string& directory() const { return directory_; }
  /// The campaign's SPICE kernels, once loaded (null for a campaign of tables).
  void set_kernels(const spice::KernelSet* kernels) { kernels_ = kernels; }
  const spice::KernelSet* kernels() const { return kernels_; }

  // A SPICE key given together with a table key it replaces is an error naming both, and a
  // SPICE key needs [spice] kernels.
  void check_exclusive(const toml::table& table, const std::string& prefix,
                       const std::vector<std::string>& table_keys,
                       const std::string& spice_key) const {
    const toml::node* spice = table.get(spice_key);
    if (!spice) return;
    for (const std::string& k : table_keys) {
      if (const toml::node* n = table.get(k)) {
        fail(join(prefix, k), n,
             "is given together with " + join(prefix, spice_key) + " (line " +
                 std::to_string(spice->source().begin.line) +
                 "), which replaces it: give one of the two");
      }
    }
    if (!kernels_) {
      fail(join(prefix, spice_key), spice,
           "needs SPICE kernels: add a [spice] table with kernels = [...]");
    }
  }

  [[noreturn]] void fail(const std::string& key, const toml::node* node,
                         const std::string& message) const {
    fail_at(key, node ? static_cast<long>(node->source().begin.line) : 0, message);
  }

  [[noreturn]] void fail_at(const std::string& key, long line, const std::string& message) const {
    const std::string where =
        line > 0 ? "key " + key + " (line " + std::to_string(line) + ")" : "key " + key;
    throw InputError(path_, where, message);
  }

  // Unknown keys anywhere are an error, with the allowed ones listed.
  void check_keys(const toml::table& table, const std::string& prefix,
                  const std::vector<std::string>& allowed) const {
    for (auto&& [key, node] : table) {
      const std::string k(key.str());
      bool known = false;
      for (const std::string& a : allowed) known = known || a == k;
      if (!known) {
        std::string list;
        for (const std::string& a : allowed) list += (list.empty() ? "" : ", ") + a;
        fail(join(prefix, k), &node, "unknown key (allowed here: " + list + ")");
      }
    }
  }

  static std::string join(const std::string& prefix, const std::string& key) {
    return prefix.empty() ? key : prefix + "." + key;
  }

  const toml::node* find(const toml::table& table, const std::string& key) const {
    return table.get(key);
  }

  const toml::node& require(const toml::table& table, const std::string& prefix,
                            const std::string& key) const {
    const toml::node* node = table.get(key);
    if (!node) {
      if (prefix.empty()) {
        // A missing top-level table has no line of its own: point at the end of the file, where
        // it would have to be added.
        long lines = 0;
        std::ifstream in(path_);
        std::string text_line;
        while (std::getline(in, text_line)) ++lines;
        fail_at(key, std::max(1L, lines),
                "missing (required; no [" + key + "] table up to the end of the file)");
      }
      fail_at(join(prefix, key), static_cast<long>(table.source().begin.line),
              "missing (required in " + prefix + ")");
    }
    return *node;
  }

  const toml::table& as_table(const toml::node& node, const std::string& key) const {
    if (!node.is_table()) fail(key, &node, std::string("must be a table, got ") + type_name(node));
    return *node.as_table();
  }

  std::string as_string(const toml::node& node, const std::string& key) const {
    if (!node.is_string()) {
      fail(key, &node, std::string("must be a string, got ") + type_name(node));
    }
    return *node.value<std::string>();
  }

  std::string as_nonempty_string(const toml::node& node, const std::string& key) const {
    std::string s = as_string(node, key);
    if (s.empty()) fail(key, &node, "must not be empty");
    return s;
  }

  // Integers are accepted where a float is expected.
  double as_number(const toml::node& node, const std::string& key) const {
    if (!node.is_number()) {
      fail(key, &node, std::string("must be a number, got ") + type_name(node));
    }
    const double v = *node.value<double>();
    if (!std::isfinite(v)) fail(key, &node, "must be finite, got " + fmt17(v));
    return v;
  }

  long long as_integer(const toml::node& node, const std::string& key) const {
    if (!node.is_integer()) {
      fail(key, &node, std::string("must be an integer, got ") + type_name(node));
    }
    return *node.value<long long>();
  }

  template <int N>
  Eigen::Matrix<double, N, 1> as_vector(const toml::node& node, const std::string& key) const {
    if (!node.is_array()) {
      fail(key, &node,
           "must be an array of " + std::to_string(N) + " numbers, got " + type_name(node));
    }
    const toml::array& array = *node.as_array();
    if (array.size() != N) {
      fail(key, &node,
           "must have " + std::to_string(N) + " elements, got " + std::to_string(array.size()));
    }
    Eigen::Matrix<double, N, 1> out;
    for (int i = 0; i < N; ++i) out[i] = as_number(array[i], key + "[" + std::to_string(i) + "]");
    return out;
  }

  Eigen::Vector4d as_unit_quaternion(const toml::node& node, const std::string& key) const {
    Eigen::Vector4d q = as_vector<4>(node, key);
    const double norm = q.norm();
    if (std::abs(norm - 1.0) > kQuaternionNormTolerance) {
      fail(key, &node,
           "must be a unit quaternion [w, x, y, z]: its norm " + fmt17(norm) +
               " differs from 1 by more than 1e-6");
    }
    if (std::abs(norm - 1.0) > kQuaternionRenormaliseAbove) q /= norm;
    return q;
  }

  // An epoch: TDB seconds past J2000 (number), a UTC string, or a TOML date-time in UTC.
  double as_epoch(const toml::node& node, const std::string& key) const {
    if (node.is_number()) return as_number(node, key);
    if (node.is_string()) {
      const std::string text = *node.value<std::string>();
      try {
        if (kernels_ && kernels_->leap_seconds().from_kernel())
          return kernels_->leap_seconds().utc_to_et(parse_utc(text));
        return utc_to_tdb_s(parse_utc(text));
      } catch (const std::exception& e) {
        fail(key, &node, e.what());
      }
    }
    if (node.is_date_time()) {
      const toml::date_time dt = node.as_date_time()->get();
      if (!dt.offset || dt.offset->minutes != 0) {
        fail(key, &node, "a TOML date-time epoch must be UTC (end it with Z)");
      }
      UtcEpoch u;
      u.year = dt.date.year;
      u.month = dt.date.month;
      u.day = dt.date.day;
      u.hour = dt.time.hour;
      u.minute = dt.time.minute;
      u.second = dt.time.second + dt.time.nanosecond * 1e-9;
      try {
        if (kernels_ && kernels_->leap_seconds().from_kernel())
          return kernels_->leap_seconds().utc_to_et(u);
        return utc_to_tdb_s(u);
      } catch (const std::exception& e) {
        fail(key, &node, e.what());
      }
    }
    fail(key, &node,
         std::string("must be an epoch (TDB seconds past J2000 or a UTC string), got ") +
             type_name(node));
  }

  // A file named relative to the campaign folder (or absolute); it must exist.
  std::string as_existing_path(const toml::node& node, const std::string& key) const {
    const std::string text = as_nonempty_string(node, key);
    fs::path p(text);
    if (p.is_relative()) p = fs::path(directory_) / p;
    p = p.lexically_normal();
    std::error_code ec;
    if (!fs::exists(p, ec))
      fail(key, &node, "file \"" + text + "\" not found (" + p.string() + ")");
    if (fs::is_directory(p, ec)) fail(key, &node, "\"" + text + "\" is a folder, not a file");
    return p.string();
  }

  void require_positive(double v, const toml::node& node, const std::string& key) const {
    if (!(v > 0.0)) fail(key, &node, "must be > 0, got " + fmt17(v));
  }
  void require_non_negative(double v, const toml::node& node, const std::string& key) const {
    if (!(v >= 0.0)) fail(key, &node, "must be >= 0, got " + fmt17(v));
  }

  // [[name]] arrays of tables (an inline array of inline tables is accepted too).
  std::vector<const toml::table*> as_table_array(const toml::node& node,
                                                 const std::string& key) const {
    if (!node.is_array()) {
      fail(key, &node,
           std::string("must be an array of tables ([[") + key + "]]), got " + type_name(node));
    }
    std::vector<const toml::table*> out;
    const toml::array& array = *node.as_array();
    for (std::size_t i = 0; i < array.size(); ++i) {
      if (!array[i].is_table()) {
        fail(key + "[" + std::to_string(i) + "]", &array[i],
             std::string("must be a table, got ") + type_name(array[i]));
      }
      out.push_back(array[i].as_table());
    }
    return out;
  }

 private:
  std::string path_;
  std::string directory_;
  const spice::KernelSet* kernels_ = nullptr;
};

bool is_dsk_path(const std::string& path) {
  std::string ext = fs::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
  return ext == ".bds";
}

// `[spice] kernels`: a list of files (a single string is taken as a list of one), loaded in
// order; a bad kernel throws the reader's InputError naming the kernel and place.
std::vector<std::string> read_spice(const Reader& r, const toml::table& t,
                                    spice::KernelSet* kernels) {
  r.check_keys(t, "spice", {"kernels"});
  const toml::node& list = r.require(t, "spice", "kernels");
  std::vector<std::string> paths;
  if (list.is_string()) {
    paths.push_back(r.as_existing_path(list, "spice.kernels"));
  } else if (list.is_array()) {
    const toml::array& files = *list.as_array();
    if (files.empty()) r.fail("spice.kernels", &list, "must name at least one kernel");
    for (std::size_t i = 0; i < files.size(); ++i) {
      paths.push_back(r.as_existing_path(files[i], "spice.kernels[" + std::to_string(i) + "]"));
    }
  } else {
    r.fail("spice.kernels", &list,
           std::string("must be an array of kernel file names, got ") + type_name(list));
  }
  for (const std::string& p : paths) kernels->load(p);
  return paths;
}

// An SPK id that some loaded SPK segment has data for.
int read_spk_id(const Reader& r, const toml::node& node, const std::string& key) {
  const long long id = r.as_integer(node, key);
  const spice::KernelSet& k = *r.kernels();
  for (const spice::SpkSegment& seg : k.spk_segments()) {
    if (seg.target() == id) return static_cast<int>(id);
  }
  std::set<int> targets;
  for (const spice::SpkSegment& seg : k.spk_segments()) targets.insert(seg.target());
  std::string list;
  for (int t : targets) list += (list.empty() ? "" : ", ") + std::to_string(t);
  r.fail(key, &node,
         "no loaded SPK has data for id " + std::to_string(id) +
             " (SPK targets loaded: " + (list.empty() ? "none" : list) + ")");
}

const char* frame_class_name(int frame_class) {
  switch (frame_class) {
    case 1:
      return "an inertial";
    case 2:
      return "a PCK";
    case 3:
      return "a CK";
    case 4:
      return "a TK";
    case 5:
      return "a dynamic";
    case 6:
      return "a switch";
    default:
      return "an unknown";
  }
}

spice::KernelSet::FrameInfo read_frame(const Reader& r, const toml::node& node,
                                       const std::string& key) {
  const std::string name = r.as_nonempty_string(node, key);
  const std::optional<spice::KernelSet::FrameInfo> info = r.kernels()->frame_info(name);
  if (!info) r.fail(key, &node, "no loaded kernel defines the frame \"" + name + "\"");
  return *info;
}

// Relative difference allowed between the PCK constants evaluated by BodyRotationModel and by the
// kernel reader: the prime meridian reaches ~1e7 deg, whose double carries ~5e-11 rad.
constexpr double kPckAgreement_rad = 1e-9;

// The body's rotation from a PCK frame: the BODYnnn_POLE_RA / POLE_DEC / PM constants of its
// body, checked against the kernel reader's own rotation at a few epochs.
BodyRotationModel read_pck_rotation(const Reader& r, const toml::node& node,
                                    const std::string& key) {
  const spice::KernelSet& k = *r.kernels();
  const spice::KernelSet::FrameInfo f = read_frame(r, node, key);
  if (f.frame_class != 2) {
    r.fail(key, &node,
           "\"" + f.name + "\" is " + frame_class_name(f.frame_class) +
               " frame; the body frame must be a PCK (class 2) body-fixed frame");
  }
  // The reader refuses what it does not evaluate (nutation-precession terms, another reference
  // frame) with the variable and file.
  const spice::RotationResult probe = k.rotation("J2000", f.name, 0.0);
  if (!probe.ok()) r.fail(key, &node, probe.message);
  const std::string b = "BODY" + std::to_string(f.class_id);
  auto poly = [&](const char* suffix) {
    std::vector<double> c = k.pool().numbers(b + suffix);
    c.resize(3, 0.0);
    return c;
  };
  const std::vector<double> ra = poly("_POLE_RA"), dec = poly("_POLE_DEC"), pm = poly("_PM");
  BodyRotationModel m;
  m.pole_ra_deg = ra[0];
  m.pole_ra_rate_deg_cy = ra[1];
  m.pole_ra_accel_deg_cy2 = ra[2];
  m.pole_dec_deg = dec[0];
  m.pole_dec_rate_deg_cy = dec[1];
  m.pole_dec_accel_deg_cy2 = dec[2];
  m.pm_w0_deg = pm[0];
  m.pm_rate_deg_day = pm[1];
  m.pm_accel_deg_day2 = pm[2];
  constexpr double kProbeEpochs_s[] = {-3.0e8, 0.0, 3.0e8, 6.0e8, 9.0e8};
  for (const double et : kProbeEpochs_s) {
    const Eigen::Matrix3d R = k.rotation("J2000", f.name, et).R_to_from;
    const double err = (T_B_from_N(m, et) - R).cwiseAbs().maxCoeff();
    if (!(err <= kPckAgreement_rad)) {
      r.fail(key, &node,
             "the PCK constants of " + b + " do not reproduce the frame's rotation (" + fmt17(err) +
                 " at ET " + fmt17(et) + "): not a body-fixed frame xcal evaluates");
    }
  }
  return m;
}

// The S frame: a frame whose rotation to J2000 reads CK pointing.
std::string read_spacecraft_frame(const Reader& r, const toml::node& node, const std::string& key) {
  const spice::KernelSet& k = *r.kernels();
  const spice::KernelSet::FrameInfo f = read_frame(r, node, key);
  const std::vector<spice::KernelSet::FrameInfo> cks = k.ck_frames_below(f.name);
  if (cks.empty()) {
    r.fail(
        key, &node,
        "\"" + f.name + "\" is " + frame_class_name(f.frame_class) +
            " frame with no CK frame below it: the spacecraft's attitude comes from CK pointing");
  }
  bool have_pointing = false;
  for (const spice::CkSegment& seg : k.ck_segments())
    have_pointing = have_pointing || seg.instrument() == cks.front().class_id;
  if (!have_pointing) {
    r.fail(key, &node,
           "no loaded CK has pointing for " + cks.front().name + " (CK id " +
               std::to_string(cks.front().class_id) + ")");
  }
  return f.name;
}

// An instrument frame fixed to S (TK links only between them): R_S_from_L as mount_q_L_to_S.
Eigen::Vector4d read_instrument_frame(const Reader& r, const toml::node& node,
                                      const std::string& key, const SpacecraftConfig& sc,
                                      std::string* name) {
  const spice::KernelSet& k = *r.kernels();
  const spice::KernelSet::FrameInfo f = read_frame(r, node, key);
  *name = f.name;
  if (!sc.spice_frame) {
    r.fail(key, &node,
           "needs spacecraft.spice_frame: the S frame the instrument frame is mounted in");
  }
  const auto cks_l = k.ck_frames_below(f.name), cks_s = k.ck_frames_below(*sc.spice_frame);
  bool same = cks_l.size() == cks_s.size();
  for (std::size_t i = 0; same && i < cks_l.size(); ++i) same = cks_l[i].id == cks_s[i].id;
  if (!same || cks_s.empty()) {
    r.fail(key, &node,
           "\"" + f.name + "\" does not reach " + *sc.spice_frame +
               " through fixed (TK) frames alone: xcal needs a fixed mounting");
  }
  // Any epoch with pointing will do: the CK cancels between L and S.
  const spice::RotationResult rot = spice::fixed_rotation(k, f.name, *sc.spice_frame);
  if (!rot.ok()) r.fail(key, &node, rot.message);
  return wxyz_from_rotation(rot.R_to_from);
}

DtmConfig read_dtm(const Reader& r, const toml::table& t, const std::string& prefix) {
  r.check_keys(t, prefix, {"path", "units"});
  DtmConfig d;
  d.path = r.as_existing_path(r.require(t, prefix, "path"), prefix + ".path");
  if (is_dsk_path(d.path) && !t.get("units")) {
    d.units = "km";  // a DSK states its own unit (km); read_mesh takes it from the file
    d.units_to_m = 1000.0;
    return d;
  }
  const toml::node& units = r.require(t, prefix, "units");
  d.units = r.as_string(units, prefix + ".units");
  if (d.units == "m") {
    d.units_to_m = 1.0;
  } else if (d.units == "km") {
    d.units_to_m = 1000.0;
  } else {
    r.fail(prefix + ".units", &units, "must be \"m\" or \"km\", got \"" + d.units + "\"");
  }
  return d;
}

void read_body_rotation(const Reader& r, const toml::table& t, BodyConfig* b);

BodyConfig read_body(const Reader& r, const toml::table& t) {
  const std::string p = "body";
  r.check_keys(t, p,
               {"name", "ephemeris", "pole_ra_deg", "pole_dec_deg", "pm_w0_deg", "pm_rate_deg_day",
                "pole_ra_rate_deg_cy", "pole_dec_rate_deg_cy", "shape_frame_ypr_mdeg",
                "cf_offset_m", "shape_scale", "dtm", "spice_id", "spice_frame"});
  r.check_exclusive(t, p, {"ephemeris"}, "spice_id");
  r.check_exclusive(t, p,
                    {"pole_ra_deg", "pole_dec_deg", "pm_w0_deg", "pm_rate_deg_day",
                     "pole_ra_rate_deg_cy", "pole_dec_rate_deg_cy"},
                    "spice_frame");
  BodyConfig b;
  b.name = r.as_nonempty_string(r.require(t, p, "name"), "body.name");
  if (const toml::node* n = r.find(t, "spice_id")) {
    b.spice_id = read_spk_id(r, *n, "body.spice_id");
  } else {
    b.ephemeris_path = r.as_existing_path(r.require(t, p, "ephemeris"), "body.ephemeris");
  }
  if (const toml::node* n = r.find(t, "spice_frame")) {
    b.rotation = read_pck_rotation(r, *n, "body.spice_frame");
    b.spice_frame = r.kernels()->frame_info(*n->value<std::string>())->name;
  } else {
    read_body_rotation(r, t, &b);
  }
  if (const toml::node* n = r.find(t, "shape_frame_ypr_mdeg")) {
    b.shape_frame_ypr_mdeg = r.as_vector<3>(*n, "body.shape_frame_ypr_mdeg");
  }
  if (const toml::node* n = r.find(t, "cf_offset_m")) {
    b.cf_offset_m = r.as_vector<3>(*n, "body.cf_offset_m");
  }
  if (const toml::node* n = r.find(t, "shape_scale")) {
    b.shape_scale = r.as_number(*n, "body.shape_scale");
    r.require_positive(b.shape_scale, *n, "body.shape_scale");
  }
  const toml::node& dtm = r.require(t, p, "dtm");
  const std::vector<const toml::table*> dtms = r.as_table_array(dtm, "body.dtm");
  if (dtms.empty()) r.fail("body.dtm", &dtm, "needs at least one [[body.dtm]]");
  for (std::size_t i = 0; i < dtms.size(); ++i) {
    b.dtms.push_back(read_dtm(r, *dtms[i], "body.dtm[" + std::to_string(i) + "]"));
  }
  return b;
}

// The IAU rotation model from the file's pole_* / pm_* keys.
void read_body_rotation(const Reader& r, const toml::table& t, BodyConfig* out) {
  const std::string p = "body";
  BodyConfig& b = *out;
  const toml::node& ra = r.require(t, p, "pole_ra_deg");
  b.rotation.pole_ra_deg = r.as_number(ra, "body.pole_ra_deg");
  const toml::node& dec = r.require(t, p, "pole_dec_deg");
  b.rotation.pole_dec_deg = r.as_number(dec, "body.pole_dec_deg");
  if (std::abs(b.rotation.pole_dec_deg) > 90.0) {
    r.fail("body.pole_dec_deg", &dec,
           "must be within [-90, 90], got " + fmt17(b.rotation.pole_dec_deg));
  }
  b.rotation.pm_w0_deg = r.as_number(r.require(t, p, "pm_w0_deg"), "body.pm_w0_deg");
  b.rotation.pm_rate_deg_day =
      r.as_number(r.require(t, p, "pm_rate_deg_day"), "body.pm_rate_deg_day");
  if (const toml::node* n = r.find(t, "pole_ra_rate_deg_cy")) {
    b.rotation.pole_ra_rate_deg_cy = r.as_number(*n, "body.pole_ra_rate_deg_cy");
  }
  if (const toml::node* n = r.find(t, "pole_dec_rate_deg_cy")) {
    b.rotation.pole_dec_rate_deg_cy = r.as_number(*n, "body.pole_dec_rate_deg_cy");
  }
}

SpacecraftConfig read_spacecraft(const Reader& r, const toml::table& t) {
  r.check_keys(t, "spacecraft",
               {"ephemeris", "attitude", "attitude_sigma_urad", "spice_id", "spice_frame"});
  r.check_exclusive(t, "spacecraft", {"ephemeris"}, "spice_id");
  r.check_exclusive(t, "spacecraft", {"attitude"}, "spice_frame");
  SpacecraftConfig s;
  if (const toml::node* n = r.find(t, "spice_id")) {
    s.spice_id = read_spk_id(r, *n, "spacecraft.spice_id");
  } else {
    s.ephemeris_path =
        r.as_existing_path(r.require(t, "spacecraft", "ephemeris"), "spacecraft.ephemeris");
  }
  if (const toml::node* n = r.find(t, "spice_frame")) {
    s.spice_frame = read_spacecraft_frame(r, *n, "spacecraft.spice_frame");
  } else {
    s.attitude_path =
        r.as_existing_path(r.require(t, "spacecraft", "attitude"), "spacecraft.attitude");
  }
  if (const toml::node* n = r.find(t, "attitude_sigma_urad")) {
    s.attitude_sigma_urad = r.as_number(*n, "spacecraft.attitude_sigma_urad");
    r.require_non_negative(s.attitude_sigma_urad, *n, "spacecraft.attitude_sigma_urad");
  }
  return s;
}

ClockModel read_clock(const Reader& r, const toml::table& t, const std::string& p) {
  r.check_keys(t, p, {"a", "b", "c", "t_ref"});
  ClockModel c;
  if (const toml::node* n = r.find(t, "a")) c.a = r.as_number(*n, p + ".a");
  if (const toml::node* n = r.find(t, "b")) c.b = r.as_number(*n, p + ".b");
  if (const toml::node* n = r.find(t, "c")) c.c = r.as_number(*n, p + ".c");
  if (const toml::node* n = r.find(t, "t_ref")) c.t_ref_s = r.as_epoch(*n, p + ".t_ref");
  return c;
}

Requirement read_requirement(const Reader& r, const toml::table& t, const std::string& p) {
  r.check_keys(t, p, {"fixed_m", "fraction_of_range", "sigma"});
  Requirement q;
  if (const toml::node* n = r.find(t, "fixed_m")) {
    q.fixed_m = r.as_number(*n, p + ".fixed_m");
    r.require_non_negative(q.fixed_m, *n, p + ".fixed_m");
  }
  if (const toml::node* n = r.find(t, "fraction_of_range")) {
    q.fraction_of_range = r.as_number(*n, p + ".fraction_of_range");
    r.require_non_negative(q.fraction_of_range, *n, p + ".fraction_of_range");
  }
  if (const toml::node* n = r.find(t, "sigma")) {
    q.sigma = r.as_number(*n, p + ".sigma");
    r.require_positive(q.sigma, *n, p + ".sigma");
  }
  return q;
}

const std::vector<std::string> kFlashOnlyKeys = {"array_px", "principal_point_px", "ifov_mrad",
                                                 "intensity_threshold_dn"};

InstrumentConfig read_instrument(const Reader& r, const toml::table& t, const std::string& p,
                                 const SpacecraftConfig& spacecraft) {
  std::vector<std::string> allowed = {"name",        "kind",         "mount_q_L_to_S",
                                      "lever_arm_m", "range_bias_m", "boresight_mdeg",
                                      "clock",       "requirement",  "spice_frame"};
  allowed.insert(allowed.end(), kFlashOnlyKeys.begin(), kFlashOnlyKeys.end());
  r.check_keys(t, p, allowed);
  r.check_exclusive(t, p, {"mount_q_L_to_S"}, "spice_frame");
  InstrumentConfig c;
  c.name = r.as_nonempty_string(r.require(t, p, "name"), p + ".name");
  const toml::node& kind = r.require(t, p, "kind");
  const std::string kind_text = r.as_string(kind, p + ".kind");
  if (kind_text == "scanning") {
    c.kind = InstrumentKind::kScanning;
  } else if (kind_text == "flash") {
    c.kind = InstrumentKind::kFlash;
  } else {
    r.fail(p + ".kind", &kind, "must be \"scanning\" or \"flash\", got \"" + kind_text + "\"");
  }
  if (const toml::node* n = r.find(t, "spice_frame")) {
    std::string frame;
    c.mount_q_L_to_S = read_instrument_frame(r, *n, p + ".spice_frame", spacecraft, &frame);
    c.spice_frame = frame;
  } else {
    c.mount_q_L_to_S =
        r.as_unit_quaternion(r.require(t, p, "mount_q_L_to_S"), p + ".mount_q_L_to_S");
  }
  c.lever_arm_m = r.as_vector<3>(r.require(t, p, "lever_arm_m"), p + ".lever_arm_m");
  if (const toml::node* n = r.find(t, "range_bias_m")) {
    c.range_bias_m = r.as_number(*n, p + ".range_bias_m");
  }
  if (const toml::node* n = r.find(t, "boresight_mdeg")) {
    c.boresight_mdeg = r.as_vector<2>(*n, p + ".boresight_mdeg");
  }
  if (const toml::node* n = r.find(t, "clock")) {
    c.clock = read_clock(r, r.as_table(*n, p + ".clock"), p + ".clock");
  }
  if (const toml::node* n = r.find(t, "requirement")) {
    c.requirement = read_requirement(r, r.as_table(*n, p + ".requirement"), p + ".requirement");
  }
  if (c.kind == InstrumentKind::kScanning) {
    for (const std::string& k : kFlashOnlyKeys) {
      if (const toml::node* n = r.find(t, k)) {
        r.fail(p + "." + k, n, "is a flash LIDAR key; \"" + c.name + "\" is a scanning instrument");
      }
    }
    return c;
  }
  // Flash geometry has no sensible default: a wrong IFOV is a calibration error.
  const toml::node& array = r.require(t, p, "array_px");
  const std::string array_key = p + ".array_px";
  if (!array.is_array() || array.as_array()->size() != 2) {
    r.fail(array_key, &array, "must be an array of 2 integers [width, height]");
  }
  const long long w = r.as_integer((*array.as_array())[0], array_key + "[0]");
  const long long h = r.as_integer((*array.as_array())[1], array_key + "[1]");
  if (w <= 0 || h <= 0 || w > 65536 || h > 65536) {
    r.fail(array_key, &array,
           "must be positive (at most 65536), got [" + std::to_string(w) + ", " +
               std::to_string(h) + "]");
  }
  c.array_width_px = static_cast<int>(w);
  c.array_height_px = static_cast<int>(h);
  c.principal_point_px =
      r.as_vector<2>(r.require(t, p, "principal_point_px"), p + ".principal_point_px");
  const toml::node& ifov = r.require(t, p, "ifov_mrad");
  const double ifov_mrad = r.as_number(ifov, p + ".ifov_mrad");
  r.require_positive(ifov_mrad, ifov, p + ".ifov_mrad");
  c.ifov_rad = ifov_mrad / 1000.0;
  c.intensity_threshold_dn =
      r.as_number(r.require(t, p, "intensity_threshold_dn"), p + ".intensity_threshold_dn");
  return c;
}

ScanConfig read_scan(const Reader& r, const toml::table& t, const std::string& p,
                     const std::vector<InstrumentConfig>& instruments) {
  r.check_keys(t, p, {"id", "instrument", "l2", "frames", "telemetry", "activity"});
  ScanConfig s;
  s.id = r.as_nonempty_string(r.require(t, p, "id"), p + ".id");
  if (const toml::node* n = r.find(t, "activity")) {
    const std::string a = r.as_string(*n, p + ".activity");
    if (a == "cross-calibration") {
      s.activity = ScanActivity::kCrossCalibration;
    } else if (a == "limb-crossing") {
      s.activity = ScanActivity::kLimbCrossing;
    } else {
      r.fail(p + ".activity", n,
             "must be \"cross-calibration\" or \"limb-crossing\", got \"" + a + "\"");
    }
  }
  const toml::node& inst = r.require(t, p, "instrument");
  s.instrument = r.as_nonempty_string(inst, p + ".instrument");
  const InstrumentConfig* config = nullptr;
  for (const InstrumentConfig& i : instruments) {
    if (i.name == s.instrument) config = &i;
  }
  if (!config) {
    std::string names;
    for (const InstrumentConfig& i : instruments) names += (names.empty() ? "" : ", ") + i.name;
    r.fail(p + ".instrument", &inst,
           "no [[instrument]] is called \"" + s.instrument + "\" (have: " + names + ")");
  }
  if (config->kind == InstrumentKind::kScanning) {
    for (const char* k : {"frames", "telemetry"}) {
      if (const toml::node* n = r.find(t, k)) {
        r.fail(p + "." + k, n, "is a flash scan key; \"" + s.instrument + "\" is scanning");
      }
    }
    const toml::node& l2 = r.require(t, p, "l2");
    if (!l2.is_array()) {
      r.fail(p + ".l2", &l2, std::string("must be an array of file names, got ") + type_name(l2));
    }
    const toml::array& files = *l2.as_array();
    if (files.empty()) r.fail(p + ".l2", &l2, "must name at least one OLA Level 2 file");
    for (std::size_t i = 0; i < files.size(); ++i) {
      s.l2_paths.push_back(r.as_existing_path(files[i], p + ".l2[" + std::to_string(i) + "]"));
    }
    return s;
  }
  if (const toml::node* n = r.find(t, "l2")) {
    r.fail(p + ".l2", n, "is a scanning scan key; \"" + s.instrument + "\" is a flash LIDAR");
  }
  const toml::node& frames = r.require(t, p, "frames");
  if (frames.is_array()) {
    const toml::array& files = *frames.as_array();
    if (files.empty()) r.fail(p + ".frames", &frames, "must name at least one frames file");
    for (std::size_t i = 0; i < files.size(); ++i) {
      const std::string key = p + ".frames[" + std::to_string(i) + "]";
      s.frames_paths.push_back(r.as_existing_path(files[i], key));
      for (std::size_t j = 0; j < i; ++j) {
        if (s.frames_paths[j] == s.frames_paths[i])
          r.fail(key, &files[i],
                 "names the same file as " + p + ".frames[" + std::to_string(j) + "]");
      }
    }
  } else {
    s.frames_paths.push_back(r.as_existing_path(frames, p + ".frames"));
  }
  if (const toml::node* n = r.find(t, "telemetry")) {
    s.telemetry_path = r.as_existing_path(*n, p + ".telemetry");
  }
  return s;
}

}  // namespace

Campaign load_campaign(const std::string& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw InputError(path, "", "campaign file not found");
  toml::table root;
  try {
    root = toml::parse_file(path);
  } catch (const toml::parse_error& e) {
    throw InputError(path, "line " + std::to_string(e.source().begin.line),
                     "not valid TOML: " + std::string(e.description()));
  }
  Reader r(path);
  r.check_keys(root, "", {"campaign", "body", "spacecraft", "instrument", "scan", "spice"});
  Campaign c;
  c.path = path;
  c.directory = r.directory();
  // Kernels first: the SPICE keys below are checked against them, and an LSK among them gives
  // the leap seconds of UTC epochs.
  if (const toml::node* n = r.find(root, "spice")) {
    auto kernels = std::make_shared<spice::KernelSet>();
    c.spice_kernels = read_spice(r, r.as_table(*n, "spice"), kernels.get());
    c.kernels = kernels;
    r.set_kernels(c.kernels.get());
  }

  const toml::table& campaign = r.as_table(r.require(root, "", "campaign"), "campaign");
  r.check_keys(campaign, "campaign", {"name"});
  c.name = r.as_nonempty_string(r.require(campaign, "campaign", "name"), "campaign.name");

  c.body = read_body(r, r.as_table(r.require(root, "", "body"), "body"));
  c.spacecraft = read_spacecraft(r, r.as_table(r.require(root, "", "spacecraft"), "spacecraft"));

  const toml::node& instruments = r.require(root, "", "instrument");
  const std::vector<const toml::table*> inst_tables = r.as_table_array(instruments, "instrument");
  if (inst_tables.empty()) r.fail("instrument", &instruments, "needs at least one [[instrument]]");
  for (std::size_t i = 0; i < inst_tables.size(); ++i) {
    const std::string p = "instrument[" + std::to_string(i) + "]";
    c.instruments.push_back(read_instrument(r, *inst_tables[i], p, c.spacecraft));
    for (std::size_t j = 0; j < i; ++j) {
      if (c.instruments[j].name == c.instruments[i].name) {
        r.fail(p + ".name", inst_tables[i]->get("name"),
               "instrument name \"" + c.instruments[i].name + "\" is already used by instrument[" +
                   std::to_string(j) + "]");
      }
    }
  }

  const toml::node& scans = r.require(root, "", "scan");
  const std::vector<const toml::table*> scan_tables = r.as_table_array(scans, "scan");
  if (scan_tables.empty()) r.fail("scan", &scans, "needs at least one [[scan]]");
  for (std::size_t i = 0; i < scan_tables.size(); ++i) {
    const std::string p = "scan[" + std::to_string(i) + "]";
    c.scans.push_back(read_scan(r, *scan_tables[i], p, c.instruments));
    for (std::size_t j = 0; j < i; ++j) {
      if (c.scans[j].id == c.scans[i].id) {
        r.fail(
            p + ".id", scan_tables[i]->get("id"),
            "scan id \"" + c.scans[i].id + "\" is already used by scan[" + std::to_string(j) + "]");
      }
    }
  }
  return c;
}

// ---------------------------------------------------------------------------------------------
// Writer

namespace {

// Shortest decimal that reads back to the same double, always with a '.' or an exponent so that
// TOML reads a float.
std::string toml_float(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buffer[40];
  for (int digits = 15; digits <= 17; ++digits) {
    std::snprintf(buffer, sizeof buffer, "%.*g", digits, v);
    if (std::strtod(buffer, nullptr) == v) break;
  }
  std::string s(buffer);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  return s;
}

std::string toml_string(const std::string& s) {
  std::string out = "\"";
  for (const char ch : s) {
    const unsigned char u = static_cast<unsigned char>(ch);
    if (ch == '"' || ch == '\\') {
      out += '\\';
      out += ch;
    } else if (u < 0x20 || u == 0x7f) {
      char buffer[8];
      std::snprintf(buffer, sizeof buffer, "\\u%04x", u);
      out += buffer;
    } else {
      out += ch;
    }
  }
  return out + "\"";
}

template <typename Vector>
std::string toml_vector(const Vector& v) {
  std::string out = "[";
  for (int i = 0; i < v.size(); ++i) out += (i ? ", " : "") + toml_float(v[i]);
  return out + "]";
}

// A path relative to the folder the campaign is written to (absolute when on another root).
std::string relative_path(const std::string& path, const fs::path& folder) {
  const fs::path p = fs::absolute(fs::path(path)).lexically_normal();
  const fs::path rel = p.lexically_relative(folder);
  return toml_string(rel.empty() ? p.generic_string() : rel.generic_string());
}

// ifov_mrad such that ifov_mrad / 1000 gives back ifov_rad exactly (the reader's division): the
// one with the fewest digits (0.818, not 0.8180000000000001 = 0.818e-3 * 1000), else the nearest
// double that does.
double ifov_mrad_for(double ifov_rad) {
  const double guess = ifov_rad * 1000.0;
  for (int digits = 1; digits <= 17; ++digits) {
    char buffer[40];
    std::snprintf(buffer, sizeof buffer, "%.*g", digits, guess);
    const double shortest = std::strtod(buffer, nullptr);
    if (shortest / 1000.0 == ifov_rad) return shortest;
  }
  double candidate = guess;
  for (int step = 0; step < 8; ++step) {
    if (candidate / 1000.0 == ifov_rad) return candidate;
    candidate = std::nextafter(candidate, (candidate / 1000.0 < ifov_rad) ? HUGE_VAL : -HUGE_VAL);
  }
  return guess;
}

// A TOML array of paths relative to the campaign's folder: [a, b, ...].
std::string path_array(const std::vector<std::string>& paths, const fs::path& folder) {
  std::string text = "[";
  for (std::size_t k = 0; k < paths.size(); ++k)
    text += (k ? ", " : "") + relative_path(paths[k], folder);
  return text + "]";
}

void write_body(const BodyConfig& b, const fs::path& folder, std::ostream& out) {
  out << "[body]\n"
      << "name = " << toml_string(b.name) << "\n";
  if (b.spice_id) {
    out << "spice_id = " << *b.spice_id << "\n";
  } else {
    out << "ephemeris = " << relative_path(b.ephemeris_path, folder) << "\n";
  }
  if (b.spice_frame) {
    out << "spice_frame = " << toml_string(*b.spice_frame) << "\n";
  } else {
    out << "pole_ra_deg = " << toml_float(b.rotation.pole_ra_deg) << "\n"
        << "pole_dec_deg = " << toml_float(b.rotation.pole_dec_deg) << "\n"
        << "pm_w0_deg = " << toml_float(b.rotation.pm_w0_deg) << "\n"
        << "pm_rate_deg_day = " << toml_float(b.rotation.pm_rate_deg_day) << "\n"
        << "pole_ra_rate_deg_cy = " << toml_float(b.rotation.pole_ra_rate_deg_cy) << "\n"
        << "pole_dec_rate_deg_cy = " << toml_float(b.rotation.pole_dec_rate_deg_cy) << "\n";
  }
  out << "shape_frame_ypr_mdeg = " << toml_vector(b.shape_frame_ypr_mdeg) << "\n"
      << "cf_offset_m = " << toml_vector(b.cf_offset_m) << "\n"
      << "shape_scale = " << toml_float(b.shape_scale) << "\n\n";
  for (const DtmConfig& d : b.dtms) {
    if (d.units != "m" && d.units != "km") {
      throw std::invalid_argument("write_campaign: DTM " + d.path + " has units \"" + d.units +
                                  "\" (must be \"m\" or \"km\")");
    }
    if (d.units_to_m != (d.units == "m" ? 1.0 : 1000.0)) {
      throw std::invalid_argument("write_campaign: DTM " + d.path + " has units \"" + d.units +
                                  "\" but units_to_m = " + fmt17(d.units_to_m) +
                                  " (the file can only say \"m\" or \"km\")");
    }
    out << "[[body.dtm]]\npath = " << relative_path(d.path, folder) << "\n";
    // A DSK states its own unit (km), so its entry has none.
    if (!is_dsk_path(d.path)) out << "units = " << toml_string(d.units) << "\n";
    out << "\n";
  }
}

void write_spacecraft(const SpacecraftConfig& sc, const fs::path& folder, std::ostream& out) {
  out << "[spacecraft]\n";
  if (sc.spice_id) {
    out << "spice_id = " << *sc.spice_id << "\n";
  } else {
    out << "ephemeris = " << relative_path(sc.ephemeris_path, folder) << "\n";
  }
  if (sc.spice_frame) {
    out << "spice_frame = " << toml_string(*sc.spice_frame) << "\n";
  } else {
    out << "attitude = " << relative_path(sc.attitude_path, folder) << "\n";
  }
  // Written only when stated, so campaigns without it keep their text.
  if (sc.attitude_sigma_urad != 0.0)
    out << "attitude_sigma_urad = " << toml_float(sc.attitude_sigma_urad) << "\n";
  out << "\n";
}

void write_instrument(const InstrumentConfig& i, std::ostream& out) {
  const bool flash = i.kind == InstrumentKind::kFlash;
  out << "[[instrument]]\n"
      << "name = " << toml_string(i.name) << "\n"
      << "kind = " << (flash ? "\"flash\"" : "\"scanning\"") << "\n";
  if (i.spice_frame) {
    out << "spice_frame = " << toml_string(*i.spice_frame) << "\n";
  } else {
    out << "mount_q_L_to_S = " << toml_vector(i.mount_q_L_to_S) << "\n";
  }
  out << "lever_arm_m = " << toml_vector(i.lever_arm_m) << "\n"
      << "range_bias_m = " << toml_float(i.range_bias_m) << "\n"
      << "boresight_mdeg = " << toml_vector(i.boresight_mdeg) << "\n"
      << "clock = { a = " << toml_float(i.clock.a) << ", b = " << toml_float(i.clock.b)
      << ", c = " << toml_float(i.clock.c) << ", t_ref = " << toml_float(i.clock.t_ref_s) << " }\n"
      << "requirement = { fixed_m = " << toml_float(i.requirement.fixed_m)
      << ", fraction_of_range = " << toml_float(i.requirement.fraction_of_range)
      << ", sigma = " << toml_float(i.requirement.sigma) << " }\n";
  if (flash) {
    out << "array_px = [" << i.array_width_px << ", " << i.array_height_px << "]\n"
        << "principal_point_px = " << toml_vector(i.principal_point_px) << "\n"
        << "ifov_mrad = " << toml_float(ifov_mrad_for(i.ifov_rad)) << "\n"
        << "intensity_threshold_dn = " << toml_float(i.intensity_threshold_dn) << "\n";
  }
  out << "\n";
}

void write_scan(const ScanConfig& s, const fs::path& folder, std::ostream& out) {
  out << "[[scan]]\n"
      << "id = " << toml_string(s.id) << "\n"
      << "instrument = " << toml_string(s.instrument) << "\n";
  if (!s.l2_paths.empty()) out << "l2 = " << path_array(s.l2_paths, folder) << "\n";
  if (s.activity != ScanActivity::kCrossCalibration)
    out << "activity = " << toml_string(scan_activity_name(s.activity)) << "\n";
  if (s.frames_paths.size() == 1) {
    out << "frames = " << relative_path(s.frames_paths.front(), folder) << "\n";
  } else if (!s.frames_paths.empty()) {
    out << "frames = " << path_array(s.frames_paths, folder) << "\n";
  }
  if (s.telemetry_path) {
    out << "telemetry = " << relative_path(*s.telemetry_path, folder) << "\n";
  }
  out << "\n";
}

}  // namespace

void write_campaign(const std::string& path, const Campaign& campaign) {
  const fs::path folder = fs::absolute(fs::path(path)).parent_path().lexically_normal();
  std::ostringstream out;
  out << "# xcal campaign (written by xcal; see docs/formats.md)\n\n";
  out << "[campaign]\nname = " << toml_string(campaign.name) << "\n\n";
  if (!campaign.spice_kernels.empty()) {
    out << "[spice]\nkernels = " << path_array(campaign.spice_kernels, folder) << "\n\n";
  }
  write_body(campaign.body, folder, out);
  write_spacecraft(campaign.spacecraft, folder, out);
  for (const InstrumentConfig& i : campaign.instruments) write_instrument(i, out);
  for (const ScanConfig& s : campaign.scans) write_scan(s, folder, out);
  const std::string text = out.str();
  write_file_atomically(path, [&](std::ostream& o) { o << text; });
}

}  // namespace xcal::lidar
