"""The controller's pure cycle: decoded frames, the time and the configuration in; valve command, status and
a cycle record out. No sockets, no clock: the same `ControllerCore.step` runs in unit tests, in lockstep
HIL, in log replay and in real time on the vehicle (controller.daemon owns the bus and the clock).

One cycle, in two halves so that a real-time runner sends the command as early as it can (`step` runs both):
  `command`  ingest frames -> joint state -> Kalman predict -> safety state machine -> law -> limits -> valve
  `finish`   the measurement updates of this cycle's frames (one cycle late for the law, see docs/controller.md)
             -> the observer's torque model -> the cycle record -> CTRL_STATUS when due.

This module holds the core's state and the cycle's order; its stages live apart: controller.inputs (frames
in, the estimator's predict and measurement updates), controller.conditions (the safety conditions collected
each cycle), controller.enabled (the view, the law's torques and the setpoint of an enabled controller) and
controller.goals (the operator's requests from outside the bus).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller import conditions, enabled, goals, inputs
from controller.consistency import ConsistencyMonitor
from controller.estimator import VehicleEstimator
from controller.feasibility import Feasibility
from controller.goals import Goal, Verdict, apply_enable, apply_goal
from controller.inputs import Late
from controller.joint_observer import JointObserver
from controller.laws import PDGains, torque_to_valve
from controller.mass_model import mass_bounds
from controller.model_cache import CachedModel
from controller.record import CycleRecord
from controller.safety import NO_FAULT, Bit, CommandLimiter, Fault, InputClock, Requests, SafetyMachine, State
from controller.sensing import Health, Law, Sensing
from controller.vehicle_model import VehicleModel
from hil.codec import Frame, Rejection
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.trajectory import Line, Profile

Array = NDArray[np.float64]
STATUS_PERIOD = 0.010
# enum members as module constants: a member lookup on an Enum class costs 150 ns, and the cycle makes
# some fifteen of them (controller.inputs, .conditions and .enabled keep their own)
_ENABLED, _LIMITED, _OK, _FAULT = State.ENABLED, Sensing.LIMITED, Health.OK, Health.FAULT


@dataclass(slots=True)
class CycleOutput:
    valve: dict[str, float]  # VALVE_CMD signals (ACTIVE, VALVE_J1..3)
    status: dict[str, float] | None  # CTRL_STATUS signals when due
    record: CycleRecord


class ControllerCore:
    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self.mm = CachedModel(cfg.model)  # r_e^V, J_fb, G once per cycle
        self.dt = cfg.cycle.dt
        info = default_contract().info
        self.clock = InputClock(
            {n: cfg.cycle.timeout_factor * max(i.cycle_time_s, self.dt) for n, i in info.items()}
        )
        self.safety = SafetyMachine()
        self.req = Requests()
        self.limiter = CommandLimiter(cfg.limits, self.dt)
        self.latest: dict[str, dict[str, float]] = {}
        self.vm: VehicleModel | None = None
        self.est: VehicleEstimator | None = None
        self.obs = JointObserver(cfg.actuators, self.dt, cfg.actuators.observer_bandwidth_hz)
        self.q = np.zeros(3)
        self.qd = np.zeros(3)
        self._t_enc: float | None = None
        self.law = Law.JT
        self.sensing = Sensing.IDEAL
        self.line: Line | None = None  # JT: inertial frame; PD: vehicle frame (fixed base)
        self.q_des = np.zeros(3)
        self.gains: PDGains | None = None
        self.move_id = 0
        self._qs_prev: Array | None = None
        self._qs_rate = np.zeros(6)
        self._rejections: deque[tuple[float, int]] = deque()
        self._rejections_in_window = 0  # the sum over _rejections, kept as they come and go
        self.rejected_total = 0
        self.overruns = 0
        self._t_status = -np.inf
        self._t_arm_force = -np.inf
        self.shoulder_V = self.mm.shoulder_V()
        self._required_cache: dict[Sensing, tuple[str, ...]] = {}
        self._q_low = self.mm.lower + cfg.limits.joint_margin
        self._q_high = self.mm.upper - cfg.limits.joint_margin
        self._limits = tuple(zip(self._q_low.tolist(), self._q_high.tolist(), strict=True))
        self._beyond_limits = conditions.outside_limits(self, self.q)
        self._zero3 = np.zeros(3)
        self.record = CycleRecord()
        self._remote_disable = False  # a Zenoh disable (controller.goals), honoured in the next step
        self.bus_fault = False  # set by the runner from the bus edge (hil.busguard) before each cycle
        self._late: Late | None = None  # what `finish` still has to do for the cycle `command` ran
        self.feasibility: Feasibility | None = None  # the move check's own model, built at the first move
        self.monitor = ConsistencyMonitor(cfg.estimator)
        self.notices = 0  # announced, not faults (ESTIMATOR_DIVERGED): in FAULTS until the next enable
        self.degraded = False  # this enable's sensing degraded from LIMITED: the estimate is not used
        # the mass parameters the law uses (_learnt): bounded, held while the limiter clamps
        self._theta_lo, self._theta_hi = mass_bounds(
            cfg.estimator.mass_uncertainty, cfg.estimator.payload_uncertainty
        )
        self._theta_law = np.zeros(4)

    @property
    def qdd(self) -> Array:
        """The joint observer's acceleration estimate."""
        return self.obs.qdd

    # -- the cycle -----------------------------------------------------------------------------------
    def step(self, frames: Sequence[Frame], now: float, rejections: Sequence[Rejection] = ()) -> CycleOutput:
        """One whole cycle: `command`, then `finish` (lockstep, replay, the in-process bench, tests)."""
        valve = self.command(frames, now, rejections)
        status = self.finish()
        return CycleOutput(valve, status, self.record)

    def command(
        self, frames: Sequence[Frame], now: float, rejections: Sequence[Rejection] = ()
    ) -> dict[str, float]:
        """The cycle up to its valve command (VALVE_CMD signals), which a real-time runner sends at once;
        `finish` does the rest. A cycle whose `finish` was never called is finished first."""
        if self._late is not None:
            self.finish()
        faults = inputs.ingest(self, frames, rejections, now)
        rec = self.record
        req = self.req
        if self.safety.state != _ENABLED:  # the mode is taken at the enable transition
            self.law, self.sensing = Law(min(req.law, 1)), Sensing(min(req.sensing, 4))
        if self.est is not None and self.monitor.diverged(now, self.est.kf.P[3, 3], self.est.kf.P[4, 4]):
            enabled.diverged(self, now)
        faults |= conditions.input_faults(self, self.sensing, now)
        if self.bus_fault:
            faults |= Bit.BUS_FAULT
        enabled_faults = 0
        torque = cmd = self._zero3
        active = False
        if self.safety.state == _ENABLED and self._t_enc is not None:
            torque, x_des, x_e, err = enabled.control(self, now)
            cmd, saturated_too_long = self.limiter.apply(torque_to_valve(self.cfg.actuators, torque), now)
            if saturated_too_long:
                enabled_faults |= Bit.CMD_SATURATED
            if err > self.cfg.limits.max_tracking_error:
                enabled_faults |= Bit.TRACKING_ERROR
            enabled_faults |= conditions.plant_faults(self)
            rec.x_des, rec.x_e = x_des, x_e
        stale = (
            self.clock.stale(conditions.required(self, self.sensing), now) if req.enable_edge else []
        )  # only read then
        blockers = [f"{n} stale" for n in stale]
        if self.bus_fault:
            blockers.append("bus fault")
        if self._t_enc is None:
            blockers.append("no encoder frame yet")
        if self.sensing == _LIMITED and self.est is not None:
            health = self.est.health(now)
            if health != _OK:
                blockers.append(f"estimator {health.name}")
            elif not self.est.converged(now):  # every cycle: it times how long the filter has been OK
                blockers.append("estimator not converged yet")
        console_enable = req.enable
        if self._remote_disable:  # a Zenoh disable (controller.goals): ENABLE reads low for this step only
            req.enable, self._remote_disable = False, False
        all_faults = faults | enabled_faults
        prev, state = self.safety.step(req, Fault(all_faults) if all_faults else NO_FAULT, blockers)
        req.enable = console_enable
        if state == _ENABLED and prev != _ENABLED:
            enabled.on_enable(self, now)
        if state == _ENABLED:
            active = prev == _ENABLED  # the first enabled cycle still sends neutral: setpoint captured
            if not active:
                cmd = np.zeros(3)
        else:
            cmd = np.zeros(3)
            self.line = None
        if torque is self._zero3:
            torque = np.zeros(3)  # the record's own arrays, never the shared zero
        if cmd is self._zero3:
            cmd = np.zeros(3)
        req.end_cycle()
        assert self._late is not None
        self._late.state, self._late.active, self._late.torque, self._late.cmd = state, active, torque, cmd
        c = cmd.tolist()
        return {"ACTIVE": float(active), "VALVE_J1": c[0], "VALVE_J2": c[1], "VALVE_J3": c[2]}

    def finish(self) -> dict[str, float] | None:
        """The rest of the cycle `command` ran, after its command is on the bus: the measurement updates,
        the observer's torque model, the cycle record; returns the CTRL_STATUS signals when one is due."""
        late, self._late = self._late, None
        if late is None:
            return None
        inputs.update_measurements(self, late)
        now, state, active, cmd = late.now, late.state, late.active, late.cmd
        self.obs.command(cmd, active, self._zero3 if active else self.mm.G_arm(self._zero3, self.q))
        est, rec = self.est, self.record
        rec.t, rec.state, rec.law, rec.sensing = now, int(state), int(self.law), int(self.sensing)
        rec.move_id, rec.move_active = self.move_id, self.line is not None and not self.line.done(now)
        rec.faults, rec.active = int(self.safety.latched) | self.notices, active
        rec.estimator = int(est.health(now)) if est is not None else int(_FAULT)
        rec.q, rec.qd, rec.torque, rec.cmd = self.q, self.qd, late.torque, cmd
        if est is not None:
            rec.est_delta, rec.est_sigma = est.est.delta, est.est.sigma[0:6]
            rec.nis_incl, rec.nis_usnd = est.incl.last_nis, est.usnd.last_nis
        rec.rejected, rec.refused = self.rejected_total, self.safety.refused
        if now - self._t_status >= STATUS_PERIOD - 1e-9:
            self._t_status = now
            return self.status()
        return None

    def status(self) -> dict[str, float]:
        r = self.record
        return {
            "STATE": float(r.state), "LAW": float(r.law), "SENSING": float(r.sensing),
            "MOVE_ID": float(r.move_id), "MOVE_ACTIVE": float(r.move_active), "ESTIMATOR": float(r.estimator),
            "FAULTS": float((int(self.safety.latched) | self.notices) & 0xFFFFF), "REJECTED": float(min(self.rejected_total, 255)),
            "OVERRUNS": float(min(self.overruns, 255)),
        }  # fmt: skip

    # -- operator requests from outside the bus (controller.goals), applied by the daemon between cycles --
    @property
    def state(self) -> State:
        return self.safety.state

    @property
    def latched(self) -> Fault:
        return self.safety.latched

    @property
    def console_enable(self) -> bool:
        return self.req.enable

    def goal_blocker(self, now: float) -> str | None:
        return goals.check_goal_state(self, now)

    def move_blocker(self, target_V: Array, duration: float, profile: Profile, now: float) -> str | None:
        return goals.check_move(self, target_V, duration, profile, now)

    def start_line(
        self, target_V: Array, now: float, duration: float, profile: Profile, move_id: int
    ) -> None:
        goals.start_line(self, target_V, now, duration, profile, move_id)

    def remote_disable(self) -> None:
        self._remote_disable = True

    def remote_enable_edge(self) -> None:
        self.req.enable_edge = True

    def request_goal(self, goal: Goal, now: float) -> Verdict:
        """Start a target or named-move goal at `now` (the coming cycle's time), or reject it with a reason."""
        return apply_goal(self, goal, now)

    def request_enable(self, on: bool, now: float) -> Verdict | None:
        """Enable or disable for the coming cycle; None = decided by that cycle's state machine."""
        return apply_enable(self, on, now)
