// The nanoflann KD-tree over a vector of double points that the ICP target and the outlier
// filter share. Private to registration/ (.cpp files only): nanoflann stays out of the public
// headers.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <nanoflann.hpp>
#include <vector>

namespace xcal::registration::detail {

struct CloudAdaptor {
  const std::vector<Eigen::Vector3d>* points = nullptr;
  std::size_t kdtree_get_point_count() const { return points->size(); }
  double kdtree_get_pt(std::size_t index, std::size_t dim) const { return (*points)[index][dim]; }
  template <class Box>
  bool kdtree_get_bbox(Box&) const {
    return false;
  }
};

using KdTree =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, CloudAdaptor>,
                                        CloudAdaptor, 3, std::size_t>;

}  // namespace xcal::registration::detail
