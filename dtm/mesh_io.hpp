// Shape-model files (docs/formats.md): Wavefront OBJ, PLY (ASCII, binary little and big endian)
// and Gaskell ICQ read into a TriangleMesh in metres; meshes and point clouds written as binary
// little-endian PLY that CloudCompare, MeshLab and ParaView open. The formats and the welding
// rules are described in docs/formats.md ("Shape models").
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "dtm/mesh.hpp"

namespace xcal::dtm {

/// Reads a shape model, dispatching on the extension (case-insensitive): .obj, .ply, .icq or
/// .txt (Gaskell ICQ). Vertices are multiplied by units_to_m (1 for "m", 1000 for "km"). With
/// `weld` (the default) vertices at exactly the same position after unit conversion are merged
/// into the first of them and facets remapped; facets with a repeated corner are dropped (both
/// counted in the mesh). Throws lidar::InputError naming the file and the line (text) or byte
/// (binary) on a malformed file, std::invalid_argument when units_to_m is not finite and > 0.
TriangleMesh read_mesh(const std::string& path, double units_to_m, bool weld = true);
TriangleMesh read_obj(const std::string& path, double units_to_m, bool weld = true);
TriangleMesh read_ply(const std::string& path, double units_to_m, bool weld = true);
TriangleMesh read_icq(const std::string& path, double units_to_m, bool weld = true);

/// Binary little-endian PLY: `element vertex` (double x, y, z), `element face` (uchar count,
/// uint vertex_indices). Written whole or not at all.
void write_ply(const std::string& path, const TriangleMesh& mesh);

/// Binary little-endian PLY point cloud: double x, y, z, optionally one float scalar property
/// named `scalar_name` (same size as points) and uchar red, green, blue. Throws
/// std::invalid_argument on a size mismatch or a scalar name that is not a PLY identifier.
void write_point_cloud_ply(const std::string& path, const std::vector<Eigen::Vector3d>& points,
                           const std::vector<float>* scalar = nullptr,
                           const std::string& scalar_name = "scalar",
                           const std::vector<std::array<std::uint8_t, 3>>* rgb = nullptr);

}  // namespace xcal::dtm
