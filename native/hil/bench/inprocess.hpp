// The in-process lockstep loop of hil/bench/inprocess.py (run_inprocess), over the engines' ports (hil/lockstep.hpp).
#pragma once

#include "hil/lockstep.hpp"

namespace hil {

// `steps` lockstep steps of `dt` from the plant's frames of step 0, exactly as run_inprocess's loop: returns the
// steps run, or -1 when a port failed (its Python exception set). `interrupted()` (PyErr_CheckSignals) is asked
// every `check_every` steps so that a long run stays interruptible; nonzero stops the run with -1 as well.
long lockstep(const LockstepPort& plant, const LockstepPort& ctrl, long steps, double dt, int (*interrupted)(),
              long check_every = 1000);

}  // namespace hil
