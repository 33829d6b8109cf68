// What an enabled controller does, compiled (mirrors controller/enabled.py): the view of the active sensing
// mode, the active law's torques and the setpoint at an enable, a bus move and an estimator divergence.
// ControllerCore's members, declared in core.hpp.
#include "controller/core.hpp"

#include <stdexcept>

#include "controller/py_format.hpp"

namespace ctrl {

void ControllerCore::view_(double now, VehicleView& view, Vec3& x_e, Vec3& xd_e) {  // enabled.sensed_view
  (void)now;
  const Sensing s = sensing_;
  if (s == Sensing::IDEAL) {
    view = view_ideal_attitude(latest_);
    ideal_endpoint(latest_, x_e, xd_e);
    return;
  }
  if (s == Sensing::LIMITED_TRUTH) {
    view = view_limited_truth(latest_);
  } else if (s == Sensing::LIMITED) {
    view = view_limited(est_->est());
  } else if (s == Sensing::QUASI_STATIC) {
    const Vec6 dfl = vm_->static_deflection(q_);
    if (have_qs_prev_) qs_rate_ = qs_rate_ + 0.2 * ((dfl - qs_prev_) / dt_ - qs_rate_);
    qs_prev_ = dfl;
    have_qs_prev_ = true;
    view = view_quasi_static(dfl, qs_rate_);
  } else {
    view = VehicleView();
  }
  ee_from_view(mm_, view, q_, qd_, x_e, xd_e);
}

void ControllerCore::on_enable_(double now) {  // enabled.on_enable: start from the measured pose
  notices_ = 0;
  degraded_ = false;
  VehicleView view;
  Vec3 x_e, xd_e;
  view_(now, view, x_e, xd_e);
  move_id_ = 0;
  q_des_ = q_;
  Vec3 hold_torque;
  if (law_ == Law::JT) {
    line_ = hold(x_e, now);
    Vec3 learnt;
    const Vec3* lp = learnt_(learnt, true);
    hold_torque = cfg_.jt.gravity_compensation ? jt_torque(mm_, cfg_.jt, view.rpy, q_, Vec3::Zero(), lp)
                                               : mm_.G_arm(view.rpy, q_);
  } else {
    line_ = hold(mm_.kin(q_).r, now);
    if (!pd_gains(mm_, cfg_.pd, cfg_.actuators, q_, gains_)) {
      const Vec3& lag = cfg_.actuators.lag;
      throw std::invalid_argument("PD bandwidth " + py_float(cfg_.pd.bandwidth_hz) + " Hz with zeta " +
                                  py_float(cfg_.pd.zeta) + " is not reachable through valve lags (" +
                                  py_float(lag[0]) + ", " + py_float(lag[1]) + ", " + py_float(lag[2]) + ") s");
    }
    hold_torque = mm_.G_arm(Vec3::Zero(), q_);
  }
  have_line_ = true;
  limiter_.reset(torque_to_valve(cfg_.actuators, hold_torque));
}

void ControllerCore::start_move_(double now) {  // enabled.start_move: a move requested on the bus
  const MoveConfig* move = nullptr;
  for (const MoveConfig& m : cfg_.moves)
    if (m.id == req_.move_id) {
      move = &m;
      break;
    }
  if (move == nullptr || !have_line_) {
    safety_.refused = "move " + std::to_string(req_.move_id) + " refused: not configured";
    return;
  }
  const Vec3 target_V = shoulder_V_ + move->target;
  const std::string why = move_blocker(target_V, move->duration, move->profile, now);
  if (!why.empty()) {
    safety_.refused = "move " + std::to_string(move->id) + " (" + move->name + ") refused: " + why;
    return;
  }
  start_line(target_V, now, move->duration, move->profile, move->id);
}

void ControllerCore::control_(double now, Vec3& torque, Vec3& x_des, Vec3& x_e, double& err) {
  if (req_.move_edge) start_move_(now);
  Vec3 p, pd, pdd;
  line_.at(now, p, pd, pdd);
  x_des = p;
  if (law_ == Law::JT) {
    VehicleView view;
    Vec3 xd_e;
    view_(now, view, x_e, xd_e);
    const Vec3 F = F_e_des(cfg_.jt, p, pd, x_e, xd_e);
    Vec3 learnt;
    const Vec3* lp = learnt_(learnt);
    torque = jt_torque(mm_, cfg_.jt, view.rpy, q_, F, lp);
    err = distance(p, x_e);
    return;
  }
  // joint PD on the fixed-base inverse kinematics of the line (vehicle frame = inertial frame)
  Vec3 q_next;
  if (!mm_.ik(p, q_des_, q_next))
    throw std::invalid_argument("inverse kinematics did not converge for target [" + py_float(p[0]) + ", " +
                                py_float(p[1]) + ", " + py_float(p[2]) + "]");
  q_des_ = q_next;
  const Mat3 J = mm_.kin(q_des_).J.topRows<3>();
  const Vec3 qd_des = J.partialPivLu().solve(pd);
  torque = pd_torque(gains_, q_des_, qd_des, q_, qd_);
  if (cfg_.pd.gravity_compensation) torque = torque + mm_.G_arm(Vec3::Zero(), q_);
  x_e = mm_.kin(q_).r;
  err = distance(p, x_e);
}

const Vec3* ControllerCore::learnt_(Vec3& out, bool fresh) {  // enabled.learnt (mass_model.learnt_torque)
  if (!cfg_.jt.mass_compensation || !est_ || !vm_ || degraded_) return nullptr;
  if (fresh || !limiter_.clamped) theta_law_ = est_->est().mass.cwiseMax(theta_lo_).cwiseMin(theta_hi_);
  out = vm_->mass_shapes(q_).bottomRows<3>() * theta_law_;
  return &out;
}

void ControllerCore::diverged_(double now) {  // enabled.diverged
  est_->reset();
  monitor_.reset();
  notices_ |= fault::ESTIMATOR_DIVERGED;
  if (safety_.state != State::ENABLED || sensing_ != Sensing::LIMITED || law_ != Law::JT) return;
  degraded_ = true;
  sensing_ = static_cast<Sensing>(cfg_.estimator.degrade_to);
  have_qs_prev_ = false;
  qs_rate_.setZero();
  VehicleView view;
  Vec3 x_e, xd_e;
  view_(now, view, x_e, xd_e);
  line_ = hold(x_e, now);
  have_line_ = true;
  move_id_ = 0;
}

}  // namespace ctrl
