// The C++ half of the Python package `xcal` (pybind11): campaigns, shot tables as numpy arrays,
// the ray-traced model and `xcal run`. The package (pipelines/python/xcal/__init__.py) adds the
// report objects on top (docs/python.md).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

#include "dtm/mesh_io.hpp"
#include "dtm/ray_scene.hpp"
#include "lidar/campaign.hpp"
#include "lidar/errors.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/shots.hpp"
#include "lidar/world.hpp"
#include "pipelines/run.hpp"

namespace py = pybind11;

namespace xcal::pipelines::python {
namespace {

py::dict instrument_dict(const lidar::InstrumentConfig& i) {
  py::dict d;
  d["name"] = i.name;
  d["kind"] = i.kind == lidar::InstrumentKind::kFlash ? "flash" : "scanning";
  d["range_bias_m"] = i.range_bias_m;
  d["boresight_mdeg"] = std::vector<double>{i.boresight_mdeg.x(), i.boresight_mdeg.y()};
  d["lever_arm_m"] = std::vector<double>{i.lever_arm_m.x(), i.lever_arm_m.y(), i.lever_arm_m.z()};
  d["mount_q_L_to_S"] = std::vector<double>{i.mount_q_L_to_S[0], i.mount_q_L_to_S[1],
                                            i.mount_q_L_to_S[2], i.mount_q_L_to_S[3]};
  d["spice_frame"] = i.spice_frame ? py::cast(*i.spice_frame) : py::none();
  return d;
}

py::dict scan_dict(const lidar::ScanConfig& s) {
  py::dict d;
  d["id"] = s.id;
  d["instrument"] = s.instrument;
  d["activity"] = lidar::scan_activity_name(s.activity);
  d["l2"] = s.l2_paths;
  d["frames"] = s.frames_paths;
  d["telemetry"] = s.telemetry_path ? py::cast(*s.telemetry_path) : py::none();
  return d;
}

template <typename T>
py::array_t<T> array_of(const std::vector<T>& v) {
  py::array_t<T> a(static_cast<py::ssize_t>(v.size()));
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

// A shot table as a dict of numpy arrays (lines of sight expanded to one row per shot).
py::dict shots_dict(const lidar::ShotTable& t) {
  py::dict d;
  d["instrument"] = t.instrument;
  d["t_emit_tdb_s"] = array_of(t.t_emit_tdb_s);
  d["range_m"] = array_of(t.range_m);
  d["intensity_dn"] = array_of(t.intensity_dn);
  d["index"] = array_of(t.index);
  d["pixel"] = array_of(t.pixel);
  py::array_t<double> los({static_cast<py::ssize_t>(t.size()), py::ssize_t{3}});
  auto L = los.mutable_unchecked<2>();
  std::vector<std::uint8_t> status(t.size());
  for (std::size_t i = 0; i < t.size(); ++i) {
    const Eigen::Vector3d& u = t.los(i);
    for (int k = 0; k < 3; ++k) L(static_cast<py::ssize_t>(i), k) = u[k];
    status[i] = static_cast<std::uint8_t>(t.status[i]);
  }
  d["los_L"] = los;
  d["status"] = array_of(status);
  std::vector<std::string> names;
  for (std::size_t s = 0; s < lidar::kShotStatusCount; ++s)
    names.push_back(lidar::shot_status_name(static_cast<lidar::ShotStatus>(s)));
  d["status_names"] = names;
  return d;
}

// A loaded campaign with its world and DTM scene: what the model needs, built once.
class Model {
 public:
  explicit Model(const std::string& campaign_path)
      : campaign_(lidar::load_campaign(campaign_path)), world_(lidar::load_world(campaign_)) {
    std::vector<dtm::TriangleMesh> meshes;
    for (const auto& d : campaign_.body.dtms) meshes.push_back(dtm::read_mesh(d.path, d.units_to_m));
    scene_ = std::make_unique<dtm::RayScene>(std::move(meshes));
  }

  py::dict campaign() const {
    py::dict d;
    d["path"] = campaign_.path;
    d["name"] = campaign_.name;
    py::list inst, scans;
    for (const auto& i : campaign_.instruments) inst.append(instrument_dict(i));
    for (const auto& s : campaign_.scans) scans.append(scan_dict(s));
    d["instruments"] = inst;
    d["scans"] = scans;
    return d;
  }

  // The scan's shots as its decoder reads them (OLA Level 2 or flash frames, merged).
  py::dict shots(const std::string& scan_id) const {
    for (const auto& s : campaign_.scans) {
      if (s.id != scan_id) continue;
      const lidar::InstrumentConfig& inst = campaign_.instrument(s.instrument);
      if (inst.kind == lidar::InstrumentKind::kScanning)
        return shots_dict(lidar::read_ola_scan(s.l2_paths, inst).shots);
      std::vector<lidar::FlashFrames> parts;
      for (const auto& f : s.frames_paths) parts.push_back(lidar::read_flash_frames(f));
      return shots_dict(
          lidar::flash_to_shots(lidar::merge_flash_frames(std::move(parts), s.frames_paths), inst));
    }
    throw py::key_error("no scan \"" + scan_id + "\" in " + campaign_.path);
  }

  // The ray-traced model (eqs. 3-11) of shots of `instrument` with its a-priori geometry, plus
  // `range_bias_m` and `boresight_mdeg` when given: range, light-time legs, intercept and the
  // partials for the bias and the boresight.
  py::dict ranges(const std::string& instrument, py::array_t<double> t_emit_tdb_s,
                  py::array_t<double> los_L, py::object range_bias_m,
                  py::object boresight_mdeg) const {
    lidar::InstrumentGeometry g = lidar::instrument_geometry(campaign_.instrument(instrument));
    if (!range_bias_m.is_none()) g.range_bias_m = range_bias_m.cast<double>();
    if (!boresight_mdeg.is_none()) {
      const auto b = boresight_mdeg.cast<std::vector<double>>();
      if (b.size() != 2) throw py::value_error("boresight_mdeg must have 2 values");
      g.boresight_rad = Eigen::Vector2d(b[0], b[1]) * lidar::kMdegToRad;
    }
    const auto t = t_emit_tdb_s.unchecked<1>();
    const auto u = los_L.unchecked<2>();
    if (u.shape(0) != t.shape(0) || u.shape(1) != 3)
      throw py::value_error("los_L must be n x 3 with n = len(t_emit_tdb_s)");
    std::vector<double> times(static_cast<std::size_t>(t.shape(0)));
    std::vector<Eigen::Vector3d> los(times.size());
    for (py::ssize_t i = 0; i < t.shape(0); ++i) {
      times[static_cast<std::size_t>(i)] = t(i);
      los[static_cast<std::size_t>(i)] = Eigen::Vector3d(u(i, 0), u(i, 1), u(i, 2));
    }
    lidar::ModelOptions options;
    options.compute_partials = true;
    std::vector<lidar::RangeResult> r;
    {
      py::gil_scoped_release release;  // the model runs on every core
      r = lidar::compute_ranges(world_, g, *scene_, times, los, options);
    }
    std::vector<double> range(r.size()), down(r.size()), up(r.size()), ddx(r.size()),
        ddy(r.size());
    std::vector<std::uint8_t> status(r.size());
    py::array_t<double> point({static_cast<py::ssize_t>(r.size()), py::ssize_t{3}});
    auto P = point.mutable_unchecked<2>();
    for (std::size_t i = 0; i < r.size(); ++i) {
      range[i] = r[i].range_m;
      down[i] = r[i].tau_down_s;
      up[i] = r[i].tau_up_s;
      ddx[i] = r[i].d_range_d_dx_m_per_rad;
      ddy[i] = r[i].d_range_d_dy_m_per_rad;
      status[i] = static_cast<std::uint8_t>(r[i].status);
      for (int k = 0; k < 3; ++k) P(static_cast<py::ssize_t>(i), k) = r[i].point_A[k];
    }
    py::dict d;
    d["range_m"] = array_of(range);
    d["tau_down_s"] = array_of(down);
    d["tau_up_s"] = array_of(up);
    d["point_A_m"] = point;
    d["d_range_d_dx_m_per_rad"] = array_of(ddx);
    d["d_range_d_dy_m_per_rad"] = array_of(ddy);
    d["status"] = array_of(status);
    return d;
  }

 private:
  lidar::Campaign campaign_;
  lidar::World world_;
  std::unique_ptr<dtm::RayScene> scene_;
};

py::dict run(const std::string& campaign_path, const std::string& out_dir, int threads,
             bool figures, const std::string& truth_path, const std::string& write_calibrated) {
  RunOptions o;
  o.campaign_path = campaign_path;
  o.out_dir = out_dir;
  o.threads = threads;
  o.figures = figures;
  o.progress = false;
  o.truth_path = truth_path;
  o.write_calibrated_path = write_calibrated;
  // The flash decoder child: the interpreter is not xcal, so name the decoder built with this
  // module (XCAL_DECODER_EXE in the environment overrides it, e.g. for an installed copy).
  const char* env = std::getenv("XCAL_DECODER_EXE");
  o.decoder.executable = env ? env : XCAL_DECODER_EXE;
  RunSummary s;
  {
    py::gil_scoped_release release;
    s = run_campaign(o);
  }
  py::dict d;
  d["exit_status"] = s.exit_status;
  d["report_json"] = s.report_json;
  d["report_html"] = s.report_html;
  d["errors"] = s.errors;
  d["warnings"] = s.warnings;
  return d;
}

}  // namespace
}  // namespace xcal::pipelines::python

PYBIND11_MODULE(_xcal, m) {
  using namespace xcal::pipelines::python;
  m.doc() = "xcal's C++ core (use the `xcal` package)";
  // Bad input keeps its message (file and line, record or dataset).
  py::register_exception<xcal::lidar::InputError>(m, "InputError", PyExc_ValueError);
  py::class_<Model>(m, "Model")
      .def(py::init<const std::string&>(), py::arg("campaign_path"))
      .def("campaign", &Model::campaign)
      .def("shots", &Model::shots, py::arg("scan_id"))
      .def("ranges", &Model::ranges, py::arg("instrument"), py::arg("t_emit_tdb_s"),
           py::arg("los_L"), py::arg("range_bias_m") = py::none(),
           py::arg("boresight_mdeg") = py::none());
  m.def("run", &run, py::arg("campaign_path"), py::arg("out_dir"), py::arg("threads") = 0,
        py::arg("figures") = false, py::arg("truth_path") = "",
        py::arg("write_calibrated") = "");
}
