"""The controller cycle's inputs (controller.core): this cycle's decoded frames and rejections into the
latest values and the input clock, the rejected-frame window, the joint state from the encoders (the vehicle
model, the estimator and the observer are built at the first encoder frame), the joint observer's update and
the estimator's predict in `command`, and the measurement updates of the same frames in `finish`, after the
command is out (one cycle late for the law: docs/controller.md). Functions of the core's state, as
controller.goals' rules are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from controller.conditions import outside_limits
from controller.estimator import VehicleEstimator
from controller.safety import Bit, State
from controller.vehicle_model import VehicleModel
from hil.codec import Frame, Reason, Rejection

if TYPE_CHECKING:
    from controller.core import ControllerCore

Array = NDArray[np.float64]
# an OPERATOR_CMD that fails authentication (a frame without the key: forged, unkeyed, replayed)
_AUTH_FAILURES = frozenset({Reason.BAD_MAC, Reason.NO_KEY, Reason.FRESHNESS_REUSED})


@dataclass(slots=True)
class Late:
    """What `command` leaves to `finish`: this cycle's measurements and what it decided."""

    now: float
    H: Array | None  # the arm's inertia when the observer's torque discrepancy is due for fusion
    incl: dict[str, float] | None
    usnd: dict[str, float] | None
    state: State = State.INIT
    active: bool = False
    torque: Array = field(default_factory=lambda: np.zeros(3))
    cmd: Array = field(default_factory=lambda: np.zeros(3))


def ingest(core: ControllerCore, frames: Sequence[Frame], rejections: Sequence[Rejection], now: float) -> int:
    """The first part of `command`: this cycle's frames taken in, the observer updated and the estimator
    predicted to `now`; returns the faults found in the inputs themselves (bad frames, failed authentication)
    and leaves the measurement updates to `finish` (`core._late`)."""
    faults = 0
    auth_failed = False
    if rejections:
        for r in rejections:
            if r.name == "OPERATOR_CMD" and r.reason in _AUTH_FAILURES:
                auth_failed = True
        n_rej = sum(1 for r in rejections if r.reason != Reason.NOT_CONSUMED)
        core.rejected_total += n_rej
        if n_rej:
            core._rejections.append((now, n_rej))
            core._rejections_in_window += n_rej
    window = core._rejections
    while window and window[0][0] <= now - 1.0:
        core._rejections_in_window -= window.popleft()[1]
    if core._rejections_in_window > core.cfg.cycle.max_rejected_per_s:
        faults |= Bit.BAD_FRAMES
    new_incl = new_usnd = None
    q_meas = None
    latest, seen = core.latest, core.clock.t_last  # InputClock.seen, inlined: it runs for every frame
    for f in frames:
        latest[f.name] = f.values
        seen[f.name] = now
        if f.name == "JOINT_ENCODERS":
            q_meas = joint_state(core, f.values, now)
        elif f.name == "INCLINOMETER" and f.values["SENSOR_OK"]:
            new_incl = f.values
        elif f.name == "ULTRASONIC" and f.values["ECHO_OK"]:
            new_usnd = f.values
        elif f.name == "OPERATOR_CMD":
            core.req.operator_frame(f.values)
        elif f.name == "ESTOP":
            core.req.estop_latch.frame(bool(f.values["ESTOP_ACTIVE"]), now)
    if auth_failed and not core.clock.fresh("OPERATOR_CMD", now):
        # a forged OPERATOR_CMD among the operator's authentic ones is refused and counted, no more: it
        # must not take the arm out of service; with no authentic one within its timeout (a wrong key,
        # a forger alone on the bus) it is a fault, from READY too
        faults |= Bit.AUTH_FAIL
    est, vm = core.est, core.vm
    if est is not None:
        assert vm is not None
        held = not core.record.active  # held by its valves: no arm model, no driven reaction
        H, nle = vm.arm_dynamics(core.q, core.obs.qd, inverse=not held)
        if held:
            core.obs.update(q_meas, H[6:9, 6:9], None, True)
        else:
            a_v = est.vehicle_acceleration()  # last cycle's: couples the arm to the moving base
            core.obs.update(q_meas, H[6:9, 6:9], nle[6:9] + H[6:9, 0:6] @ a_v, False, vm.H_mm_inv)
        core.qd = core.obs.qd
        M_eff, u, W = vm.reaction(H, nle, core.q, None if held else core.obs.net_torque())
        e = core.cfg.estimator
        u_sigma = vm.reaction_sigma(
            H, nle, core.q, core.obs.qdd, e.reaction_uncertainty, e.payload_uncertainty
        )
        est.predict(M_eff, vm.stiffness(core.q), u, W, u_sigma)
        # not while the limiter clamps: the valves' shortfall is no mass error (controller.mass_model)
        arm_force = not held and q_meas is not None and not core.limiter.clamped and arm_force_due(core, now)
        core._late = Late(now, H if arm_force else None, new_incl, new_usnd)
    else:
        core._late = Late(now, None, None, None)
    return faults


def update_measurements(core: ControllerCore, late: Late) -> None:
    """The measurement updates of the frames that came with the cycle `command` ran, after its command:
    the law used the prediction, and these corrections reach the next cycle's (at 100 / 50 Hz against a
    1 kHz cycle, one cycle late is harmless: docs/controller.md)."""
    est, now = core.est, late.now
    if est is None:
        return
    if late.H is not None:
        assert core.vm is not None
        H_mm, e = late.H[6:9, 6:9], core.cfg.estimator
        J = core.mm.kin(core.q)[1][0:3]
        inertial = core.vm.inertial_torque_sigma(
            H_mm, J, core.obs.qdd, e.reaction_uncertainty, e.payload_uncertainty
        )
        est.update_arm_force(H_mm @ core.obs.a_d, core.vm.mass_shapes(core.q)[6:9], now, inertial)
    if late.incl is not None:
        est.update_inclinometer(late.incl["PITCH"], late.incl["ROLL"], now)
        core.monitor.frame(est.incl.last_nis, now)
    if late.usnd is not None:
        est.update_ultrasonic(late.usnd["RANGE"], now)


def arm_force_due(core: ControllerCore, now: float) -> bool:
    if now - core._t_arm_force >= core.cfg.estimator.arm_force_period - 1e-9:
        core._t_arm_force = now
        return True
    return False


def joint_state(core: ControllerCore, v: dict[str, float], now: float) -> Array:
    q = np.array([v["Q1"], v["Q2"], v["Q3"]])
    if core._t_enc is None:
        core.vm = VehicleModel(core.mm, core.cfg.estimator.suspension, q)
        incl_to = core.clock.timeouts["INCLINOMETER"]
        usnd_to = core.clock.timeouts["ULTRASONIC"]
        core.est = VehicleEstimator(
            core.cfg.estimator, core.vm, core.dt, core.cfg.model.gravity, incl_to, usnd_to
        )
        core.obs.start(q, core.mm.G_m(np.zeros(3), q))
    core.q, core._t_enc = q, now
    core._beyond_limits = outside_limits(core, q)  # the joints change only with an encoder frame
    return q
