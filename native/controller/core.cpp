// The controller's cycle, compiled (mirrors controller/core.py and the parts of controller/goals.py that run in
// the cycle; each method carries the name of the one it mirrors).
#include "controller/core.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>

namespace ctrl {
namespace {
namespace d = dbc;

// Python's repr of a float (shortest round trip, '.0' on integers), for refusals that quote numbers
std::string py_float(double v) {
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof buf, v);
  std::string s(buf, res.ptr);
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";  // 2 -> 2.0 (inf/nan have an 'n')
  return s;
}

std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

void put_u16(uint8_t*& p, uint16_t v) { std::memcpy(p, &v, 2), p += 2; }
void put_u32(uint8_t*& p, uint32_t v) { std::memcpy(p, &v, 4), p += 4; }
void put_f64(uint8_t*& p, double v) { std::memcpy(p, &v, 8), p += 8; }
template <typename V>
void put_vec(uint8_t*& p, const V& v) {
  for (int i = 0; i < v.size(); ++i) put_f64(p, v[i]);
}
}  // namespace

void pack_raw(const CycleRecord& r, uint32_t seq, uint8_t* out) {  // little-endian hosts only (x86, arm64)
  uint8_t* p = out;
  put_u16(p, 1);  // SCHEMA_VERSION
  put_u16(p, RAW_RECORD_SIZE);
  put_u32(p, seq);
  put_f64(p, r.t);
  const int small[] = {r.state, r.law, r.sensing, r.move_id, r.move_active, r.active, r.estimator};
  for (int v : small) *p++ = static_cast<uint8_t>(v);
  *p++ = 0;
  put_u32(p, r.faults);
  put_u32(p, static_cast<uint32_t>(std::min<long>(r.rejected, 0xFFFFFFFFL)));
  put_f64(p, r.nis_incl);
  put_f64(p, r.nis_usnd);
  put_vec(p, r.q), put_vec(p, r.qd), put_vec(p, r.x_des), put_vec(p, r.x_e), put_vec(p, r.torque);
  put_vec(p, r.cmd), put_vec(p, r.est_delta), put_vec(p, r.est_sigma);
}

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

// -- inputs ----------------------------------------------------------------------------------------------------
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

