#include "pipelines/calibration_product.hpp"

#include <fmt/format.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "lidar/io_util.hpp"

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

}  // namespace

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
}

}  // namespace xcal::pipelines
