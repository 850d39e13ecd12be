// The raw-Embree peer's ray, shared by the dtm and models benchmarks: one rtcIntersect1 of a
// single ray filled as plain Embree use does it. It is not RayScene's code (dtm/ray_scene.cpp
// fills its rays alike on purpose): a peer must not call what it is measured against.
#pragma once

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <limits>

namespace xcal::pipelines {

/// The ray origin + s direction (origin relative to the scene's vertex frame, float as Embree
/// takes it) on `scene`: the hit's tfar (infinity on a miss); its geomID into *geom_id if given.
inline float raw_embree_ray(RTCScene scene, const Eigen::Vector3d& origin_rel,
                            const Eigen::Vector3d& direction, unsigned* geom_id = nullptr) {
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRayHit rh;
  rh.ray.org_x = static_cast<float>(origin_rel.x());
  rh.ray.org_y = static_cast<float>(origin_rel.y());
  rh.ray.org_z = static_cast<float>(origin_rel.z());
  rh.ray.dir_x = static_cast<float>(direction.x());
  rh.ray.dir_y = static_cast<float>(direction.y());
  rh.ray.dir_z = static_cast<float>(direction.z());
  rh.ray.tnear = 0.0f;
  rh.ray.tfar = std::numeric_limits<float>::infinity();
  rh.ray.time = 0.0f;
  rh.ray.mask = 0xFFFFFFFFu;
  rh.ray.id = 0;
  rh.ray.flags = 0;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene, &context, &rh);
  if (geom_id != nullptr) *geom_id = rh.hit.geomID;
  return rh.ray.tfar;
}

}  // namespace xcal::pipelines
