// Joint position/velocity/acceleration from 17-bit encoders and the commanded torques (mirrors
// controller/joint_observer.py, the same scalar operations in the same order): an extended-state observer
// integrates q_ddot = H_mm^-1 (tau_hat - V qd - b_m) + a_d from the torque the valves are believed to deliver
// (command -> static gain -> first-order lag) and corrects with the encoder (triple pole at -w); held joints
// stand still.
#pragma once

#include <cmath>

#include "controller/config.hpp"

namespace ctrl {

class JointObserver {
 public:
  JointObserver(const ActuatorModelConfig& act, double dt, double bandwidth_hz) : dt_(dt) {
    rated_ = act.rated_torque;
    V_ = act.viscous_friction;
    for (int i = 0; i < 3; ++i) lag_alpha_[i] = 1.0 - std::exp(-dt / act.lag[i]);
    const double w = 2.0 * M_PI * bandwidth_hz;
    l1_ = std::min(3.0 * w * dt, 1.0);
    l2_ = 3.0 * w * w * dt;
    l3_ = std::pow(w, 3) * dt;
  }

  const Vec3& q() const { return q_; }
  const Vec3& qd() const { return qd_; }
  const Vec3& qdd() const { return qdd_; }
  const Vec3& a_d() const { return a_d_; }  // the acceleration the model misses, rad/s^2
  const Vec3& tau_hat() const { return tau_; }
  bool started = false;

  // the whole state at once (the per-cycle equality tests align it with the reference's)
  void set_state(const Vec3& q, const Vec3& qd, const Vec3& qdd, const Vec3& a_d, const Vec3& tau) {
    q_ = q, qd_ = qd, qdd_ = qdd, a_d_ = a_d, tau_ = tau;
  }

  void start(const Vec3& q, const Vec3& tau_hold) {
    q_ = q;
    qd_.setZero();
    qdd_.setZero();
    tau_ = tau_hold;
    started = true;
  }

  // Advance the torque model by one cycle with the command just sent.
  void command(const Vec3& cmd_pct, bool active, const Vec3& tau_hold) {
    if (!active) {
      tau_ = tau_hold;  // the trapped oil carries the load
      return;
    }
    for (int i = 0; i < 3; ++i) {
      const double d = rated_[i] * cmd_pct[i] / 100.0;
      tau_[i] = tau_[i] + lag_alpha_[i] * (d - tau_[i]);
    }
  }

  // Actuator torque minus viscous friction: what accelerates the joints besides C + G.
  Vec3 net_torque() const {
    Vec3 n;
    for (int i = 0; i < 3; ++i) n[i] = tau_[i] - V_[i] * qd_[i];
    return n;
  }

  // One cycle: predict with the arm's dynamics, correct with the encoder frame if one arrived (q_meas may be
  // nullptr). b_m: C + G and the coupling H_mv a_v (unused while held).
  void update(const Vec3* q_meas, const Mat3& H_mm_inv, const Vec3& b_m, bool held) {
    const double dt = dt_;
    Vec3 qdd = Vec3::Zero();
    if (!held) {
      const Vec3 n = net_torque();
      Vec3 f;
      for (int i = 0; i < 3; ++i) f[i] = n[i] - b_m[i];
      const Vec3 m = H_mm_inv * f;
      for (int i = 0; i < 3; ++i) qdd[i] = m[i] + a_d_[i];
    }
    qdd_ = qdd;
    // held: the trapped oil holds the joints, which stand still (no velocity kept from before the close)
    const Vec3 qd0 = held ? Vec3::Zero() : qd_;
    Vec3 p, v;
    for (int i = 0; i < 3; ++i) {
      const double h = 0.5 * qdd[i] * dt * dt;
      p[i] = q_[i] + qd0[i] * dt + h;
      v[i] = qd0[i] + qdd[i] * dt;
    }
    if (q_meas == nullptr) {
      q_ = p;
      qd_ = v;
      return;
    }
    Vec3 e;
    for (int i = 0; i < 3; ++i) e[i] = (*q_meas)[i] - p[i];
    for (int i = 0; i < 3; ++i) {
      q_[i] = p[i] + l1_ * e[i];
      qd_[i] = held ? 0.0 : v[i] + l2_ * e[i];
    }
    if (!held)
      for (int i = 0; i < 3; ++i) a_d_[i] = a_d_[i] + l3_ * e[i];
  }

 private:
  double dt_;
  Vec3 rated_, V_, lag_alpha_;
  double l1_, l2_, l3_;
  Vec3 q_ = Vec3::Zero(), qd_ = Vec3::Zero(), qdd_ = Vec3::Zero(), a_d_ = Vec3::Zero(), tau_ = Vec3::Zero();
};

}  // namespace ctrl
