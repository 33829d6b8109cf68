// The plant's pure step (mirrors plant_emulator/core.py; see core.hpp).
#include "plant_emulator/core.hpp"

#include <algorithm>
#include <cmath>

namespace plant {
namespace {
long period_of(int msg, double dt) {  // max(1, round(cycle_time_s / dt)), Python's round: half to even
  const double r = std::nearbyint(dbc::MESSAGES[msg].cycle_time_s / dt);
  return r < 1.0 ? 1 : static_cast<long>(r);
}
constexpr int BENCH_MSGS[6] = {dbc::BENCH_EE_POS::INDEX,  dbc::BENCH_EE_VEL::INDEX,  dbc::BENCH_VEH_POS::INDEX,
                               dbc::BENCH_VEH_ATT::INDEX, dbc::BENCH_VEH_VEL::INDEX, dbc::BENCH_VEH_RATE::INDEX};
constexpr int BENCH_SIGNALS[6][3] = {
    {dbc::BENCH_EE_POS::X, dbc::BENCH_EE_POS::Y, dbc::BENCH_EE_POS::Z},
    {dbc::BENCH_EE_VEL::VX, dbc::BENCH_EE_VEL::VY, dbc::BENCH_EE_VEL::VZ},
    {dbc::BENCH_VEH_POS::X, dbc::BENCH_VEH_POS::Y, dbc::BENCH_VEH_POS::Z},
    {dbc::BENCH_VEH_ATT::ROLL, dbc::BENCH_VEH_ATT::PITCH, dbc::BENCH_VEH_ATT::YAW},
    {dbc::BENCH_VEH_VEL::VX, dbc::BENCH_VEH_VEL::VY, dbc::BENCH_VEH_VEL::VZ},
    {dbc::BENCH_VEH_RATE::WX, dbc::BENCH_VEH_RATE::WY, dbc::BENCH_VEH_RATE::WZ}};
inline Vec3 mul(const Mat3& R, const Vec3& x) {
  return Vec3(R(0, 0) * x[0] + R(0, 1) * x[1] + R(0, 2) * x[2], R(1, 0) * x[0] + R(1, 1) * x[1] + R(1, 2) * x[2],
              R(2, 0) * x[0] + R(2, 1) * x[1] + R(2, 2) * x[2]);
}
inline Vec3 head3(const VecX& x, int i) { return Vec3(x[i], x[i + 1], x[i + 2]); }
}  // namespace

PlantCore::PlantCore(const PlantParams& p)
    : dt(p.dt), dyn(p), valves(p), faults_(p.faults),
      encoders_(p.encoders, p.dt, faults_, draws[RNG_ENCODERS]),
      incl_(p.inclinometer, p.dt, p.gravity, faults_, draws[RNG_INCLINOMETER]),
      usnd_(p.ultrasonic, p.dt, faults_, draws[RNG_ULTRASONIC]), has_operator_(p.has_operator),
      operator_(p, period_of(dbc::OPERATOR_CMD::INDEX, p.dt)), bench_mask_(p.bench_mask),
      period_status_(period_of(dbc::PLANT_STATUS::INDEX, p.dt)), ee_frame_(p.ee_frame) {
  state.q = Eigen::Map<const VecX>(p.q0.data(), static_cast<Eigen::Index>(p.q0.size()));
  state.v = VecX::Zero(dyn.model().nv());
  state.a = VecX::Zero(dyn.model().nv());
  state.tau = Vec3(p.tau0[0], p.tau0[1], p.tau0[2]);
  state.q_lock = Vec3(p.q_lock0[0], p.q_lock0[1], p.q_lock0[2]);
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 3; ++j) {
      const dbc::SignalInfo& s = dbc::MESSAGES[BENCH_MSGS[i]].signals[BENCH_SIGNALS[i][j]];
      bench_lo_[3 * i + j] = s.minimum;
      bench_hi_[3 * i + j] = s.maximum;
    }
  observe();
  incl_.reset(R);
  encoders_.push(Vec3(state.q[7], state.q[8], state.q[9]));
  incl_.update(R, head3(state.v, 0), head3(state.v, 3));
  usnd_.update(head3(state.q, 0), R);
}

