"""The controller's safety layer: one state machine, the input timeouts, the command limits.

States: INIT -> READY -> ENABLED, and FAULT, ESTOP. The rules, each in one place:
* the daemon is READY after its first cycle and never ENABLED without a rising edge of OPERATOR_CMD.ENABLE
  seen after it started (a restarted daemon does not act on a stale enable);
* ESTOP_ACTIVE -> ESTOP in the same cycle, valves neutral; released with ENABLE low -> READY;
* while ENABLED, any fault latches and moves to FAULT (valves neutral); FAULT_RESET's rising edge returns to
  READY once every cause is gone;
* every input has a timeout of `timeout_factor` x its DBC cycle time;
* a bus fault reported by the bus edge (hil.busguard: bus-off, error-passive, error frames, failing sends) is
  a fault like the others (BUS_FAULT): FAULT from ENABLED, an enable blocker, FAULT_RESET once the bus is back;
* commands are clamped to their absolute and rate limits; clamping that lasts faults (CMD_SATURATED).
Neutral means VALVE_CMD.ACTIVE = 0: the valve unit closes its load-holding valves and the arm holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np
from numpy.typing import NDArray

from hil.config.controller import LimitsConfig
from hil.contract import EstopLatch

Array = NDArray[np.float64]


class State(IntEnum):
    INIT = 0
    READY = 1
    ENABLED = 2
    FAULT = 3
    ESTOP = 4


class Fault(IntFlag):
    """Latched fault bits, as sent in CTRL_STATUS.FAULTS."""

    ENC_TIMEOUT = 1 << 0
    INCL_TIMEOUT = 1 << 1
    USND_TIMEOUT = 1 << 2
    OPER_TIMEOUT = 1 << 3
    PLANT_TIMEOUT = 1 << 4
    BENCH_TIMEOUT = 1 << 5
    BAD_FRAMES = 1 << 6  # rejected frames above the allowed rate
    AUTH_FAIL = 1 << 7  # an OPERATOR_CMD failed authentication
    CMD_SATURATED = 1 << 8
    TRACKING_ERROR = 1 << 9
    JOINT_LIMIT = 1 << 10
    ESTIMATOR_FAULT = 1 << 11
    PLANT_FAULT = 1 << 12  # valve unit: watchdog tripped or e-stop latched (AUTH_FAULT is a report)
    PLANT_INACTIVE = 1 << 13  # the valve unit does not follow commands while enabled
    LOCKSTEP = 1 << 14  # bench: the plant went on without our command
    BUS_FAULT = 1 << 15  # the bus edge (hil.busguard): bus-off, error-passive, error frames, sends failing
    # a notice, not a fault: the estimator diverged and LIMITED sensing degraded (controller.consistency);
    # reported while it lasts (until the next enable), never moves the state machine
    ESTIMATOR_DIVERGED = 1 << 16


TIMEOUT_FAULT = {
    "JOINT_ENCODERS": Fault.ENC_TIMEOUT,
    "INCLINOMETER": Fault.INCL_TIMEOUT,
    "ULTRASONIC": Fault.USND_TIMEOUT,
    "OPERATOR_CMD": Fault.OPER_TIMEOUT,
    "PLANT_STATUS": Fault.PLANT_TIMEOUT,
    "BENCH_EE_POS": Fault.BENCH_TIMEOUT,
    "BENCH_EE_VEL": Fault.BENCH_TIMEOUT,
    "BENCH_VEH_POS": Fault.BENCH_TIMEOUT,
    "BENCH_VEH_ATT": Fault.BENCH_TIMEOUT,
    "BENCH_VEH_VEL": Fault.BENCH_TIMEOUT,
    "BENCH_VEH_RATE": Fault.BENCH_TIMEOUT,
}
_TIMEOUT_BITS = {n: int(f) for n, f in TIMEOUT_FAULT.items()}
_ENC_TIMEOUT = int(Fault.ENC_TIMEOUT)

NO_FAULT = Fault(0)


class Bit:
    """Fault bits as ints: the cycle ors them as ints (an IntFlag operation costs a microsecond) and makes
    one Fault of the result for the state machine."""

    AUTH_FAIL, BAD_FRAMES, ESTIMATOR_FAULT = (
        int(Fault.AUTH_FAIL),
        int(Fault.BAD_FRAMES),
        int(Fault.ESTIMATOR_FAULT),
    )
    JOINT_LIMIT, PLANT_FAULT, LOCKSTEP = int(Fault.JOINT_LIMIT), int(Fault.PLANT_FAULT), int(Fault.LOCKSTEP)
    CMD_SATURATED, TRACKING_ERROR = int(Fault.CMD_SATURATED), int(Fault.TRACKING_ERROR)
    ESTIMATOR_DIVERGED = int(Fault.ESTIMATOR_DIVERGED)
    BUS_FAULT = int(Fault.BUS_FAULT)


@dataclass
class InputClock:
    """Arrival times of every input and its timeout."""

    timeouts: dict[str, float]
    t_last: dict[str, float] = field(default_factory=dict)

    def seen(self, name: str, now: float) -> None:
        self.t_last[name] = now

    def fresh(self, name: str, now: float) -> bool:
        t = self.t_last.get(name)
        return t is not None and now - t <= self.timeouts[name] + 1e-9

    def stale(self, names: tuple[str, ...], now: float) -> list[str]:
        return [n for n in names if not self.fresh(n, now)]

    def stale_faults(self, names: tuple[str, ...], now: float) -> int:
        """The timeout fault bits of the stale ones among `names` (`fresh`, inlined: it runs every cycle for
        every required input)."""
        f = 0
        t_last, timeouts = self.t_last, self.timeouts
        for name in names:
            t = t_last.get(name)
            if t is None or not now - t <= timeouts[name] + 1e-9:
                f |= _TIMEOUT_BITS.get(name, _ENC_TIMEOUT)
        return f


class CommandLimiter:
    """Absolute and rate-of-change limits on the valve commands; tracks how long clamping lasts."""

    def __init__(self, cfg: LimitsConfig, dt: float) -> None:
        self.cmd_max = np.asarray(cfg.cmd_max)
        self._cmd_max: list[float] = np.asarray(cfg.cmd_max, dtype=float).tolist()
        self.step_max = cfg.cmd_rate_max * dt
        self.fault_after = cfg.saturation_fault_after
        self.prev = np.zeros(3)
        self.clamped_since: float | None = None
        self.clamped = False

    def reset(self, start: Array) -> None:
        """Start the rate limit from `start` (percent): the torque the joints carry at enable."""
        self.prev = np.clip(np.asarray(start, dtype=float), -self.cmd_max, self.cmd_max)
        self.clamped_since = None

    def apply(self, cmd: Array, now: float) -> tuple[Array, bool]:
        """The limited command and whether clamping has lasted longer than allowed.

        Per joint on floats (min/max of floats are exact; numpy's per-call overhead on 3-vectors is not)."""
        step, lim = self.step_max, []
        clamped = False
        for c, m, p in zip(
            np.asarray(cmd, dtype=float).tolist(), self._cmd_max, self.prev.tolist(), strict=True
        ):
            v = min(max(c, -m), m)
            v = min(max(v, p - step), p + step)
            clamped = clamped or abs(v - c) > 1e-9
            lim.append(v)
        self.clamped = clamped
        if self.clamped:
            self.clamped_since = now if self.clamped_since is None else self.clamped_since
        else:
            self.clamped_since = None
        self.prev = out = np.array(lim)
        too_long = self.clamped_since is not None and now - self.clamped_since > self.fault_after
        return out, too_long


@dataclass
class Requests:
    """What the operator asks for, with edges detected since the daemon started."""

    enable: bool = False
    enable_low_seen: bool = False  # a frame with ENABLE=0 arrived since start or since the last enable
    enable_edge: bool = False  # this cycle: ENABLE went 0 -> 1
    reset: bool = False
    reset_edge: bool = False
    estop_latch: EstopLatch = field(default_factory=EstopLatch)
    law: int = 1
    sensing: int = 0
    move_id: int = 0
    move_edge: bool = False  # this cycle: MOVE_ID changed to a non-zero value

    def operator_frame(self, values: dict[str, float]) -> None:
        enable = bool(values["ENABLE"])
        if not enable:
            self.enable_low_seen = True
        if enable and not self.enable and self.enable_low_seen:
            self.enable_edge = True
        self.enable = enable
        reset = bool(values["FAULT_RESET"])
        self.reset_edge = self.reset_edge or (reset and not self.reset)
        self.reset = reset
        self.law = int(values["LAW"])
        self.sensing = int(values["SENSING"])
        move = int(values["MOVE_ID"])
        if move != self.move_id and move != 0:
            self.move_edge = True
        self.move_id = move

    @property
    def estop(self) -> bool:
        """E-stop in force (hil.contract.EstopLatch: released only 40 ms after the last active frame)."""
        return self.estop_latch.active

    def end_cycle(self) -> None:
        self.enable_edge = self.reset_edge = self.move_edge = False


class SafetyMachine:
    """The state and latched faults; `step` applies this cycle's conditions (see module docstring)."""

    def __init__(self) -> None:
        self.state = State.INIT
        self.latched = Fault(0)
        self.refused: str = ""  # why the last enable (or, set by the core, move) request was refused

    def step(self, req: Requests, faults_now: Fault, enable_blockers: list[str]) -> tuple[State, State]:
        """Advance one cycle; returns (previous, new) state."""
        prev = self.state
        if self.state == State.INIT:
            self.state = State.READY
        if req.estop:
            self.state = State.ESTOP
        elif self.state == State.ESTOP:
            if not req.enable:
                self.state = State.READY
        elif self.state == State.ENABLED:
            if faults_now:
                self.latched |= faults_now
                self.state = State.FAULT
            elif not req.enable:
                self.state = State.READY
        elif self.state == State.FAULT and req.reset_edge and not faults_now:
            self.latched = Fault(0)
            self.state = State.READY
        if req.enable_edge and self.state in (State.FAULT, State.ESTOP):
            why = f"latched faults {self.latched!r}: FAULT_RESET first" if self.state == State.FAULT else (
                "e-stop active" if req.estop else "e-stop released: ENABLE low first")  # fmt: skip
            self.refused = f"enable refused in {self.state.name} ({why})"
        if self.state == State.READY:
            always = faults_now & Fault.AUTH_FAIL
            if always:
                self.latched |= always
                self.state = State.FAULT
            elif req.enable_edge:
                if self.latched:
                    self.refused = f"enable refused: latched faults {self.latched!r}"
                elif enable_blockers:
                    self.refused = "enable refused: " + "; ".join(enable_blockers)
                else:
                    self.refused = ""
                    self.state = State.ENABLED
                    req.enable_low_seen = False
        return prev, self.state
