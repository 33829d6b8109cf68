// Lossless ground truth of a plant run (mirrors plant_emulator/truth.py): one row of TRUTH_WIDTH doubles per
// step, in the column order of plant_emulator.truth.COLUMNS. The Python side takes the rows away in blocks
// (`take`), so memory holds only what it has not collected yet and the storage is reused.
#pragma once

#include <vector>

namespace plant {

// t 1, q 10, v 9, tau 3, joint_torque 3, cmd 3, valves_active, watchdog, estop, auth_fault, ee 3, ee_vel 3,
// rpy 3, veh_vel 3, veh_rate 3, ctrl_state, lockstep_timeout (plant_emulator/compiled.py checks the sum)
constexpr int TRUTH_WIDTH = 50;

class TruthRecorder {
 public:
  TruthRecorder() { rows_.reserve(4096 * TRUTH_WIDTH); }
  double* append() {  // the next row, to be filled in place
    rows_.resize(rows_.size() + TRUTH_WIDTH);
    ++n_;
    return rows_.data() + rows_.size() - TRUTH_WIDTH;
  }
  long n() const { return n_; }  // rows recorded since the start
  const std::vector<double>& pending() const { return rows_; }  // rows not yet taken
  void clear_pending() { rows_.clear(); }  // keeps the capacity

 private:
  std::vector<double> rows_;
  long n_ = 0;
};

}  // namespace plant