void PlantCore::observe() {
  hil::PinModel& m = dyn.model();
  m.forward_kinematics(state.q, state.v);
  ee = m.frame_translation(ee_frame_);
  ee_vel = m.frame_linear_velocity_world(ee_frame_);
  R = Eigen::Quaterniond(state.q[6], state.q[3], state.q[4], state.q[5]).toRotationMatrix();
  rpy = hil::PinModel::matrix_to_rpy(R);
  veh_vel = mul(R, head3(state.v, 0));
  veh_rate = mul(R, head3(state.v, 3));
}

void PlantCore::add(Outgoing* out, int& n, int msg, int target, double t) const {
  out[n].msg = msg;
  out[n].corrupt_probability = faults_.corrupt_probability(target, t);
  ++n;
}

int PlantCore::sample(bool lockstep, Outgoing* out) {
  const long k = step_index;
  const double t = this->t();
  int n = 0;
  if (faults_.active(BUS, SILENCE, t) != nullptr) return n;
  for (int i = 0; i < MAX_OUT; ++i) out[i].values.fill(0.0);
  if (has_operator_) {
    bool send_estop = false, send_cmd = false;
    operator_.frames(k, t, send_estop, send_cmd);
    if (send_estop) {
      valves.on_estop(operator_.estop, t);  // the console's frame reaches the valves
      out[n].values[dbc::ESTOP::ESTOP_ACTIVE] = operator_.estop ? 1.0 : 0.0;
      add(out, n, dbc::ESTOP::INDEX, BUS, t);
    }
    if (send_cmd) {
      using namespace dbc::OPERATOR_CMD;
      const int idx[5] = {ENABLE, FAULT_RESET, LAW, SENSING, MOVE_ID};
      for (int i = 0; i < 5; ++i) out[n].values[idx[i]] = operator_.state[i];
      add(out, n, INDEX, BUS, t);
    }
  }
  if (incl_.due(k)) {
    double pr[2];
    if (incl_.sample(t, pr)) {
      using namespace dbc::INCLINOMETER;
      out[n].values[PITCH] = pr[0];
      out[n].values[ROLL] = pr[1];
      out[n].values[SENSOR_OK] = 1.0;
      add(out, n, INDEX, INCLINOMETER, t);
    }
  }
  if (usnd_.due(k)) {
    double range;
    if (usnd_.sample(t, &range)) {
      using namespace dbc::ULTRASONIC;
      out[n].values[RANGE] = range;
      out[n].values[ECHO_OK] = 1.0;
      add(out, n, INDEX, ULTRASONIC, t);
    }
  }
  if (k % period_status_ == 0 && !faults_.dropped(PLANT_STATUS, t)) {
    using namespace dbc::PLANT_STATUS;
    // the flag of a step's timeout can only reach the wire in a later step (sample() runs before the wait), so
    // it is held until a PLANT_STATUS has carried it
    hil::Values& v = out[n].values;
    v[VALVES_ACTIVE] = (valves.cmd_active && !state.locked) ? 1.0 : 0.0;
    v[WATCHDOG_TRIPPED] = valves.tripped ? 1.0 : 0.0;
    v[ESTOP_LATCHED] = valves.estop ? 1.0 : 0.0;
    v[AUTH_FAULT] = valves.auth_fault ? 1.0 : 0.0;
    v[LOCKSTEP_TIMEOUT] = timeout_unreported_ ? 1.0 : 0.0;
    v[REJECTED] = static_cast<double>(std::min(valves.rejected, 255L));
    v[OVERRUNS] = static_cast<double>(std::min(overruns, 127L));
    add(out, n, INDEX, PLANT_STATUS, t);
    timeout_unreported_ = false;
  }
  if (bench_mask_ != 0 && !faults_.dropped(BENCH, t)) {
    const Vec3 parts[6] = {ee, ee_vel, head3(state.q, 0), rpy, veh_vel, veh_rate};
    for (int i = 0; i < 6; ++i) {
      if (!(bench_mask_ & (1 << i))) continue;
      for (int j = 0; j < 3; ++j) {
        const double x = std::max(parts[i][j], bench_lo_[3 * i + j]);  // np.maximum then np.minimum
        out[n].values[BENCH_SIGNALS[i][j]] = std::min(x, bench_hi_[3 * i + j]);
      }
      add(out, n, BENCH_MSGS[i], BENCH, t);
    }
  }
  if (encoders_.due(k)) {
    double q[3];
    if (encoders_.sample(t, q)) {
      using namespace dbc::JOINT_ENCODERS;
      out[n].values[Q1] = q[0];
      out[n].values[Q2] = q[1];
      out[n].values[Q3] = q[2];
      add(out, n, INDEX, ENCODERS, t);
    }
  }
  if (lockstep) {  // the clock itself is never faulted
    out[n].msg = dbc::BENCH_SYNC::INDEX;
    out[n].corrupt_probability = 0.0;
    out[n].values[dbc::BENCH_SYNC::STEP] = static_cast<double>(k);
    ++n;
  }
  return n;
}

