// The in-process lockstep loop (mirrors hil/bench/inprocess.py's run_inprocess; see inprocess.hpp): the plant's
// frames of step k to the controller's cycle at t_k, its frames back, the plant's step to k + 1. One call for the
// whole run instead of two Python calls and two bytes objects a step; the Python loop stays the reference and
// tests/bench/test_inprocess_driver.py holds the two equal.
#include "hil/bench/inprocess.hpp"

namespace hil {

long lockstep(const LockstepPort& plant, const LockstepPort& ctrl, long steps, double dt, int (*interrupted)(),
              long check_every) {
  RawFrame tx[PORT_MAX_FRAMES], rx[PORT_MAX_FRAMES];
  int ntx = plant.sample(plant.self, tx);
  if (ntx < 0) return -1;
  for (long k = 0; k < steps; ++k) {
    if (interrupted != nullptr && check_every > 0 && k % check_every == check_every - 1 && interrupted() != 0)
      return -1;
    const int nrx = ctrl.step(ctrl.self, tx, ntx, static_cast<double>(k) * dt, rx);
    if (nrx < 0) return -1;
    if (k + 1 < steps) {
      ntx = plant.cycle(plant.self, rx, nrx, tx);  // receive, step to t_k+1, the frames due there
      if (ntx < 0) return -1;
    } else if (plant.finish(plant.self, rx, nrx) < 0) {
      return -1;
    }
  }
  return steps;
}

}  // namespace hil
