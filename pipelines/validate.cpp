#include "pipelines/validate.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <exception>
#include <filesystem>

#include "dtm/mesh_io.hpp"
#include "lidar/campaign.hpp"
#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/telemetry.hpp"
#include "lidar/time.hpp"
#include "lidar/world.hpp"

namespace xcal::pipelines {

namespace {

// The valid shots' epochs against the tables a model evaluates at them (emission epochs; the
// light time adds microseconds).
std::string coverage(const lidar::World& world, const lidar::ShotTable& shots,
                     std::size_t* outside) {
  std::size_t valid = 0;
  double t0 = 0, t1 = 0;
  *outside = 0;
  for (std::size_t i = 0; i < shots.size(); ++i) {
    if (shots.status[i] != lidar::ShotStatus::kValid) continue;
    const double t = shots.t_emit_tdb_s[i];
    if (valid++ == 0) t0 = t;
    t1 = t;
    if (!world.body.ephemeris_ssb.covers(t) || !world.spacecraft.ephemeris_body.covers(t) ||
        !world.spacecraft.attitude.covers(t)) {
      ++*outside;
    }
  }
  if (valid == 0) return "no valid shot";
  return fmt::format("{} valid, {} .. {} UTC, {} outside the ephemeris or attitude", valid,
                     lidar::format_utc(lidar::tdb_s_to_utc(t0), 1),
                     lidar::format_utc(lidar::tdb_s_to_utc(t1), 1), *outside);
}

ValidateItem check_scan(const lidar::Campaign& campaign, const lidar::World& world,
                        const lidar::ScanConfig& scan, const ValidateOptions& options) {
  ValidateItem item{"scan " + scan.id, false, ""};
  const lidar::InstrumentConfig& inst = campaign.instrument(scan.instrument);
  std::size_t outside = 0;
  const bool limb = scan.activity == lidar::ScanActivity::kLimbCrossing;
  const std::string activity = !limb ? ""
                               : inst.kind == lidar::InstrumentKind::kScanning
                                   ? "; activity limb-crossing: not analysed for a scanning LIDAR"
                                   : "; activity limb-crossing";
  if (limb && inst.kind == lidar::InstrumentKind::kFlash) {
    // A limb sequence's files keep their own window sizes (a run analyses them apart).
    std::vector<lidar::FlashFrames> parts;
    for (const std::string& path : scan.frames_paths) {
      parts.push_back(decode_flash({path}, std::nullopt, options.decoder).frames);
    }
    std::size_t frames = 0, samples = 0;
    std::vector<std::string> sizes;
    for (std::size_t k : lidar::order_flash_parts(parts, scan.frames_paths)) {
      const lidar::ShotTable shots = lidar::flash_to_shots(parts[k], inst);
      std::size_t out_k = 0;
      coverage(world, shots, &out_k);
      outside += out_k;
      frames += parts[k].num_frames();
      samples += shots.size();
      sizes.push_back(fmt::format("{}x{}", parts[k].width, parts[k].height));
    }
    item.message = fmt::format(
        "{} frames in {} files ({}), {} pixel samples, {} valid returns "
        "outside the ephemeris or attitude",
        frames, parts.size(), fmt::join(sizes, ", "), samples, outside);
  } else if (inst.kind == lidar::InstrumentKind::kScanning) {
    const lidar::OlaScan ola = lidar::read_ola_scan(scan.l2_paths, inst);
    item.message =
        fmt::format("{} records; ", ola.shots.size()) + coverage(world, ola.shots, &outside);
    for (const auto& w : ola.warnings) item.message += "; warning: " + w;
  } else {
    const DecodedFlash d = decode_flash(scan.frames_paths, scan.telemetry_path, options.decoder);
    const lidar::ShotTable shots = lidar::flash_to_shots(d.frames, inst);
    item.message = fmt::format("{} frames of {}x{}; ", d.frames.num_frames(), d.frames.width,
                               d.frames.height) +
                   coverage(world, shots, &outside);
    if (scan.telemetry_path) {
      const auto check = lidar::check_telemetry(d.frames, d.telemetry, inst.intensity_threshold_dn);
      item.message += "; telemetry " + check.message;
    }
  }
  item.message += activity;
  item.ok = true;
  return item;
}

}  // namespace

std::string ValidateSummary::text() const {
  std::string out;
  for (const auto& i : items)
    out += fmt::format("{:<24} {:<6} {}\n", i.what, i.ok ? "ok" : "FAILED", i.message);
  return out;
}

ValidateSummary validate_campaign(const ValidateOptions& options) {
  ValidateSummary s;
  lidar::Campaign campaign;
  lidar::World world;
  try {
    campaign = lidar::load_campaign(options.campaign_path);
    world = lidar::load_world(campaign);
    s.items.push_back(
        {"campaign", true,
         fmt::format("{} instruments, {} scans, {} shape models", campaign.instruments.size(),
                     campaign.scans.size(), campaign.body.dtms.size())});
  } catch (const lidar::InputError& e) {
    s.items.push_back({"campaign", false, e.what()});
    s.exit_status = 2;
    return s;
  }
  for (const auto& d : campaign.body.dtms) {
    try {
      const dtm::TriangleMesh mesh = dtm::read_mesh(d.path, d.units_to_m);
      s.items.push_back(
          {"dtm " + d.path, true,
           fmt::format("{} facets, {} vertices", mesh.num_facets(), mesh.num_vertices())});
    } catch (const lidar::InputError& e) {
      s.items.push_back({"dtm " + d.path, false, e.what()});
      s.exit_status = 2;
    }
  }
  for (const auto& scan : campaign.scans) {
    try {
      s.items.push_back(check_scan(campaign, world, scan, options));
    } catch (const lidar::UnsupportedInput& e) {
      // Valid, but a run will not analyse it: said, not an error.
      s.items.push_back(
          {"scan " + scan.id, true, std::string("not analysed by a run: ") + e.what()});
    } catch (const lidar::InputError& e) {
      s.items.push_back({"scan " + scan.id, false, e.what()});
      s.exit_status = 2;
    } catch (const std::exception& e) {
      s.items.push_back({"scan " + scan.id, false, std::string("internal failure: ") + e.what()});
      if (s.exit_status == 0) s.exit_status = 1;
    }
  }
  return s;
}

}  // namespace xcal::pipelines
