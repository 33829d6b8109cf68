"""What an enabled controller does (controller.core): the vehicle and end-effector as the active sensing
mode sees them, the active law's torques (the extended Jacobian transpose or the joint PD) towards the
line's setpoint, and the setpoint itself at an enable, a move requested on the bus and an estimator
divergence. Functions of the core's state, as controller.goals' rules are.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from controller.goals import check_move
from controller.laws import (
    F_e_des,
    VehicleView,
    distance,
    ee_from_view,
    jt_torque,
    pd_gains,
    pd_torque,
    torque_to_valve,
)
from controller.mass_model import learnt_torque
from controller.safety import Bit, State
from controller.sensing import (
    Law,
    Sensing,
    ideal_endpoint,
    view_ideal_attitude,
    view_limited,
    view_limited_truth,
    view_quasi_static,
)  # fmt: skip
from controller.vehicle_model import solve_small
from hil.trajectory import Line, hold

if TYPE_CHECKING:
    from controller.core import ControllerCore

Array = NDArray[np.float64]
_ENABLED, _LIMITED, _JT = State.ENABLED, Sensing.LIMITED, Law.JT  # an Enum member lookup costs 150 ns


def sensed_view(core: ControllerCore, now: float) -> tuple[VehicleView, Array, Array]:
    """(vehicle view, x_e, x_e_dot) for the active sensing mode."""
    s = core.sensing
    if s == Sensing.IDEAL:
        view = view_ideal_attitude(core.latest)
        x_e, xd_e = ideal_endpoint(core.latest)
        return view, x_e, xd_e
    if s == Sensing.LIMITED_TRUTH:
        view = view_limited_truth(core.latest)
    elif s == _LIMITED:
        assert core.est is not None
        view = view_limited(core.est.est)
    elif s == Sensing.QUASI_STATIC:
        assert core.vm is not None
        d = core.vm.static_deflection(core.q)
        if core._qs_prev is not None:
            core._qs_rate += 0.2 * ((d - core._qs_prev) / core.dt - core._qs_rate)
        core._qs_prev = d
        view = view_quasi_static(d, core._qs_rate)
    else:
        view = VehicleView()
    x_e, xd_e = ee_from_view(core.mm, view, core.q, core.qd)
    return view, x_e, xd_e


def on_enable(core: ControllerCore, now: float) -> None:
    """Start from the measured pose, never from a stale setpoint."""
    core.notices, core.degraded = 0, False
    view, x_e, _ = sensed_view(core, now)
    core.move_id = 0
    core.q_des = core.q.copy()
    if core.law == _JT:
        core.line = hold(x_e, now)
        tau_learnt = learnt(core, fresh=True)
        hold_torque = jt_torque(core.mm, core.cfg.jt, view.rpy, core.q, core._zero3, tau_learnt)
        if not core.cfg.jt.gravity_compensation:
            hold_torque = core.mm.G_m(view.rpy, core.q)
    else:
        core.line = hold(core.mm.r_e_V(core.q), now)
        core.gains = pd_gains(core.mm, core.cfg.pd, core.cfg.actuators, core.q)
        hold_torque = core.mm.G_m(np.zeros(3), core.q)
    core.limiter.reset(torque_to_valve(core.cfg.actuators, hold_torque))


def diverged(core: ControllerCore, now: float) -> None:
    """The estimator has diverged (controller.consistency): back to its prior, announced; an enabled JT law
    on LIMITED sensing degrades to `degrade_to` and holds the end-effector where that mode sees it, instead
    of commanding from a runaway estimate (until the next enable, which needs the filter converged again)."""
    assert core.est is not None
    core.est.reset()
    core.monitor.reset()
    core.notices |= Bit.ESTIMATOR_DIVERGED
    if core.safety.state != _ENABLED or core.sensing != _LIMITED or core.law != _JT:
        return
    core.degraded = True
    core.sensing = Sensing[core.cfg.estimator.degrade_to]
    core._qs_prev, core._qs_rate = None, np.zeros(6)
    _, x_e, _ = sensed_view(core, now)
    core.line = hold(x_e, now)
    core.move_id = 0


def start_move(core: ControllerCore, now: float) -> None:
    """A move requested on the bus (OPERATOR_CMD): the same workspace rules as a Zenoh goal."""
    move = next((m for m in core.cfg.moves if m.id == core.req.move_id), None)
    if move is None or core.line is None:
        core.safety.refused = f"move {core.req.move_id} refused: not configured"
        return
    target_V = core.shoulder_V + np.array(move.target)
    if (why := check_move(core, target_V, move.duration, move.profile, now)) is not None:
        core.safety.refused = f"move {move.id} ({move.name}) refused: {why}"
        return
    start, _, _ = core.line.at(now)
    core.line = Line(start, target_V, now, move.duration, move.profile)
    core.move_id = move.id


def learnt(core: ControllerCore, fresh: bool = False) -> Array | None:
    """The joint torque the estimator's mass parameters say the model's G misses (controller.mass_model),
    when the law compensates and the estimate is trusted. The parameters within their bounds, and held at
    their last value while the limiter clamped the previous command (`fresh`: at the enable, taken anew)."""
    if not core.cfg.jt.mass_compensation or core.est is None or core.vm is None or core.degraded:
        return None
    if fresh or not core.limiter.clamped:
        core._theta_law = np.clip(core.est.est.mass, core._theta_lo, core._theta_hi)
    return learnt_torque(core.vm.mass_shapes(core.q), core._theta_law)


def control(core: ControllerCore, now: float) -> tuple[Array, Array, Array, float]:
    """Torques of the active law; returns (m, x_des, x_e, tracking error)."""
    if core.req.move_edge:
        start_move(core, now)
    assert core.line is not None
    p, pd_, _ = core.line.at(now)
    if core.law == _JT:
        view, x_e, xd_e = sensed_view(core, now)
        F = F_e_des(core.cfg.jt, p, pd_, x_e, xd_e)
        return (
            jt_torque(core.mm, core.cfg.jt, view.rpy, core.q, F, learnt(core)),
            p,
            x_e,
            distance(p, x_e),
        )
    # joint PD on the fixed-base inverse kinematics of the line (vehicle frame = inertial frame)
    core.q_des = core.mm.ik(p, core.q_des)
    qd_des = solve_small(core.mm.kin(core.q_des)[1][0:3], pd_)
    assert core.gains is not None
    m = pd_torque(core.gains, core.q_des, qd_des, core.q, core.qd)
    if core.cfg.pd.gravity_compensation:
        m = m + core.mm.G_arm(core._zero3, core.q)
    x_e = core.mm.r_e_V(core.q)
    return m, p, x_e, distance(p, x_e)
