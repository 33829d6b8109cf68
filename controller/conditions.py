"""The safety conditions the controller cycle collects (controller.core): which inputs each sensing mode
requires, the input faults (a required input stale, the estimator faulted, a joint beyond its limit less the
margin) and the valve unit's reported faults. Each a function of the core's state, as controller.goals'
rules are; the safety state machine that turns them into states is controller.safety.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from controller.safety import Bit
from controller.sensing import REQUIRED_INPUTS, Health, Sensing

if TYPE_CHECKING:
    from controller.core import ControllerCore

Array = NDArray[np.float64]
_LIMITED, _FAULT = Sensing.LIMITED, Health.FAULT  # an Enum member lookup costs 150 ns: once per import


def required(core: ControllerCore, sensing: Sensing) -> tuple[str, ...]:
    req = core._required_cache.get(sensing)
    if req is None:  # the configuration is fixed: built once per sensing mode
        names = ["JOINT_ENCODERS", *REQUIRED_INPUTS[sensing]]
        if core.cfg.safety.operator_heartbeat:
            names.append("OPERATOR_CMD")
        if core.cfg.safety.plant_status_required:
            names.append("PLANT_STATUS")
        req = core._required_cache[sensing] = tuple(names)
    return req


def input_faults(core: ControllerCore, sensing: Sensing, now: float) -> int:
    f = core.clock.stale_faults(required(core, sensing), now)
    if sensing == _LIMITED and core.est is not None and core.est.health(now) == _FAULT:
        f |= Bit.ESTIMATOR_FAULT
    if core._beyond_limits:
        f |= Bit.JOINT_LIMIT
    return f


def plant_faults(core: ControllerCore) -> int:
    ps = core.latest.get("PLANT_STATUS")
    if ps is None:
        return 0
    f = 0
    if ps["WATCHDOG_TRIPPED"] or ps["ESTOP_LATCHED"]:  # AUTH_FAULT is a report (plant_emulator.valve_unit)
        f |= Bit.PLANT_FAULT
    if ps["LOCKSTEP_TIMEOUT"]:
        f |= Bit.LOCKSTEP
    return f


def outside_limits(core: ControllerCore, q: Array) -> bool:
    return any(v < lo or v > hi for v, (lo, hi) in zip(q.tolist(), core._limits, strict=True))
