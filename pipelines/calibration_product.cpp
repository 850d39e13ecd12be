#include "pipelines/calibration_product.hpp"

#include <fmt/format.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "lidar/frames.hpp"
#include "lidar/io_util.hpp"
#include "lidar/spice/kernel_set.hpp"

namespace xcal::pipelines {

using json = nlohmann::json;

namespace {

bool number(const json& j) { return j.is_number(); }

// Whether report.json has a full estimate (bias, both angles and their sigmas) for `name`.
const json* estimate_for(const json& instruments, const std::string& name) {
  for (const auto& i : instruments) {
    if (i.value("name", "") != name || i.value("reference", false)) continue;
    if (number(i["range_bias_m"]) && number(i["range_bias_sigma_m"]) &&
        number(i["boresight_mdeg"][0]) && number(i["boresight_mdeg"][1]) &&
        number(i["boresight_sigma_mdeg"][0]) && number(i["boresight_sigma_mdeg"][1])) {
      return &i;
    }
  }
  return nullptr;
}

std::string num17(double v) { return fmt::format("{:.17g}", v); }

// One flash LIDAR's TK frame again, with the boresight estimate folded in: R_REL_from_L' =
// R_REL_from_L Rx(dx) Ry(dy), so that L' +Z is the corrected line of sight (eq. of the
// boresight correction, docs/conventions.md). Empty, with the reason in *why, when the frame is
// not a TK frame of the kernels.
std::string tk_override(const lidar::spice::KernelSet& k, const lidar::InstrumentConfig& inst,
                        const Eigen::Vector2d& boresight_mdeg, std::string* why) {
  const auto f = k.frame_info(*inst.spice_frame);
  if (!f || f->frame_class != 4) {
    *why = *inst.spice_frame + " is not a TK frame";
    return "";
  }
  const std::string by_id = "TKFRAME_" + std::to_string(f->id) + "_RELATIVE";
  const std::string by_name = "TKFRAME_" + f->name + "_RELATIVE";
  const std::string key = k.pool().has(by_id) ? by_id : by_name;
  if (!k.pool().has(key)) {
    *why = "no " + by_id + " in the kernels";
    return "";
  }
  const std::string relative = k.pool().strings(key).front();
  const lidar::spice::RotationResult r = lidar::spice::fixed_rotation(k, f->name, relative);
  if (!r.ok()) {
    *why = r.message;
    return "";
  }
  const Eigen::Vector2d b = boresight_mdeg * lidar::kMdegToRad;
  const Eigen::Matrix3d M = r.R_to_from * lidar::Rx(b.x()) * lidar::Ry(b.y());
  const std::string id = std::to_string(f->id);
  std::string t = fmt::format("TKFRAME_{}_RELATIVE = '{}'\nTKFRAME_{}_SPEC = 'MATRIX'\n"
                              "TKFRAME_{}_MATRIX = (",
                              id, relative, id, id);
  for (int c = 0; c < 3; ++c) {  // written column by column: TK coordinates to RELATIVE's
    t += "\n   ";
    for (int row = 0; row < 3; ++row) t += " " + num17(M(row, c));
  }
  return t + " )\n";
}

// The frames-kernel fragment beside a SPICE campaign's calibrated campaign: each calibrated
// flash LIDAR's TK frame with its corrected boresight, to load after the mission's FK (a later
// assignment wins in the kernel pool). Empty when no calibrated instrument has a spice_frame.
std::string fk_fragment(const lidar::Campaign& campaign, const lidar::Campaign& calibrated) {
  if (!campaign.kernels) return "";
  std::string frames, notes;
  for (const auto& inst : calibrated.instruments) {
    if (inst.kind != lidar::InstrumentKind::kFlash || !inst.spice_frame) continue;
    std::string why;
    const std::string t = tk_override(*campaign.kernels, inst, inst.boresight_mdeg, &why);
    if (t.empty()) {
      notes += "  " + inst.name + ": not written (" + why + ")\n";
      continue;
    }
    frames += "\n" + t;
    notes += fmt::format("  {}: {} with boresight_mdeg [{:.6f}, {:.6f}] folded in (range_bias_m "
                         "{:.6f} is not a frame quantity: keep it from the campaign)\n",
                         inst.name, *inst.spice_frame, inst.boresight_mdeg.x(),
                         inst.boresight_mdeg.y(), inst.range_bias_m);
  }
  if (frames.empty()) return "";
  return "KPL/FK\n\nCalibrated flash LIDAR frames, written by xcal run of " + campaign.path +
         ". Load after the mission's frames kernel: these assignments replace its TK frame\n"
         "definitions of the same ids. The calibrated campaign beside it does not load it (it "
         "carries the\ncorrection as boresight_mdeg); loading both would apply it twice.\n\n" +
         notes + "\n\\begindata\n" + frames + "\\begintext\n";
}

}  // namespace

std::string calibrated_fk_path(const std::string& campaign_path) {
  return std::filesystem::path(campaign_path).replace_extension(".tf").string();
}

void write_calibrated_campaign(const lidar::Campaign& campaign, const json& instruments,
                               const std::string& path) {
  lidar::Campaign out = campaign;
  std::ostringstream header;
  header << "# Calibrated by xcal run of " << campaign.path << "\n"
         << "# a-priori range_bias_m and boresight_mdeg below are that run's estimates (1 sigma):\n";
  for (auto& inst : out.instruments) {
    if (inst.kind != lidar::InstrumentKind::kFlash) continue;
    const json* e = estimate_for(instruments, inst.name);
    if (e == nullptr) {
      header << "#   " << inst.name << ": no estimate; a-priori values kept\n";
      continue;
    }
    inst.range_bias_m = (*e)["range_bias_m"].get<double>();
    inst.boresight_mdeg = {(*e)["boresight_mdeg"][0].get<double>(),
                           (*e)["boresight_mdeg"][1].get<double>()};
    header << fmt::format("#   {}: range_bias_m {:.4f} +- {:.4f} m, boresight_mdeg [{:.3f}, {:.3f}] "
                          "+- [{:.3f}, {:.3f}] mdeg\n",
                          inst.name, inst.range_bias_m, (*e)["range_bias_sigma_m"].get<double>(),
                          inst.boresight_mdeg.x(), inst.boresight_mdeg.y(),
                          (*e)["boresight_sigma_mdeg"][0].get<double>(),
                          (*e)["boresight_sigma_mdeg"][1].get<double>());
  }
  // write_campaign writes the TOML whole; the header is then put in front, again whole.
  const std::string body_path = path + ".body.tmp";
  lidar::write_campaign(body_path, out);
  std::ifstream in(body_path);
  std::stringstream body;
  body << in.rdbuf();
  in.close();
  std::filesystem::remove(body_path);
  lidar::write_file_atomically(path, [&](std::ostream& o) { o << header.str() << body.str(); });
  const std::string fk = fk_fragment(campaign, out);
  if (!fk.empty()) {
    lidar::write_file_atomically(calibrated_fk_path(path), [&](std::ostream& o) { o << fk; });
  }
}

}  // namespace xcal::pipelines