void PlantCore::receive_frame(int msg, const hil::Values& v) {
  const double t = this->t();
  if (msg == dbc::VALVE_CMD::INDEX) {
    using namespace dbc::VALVE_CMD;
    valves.on_command(v[ACTIVE] != 0.0, Vec3(v[VALVE_J1], v[VALVE_J2], v[VALVE_J3]), t);
  } else if (msg == dbc::ESTOP::INDEX) {
    valves.on_estop(v[dbc::ESTOP::ESTOP_ACTIVE] != 0.0, t);
  } else if (msg == dbc::CTRL_STATUS::INDEX) {
    ctrl_state = v[dbc::CTRL_STATUS::STATE];
  }
}

void PlantCore::receive_rejection(int msg, hil::Reason reason) {
  if (msg == dbc::VALVE_CMD::INDEX || msg == dbc::ESTOP::INDEX || msg < 0) valves.on_rejection(reason, t());
}

void PlantCore::lockstep_timeout() {
  ++lockstep_timeouts;
  timeout_this_step_ = true;
  timeout_unreported_ = true;
}

void PlantCore::advance() {
  const double t = this->t();
  const bool active = valves.update(t);
  dyn.set_locked(state, !active);
  const Vec3 demand = active ? dyn.hyd().demand(valves.cmd) : state.tau;
  double* row = truth.append();
  // the start-of-step state and what was observed of it; the joint torque is the RK4's first stage
  row[0] = t;
  for (int i = 0; i < 10; ++i) row[1 + i] = state.q[i];
  for (int i = 0; i < 9; ++i) row[11 + i] = state.v[i];
  for (int i = 0; i < 3; ++i) row[20 + i] = state.tau[i];
  dyn.step(state, demand);
  const Vec3 tail[5] = {ee, ee_vel, rpy, veh_vel, veh_rate};
  for (int i = 0; i < 3; ++i) {
    row[23 + i] = dyn.last_joint_torque[i] + 0.0;
    row[26 + i] = valves.cmd[i];
  }
  row[29] = active ? 1.0 : 0.0;
  row[30] = valves.tripped ? 1.0 : 0.0;
  row[31] = valves.estop ? 1.0 : 0.0;
  row[32] = valves.auth_fault ? 1.0 : 0.0;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 3; ++j) row[33 + 3 * i + j] = tail[i][j];
  row[48] = ctrl_state;
  row[49] = timeout_this_step_ ? 1.0 : 0.0;
  ++step_index;
  timeout_this_step_ = false;
  observe();
  encoders_.push(Vec3(state.q[7], state.q[8], state.q[9]));
  incl_.update(R, head3(state.v, 0), head3(state.v, 3));
  usnd_.update(head3(state.q, 0), R);
}

}  // namespace plant
