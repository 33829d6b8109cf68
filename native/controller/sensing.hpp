// Sensing modes of the JT law: where the vehicle and the end-effector are, from which frames (mirrors
// controller/sensing.py). In every mode but IDEAL, x_e follows from the joints and the view by eq. 1.
#pragma once

#include <array>

#include "controller/estimator.hpp"
#include "controller/laws.hpp"
#include "dbc_table.hpp"

namespace ctrl {

enum class Sensing : int { IDEAL = 0, LIMITED = 1, LIMITED_TRUTH = 2, FIXED_BASE = 3, QUASI_STATIC = 4 };
enum class Law : int { JOINT_PD = 0, JT = 1 };

// the latest accepted values of every message (ControllerCore.latest), by message index
using Latest = std::array<std::array<double, dbc::MAX_SIGNALS>, dbc::N_MESSAGES>;

// the inputs each mode needs (REQUIRED_INPUTS), as message indices; n is the count
struct Required {
  std::array<int, 8> msg{};
  int n = 0;
  void add(int m) { msg[static_cast<size_t>(n++)] = m; }
};
inline Required required_inputs(Sensing s) {
  Required r;
  switch (s) {
    case Sensing::IDEAL:
      r.add(dbc::BENCH_EE_POS::INDEX);
      r.add(dbc::BENCH_EE_VEL::INDEX);
      r.add(dbc::BENCH_VEH_ATT::INDEX);
      break;
    case Sensing::LIMITED_TRUTH:
      r.add(dbc::BENCH_VEH_POS::INDEX);
      r.add(dbc::BENCH_VEH_ATT::INDEX);
      r.add(dbc::BENCH_VEH_VEL::INDEX);
      r.add(dbc::BENCH_VEH_RATE::INDEX);
      break;
    case Sensing::LIMITED:
      r.add(dbc::INCLINOMETER::INDEX);
      r.add(dbc::ULTRASONIC::INDEX);
      break;
    default:
      break;
  }
  return r;
}

// z, roll, pitch and their rates from the estimate; the unsensed x, y, yaw as zero
inline VehicleView view_limited(const Estimate& est) {
  VehicleView v;
  v.r_v = Vec3(0.0, 0.0, est.delta[2]);
  v.rpy = Vec3(est.delta[3], est.delta[4], 0.0);
  v.v = Vec3(0.0, 0.0, est.delta_dot[2]);
  v.w = Vec3(est.delta_dot[3], est.delta_dot[4], 0.0);
  return v;
}

inline VehicleView view_limited_truth(const Latest& l) {
  namespace d = dbc;
  const auto& pos = l[d::BENCH_VEH_POS::INDEX];
  const auto& att = l[d::BENCH_VEH_ATT::INDEX];
  const auto& vel = l[d::BENCH_VEH_VEL::INDEX];
  const auto& rate = l[d::BENCH_VEH_RATE::INDEX];
  VehicleView v;
  v.r_v = Vec3(0.0, 0.0, pos[d::BENCH_VEH_POS::Z]);
  v.rpy = Vec3(att[d::BENCH_VEH_ATT::ROLL], att[d::BENCH_VEH_ATT::PITCH], 0.0);
  v.v = Vec3(0.0, 0.0, vel[d::BENCH_VEH_VEL::VZ]);
  v.w = Vec3(rate[d::BENCH_VEH_RATE::WX], rate[d::BENCH_VEH_RATE::WY], 0.0);
  return v;
}

inline VehicleView view_ideal_attitude(const Latest& l) {
  const auto& att = l[dbc::BENCH_VEH_ATT::INDEX];
  VehicleView v;
  v.rpy = Vec3(att[dbc::BENCH_VEH_ATT::ROLL], att[dbc::BENCH_VEH_ATT::PITCH], att[dbc::BENCH_VEH_ATT::YAW]);
  return v;
}

inline void ideal_endpoint(const Latest& l, Vec3& x_e, Vec3& xd_e) {
  const auto& p = l[dbc::BENCH_EE_POS::INDEX];
  const auto& v = l[dbc::BENCH_EE_VEL::INDEX];
  x_e = Vec3(p[dbc::BENCH_EE_POS::X], p[dbc::BENCH_EE_POS::Y], p[dbc::BENCH_EE_POS::Z]);
  xd_e = Vec3(v[dbc::BENCH_EE_VEL::VX], v[dbc::BENCH_EE_VEL::VY], v[dbc::BENCH_EE_VEL::VZ]);
}

inline VehicleView view_quasi_static(const Vec6& delta, const Vec6& delta_dot) {
  VehicleView v;
  v.r_v = Vec3(0.0, 0.0, delta[2]);
  v.rpy = Vec3(delta[3], delta[4], 0.0);
  v.v = Vec3(0.0, 0.0, delta_dot[2]);
  v.w = Vec3(delta_dot[3], delta_dot[4], 0.0);
  return v;
}

}  // namespace ctrl
