// The operator console, emulated by the plant for repeatable bench runs (mirrors plant_emulator/operator.py):
// it replays the scenario's scripted events and sends OPERATOR_CMD and ESTOP at their DBC period and at once
// when they change.
#pragma once

#include <algorithm>
#include <vector>

#include "plant_emulator/params.hpp"

namespace plant {

class ScriptedOperator {
 public:
  ScriptedOperator(const PlantParams& p, long period_steps) : events_(p.events), heartbeat_(p.heartbeat),
                                                               period_(period_steps) {
    std::stable_sort(events_.begin(), events_.end(),
                     [](const OperatorEvent& a, const OperatorEvent& b) { return a.t < b.t; });
  }

  // Which of ESTOP and OPERATOR_CMD are due at this step (cyclic, and immediately on a change).
  void frames(long step, double t, bool& send_estop, bool& send_cmd) {
    bool changed = false, estop_changed = false;
    while (next_ < events_.size() && events_[next_].t <= t + 1e-9) {
      const OperatorEvent& e = events_[next_++];
      const int fields[5] = {e.enable, e.fault_reset, e.law, e.sensing, e.move_id};
      for (int i = 0; i < 5; ++i)
        if (fields[i] >= 0) {
          state[i] = static_cast<double>(fields[i]);
          changed = true;
        }
      if (e.estop >= 0 && (e.estop != 0) != estop) {
        estop = e.estop != 0;
        estop_changed = true;
      }
    }
    const bool cyclic = heartbeat_ && step % period_ == 0;
    send_estop = cyclic || estop_changed;
    send_cmd = cyclic || changed;
  }

  // ENABLE, FAULT_RESET, LAW, SENSING, MOVE_ID (LAW starts as JT)
  double state[5] = {0.0, 0.0, 1.0, 0.0, 0.0};
  bool estop = false;

 private:
  std::vector<OperatorEvent> events_;
  bool heartbeat_;
  long period_;
  size_t next_ = 0;
};

}  // namespace plant
