// The controller's safety layer: one state machine, the input timeouts, the command limits (mirrors
// controller/safety.py and hil.contract.EstopLatch; the rules are documented there and in docs/controller.md).
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

#include "controller/config.hpp"
#include "dbc_table.hpp"

namespace ctrl {

enum class State : int { INIT = 0, READY = 1, ENABLED = 2, FAULT = 3, ESTOP = 4 };
const char* state_name(State s);

// Latched fault bits, as sent in CTRL_STATUS.FAULTS (controller.safety.Fault)
namespace fault {
constexpr uint32_t ENC_TIMEOUT = 1u << 0, INCL_TIMEOUT = 1u << 1, USND_TIMEOUT = 1u << 2, OPER_TIMEOUT = 1u << 3,
                   PLANT_TIMEOUT = 1u << 4, BENCH_TIMEOUT = 1u << 5, BAD_FRAMES = 1u << 6, AUTH_FAIL = 1u << 7,
                   CMD_SATURATED = 1u << 8, TRACKING_ERROR = 1u << 9, JOINT_LIMIT = 1u << 10,
                   ESTIMATOR_FAULT = 1u << 11, PLANT_FAULT = 1u << 12, PLANT_INACTIVE = 1u << 13,
                   LOCKSTEP = 1u << 14, BUS_FAULT = 1u << 15,
                   ESTIMATOR_DIVERGED = 1u << 16;  // a notice: the estimator diverged (controller.consistency)
}
// repr(Fault(bits)) as Python 3.11 writes it: "<Fault.ENC_TIMEOUT|TRACKING_ERROR: 513>", "<Fault: 0>"
std::string fault_repr(uint32_t bits);
// TIMEOUT_FAULT: the bit a stale message raises (ENC_TIMEOUT for one without its own)
uint32_t timeout_fault(int msg);

constexpr double ESTOP_RELEASE_S = 0.040;  // hil.contract.ESTOP_RELEASE_S

// hil.contract.EstopLatch: set at once by an active frame, cleared by a release frame only ESTOP_RELEASE_S after
// the last active one.
struct EstopLatch {
  bool active = false;
  double t_active = -std::numeric_limits<double>::infinity();
  void frame(bool is_active, double t) {
    if (is_active) {
      active = true;
      t_active = t;
    } else if (t - t_active >= ESTOP_RELEASE_S - 1e-9) {
      active = false;
    }
  }
};

// Arrival times of every input and its timeout (by message index).
struct InputClock {
  std::array<double, dbc::N_MESSAGES> timeouts{};
  std::array<double, dbc::N_MESSAGES> t_last{};
  std::array<bool, dbc::N_MESSAGES> have{};
  void seen(int msg, double now) {
    t_last[static_cast<size_t>(msg)] = now;
    have[static_cast<size_t>(msg)] = true;
  }
  bool fresh(int msg, double now) const {
    const auto k = static_cast<size_t>(msg);
    return have[k] && now - t_last[k] <= timeouts[k] + 1e-9;
  }
  uint32_t stale_faults(const int* msgs, int n, double now) const {
    uint32_t f = 0;
    for (int i = 0; i < n; ++i)
      if (!fresh(msgs[i], now)) f |= timeout_fault(msgs[i]);
    return f;
  }
};

// Absolute and rate-of-change limits on the valve commands; tracks how long clamping lasts.
class CommandLimiter {
 public:
  CommandLimiter(const LimitsConfig& cfg, double dt)
      : cmd_max_(cfg.cmd_max), step_max_(cfg.cmd_rate_max * dt), fault_after_(cfg.saturation_fault_after) {}
  // start the rate limit from `start` (percent): the torque the joints carry at enable
  void reset(const Vec3& start) {
    for (int i = 0; i < 3; ++i) prev_[i] = std::min(std::max(start[i], -cmd_max_[i]), cmd_max_[i]);
    clamped_since_set_ = false;
  }
  // the limited command; returns whether clamping has lasted longer than allowed
  bool apply(const Vec3& cmd, double now, Vec3& out) {
    bool clamped = false;
    for (int i = 0; i < 3; ++i) {
      const double c = cmd[i], m = cmd_max_[i], p = prev_[i];
      double v = std::min(std::max(c, -m), m);
      v = std::min(std::max(v, p - step_max_), p + step_max_);
      clamped = clamped || std::abs(v - c) > 1e-9;
      out[i] = v;
    }
    this->clamped = clamped;
    if (clamped) {
      if (!clamped_since_set_) {
        clamped_since_ = now;
        clamped_since_set_ = true;
      }
    } else {
      clamped_since_set_ = false;
    }
    prev_ = out;
    return clamped_since_set_ && now - clamped_since_ > fault_after_;
  }
  bool clamped = false;
  const Vec3& prev() const { return prev_; }
  void set_prev(const Vec3& p) { prev_ = p; }  // (the per-cycle equality tests)

