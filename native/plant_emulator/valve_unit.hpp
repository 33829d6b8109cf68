// The hydraulic valve unit's own logic (mirrors plant_emulator/valve_unit.py): command watchdog, e-stop latch,
// authentication-failure report. It decides each step whether the servo valves follow the last command or the
// load-holding valves close, and trusts nothing but valid VALVE_CMD frames (the codec checked them):
// * no valid command for `timeout` (20 ms) -> WATCHDOG_TRIPPED, valves closed, latched;
// * ESTOP_ACTIVE -> ESTOP_LATCHED, valves closed until released by the contract's rule (hil.contract.EstopLatch);
// * `auth_fail_limit` MAC failures (or replays) within the last `auth_window` -> AUTH_FAULT reported while that
//   holds (sliding, not latched), without closing the valves: a forged frame is never acted on, so it must not
//   take the arm out of service either.
// A latched trip clears only on a valid ACTIVE=0 command: the controller must acknowledge neutral first.
#pragma once

#include <limits>
#include <vector>

#include "hil/codec.hpp"
#include "hil/model/model.hpp"
#include "plant_emulator/params.hpp"

namespace plant {

using hil::Vec3;

class ValveUnit {
 public:
  explicit ValveUnit(const PlantParams& p)
      : timeout_(p.watchdog_timeout), auth_window_(p.auth_window),
        estop_release_(p.estop_release_s), failures_(static_cast<size_t>(p.auth_fail_limit)) {}

  void on_command(bool active, const Vec3& cmd, double t) {
    if (tripped && !active) tripped = false;
    cmd_active = active;
    this->cmd = cmd;
    t_last_ = t;
    armed_ = true;
  }
  void on_rejection(hil::Reason reason, double t) {
    ++rejected;
    if (reason == hil::Reason::BAD_MAC || reason == hil::Reason::NO_KEY || reason == hil::Reason::FRESHNESS_REUSED) {
      // a ring of the latest `limit` failure times, as the Python deque(maxlen=limit)
      failures_[next_] = t;
      next_ = (next_ + 1) % failures_.size();
      if (n_failures_ < failures_.size()) ++n_failures_;
      auth_report_(t);
    }
  }
  void on_estop(bool active, double t) {  // hil.contract.EstopLatch.frame
    if (active) {
      estop = true;
      t_estop_ = t;
    } else if (t - t_estop_ >= estop_release_ - 1e-9) {
      estop = false;
    }
  }
  // Whether the valves follow the command during the step starting at t: the 20th step without a command (the
  // one starting 20 ms after the last) already runs with the valves closed.
  bool update(double t) {
    if (armed_ && t - t_last_ >= timeout_ - 1e-9) tripped = true;
    auth_report_(t);
    return cmd_active && !(tripped || estop);
  }

  Vec3 cmd = Vec3::Zero();  // percent
  bool cmd_active = false;
  bool tripped = false;
  bool estop = false;
  bool auth_fault = false;
  long rejected = 0;

 private:
  // AUTH_FAULT while the limit-th latest failure (the ring's oldest once full) is within auth_window of t
  void auth_report_(double t) {
    auth_fault = n_failures_ >= failures_.size() && !(failures_[next_] < t - auth_window_);
  }
  double timeout_, auth_window_;
  double estop_release_;
  double t_last_ = 0.0;
  bool armed_ = false;  // a valid command was seen (the Python t_last is not None)
  double t_estop_ = -std::numeric_limits<double>::infinity();
  std::vector<double> failures_;  // ring of the latest auth failure times
  size_t next_ = 0, n_failures_ = 0;
};

}  // namespace plant