uint32_t ControllerCore::ingest_(double now) {  // ControllerCore._ingest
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

void ControllerCore::update_measurements_() {  // ControllerCore._update_measurements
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

bool ControllerCore::outside_limits_(const Vec3& q) const {
  for (int i = 0; i < 3; ++i)
    if (q[i] < q_low_[i] || q[i] > q_high_[i]) return true;
  return false;
}

// -- where the vehicle and the end-effector are ------------------------------------------------------------------
void ControllerCore::view_(double now, VehicleView& view, Vec3& x_e, Vec3& xd_e) {  // ControllerCore._view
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

// -- safety conditions -------------------------------------------------------------------------------------------
uint32_t ControllerCore::input_faults_(Sensing s, double now) {
  const Required& r = required_(s);
  uint32_t f = clock_.stale_faults(r.msg.data(), r.n, now);
  if (s == Sensing::LIMITED && est_ && est_->health(now) == Health::FAULT) f |= fault::ESTIMATOR_FAULT;
  if (beyond_limits_) f |= fault::JOINT_LIMIT;
  return f;
}

uint32_t ControllerCore::plant_faults_() const {
  if (!have_[d::PLANT_STATUS::INDEX]) return 0;
  const auto& ps = latest_[d::PLANT_STATUS::INDEX];
  uint32_t f = 0;
  if (ps[d::PLANT_STATUS::WATCHDOG_TRIPPED] != 0.0 || ps[d::PLANT_STATUS::ESTOP_LATCHED] != 0.0)
    f |= fault::PLANT_FAULT;  // AUTH_FAULT is a report (plant_emulator.valve_unit)
  if (ps[d::PLANT_STATUS::LOCKSTEP_TIMEOUT] != 0.0) f |= fault::LOCKSTEP;
  return f;
}

// the enable blockers joined as the reference joins them (only built when an enable edge asks)
std::string ControllerCore::blockers_(double now, bool not_converged) const {
  std::string out;
  auto add = [&out](const std::string& s) {
    if (!out.empty()) out += "; ";
    out += s;
  };
  if (req_.enable_edge) {
    const Required& r = required_(sensing_);
    for (int i = 0; i < r.n; ++i)
      if (!clock_.fresh(r.msg[static_cast<size_t>(i)], now))
        add(std::string(d::MESSAGES[r.msg[static_cast<size_t>(i)]].name) + " stale");
  }
  if (bus_fault) add("bus fault");
  if (!have_enc_) add("no encoder frame yet");
  if (sensing_ == Sensing::LIMITED && est_) {
    const Health h = est_->health(now);
    if (h != Health::OK)
      add(std::string("estimator ") + health_name(h));
    else if (not_converged)
      add("estimator not converged yet");
  }
  return out;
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

// -- enabled behaviour -------------------------------------------------------------------------------------------
void ControllerCore::on_enable_(double now) {  // ControllerCore._on_enable: start from the measured pose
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

void ControllerCore::start_move_(double now) {  // ControllerCore._start_move: a move requested on the bus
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

const Vec3* ControllerCore::learnt_(Vec3& out, bool fresh) {  // ControllerCore._learnt (mass_model.learnt_torque)
  if (!cfg_.jt.mass_compensation || !est_ || !vm_ || degraded_) return nullptr;
  if (fresh || !limiter_.clamped) theta_law_ = est_->est().mass.cwiseMax(theta_lo_).cwiseMin(theta_hi_);
  out = vm_->mass_shapes(q_).bottomRows<3>() * theta_law_;
  return &out;
}

void ControllerCore::diverged_(double now) {  // ControllerCore._diverged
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

// -- operator requests (controller.goals) -------------------------------------------------------------------------
std::string ControllerCore::goal_blocker(double now) const {  // goals.check_goal_state
  if (safety_.state != State::ENABLED) return std::string("state ") + state_name(safety_.state) + ": goals need ENABLED";
  if (have_line_ && !line_.done(now))
    return "move " + std::to_string(move_id_) + " is still running (ends at t=" + fmt("%.3f", line_.t_end()) + " s)";
  return "";
}

std::string ControllerCore::target_blocker(const Vec3& target_V) {  // goals.check_target
  const Vec3 dv = target_V - shoulder_V_;
  const double dist = std::sqrt(dv.dot(dv));
  if (!target_V.allFinite()) return "target is not finite";
  const double reach = mm_.reach();
  if (dist > reach)
    return "target " + fmt("%.3f", dist) + " m from the shoulder, beyond the arm's reach of " + fmt("%.3f", reach) +
           " m";
  Vec3 q_goal;
  if (!mm_.ik(target_V, q_, q_goal)) return "target has no inverse-kinematics solution from the current pose";
  const double margin = cfg_.limits.joint_margin;
  bool outside = false;
  for (int i = 0; i < 3; ++i)
    outside = outside || q_goal[i] < mm_.lower()[i] + margin || q_goal[i] > mm_.upper()[i] - margin;
  if (outside) {
    std::string list = "[";
    for (int i = 0; i < 3; ++i) {
      if (i) list += ", ";
      list += py_float(std::nearbyint(q_goal[i] * 1000.0) / 1000.0);  // np.round(q, 3)
    }
    return "target needs joints " + list + "] rad, outside the joint limits";
  }
  return "";
}

std::string ControllerCore::move_blocker(const Vec3& target_V, double duration, Profile profile, double now) {
  std::string why = target_blocker(target_V);
  if (!why.empty() || !have_line_ || !feasibility) return why;
  Vec3 start, v, a;
  line_.at(now, start, v, a);  // JT: inertial frame, within the vehicle's deflection of its own frame
  return feasibility(start - shoulder_V_, target_V - shoulder_V_, duration, static_cast<int>(profile), q_,
                     static_cast<int>(law_));
}

void ControllerCore::start_line(const Vec3& target_V, double now, double duration, Profile profile, int move_id) {
  Vec3 start, v, a;
  line_.at(now, start, v, a);
  line_ = Line(start, target_V, now, duration, profile);
  have_line_ = true;
  move_id_ = move_id;
}

}  // namespace ctrl
