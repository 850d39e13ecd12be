#pragma once
// The limb-crossing checkout's ground-track background: the DTM's hillshade on a global
// longitude-latitude grid (body-fixed A frame, planetocentric), for the figure of the window
// centre's track coloured by incidence (report.py, docs/formats.md "Limb-crossing scans").

#include <cstdint>
#include <string>
#include <vector>

#include "dtm/ray_scene.hpp"

namespace xcal::pipelines {

/// An 8-bit image, row-major.
struct GlobalHillshade {
  int width = 0, height = 0;
  double cell_deg = 0.0;
  std::vector<std::uint8_t> shade;  ///< width x height, row 0 at latitude +90 deg
  std::uint8_t at(int row, int col) const {
    return shade[static_cast<std::size_t>(row) * width + col];
  }
};

/// Longitudes -180..180 deg left to right, latitudes 90..-90 deg top to bottom, square cells of
/// cell_deg; shaded by hillshade_shade (pipelines/hillshade.hpp). Each cell's radius comes from a
/// ray cast from outside the body's largest vertex radius straight to its centre; a cell without a
/// hit takes the smallest radius found.
GlobalHillshade global_hillshade(const dtm::RayScene& scene, double cell_deg);

/// Writes global_hillshade as DIR/limb_hillshade.png (through a temporary file) and its extent
/// as DIR/limb_map.json (`lon_min_deg`, `lon_max_deg`, `lat_min_deg`, `lat_max_deg`,
/// `cell_deg`). Throws std::runtime_error when a file cannot be written.
void write_global_hillshade(const std::string& dir, const dtm::RayScene& scene, double cell_deg);

}  // namespace xcal::pipelines
