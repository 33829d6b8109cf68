// The controller cycle's inputs, compiled (mirrors controller/inputs.py): ControllerCore's members that take
// this cycle's frames in, keep the rejected-frame window, set the joint state and run the estimator's predict
// (in `command`) and measurement updates (in `finish`). Declared in core.hpp.
#include "controller/core.hpp"

#include <cstring>

namespace ctrl {
namespace d = dbc;

int ControllerCore::take(const hil::Decoded& dec) {
  queue_.push_back(dec);  // (a burst beyond the reserve grows the queue once)
  if (dec.reason != hil::Reason::NONE) return 0;
  if (dec.msg == d::JOINT_ENCODERS::INDEX) return RX_ENCODER;
  if (dec.msg == d::BENCH_SYNC::INDEX) {
    sync_step_ = dec.values[d::BENCH_SYNC::STEP];
    return RX_SYNC;
  }
  return 0;
}

uint32_t ControllerCore::ingest_(double now) {  // inputs.ingest
  uint32_t faults = 0;
  long n_rej = 0;
  bool any_rej = false, auth_failed = false;
  for (const hil::Decoded& dec : queue_) {
    if (dec.reason == hil::Reason::NONE) continue;
    any_rej = true;
    if (dec.msg == d::OPERATOR_CMD::INDEX &&
        (dec.reason == hil::Reason::BAD_MAC || dec.reason == hil::Reason::NO_KEY ||
         dec.reason == hil::Reason::FRESHNESS_REUSED))
      auth_failed = true;
    if (dec.reason != hil::Reason::NOT_CONSUMED) ++n_rej;
  }
  if (any_rej) {
    rejected_total_ += n_rej;
    if (n_rej) {
      if (rej_n_ == rej_.size()) {  // more cycles in one second than the ring holds: grow it (never steady)
        std::vector<std::pair<double, long>> grown(rej_.size() * 2);
        for (size_t i = 0; i < rej_n_; ++i) grown[i] = rej_[(rej_head_ + i) % rej_.size()];
        rej_.swap(grown);
        rej_head_ = 0;
      }
      rej_[(rej_head_ + rej_n_) % rej_.size()] = {now, n_rej};
      ++rej_n_;
      rej_in_window_ += n_rej;
    }
  }
  while (rej_n_ && rej_[rej_head_].first <= now - 1.0) {
    rej_in_window_ -= rej_[rej_head_].second;
    rej_head_ = (rej_head_ + 1) % rej_.size();
    --rej_n_;
  }
  if (static_cast<double>(rej_in_window_) > cfg_.max_rejected_per_s) faults |= fault::BAD_FRAMES;
  bool have_q_meas = false, new_incl = false, new_usnd = false;
  Vec3 q_meas = Vec3::Zero();
  double pitch = 0.0, roll = 0.0, range = 0.0;
  for (const hil::Decoded& dec : queue_) {
    if (dec.reason != hil::Reason::NONE) continue;
    const auto k = static_cast<size_t>(dec.msg);
    std::memcpy(latest_[k].data(), dec.values.data(), sizeof(double) * dbc::MAX_SIGNALS);
    have_[k] = true;
    clock_.seen(dec.msg, now);
    const double* v = dec.values.data();
    switch (dec.msg) {
      case d::JOINT_ENCODERS::INDEX:
        joint_state_(v, now);
        q_meas = q_;
        have_q_meas = true;
        break;
      case d::INCLINOMETER::INDEX:
        if (v[d::INCLINOMETER::SENSOR_OK] != 0.0) {
          new_incl = true;
          pitch = v[d::INCLINOMETER::PITCH];
          roll = v[d::INCLINOMETER::ROLL];
        }
        break;
      case d::ULTRASONIC::INDEX:
        if (v[d::ULTRASONIC::ECHO_OK] != 0.0) {
          new_usnd = true;
          range = v[d::ULTRASONIC::RANGE];
        }
        break;
      case d::OPERATOR_CMD::INDEX: req_.operator_frame(v); break;
      case d::ESTOP::INDEX: req_.estop_latch.frame(v[d::ESTOP::ESTOP_ACTIVE] != 0.0, now); break;
      default: break;
    }
  }
  // a forged OPERATOR_CMD among authentic ones is refused, no more; with none authentic within its timeout: fault
  if (auth_failed && !clock_.fresh(d::OPERATOR_CMD::INDEX, now)) faults |= fault::AUTH_FAIL;
  queue_.clear();
  late_ = Late{};
  late_.pending = true;
  late_.now = now;
  if (est_) {
    VehicleEstimator& est = *est_;
    VehicleModel& vm = *vm_;
    const bool held = !rec_.active;  // held by its valves: no arm model, no driven reaction
    vm.arm_dynamics(q_, obs_.qd(), !held);
    const Mat9& H = vm.H();
    const Vec9& nle = vm.nle();
    const Vec3* qm = have_q_meas ? &q_meas : nullptr;
    if (held) {
      obs_.update(qm, vm.H_mm_inv, Vec3::Zero(), true);
    } else {
      const Vec6 a_v = est.vehicle_acceleration();  // last cycle's: couples the arm to the moving base
      const Vec3 b_m = nle.segment<3>(6) + H.block<3, 6>(6, 0) * a_v;
      obs_.update(qm, vm.H_mm_inv, b_m, false);
    }
    qd_ = obs_.qd();
    Mat6 M_eff;
    Vec6 u;
    Mat64 W;
    const Vec3 tau_net = obs_.net_torque();
    vm.reaction(H, nle, q_, held ? nullptr : &tau_net, M_eff, u, W);
    const EstimatorConfig& ec = cfg_.estimator;
    const Vec6 u_sigma = vm.reaction_sigma(H, nle, q_, obs_.qdd(), ec.reaction_uncertainty, ec.payload_uncertainty);
    const Mat6 K = vm.stiffness(q_);
    est.predict(M_eff, K, u, W, &u_sigma);
    // not while the limiter clamps: the valves' shortfall is no mass error (controller.mass_model)
    late_.arm_force = !held && have_q_meas && !limiter_.clamped && arm_force_due_(now);
    late_.incl = new_incl;
    late_.pitch = pitch;
    late_.roll = roll;
    late_.usnd = new_usnd;
    late_.range = range;
  }
  return faults;
}

void ControllerCore::update_measurements_() {  // inputs.update_measurements
  if (!est_) return;
  VehicleEstimator& est = *est_;
  const double now = late_.now;
  if (late_.arm_force) {
    const Mat3 H_mm = vm_->H().block<3, 3>(6, 6);
    const EstimatorConfig& ec = cfg_.estimator;
    const Mat3 J = mm_.kin(q_).J.topRows<3>();
    const Vec3 inertial = VehicleModel::inertial_torque_sigma(H_mm, J, obs_.qdd(), ec.reaction_uncertainty,
                                                              ec.payload_uncertainty);
    const Vec3 d_tau = H_mm * obs_.a_d();
    est.update_arm_force(d_tau, vm_->mass_shapes(q_).bottomRows<3>(), now, &inertial);
  }
  if (late_.incl) {
    est.update_inclinometer(late_.pitch, late_.roll, now);
    monitor_.frame(est.incl.last_nis, now);
  }
  if (late_.usnd) est.update_ultrasonic(late_.range, now);
}

bool ControllerCore::arm_force_due_(double now) {
  if (now - t_arm_force_ >= cfg_.estimator.arm_force_period - 1e-9) {
    t_arm_force_ = now;
    return true;
  }
  return false;
}

void ControllerCore::joint_state_(const double* v, double now) {
  const Vec3 q(v[d::JOINT_ENCODERS::Q1], v[d::JOINT_ENCODERS::Q2], v[d::JOINT_ENCODERS::Q3]);
  if (!have_enc_) {
    vm_ = std::make_unique<VehicleModel>(mm_, cfg_.estimator.suspension, q, G_body_, shape_models_);
    est_ = std::make_unique<VehicleEstimator>(cfg_.estimator, *vm_, dt_, cfg_.gravity,
                                              clock_.timeouts[d::INCLINOMETER::INDEX],
                                              clock_.timeouts[d::ULTRASONIC::INDEX]);
    obs_.start(q, mm_.G_arm(Vec3::Zero(), q));
  }
  q_ = q;
  t_enc_ = now;
  have_enc_ = true;
  beyond_limits_ = outside_limits_(q);  // the joints change only with an encoder frame
}

}  // namespace ctrl