 private:
  Vec3 cmd_max_;
  double step_max_, fault_after_;
  Vec3 prev_ = Vec3::Zero();
  bool clamped_since_set_ = false;
  double clamped_since_ = 0.0;
};

// What the operator asks for, with edges detected since the start.
struct Requests {
  bool enable = false;
  bool enable_low_seen = false;  // a frame with ENABLE=0 arrived since start or since the last enable
  bool enable_edge = false;      // this cycle: ENABLE went 0 -> 1
  bool reset = false;
  bool reset_edge = false;
  EstopLatch estop_latch;
  int law = 1;
  int sensing = 0;
  int move_id = 0;
  bool move_edge = false;  // this cycle: MOVE_ID changed to a non-zero value

  void operator_frame(const double* v) {
    namespace o = dbc::OPERATOR_CMD;
    const bool en = v[o::ENABLE] != 0.0;
    if (!en) enable_low_seen = true;
    if (en && !enable && enable_low_seen) enable_edge = true;
    enable = en;
    const bool rs = v[o::FAULT_RESET] != 0.0;
    reset_edge = reset_edge || (rs && !reset);
    reset = rs;
    law = static_cast<int>(v[o::LAW]);
    sensing = static_cast<int>(v[o::SENSING]);
    const int move = static_cast<int>(v[o::MOVE_ID]);
    if (move != move_id && move != 0) move_edge = true;
    move_id = move;
  }
  bool estop() const { return estop_latch.active; }
  void end_cycle() { enable_edge = reset_edge = move_edge = false; }
};

// The state and latched faults; `step` applies this cycle's conditions. The enable blockers are joined into the
// refusal only when an enable edge asks for them (`blockers` is called then, never in a steady cycle).
class SafetyMachine {
 public:
  State state = State::INIT;
  uint32_t latched = 0;
  std::string refused;  // why the last enable request was refused

  template <typename Blockers>
  State step(Requests& req, uint32_t faults_now, Blockers&& blockers) {  // returns the previous state
    const State prev = state;
    if (state == State::INIT) state = State::READY;
    if (req.estop()) {
      state = State::ESTOP;
    } else if (state == State::ESTOP) {
      if (!req.enable) state = State::READY;
    } else if (state == State::ENABLED) {
      if (faults_now) {
        latched |= faults_now;
        state = State::FAULT;
      } else if (!req.enable) {
        state = State::READY;
      }
    } else if (state == State::FAULT && req.reset_edge && !faults_now) {
      latched = 0;
      state = State::READY;
    }
    if (req.enable_edge && (state == State::FAULT || state == State::ESTOP)) {
      const std::string why = state == State::FAULT ? "latched faults " + fault_repr(latched) + ": FAULT_RESET first"
                              : req.estop()         ? std::string("e-stop active")
                                                    : std::string("e-stop released: ENABLE low first");
      refused = std::string("enable refused in ") + state_name(state) + " (" + why + ")";
    }
    if (state == State::READY) {
      const uint32_t always = faults_now & fault::AUTH_FAIL;
      if (always) {
        latched |= always;
        state = State::FAULT;
      } else if (req.enable_edge) {
        if (latched) {
          refused = "enable refused: latched faults " + fault_repr(latched);
        } else {
          std::string b = blockers();
          if (!b.empty()) {
            refused = "enable refused: " + b;
          } else {
            refused.clear();
            state = State::ENABLED;
            req.enable_low_seen = false;
          }
        }
      }
    }
    return prev;
  }
};

}  // namespace ctrl
