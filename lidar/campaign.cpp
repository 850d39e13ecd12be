// The campaign file (campaign.toml) read with toml++ into typed structs, every rule checked with
// the key and line in the message, and written back.
#include "lidar/campaign.hpp"

#include <stdexcept>

namespace xcal::lidar {

double ClockModel::drift_s(double t_tdb_s) const {
  const double u = t_tdb_s - t_ref_s;
  return (a * u + b) * u + c;
}

double ClockModel::delta_s(double t_tdb_s, double dt_s) const {
  // a ((u + dt)^2 - u^2) + b dt = dt (a (2u + dt) + b): no large terms cancel.
  const double u = t_tdb_s - t_ref_s;
  return dt_s * (a * (2.0 * u + dt_s) + b);
}

const InstrumentConfig& Campaign::instrument(const std::string& name) const {
  for (const InstrumentConfig& i : instruments) {
    if (i.name == name) return i;
  }
  throw std::out_of_range("campaign " + path + " has no instrument \"" + name + "\"");
}

}  // namespace xcal::lidar
