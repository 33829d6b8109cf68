// Control laws: the paper's joint-PD baseline and the extended Jacobian-transpose law (eq. 8-9), mirroring
// controller/laws.py. The task is translational: F_e = [f; 0] and only the linear rows of J_fb act.
#pragma once

#include <cmath>

#include "controller/config.hpp"
#include "controller/model_cache.hpp"

namespace ctrl {

// What a sensing mode says about the vehicle this cycle (x, y, yaw zero where not sensed).
struct VehicleView {
  Vec3 r_v = Vec3::Zero();  // position of O, m
  Vec3 rpy = Vec3::Zero();  // roll, pitch, yaw, rad
  Vec3 v = Vec3::Zero();    // velocity of O, m/s
  Vec3 w = Vec3::Zero();    // angular velocity, rad/s
};

// x_e = r_v + R_v r_e^V(q_m) and x_e_dot = J_v x_v_dot + J_m qd_m (eq. 1-3, linear rows), written out as
// v + w x (R_v r_e^V) + R_v J_fb qd_m.
inline void ee_from_view(CachedModel& mm, const VehicleView& view, const Vec3& q_m, const Vec3& qd_m, Vec3& x_e,
                         Vec3& xd_e) {
  const Mat3 R = mm.R(view.rpy);
  const CachedModel::Kin& k = mm.kin(q_m);
  const Vec3 r = R * k.r;
  const Vec3 jq = k.J.topRows<3>() * qd_m;
  const Vec3 j = R * jq;
  const Vec3& w = view.w;
  const Vec3& v = view.v;
  for (int i = 0; i < 3; ++i) x_e[i] = view.r_v[i] + r[i];
  xd_e[0] = v[0] + (w[1] * r[2] - w[2] * r[1]) + j[0];
  xd_e[1] = v[1] + (w[2] * r[0] - w[0] * r[2]) + j[1];
  xd_e[2] = v[2] + (w[0] * r[1] - w[1] * r[0]) + j[2];
}

// |a - b| of 3-vectors, the tracking error (the squares summed in order, the root)
inline double distance(const Vec3& a, const Vec3& b) {
  const double d0 = a[0] - b[0], d1 = a[1] - b[1], d2 = a[2] - b[2];
  return std::sqrt(d0 * d0 + d1 * d1 + d2 * d2);
}

// F_e_des = K_p (x_e_des - x_e) + K_d (x_e_des_dot - x_e_dot), eq. 9
inline Vec3 F_e_des(const JTConfig& jt, const Vec3& x_des, const Vec3& xd_des, const Vec3& x_e, const Vec3& xd_e) {
  Vec3 F;
  for (int i = 0; i < 3; ++i) F[i] = jt.kp[i] * (x_des[i] - x_e[i]) + jt.kd[i] * (xd_des[i] - xd_e[i]);
  return F;
}

// m = J_fb^T diag(R_v^T, R_v^T) F_e_des + G(v, q_m), eq. 8 (translational F_e)
// eq. 8; with `learnt` (the joint torque the estimator says the model's G misses, controller.mass_model) the
// learnt G: G - learnt
inline Vec3 jt_torque(CachedModel& mm, const JTConfig& jt, const Vec3& rpy, const Vec3& q_m, const Vec3& F,
                      const Vec3* learnt = nullptr) {
  const Mat3 J = mm.kin(q_m).J.topRows<3>();
  const Vec3 RtF = mm.R(rpy).transpose() * F;
  Vec3 m = J.transpose() * RtF;
  if (jt.gravity_compensation) {
    if (learnt != nullptr) {
      const Vec3 G = mm.G_arm(rpy, q_m) - *learnt;  // mass_model.compensated_gravity
      m = m + G;
    } else {
      m = m + mm.G_arm(rpy, q_m);
    }
  }
  return m;
}

struct PDGains {
  Vec3 kp = Vec3::Zero();  // N m/rad
  Vec3 kd = Vec3::Zero();  // N m s/rad
};

// Per-joint PD gains for the requested bandwidth and damping ratio (laws.pd_gains); false (with `why`) when the
// valve lags make the requested poles unreachable.
inline bool pd_gains(CachedModel& mm, const JointPDConfig& cfg, const ActuatorModelConfig& act, const Vec3& q_m,
                     PDGains& out) {
  const Mat9 H = mm.H(Vec3::Zero(), q_m);
  const Vec3 inertia(H(6, 6), H(7, 7), H(8, 8));
  const double w = 2.0 * M_PI * cfg.bandwidth_hz;
  const double z = cfg.zeta;
  const Vec3& V = act.viscous_friction;
  if (!cfg.valve_lag_in_design) {
    for (int i = 0; i < 3; ++i) {
      out.kp[i] = inertia[i] * w * w;
      out.kd[i] = 2.0 * z * inertia[i] * w - V[i];
    }
    return true;
  }
  const Vec3& T = act.lag;
  Vec3 c;
  for (int i = 0; i < 3; ++i) c[i] = inertia[i] + T[i] * V[i] - 2.0 * z * w * T[i] * inertia[i];
  if ((c.array() <= 0.0).any()) return false;
  for (int i = 0; i < 3; ++i) {
    out.kp[i] = c[i] * w * w;
    out.kd[i] = w * w * T[i] * inertia[i] + 2.0 * z * w * c[i] - V[i];
  }
  return true;
}

// The baseline joint PD: m = K_p (q_des - q) + K_d (qd_des - qd)
inline Vec3 pd_torque(const PDGains& g, const Vec3& q_des, const Vec3& qd_des, const Vec3& q_m, const Vec3& qd_m) {
  Vec3 m;
  for (int i = 0; i < 3; ++i) m[i] = g.kp[i] * (q_des[i] - q_m[i]) + g.kd[i] * (qd_des[i] - qd_m[i]);
  return m;
}

// Valve command in percent through the inverse of the valve's static gain (saturation is the limits')
inline Vec3 torque_to_valve(const ActuatorModelConfig& act, const Vec3& m) {
  Vec3 c;
  for (int i = 0; i < 3; ++i) c[i] = 100.0 * m[i] / act.rated_torque[i];
  return c;
}

}  // namespace ctrl
