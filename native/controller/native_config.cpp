// The compiled controller's configuration from Python (see native_config.hpp).
#include "controller/native_config.hpp"

#include <nanobind/stl/map.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>

namespace nb = nanobind;

namespace ctrl {
namespace {

double num(const nb::dict& d, const char* k) { return nb::cast<double>(d[k]); }
bool flag(const nb::dict& d, const char* k) { return nb::cast<bool>(d[k]); }
Vec3 vec3(const nb::dict& d, const char* k) {
  const auto v = nb::cast<std::vector<double>>(d[k]);
  if (v.size() != 3) throw nb::value_error((std::string(k) + ": 3 values expected").c_str());
  return Vec3(v[0], v[1], v[2]);
}
nb::dict sub(const nb::dict& d, const char* k) { return nb::cast<nb::dict>(d[k]); }

}  // namespace

ControllerConfig parse_config(const nb::dict& c) {
  ControllerConfig cfg;
  cfg.dt = num(c, "dt");
  cfg.max_rejected_per_s = num(c, "max_rejected_per_s");
  const auto timeouts = nb::cast<std::vector<double>>(c["timeouts"]);
  if (timeouts.size() != static_cast<size_t>(dbc::N_MESSAGES)) throw nb::value_error("timeouts: one per DBC message");
  std::copy(timeouts.begin(), timeouts.end(), cfg.timeouts.begin());
  cfg.gravity = num(c, "gravity");
  const nb::dict e = sub(c, "estimator");
  EstimatorConfig& est = cfg.estimator;
  const nb::dict s = sub(e, "suspension");
  for (auto corner : nb::cast<std::vector<std::vector<double>>>(s["corners"])) {
    if (corner.size() != 3) throw nb::value_error("suspension corners: 3 coordinates each");
    est.suspension.corners.emplace_back(corner[0], corner[1], corner[2]);
  }
  est.suspension.stiffness = vec3(s, "stiffness");
  est.suspension.damping = vec3(s, "damping");
  est.inclinometer_position = vec3(e, "inclinometer_position");
  est.inclinometer_cutoff_hz = num(e, "inclinometer_cutoff_hz");
  est.ultrasonic_position = vec3(e, "ultrasonic_position");
  est.ground_clearance = num(e, "ground_clearance");
  est.ultrasonic_latency = num(e, "ultrasonic_latency");
  est.sigma_inclinometer = num(e, "sigma_inclinometer");
  est.sigma_ultrasonic = num(e, "sigma_ultrasonic");
  const auto sa = nb::cast<std::vector<double>>(e["sigma_accel"]);
  if (sa.size() != 6) throw nb::value_error("sigma_accel: 6 values expected");
  for (int i = 0; i < 6; ++i) est.sigma_accel[i] = sa[static_cast<size_t>(i)];
  est.sigma_disturbance = num(e, "sigma_disturbance");
  est.mass_uncertainty = num(e, "mass_uncertainty");
  est.sigma_ee_force = num(e, "sigma_ee_force");
  est.sigma_joint_torque = num(e, "sigma_joint_torque");
  est.arm_force_period = num(e, "arm_force_period");
  est.enable_after = num(e, "enable_after");
  // the innovation gates: chi-square quantiles of 1, 2 and 3 dof (the reference: scipy.stats.chi2.ppf),
  // Boost.Math's here so that the compiled engine's start-up does not import scipy.stats (2 s on this machine)
  const double p_gate = num(e, "gate_probability");
  for (int n = 1; n <= 3; ++n)
    est.gate[static_cast<size_t>(n)] = boost::math::quantile(boost::math::chi_squared(n), p_gate);
  est.gate_reset_after = nb::cast<int>(e["gate_reset_after"]);
  est.degraded_after = num(e, "degraded_after");
  est.fault_after = num(e, "fault_after");
  est.reaction_uncertainty = num(e, "reaction_uncertainty");
  est.payload_uncertainty = num(e, "payload_uncertainty");
  est.reaction_correlation = num(e, "reaction_correlation");
  est.consistency_window = nb::cast<int>(e["consistency_window"]);
  // the consistency monitor's bound, chi2.ppf(p, 2N) (controller.consistency.window_bound, scipy's there)
  est.consistency_bound = boost::math::quantile(boost::math::chi_squared(2 * nb::cast<int>(e["consistency_window"])),
                                                num(e, "consistency_probability"));
  est.consistency_persist = num(e, "consistency_persist");
  est.max_tilt_sigma = num(e, "max_tilt_sigma");
  est.degrade_to = nb::cast<int>(e["degrade_to_sensing"]);
  const nb::dict pd = sub(c, "pd");
  cfg.pd.bandwidth_hz = num(pd, "bandwidth_hz");
  cfg.pd.zeta = num(pd, "zeta");
  cfg.pd.gravity_compensation = flag(pd, "gravity_compensation");
  cfg.pd.valve_lag_in_design = flag(pd, "valve_lag_in_design");
  const nb::dict jt = sub(c, "jt");
  cfg.jt.kp = vec3(jt, "kp");
  cfg.jt.kd = vec3(jt, "kd");
  cfg.jt.gravity_compensation = flag(jt, "gravity_compensation");
  cfg.jt.mass_compensation = flag(jt, "mass_compensation");
  const nb::dict a = sub(c, "actuators");
  cfg.actuators.rated_torque = vec3(a, "rated_torque");
  cfg.actuators.lag = vec3(a, "lag");
  cfg.actuators.viscous_friction = vec3(a, "viscous_friction");
  cfg.actuators.observer_bandwidth_hz = num(a, "observer_bandwidth_hz");
  const nb::dict l = sub(c, "limits");
  cfg.limits.cmd_max = vec3(l, "cmd_max");
  cfg.limits.cmd_rate_max = num(l, "cmd_rate_max");
  cfg.limits.saturation_fault_after = num(l, "saturation_fault_after");
  cfg.limits.max_tracking_error = num(l, "max_tracking_error");
  cfg.limits.joint_margin = num(l, "joint_margin");
  for (nb::handle h : nb::cast<nb::list>(c["moves"])) {
    const nb::dict m = nb::cast<nb::dict>(h);
    MoveConfig mv;
    mv.id = nb::cast<int>(m["id"]);
    mv.name = nb::cast<std::string>(m["name"]);
    mv.target = vec3(m, "target");
    mv.duration = num(m, "duration");
    mv.profile = static_cast<Profile>(nb::cast<int>(m["profile"]));
    cfg.moves.push_back(mv);
  }
  cfg.operator_heartbeat = flag(c, "operator_heartbeat");
  cfg.plant_status_required = flag(c, "plant_status_required");
  cfg.mass_models = nb::cast<std::vector<std::string>>(c["mass_models"]);
  return cfg;
}

hil::CodecConfig codec_config(const std::vector<std::string>& consumed, const std::map<std::string, nb::bytes>& keys,
                              bool require_auth, int max_counter_delta) {
  hil::CodecConfig cfg;
  cfg.sender_nodes = dbc::NODE_CTRL;
  for (const auto& c : consumed) {
    const int k = dbc::index_of_name(c.c_str());
    if (k < 0) throw nb::key_error(c.c_str());
    cfg.consumed |= 1u << k;
  }
  for (const auto& [name, key] : keys) cfg.keys[name] = std::string(key.c_str(), key.size());
  cfg.require_auth = require_auth;
  cfg.max_counter_delta = max_counter_delta;
  cfg.node_label = "CTRL";
  return cfg;
}

}  // namespace ctrl
