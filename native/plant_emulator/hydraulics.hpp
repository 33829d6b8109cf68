// Per-joint servo-valve / actuator model (mirrors plant_emulator/hydraulics.py): the joint torques m of eq. 5.
// A VALVE_CMD percentage becomes a torque demand through the valve's gain with a spool overlap (deadband),
// saturated at the rated torque; the realised torque follows with a first-order lag. Closed load-holding valves
// hold each joint like a stiff spring-damper around the pose where they closed (bumpless both ways).
#pragma once

#include <cmath>

#include "hil/model/model.hpp"
#include "plant_emulator/params.hpp"

namespace plant {

using hil::Vec3;

struct Hydraulics {
  Vec3 rated, inv_lag, V, k_lock, c_lock;  // V: viscous friction of eq. 5
  double db = 0.3;                          // deadband, percent

  explicit Hydraulics(const PlantParams& p) {
    for (int i = 0; i < 3; ++i) {
      rated[i] = p.rated_torque[i];
      inv_lag[i] = 1.0 / p.lag[i];
      V[i] = p.friction[i];
      k_lock[i] = p.lock_stiffness[i];
      c_lock[i] = p.lock_damping[i];
    }
    db = p.deadband;
  }

  // Static valve characteristic: clip to +-100 %, |u| - deadband rescaled to 0..100 %, sign; in the Python
  // reference's order of operations.
  Vec3 demand(const Vec3& cmd_pct) const {
    const double scale = 100.0 / (100.0 - db);
    Vec3 out;
    for (int i = 0; i < 3; ++i) {
      const double x = cmd_pct[i];
      double u = (-100.0 > x) ? -100.0 : x;
      u = (100.0 < u) ? 100.0 : u;
      const double d = std::abs(u) - db;
      const double mag = ((0.0 > d) ? 0.0 : d) * scale;
      const double sign = u > 0.0 ? 1.0 : u < 0.0 ? -1.0 : 0.0;
      out[i] = sign * mag * rated[i] / 100.0;
    }
    return out;
  }
  Vec3 lock_torque(const Vec3& q_ref, const Vec3& q_m, const Vec3& qd_m) const {
    Vec3 out;
    for (int i = 0; i < 3; ++i) out[i] = k_lock[i] * (q_ref[i] - q_m[i]) - c_lock[i] * qd_m[i];
    return out;
  }
  // where the trapped oil holds the joint so that it carries `tau_now` at the moment of closing
  Vec3 lock_reference(const Vec3& q_m, const Vec3& tau_now) const {
    Vec3 out;
    for (int i = 0; i < 3; ++i) out[i] = q_m[i] + tau_now[i] / k_lock[i];
    return out;
  }
};

}  // namespace plant
