// The controller's cycle, compiled (mirrors controller/core.py: the core's state and the cycle's order; its
// stages in inputs.cpp, conditions.cpp, enabled.cpp and goals.cpp, each mirroring the Python module of its
// name; each method carries the name of the one it mirrors).
#include "controller/core.hpp"

#include <cmath>

namespace ctrl {
namespace d = dbc;

ControllerCore::ControllerCore(const ControllerConfig& cfg, const std::string& model, const Vec6& G_body)
    : cfg_(cfg),
      mm_(model),
      G_body_(G_body),
      dt_(cfg.dt),
      limiter_(cfg.limits, cfg.dt),
      obs_(cfg.actuators, cfg.dt, cfg.actuators.observer_bandwidth_hz),
      monitor_(cfg.estimator) {
  clock_.timeouts = cfg.timeouts;
  shape_models_ = parse_shape_models(cfg.mass_models);
  shoulder_V_ = mm_.shoulder_V();
  q_low_ = mm_.lower().array() + cfg.limits.joint_margin;
  q_high_ = mm_.upper().array() - cfg.limits.joint_margin;
  beyond_limits_ = outside_limits_(q_);
  {  // controller.mass_model.mass_bounds: 3 sigma of the priors, a link never below zero mass
    const double mu = cfg.estimator.mass_uncertainty, pu = cfg.estimator.payload_uncertainty;
    theta_hi_ << 3.0 * mu, 3.0 * mu, 3.0 * pu, 3.0 * mu;
    theta_lo_ = -theta_hi_;
    for (int i : {0, 1, 3}) theta_lo_[i] = std::max(theta_lo_[i], -1.0);
  }
  for (int s = 0; s < 5; ++s) {  // the configuration is fixed: the required inputs once per sensing mode
    Required& r = required_cache_[static_cast<size_t>(s)];
    r.add(d::JOINT_ENCODERS::INDEX);
    const Required m = required_inputs(static_cast<Sensing>(s));
    for (int i = 0; i < m.n; ++i) r.add(m.msg[static_cast<size_t>(i)]);
    if (cfg.operator_heartbeat) r.add(d::OPERATOR_CMD::INDEX);
    if (cfg.plant_status_required) r.add(d::PLANT_STATUS::INDEX);
  }
  rej_.resize(static_cast<size_t>(std::ceil(2.0 / cfg.dt)) + 16);
  queue_.reserve(256);
}

// -- the cycle ---------------------------------------------------------------------------------------------------
void ControllerCore::command(double now, bool& active_out, Vec3& cmd_out) {  // ControllerCore.command
  if (late_.pending) finish();
  uint32_t faults = ingest_(now);
  Requests& req = req_;
  if (safety_.state != State::ENABLED) {  // the mode is taken at the enable transition
    law_ = static_cast<Law>(std::min(req.law, 1));
    sensing_ = static_cast<Sensing>(std::min(req.sensing, 4));
  }
  if (est_ && monitor_.diverged(now, est_->P(3, 3), est_->P(4, 4))) diverged_(now);
  faults |= input_faults_(sensing_, now);
  if (bus_fault) faults |= fault::BUS_FAULT;
  uint32_t enabled_faults = 0;
  Vec3 torque = Vec3::Zero(), cmd = Vec3::Zero();
  bool active = false;
  if (safety_.state == State::ENABLED && have_enc_) {
    Vec3 x_des, x_e;
    double err;
    control_(now, torque, x_des, x_e, err);
    if (limiter_.apply(torque_to_valve(cfg_.actuators, torque), now, cmd)) enabled_faults |= fault::CMD_SATURATED;
    if (err > cfg_.limits.max_tracking_error) enabled_faults |= fault::TRACKING_ERROR;
    enabled_faults |= plant_faults_();
    rec_.x_des = x_des;
    rec_.x_e = x_e;
  }
  // every cycle: `converged` times how long the filter has been OK
  bool not_converged = false;
  if (sensing_ == Sensing::LIMITED && est_ && est_->health(now) == Health::OK) not_converged = !est_->converged(now);
  const bool console_enable = req.enable;
  if (remote_disable_) {  // a Zenoh disable (controller.goals): ENABLE reads low for this step only
    req.enable = false;
    remote_disable_ = false;
  }
  const State prev = safety_.step(req, faults | enabled_faults, [&] { return blockers_(now, not_converged); });
  const State state = safety_.state;
  req.enable = console_enable;
  if (state == State::ENABLED && prev != State::ENABLED) on_enable_(now);
  if (state == State::ENABLED) {
    active = prev == State::ENABLED;  // the first enabled cycle still sends neutral: setpoint captured
    if (!active) cmd.setZero();
  } else {
    cmd.setZero();
    have_line_ = false;
  }
  req.end_cycle();
  late_.state = state;
  late_.active = active;
  late_.torque = torque;
  late_.cmd = cmd;
  active_out = active;
  cmd_out = cmd;
}

bool ControllerCore::finish() {  // ControllerCore.finish
  if (!late_.pending) return false;
  late_.pending = false;
  update_measurements_();
  const double now = late_.now;
  obs_.command(late_.cmd, late_.active, late_.active ? Vec3::Zero() : mm_.G_arm(Vec3::Zero(), q_));
  CycleRecord& rec = rec_;
  rec.t = now;
  rec.state = static_cast<int>(late_.state);
  rec.law = static_cast<int>(law_);
  rec.sensing = static_cast<int>(sensing_);
  rec.move_id = move_id_;
  rec.move_active = have_line_ && !line_.done(now);
  rec.faults = safety_.latched | notices_;
  rec.active = late_.active;
  rec.estimator = est_ ? static_cast<int>(est_->health(now)) : static_cast<int>(Health::FAULT);
  rec.q = q_;
  rec.qd = qd_;
  rec.torque = late_.torque;
  rec.cmd = late_.cmd;
  if (est_) {
    const Estimate& e = est_->est();
    rec.est_delta = e.delta;
    rec.est_sigma = e.sigma.head<6>();
    rec.nis_incl = est_->incl.last_nis;
    rec.nis_usnd = est_->usnd.last_nis;
  }
  rec.rejected = rejected_total_;
  if (rec.refused != safety_.refused) rec.refused = safety_.refused;  // (a copy only when it changes)
  if (now - t_status_ >= STATUS_PERIOD - 1e-9) {
    t_status_ = now;
    return true;
  }
  return false;
}

void ControllerCore::status(hil::Values& v) const {
  namespace s = d::CTRL_STATUS;
  v.fill(0.0);
  const CycleRecord& r = rec_;
  v[s::STATE] = r.state;
  v[s::LAW] = r.law;
  v[s::SENSING] = r.sensing;
  v[s::MOVE_ID] = r.move_id;
  v[s::MOVE_ACTIVE] = r.move_active;
  v[s::ESTIMATOR] = r.estimator;
  v[s::FAULTS] = static_cast<double>((safety_.latched | notices_) & 0xFFFFFu);
  v[s::REJECTED] = static_cast<double>(std::min<long>(rejected_total_, 255));
  v[s::OVERRUNS] = static_cast<double>(std::min<long>(overruns, 255));
}

void ControllerCore::set_continuous(const ContinuousState& s) {
  if (est_) {
    est_->x = s.x;
    est_->P = s.P;
    est_->set_usnd_history(s.usnd_hist);
    est_->touch();
  }
  obs_.set_state(s.obs_q, s.obs_qd, s.obs_qdd, s.obs_a_d, s.obs_tau);
  qd_ = s.obs_qd;
  limiter_.set_prev(s.limiter_prev);
  q_des_ = s.q_des;
  qs_prev_ = s.qs_prev;
  qs_rate_ = s.qs_rate;
}

}  // namespace ctrl
