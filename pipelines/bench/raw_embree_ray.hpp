// The raw-Embree peer's ray and mesh, shared by the dtm, models and run benchmarks: rays and
// triangle geometry filled as plain Embree use does it. It is not RayScene's code
// (dtm/ray_scene.cpp fills its rays alike on purpose): a peer must not call what it is measured
// against.
#pragma once

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <cstdint>
#include <limits>

#include "dtm/mesh.hpp"

namespace xcal::pipelines {

/// `rh` as a fresh ray from origin_rel (relative to the scene's vertex frame) along direction,
/// from tnear on, float as Embree takes it.
inline void fill_raw_ray(const Eigen::Vector3d& origin_rel, const Eigen::Vector3d& direction,
                         RTCRayHit* rh, float tnear = 0.0f) {
  rh->ray.org_x = static_cast<float>(origin_rel.x());
  rh->ray.org_y = static_cast<float>(origin_rel.y());
  rh->ray.org_z = static_cast<float>(origin_rel.z());
  rh->ray.dir_x = static_cast<float>(direction.x());
  rh->ray.dir_y = static_cast<float>(direction.y());
  rh->ray.dir_z = static_cast<float>(direction.z());
  rh->ray.tnear = tnear;
  rh->ray.tfar = std::numeric_limits<float>::infinity();
  rh->ray.time = 0.0f;
  rh->ray.mask = 0xFFFFFFFFu;
  rh->ray.id = 0;
  rh->ray.flags = 0;
  rh->hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
}

/// Attaches `mesh` to `scene` as one triangle geometry, vertices relative to `centre` in float.
inline void attach_raw_mesh(RTCDevice device, RTCScene scene, const dtm::TriangleMesh& mesh,
                            const Eigen::Vector3d& centre) {
  RTCGeometry geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vb = static_cast<float*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0,
                                                         RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                         mesh.vertices_m.size()));
  for (std::size_t i = 0; i < mesh.vertices_m.size(); ++i) {
    const Eigen::Vector3d r = mesh.vertices_m[i] - centre;
    vb[3 * i] = static_cast<float>(r.x());
    vb[3 * i + 1] = static_cast<float>(r.y());
    vb[3 * i + 2] = static_cast<float>(r.z());
  }
  auto* ib = static_cast<std::uint32_t*>(
      rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                              3 * sizeof(std::uint32_t), mesh.facets.size()));
  for (std::size_t f = 0; f < mesh.facets.size(); ++f) {
    for (int k = 0; k < 3; ++k) ib[3 * f + k] = mesh.facets[f][k];
  }
  rtcCommitGeometry(geom);
  rtcAttachGeometry(scene, geom);
  rtcReleaseGeometry(geom);
}

/// The ray origin + s direction (origin relative to the scene's vertex frame, float as Embree
/// takes it) on `scene`: the hit's tfar (infinity on a miss); its geomID into *geom_id if given.
inline float raw_embree_ray(RTCScene scene, const Eigen::Vector3d& origin_rel,
                            const Eigen::Vector3d& direction, unsigned* geom_id = nullptr) {
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRayHit rh;
  fill_raw_ray(origin_rel, direction, &rh);
  rtcIntersect1(scene, &context, &rh);
  if (geom_id != nullptr) *geom_id = rh.hit.geomID;
  return rh.ray.tfar;
}

}  // namespace xcal::pipelines
