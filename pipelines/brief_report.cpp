#include "pipelines/brief_report.hpp"

#include <fmt/format.h>

#include <cmath>
#include <limits>

namespace xcal::pipelines {

using json = nlohmann::json;

namespace {

double number(const json& j) {
  return j.is_number() ? j.get<double>() : std::numeric_limits<double>::quiet_NaN();
}

// "+0.412 +- 0.006" with `decimals`, "n/a" where the value does not exist.
std::string with_sigma(const json& value, const json& sigma, int decimals) {
  const double v = number(value), s = number(sigma);
  if (!std::isfinite(v)) return "n/a";
  if (!std::isfinite(s)) return fmt::format("{:+.{}f}", v, decimals);
  return fmt::format("{:+.{}f} +- {:.{}f}", v, decimals, s, decimals);
}

std::string pair_with_sigma(const json& value, const json& sigma, int decimals) {
  return "[" + with_sigma(value[0], sigma[0], decimals) + ", " +
         with_sigma(value[1], sigma[1], decimals) + "]";
}

std::string fixed(const json& value, int decimals) {
  const double v = number(value);
  return std::isfinite(v) ? fmt::format("{:.{}f}", v, decimals) : "n/a";
}

std::string requirement_text(const json& scan) {
  const json& r = scan.value("requirement", json::object());
  if (!r.value("limit_3sigma_m", json()).is_number()) return "";
  const bool ok = r.value("mean_error_ok", false) && r.value("variation_ok", false);
  return fmt::format("  requirement {}", ok ? "PASS" : "FAIL");
}

std::string scan_line(const json& s) {
  const std::string id = s.value("id", ""), inst = s.value("instrument", "");
  const bool flash = s.value("kind", "") == "flash";
  const json& cal = s["calibration"];
  if (s.value("status", "") != "ok" && !(flash && cal["range_bias_m"].is_number())) {
    return fmt::format("{:<10} {:<7} FAILED {}", id, inst, s.value("reason", ""));
  }
  const std::string status = s.value("status", "") == "ok" ? "ok" : "FAILED";
  const std::string sg = fixed(s["precision"]["sg_sd_m"], 3);
  if (!flash) {
    const json& c = cal.value("trajectory_correction_m", json::array());
    std::string traj = "n/a";
    if (c.is_array() && c.size() == 3 && c[0].is_number()) {
      traj = fmt::format("[{:+.3f} {:+.3f} {:+.3f}] m", number(c[0]), number(c[1]), number(c[2]));
    }
    return fmt::format("{:<10} {:<7} {:<6} prefit {} m  sg_sd {} m  trajectory correction {}{}", id,
                       inst, status, with_sigma(s["prefit"]["mean_m"], s["prefit"]["sd_m"], 3), sg,
                       traj, requirement_text(s));
  }
  return fmt::format("{:<10} {:<7} {:<6} bias {} m  boresight {} mdeg  sg_sd {} m  jumps {}{}", id,
                     inst, status, with_sigma(cal["range_bias_m"], cal["range_bias_sigma_m"], 3),
                     pair_with_sigma(cal["boresight_mdeg"], cal["boresight_sigma_mdeg"], 2), sg,
                     s["range_jumps"].value("count", 0), requirement_text(s));
}

std::string instrument_line(const json& i) {
  const std::string name = i.value("name", "");
  const std::string sg = fixed(i["sg_sd_m_max"], 3);
  if (i.value("reference", false)) {
    return fmt::format(
        "{:<7} reference (a priori): bias {} m  boresight [{}, {}] mdeg  "
        "sg_sd_max {} m",
        name, fixed(i["range_bias_m"], 3), fixed(i["boresight_mdeg"][0], 2),
        fixed(i["boresight_mdeg"][1], 2), sg);
  }
  return fmt::format("{:<7} bias {} m  boresight {} mdeg  sg_sd_max {} m  jumps {}", name,
                     with_sigma(i["range_bias_m"], i["range_bias_sigma_m"], 3),
                     pair_with_sigma(i["boresight_mdeg"], i["boresight_sigma_mdeg"], 2), sg,
                     i["range_jumps"].value("count", 0));
}

}  // namespace

std::string brief_report(const json& report, double wall_s) {
  std::string out = "scan       instr.  status\n";
  for (const auto& s : report["scans"]) out += scan_line(s) + "\n";
  out += "\n";
  for (const auto& i : report["instruments"]) out += instrument_line(i) + "\n";
  out += fmt::format("\n{} scans in {:.1f} s\n", report["scans"].size(), wall_s);
  return out;
}

}  // namespace xcal::pipelines
