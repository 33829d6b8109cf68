// Lossless ground truth of a plant run (mirrors plant_emulator/truth.py): one row of TRUTH_WIDTH doubles per
// step, in the column order of plant_emulator.truth.COLUMNS. Rows live in fixed chunks that never move (a
// growing run allocates a chunk now and then and copies nothing); the Python side takes the rows away in
// blocks (`copy_pending` + `clear_pending`), after which the chunks are reused.
#pragma once

#include <algorithm>
#include <cstring>
#include <memory>
#include <vector>

namespace plant {

// t 1, q 10, v 9, tau 3, joint_torque 3, cmd 3, valves_active, watchdog, estop, auth_fault, ee 3, ee_vel 3,
// rpy 3, veh_vel 3, veh_rate 3, ctrl_state, lockstep_timeout (plant_emulator/compiled.py checks the sum)
constexpr int TRUTH_WIDTH = 50;
constexpr size_t TRUTH_CHUNK_ROWS = 4096;

class TruthRecorder {
 public:
  TruthRecorder() { chunks_.push_back(std::make_unique<double[]>(TRUTH_CHUNK_ROWS * TRUTH_WIDTH)); }
  double* append() {  // the next row, to be filled in place
    const size_t chunk = pending_ / TRUTH_CHUNK_ROWS, row = pending_ % TRUTH_CHUNK_ROWS;
    if (chunk == chunks_.size()) chunks_.push_back(std::make_unique<double[]>(TRUTH_CHUNK_ROWS * TRUTH_WIDTH));
    ++pending_;
    ++n_;
    return chunks_[chunk].get() + row * TRUTH_WIDTH;
  }
  // room for `rows` more rows in chunks made (and zeroed, so their pages are mapped) now: a run of known length
  // then takes no page faults and no new chunk while it steps
  void reserve(size_t rows) {
    while (chunks_.size() * TRUTH_CHUNK_ROWS < pending_ + rows)
      chunks_.push_back(std::make_unique<double[]>(TRUTH_CHUNK_ROWS * TRUTH_WIDTH));
  }
  long n() const { return n_; }  // rows recorded since the start
  size_t pending() const { return pending_; }  // rows not yet taken
  void copy_pending(double* out) const {  // pending() rows, TRUTH_WIDTH each
    for (size_t done = 0, c = 0; done < pending_; done += TRUTH_CHUNK_ROWS, ++c) {
      const size_t rows = std::min(TRUTH_CHUNK_ROWS, pending_ - done);
      std::memcpy(out + done * TRUTH_WIDTH, chunks_[c].get(), rows * TRUTH_WIDTH * sizeof(double));
    }
  }
  void clear_pending() { pending_ = 0; }  // keeps the chunks

 private:
  std::vector<std::unique_ptr<double[]>> chunks_;
  size_t pending_ = 0;
  long n_ = 0;
};

}  // namespace plant
