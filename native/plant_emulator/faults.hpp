// Fault injection: which configured faults act on a target at a given plant time (mirrors
// plant_emulator/faults.py). One place decides when a fault is on; the sensors and the core ask it.
#pragma once

#include <vector>

#include "plant_emulator/params.hpp"

namespace plant {

class FaultSchedule {
 public:
  explicit FaultSchedule(const std::vector<FaultParams>& faults) : faults_(faults) {}

  // The first fault of `kind` acting on `target` at time t (start <= t < start + duration), or nullptr.
  const FaultParams* active(int target, int kind, double t) const {
    for (const FaultParams& f : faults_)
      if (f.target == target && f.kind == kind && f.start <= t && t < f.start + f.duration) return &f;
    return nullptr;
  }
  // No frame from `target` at t: its own dropout, or the whole bus silent.
  bool dropped(int target, double t) const {
    if (faults_.empty()) return false;
    return active(target, DROPOUT, t) != nullptr || active(BUS, SILENCE, t) != nullptr;
  }
  double corrupt_probability(int target, double t) const {
    double p = 0.0;
    if (faults_.empty()) return p;
    for (int tgt : {target, static_cast<int>(BUS)}) {
      const FaultParams* f = active(tgt, CORRUPT, t);
      if (f != nullptr && f->magnitude > p) p = f->magnitude;
    }
    return p;
  }
  bool empty() const { return faults_.empty(); }

 private:
  std::vector<FaultParams> faults_;
};

}  // namespace plant
