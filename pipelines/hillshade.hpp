#pragma once
// What the report's hillshades share: the shading of a surface slope and the 8-bit PNG they are
// written as (the per-scan map under a cloud, scan_outputs.cpp; the global longitude-latitude
// map under a limb scan's ground track, limb_track.cpp).

#include <cstdint>
#include <string>

namespace xcal::pipelines {

/// Lambertian shading (0-255) of a surface of slopes dz/de and dz/dn (metres per metre, east and
/// north), light from the north-west at 45 deg elevation.
std::uint8_t hillshade_shade(double slope_east, double slope_north);

/// Writes `pixels` (width x height, row-major, 8-bit grey) as a PNG at `path`, through a
/// temporary file beside it. Throws std::runtime_error when it cannot be written.
void write_gray_png(const std::string& path, int width, int height, const std::uint8_t* pixels);

}  // namespace xcal::pipelines
