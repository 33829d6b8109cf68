"""The controller's pure cycle: decoded frames, the time and the configuration in; valve command, status and
a cycle record out. No sockets, no clock: the same `ControllerCore.step` runs in unit tests, in lockstep
HIL, in log replay and in real time on the vehicle (controller.daemon owns the bus and the clock).

One cycle, in two halves so that a real-time runner sends the command as early as it can (`step` runs both):
  `command`  ingest frames -> joint state -> Kalman predict -> safety state machine -> law -> limits -> valve
  `finish`   the measurement updates of this cycle's frames (one cycle late for the law, see docs/controller.md)
             -> the observer's torque model -> the cycle record -> CTRL_STATUS when due.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller import goals
from controller.consistency import ConsistencyMonitor
from controller.estimator import VehicleEstimator
from controller.feasibility import Feasibility
from controller.goals import Goal, Verdict, apply_enable, apply_goal, check_move
from controller.joint_observer import JointObserver
from controller.laws import (
    F_e_des,
    PDGains,
    VehicleView,
    distance,
    ee_from_view,
    jt_torque,
    pd_gains,
    pd_torque,
    torque_to_valve,
)
from controller.mass_model import learnt_torque, mass_bounds
from controller.model_cache import CachedModel
from controller.record import CycleRecord
from controller.safety import NO_FAULT, Bit, CommandLimiter, Fault, InputClock, Requests, SafetyMachine, State
from controller.sensing import (
    REQUIRED_INPUTS,
    Health,
    Law,
    Sensing,
    ideal_endpoint,
    view_ideal_attitude,
    view_limited,
    view_limited_truth,
    view_quasi_static,
)  # fmt: skip
from controller.vehicle_model import VehicleModel, solve_small
from hil.codec import Frame, Reason, Rejection
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.trajectory import Line, Profile, hold

Array = NDArray[np.float64]
STATUS_PERIOD = 0.010
# enum members as module constants: a member lookup on an Enum class costs 150 ns, and the cycle makes
# some fifteen of them
_ENABLED, _LIMITED, _JT, _OK, _FAULT = State.ENABLED, Sensing.LIMITED, Law.JT, Health.OK, Health.FAULT
# an OPERATOR_CMD that fails authentication (a frame without the key: forged, unkeyed, replayed)
_AUTH_FAILURES = frozenset({Reason.BAD_MAC, Reason.NO_KEY, Reason.FRESHNESS_REUSED})


@dataclass(slots=True)
class _Late:
    """What `command` leaves to `finish`: this cycle's measurements and what it decided."""

    now: float
    H: Array | None  # the arm's inertia when the observer's torque discrepancy is due for fusion
    incl: dict[str, float] | None
    usnd: dict[str, float] | None
    state: State = State.INIT
    active: bool = False
    torque: Array = field(default_factory=lambda: np.zeros(3))
    cmd: Array = field(default_factory=lambda: np.zeros(3))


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
        self._beyond_limits = self._outside_limits(self.q)
        self._zero3 = np.zeros(3)
        self.record = CycleRecord()
        self._remote_disable = False  # a Zenoh disable (controller.goals), honoured in the next step
        self.bus_fault = False  # set by the runner from the bus edge (hil.busguard) before each cycle
        self._late: _Late | None = None  # what `finish` still has to do for the cycle `command` ran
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

    # -- inputs --------------------------------------------------------------------------------------
    def _ingest(self, frames: Sequence[Frame], rejections: Sequence[Rejection], now: float) -> int:
        faults = 0
        auth_failed = False
        if rejections:
            for r in rejections:
                if r.name == "OPERATOR_CMD" and r.reason in _AUTH_FAILURES:
                    auth_failed = True
            n_rej = sum(1 for r in rejections if r.reason != Reason.NOT_CONSUMED)
            self.rejected_total += n_rej
            if n_rej:
                self._rejections.append((now, n_rej))
                self._rejections_in_window += n_rej
        window = self._rejections
        while window and window[0][0] <= now - 1.0:
            self._rejections_in_window -= window.popleft()[1]
        if self._rejections_in_window > self.cfg.cycle.max_rejected_per_s:
            faults |= Bit.BAD_FRAMES
        new_incl = new_usnd = None
        q_meas = None
        latest, seen = self.latest, self.clock.t_last  # InputClock.seen, inlined: it runs for every frame
        for f in frames:
            latest[f.name] = f.values
            seen[f.name] = now
            if f.name == "JOINT_ENCODERS":
                q_meas = self._joint_state(f.values, now)
            elif f.name == "INCLINOMETER" and f.values["SENSOR_OK"]:
                new_incl = f.values
            elif f.name == "ULTRASONIC" and f.values["ECHO_OK"]:
                new_usnd = f.values
            elif f.name == "OPERATOR_CMD":
                self.req.operator_frame(f.values)
            elif f.name == "ESTOP":
                self.req.estop_latch.frame(bool(f.values["ESTOP_ACTIVE"]), now)
        if auth_failed and not self.clock.fresh("OPERATOR_CMD", now):
            # a forged OPERATOR_CMD among the operator's authentic ones is refused and counted, no more: it
            # must not take the arm out of service; with no authentic one within its timeout (a wrong key,
            # a forger alone on the bus) it is a fault, from READY too
            faults |= Bit.AUTH_FAIL
        est, vm = self.est, self.vm
        if est is not None:
            assert vm is not None
            held = not self.record.active  # held by its valves: no arm model, no driven reaction
            H, nle = vm.arm_dynamics(self.q, self.obs.qd, inverse=not held)
            if held:
                self.obs.update(q_meas, H[6:9, 6:9], None, True)
            else:
                a_v = est.vehicle_acceleration()  # last cycle's: couples the arm to the moving base
                self.obs.update(q_meas, H[6:9, 6:9], nle[6:9] + H[6:9, 0:6] @ a_v, False, vm.H_mm_inv)
            self.qd = self.obs.qd
            M_eff, u, W = vm.reaction(H, nle, self.q, None if held else self.obs.net_torque())
            e = self.cfg.estimator
            u_sigma = vm.reaction_sigma(
                H, nle, self.q, self.obs.qdd, e.reaction_uncertainty, e.payload_uncertainty
            )
            est.predict(M_eff, vm.stiffness(self.q), u, W, u_sigma)
            # not while the limiter clamps: the valves' shortfall is no mass error (controller.mass_model)
            arm_force = (
                not held and q_meas is not None and not self.limiter.clamped and self._arm_force_due(now)
            )
            self._late = _Late(now, H if arm_force else None, new_incl, new_usnd)
        else:
            self._late = _Late(now, None, None, None)
        return faults

    def _update_measurements(self, late: _Late) -> None:
        """The measurement updates of the frames that came with the cycle `command` ran, after its command:
        the law used the prediction, and these corrections reach the next cycle's (at 100 / 50 Hz against a
        1 kHz cycle, one cycle late is harmless: docs/controller.md)."""
        est, now = self.est, late.now
        if est is None:
            return
        if late.H is not None:
            assert self.vm is not None
            H_mm, e = late.H[6:9, 6:9], self.cfg.estimator
            J = self.mm.kin(self.q)[1][0:3]
            inertial = self.vm.inertial_torque_sigma(
                H_mm, J, self.obs.qdd, e.reaction_uncertainty, e.payload_uncertainty
            )
            est.update_arm_force(H_mm @ self.obs.a_d, self.vm.mass_shapes(self.q)[6:9], now, inertial)
        if late.incl is not None:
            est.update_inclinometer(late.incl["PITCH"], late.incl["ROLL"], now)
            self.monitor.frame(est.incl.last_nis, now)
        if late.usnd is not None:
            est.update_ultrasonic(late.usnd["RANGE"], now)

    def _arm_force_due(self, now: float) -> bool:
        if now - self._t_arm_force >= self.cfg.estimator.arm_force_period - 1e-9:
            self._t_arm_force = now
            return True
        return False

    def _joint_state(self, v: dict[str, float], now: float) -> Array:
        q = np.array([v["Q1"], v["Q2"], v["Q3"]])
        if self._t_enc is None:
            self.vm = VehicleModel(self.mm, self.cfg.estimator.suspension, q)
            incl_to = self.clock.timeouts["INCLINOMETER"]
            usnd_to = self.clock.timeouts["ULTRASONIC"]
            self.est = VehicleEstimator(
                self.cfg.estimator, self.vm, self.dt, self.cfg.model.gravity, incl_to, usnd_to
            )
            self.obs.start(q, self.mm.G_m(np.zeros(3), q))
        self.q, self._t_enc = q, now
        self._beyond_limits = self._outside_limits(q)  # the joints change only with an encoder frame
        return q

    def _outside_limits(self, q: Array) -> bool:
        return any(v < lo or v > hi for v, (lo, hi) in zip(q.tolist(), self._limits, strict=True))

    # -- where the vehicle and the end-effector are ----------------------------------------------------
    def _view(self, now: float) -> tuple[VehicleView, Array, Array]:
        """(vehicle view, x_e, x_e_dot) for the active sensing mode."""
        s = self.sensing
        if s == Sensing.IDEAL:
            view = view_ideal_attitude(self.latest)
            x_e, xd_e = ideal_endpoint(self.latest)
            return view, x_e, xd_e
        if s == Sensing.LIMITED_TRUTH:
            view = view_limited_truth(self.latest)
        elif s == _LIMITED:
            assert self.est is not None
            view = view_limited(self.est.est)
        elif s == Sensing.QUASI_STATIC:
            assert self.vm is not None
            d = self.vm.static_deflection(self.q)
            if self._qs_prev is not None:
                self._qs_rate += 0.2 * ((d - self._qs_prev) / self.dt - self._qs_rate)
            self._qs_prev = d
            view = view_quasi_static(d, self._qs_rate)
        else:
            view = VehicleView()
        x_e, xd_e = ee_from_view(self.mm, view, self.q, self.qd)
        return view, x_e, xd_e

    # -- safety conditions ---------------------------------------------------------------------------
    def _required(self, sensing: Sensing) -> tuple[str, ...]:
        req = self._required_cache.get(sensing)
        if req is None:  # the configuration is fixed: built once per sensing mode
            names = ["JOINT_ENCODERS", *REQUIRED_INPUTS[sensing]]
            if self.cfg.safety.operator_heartbeat:
                names.append("OPERATOR_CMD")
            if self.cfg.safety.plant_status_required:
                names.append("PLANT_STATUS")
            req = self._required_cache[sensing] = tuple(names)
        return req

    def _input_faults(self, sensing: Sensing, now: float) -> int:
        f = self.clock.stale_faults(self._required(sensing), now)
        if sensing == _LIMITED and self.est is not None and self.est.health(now) == _FAULT:
            f |= Bit.ESTIMATOR_FAULT
        if self._beyond_limits:
            f |= Bit.JOINT_LIMIT
        return f

    def _plant_faults(self) -> int:
        ps = self.latest.get("PLANT_STATUS")
        if ps is None:
            return 0
        f = 0
        if (
            ps["WATCHDOG_TRIPPED"] or ps["ESTOP_LATCHED"]
        ):  # AUTH_FAULT is a report (plant_emulator.valve_unit)
            f |= Bit.PLANT_FAULT
        if ps["LOCKSTEP_TIMEOUT"]:
            f |= Bit.LOCKSTEP
        return f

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
        faults = self._ingest(frames, rejections, now)
        rec = self.record
        req = self.req
        if self.safety.state != _ENABLED:  # the mode is taken at the enable transition
            self.law, self.sensing = Law(min(req.law, 1)), Sensing(min(req.sensing, 4))
        if self.est is not None and self.monitor.diverged(now, self.est.kf.P[3, 3], self.est.kf.P[4, 4]):
            self._diverged(now)
        faults |= self._input_faults(self.sensing, now)
        if self.bus_fault:
            faults |= Bit.BUS_FAULT
        enabled_faults = 0
        torque = cmd = self._zero3
        active = False
        if self.safety.state == _ENABLED and self._t_enc is not None:
            torque, x_des, x_e, err = self._control(now)
            cmd, saturated_too_long = self.limiter.apply(torque_to_valve(self.cfg.actuators, torque), now)
            if saturated_too_long:
                enabled_faults |= Bit.CMD_SATURATED
            if err > self.cfg.limits.max_tracking_error:
                enabled_faults |= Bit.TRACKING_ERROR
            enabled_faults |= self._plant_faults()
            rec.x_des, rec.x_e = x_des, x_e
        stale = (
            self.clock.stale(self._required(self.sensing), now) if req.enable_edge else []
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
            self._on_enable(now)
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
        self._update_measurements(late)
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

    # -- enabled behaviour ---------------------------------------------------------------------------
    def _on_enable(self, now: float) -> None:
        """Start from the measured pose, never from a stale setpoint."""
        self.notices, self.degraded = 0, False
        view, x_e, _ = self._view(now)
        self.move_id = 0
        self.q_des = self.q.copy()
        if self.law == _JT:
            self.line = hold(x_e, now)
            learnt = self._learnt(fresh=True)
            hold_torque = jt_torque(self.mm, self.cfg.jt, view.rpy, self.q, self._zero3, learnt)
            if not self.cfg.jt.gravity_compensation:
                hold_torque = self.mm.G_m(view.rpy, self.q)
        else:
            self.line = hold(self.mm.r_e_V(self.q), now)
            self.gains = pd_gains(self.mm, self.cfg.pd, self.cfg.actuators, self.q)
            hold_torque = self.mm.G_m(np.zeros(3), self.q)
        self.limiter.reset(torque_to_valve(self.cfg.actuators, hold_torque))

    def _diverged(self, now: float) -> None:
        """The estimator has diverged (controller.consistency): back to its prior, announced; an enabled JT law
        on LIMITED sensing degrades to `degrade_to` and holds the end-effector where that mode sees it, instead
        of commanding from a runaway estimate (until the next enable, which needs the filter converged again)."""
        assert self.est is not None
        self.est.reset()
        self.monitor.reset()
        self.notices |= Bit.ESTIMATOR_DIVERGED
        if self.safety.state != _ENABLED or self.sensing != _LIMITED or self.law != _JT:
            return
        self.degraded = True
        self.sensing = Sensing[self.cfg.estimator.degrade_to]
        self._qs_prev, self._qs_rate = None, np.zeros(6)
        _, x_e, _ = self._view(now)
        self.line = hold(x_e, now)
        self.move_id = 0

    def _start_move(self, now: float) -> None:
        """A move requested on the bus (OPERATOR_CMD): the same workspace rules as a Zenoh goal."""
        move = next((m for m in self.cfg.moves if m.id == self.req.move_id), None)
        if move is None or self.line is None:
            self.safety.refused = f"move {self.req.move_id} refused: not configured"
            return
        target_V = self.shoulder_V + np.array(move.target)
        if (why := check_move(self, target_V, move.duration, move.profile, now)) is not None:
            self.safety.refused = f"move {move.id} ({move.name}) refused: {why}"
            return
        start, _, _ = self.line.at(now)
        self.line = Line(start, target_V, now, move.duration, move.profile)
        self.move_id = move.id

    def _learnt(self, fresh: bool = False) -> Array | None:
        """The joint torque the estimator's mass parameters say the model's G misses (controller.mass_model),
        when the law compensates and the estimate is trusted. The parameters within their bounds, and held at
        their last value while the limiter clamped the previous command (`fresh`: at the enable, taken anew)."""
        if not self.cfg.jt.mass_compensation or self.est is None or self.vm is None or self.degraded:
            return None
        if fresh or not self.limiter.clamped:
            self._theta_law = np.clip(self.est.est.mass, self._theta_lo, self._theta_hi)
        return learnt_torque(self.vm.mass_shapes(self.q), self._theta_law)

    def _control(self, now: float) -> tuple[Array, Array, Array, float]:
        """Torques of the active law; returns (m, x_des, x_e, tracking error)."""
        if self.req.move_edge:
            self._start_move(now)
        assert self.line is not None
        p, pd_, _ = self.line.at(now)
        if self.law == _JT:
            view, x_e, xd_e = self._view(now)
            F = F_e_des(self.cfg.jt, p, pd_, x_e, xd_e)
            return (
                jt_torque(self.mm, self.cfg.jt, view.rpy, self.q, F, self._learnt()),
                p,
                x_e,
                distance(p, x_e),
            )
        # joint PD on the fixed-base inverse kinematics of the line (vehicle frame = inertial frame)
        self.q_des = self.mm.ik(p, self.q_des)
        qd_des = solve_small(self.mm.kin(self.q_des)[1][0:3], pd_)
        assert self.gains is not None
        m = pd_torque(self.gains, self.q_des, qd_des, self.q, self.qd)
        if self.cfg.pd.gravity_compensation:
            m = m + self.mm.G_arm(self._zero3, self.q)
        x_e = self.mm.r_e_V(self.q)
        return m, p, x_e, distance(p, x_e)
