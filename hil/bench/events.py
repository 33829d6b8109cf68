"""Process events of a bench run (SIGKILL the controller, restart it, SIGKILL the emulator) and the judgement
of fault scenarios: valves neutral within a time, fault flags latched, a restarted controller's states.

Why here and not in run.py: the events need a wire tap of their own (what the controller reported and
when, across the processes it was) and their own timing, and a normal run has none of it; run.py only asks
`EventRunner` to start the controller, to act at each progress poll, and to judge at the end.

The tap decodes with cantools alone (no E2E or SecOC checks): it is the bench's trusted view of the wire,
and a restarted controller's counters beginning again must not hide its first frames from it.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil.bench.buslog import receipt
from hil.bench.launch import Child
from hil.config.scenario import EventConfig, ScenarioConfig
from hil.contract import default_contract

STATES = ("INIT", "READY", "ENABLED", "FAULT", "ESTOP")


@dataclass(frozen=True, slots=True)
class Status:
    wall: float  # the frame's receipt on time.monotonic()'s clock
    step: int  # plant steps seen so far (lockstep: BENCH_SYNC frames; real time: encoder frames)
    generation: int  # 0: the first controller process, 1: the one after the first restart, ...
    state: str
    faults: int


@dataclass
class Tap(can.Listener):
    """CTRL_STATUS, VALVE_CMD and PLANT_STATUS as they appear on the bus, stamped with wall time and step."""

    clock: str
    generation: int = 0
    step: int = 0
    statuses: list[Status] = field(default_factory=list)
    valve_cmds: list[tuple[float, int, bool]] = field(default_factory=list)  # (wall, generation, active)
    plant_active: list[tuple[float, bool]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    keep_ticks: bool = False  # also keep each tick frame's kernel receive time (the plant's step clock)
    ticks: list[float] = field(default_factory=list)
    valve_stamps: list[tuple[float, int, bool]] = field(default_factory=list)  # (kernel time, gen, active)

    def __post_init__(self) -> None:
        c = default_contract()
        self.msgs = {i.frame_id: c.by_name[n] for n, i in c.info.items()}
        self.tick = c.info["BENCH_SYNC" if self.clock == "lockstep" else "JOINT_ENCODERS"].frame_id
        self.ids = {c.info[n].frame_id: n for n in ("CTRL_STATUS", "VALVE_CMD", "PLANT_STATUS")}

    def on_message_received(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid == self.tick:
            self.step += 1
            if self.keep_ticks:
                self.ticks.append(float(msg.timestamp))
            return
        name = self.ids.get(fid)
        if name is None or msg.is_extended_id:
            return
        try:
            v = self.msgs[fid].decode(bytes(msg.data), decode_choices=False)
        except Exception:  # a frame the tap cannot read is simply not recorded
            return
        assert isinstance(v, dict)
        now = receipt(msg)  # the bench's tap reads in batches: the frame's own time, not the batch's
        with self.lock:
            if name == "CTRL_STATUS":
                self.statuses.append(
                    Status(now, self.step, self.generation, STATES[int(v["STATE"]) % 5], int(v["FAULTS"]))  # type: ignore[arg-type]
                )
            elif name == "VALVE_CMD":
                self.valve_cmds.append((now, self.generation, bool(v["ACTIVE"])))
                if self.keep_ticks:
                    self.valve_stamps.append((float(msg.timestamp), self.generation, bool(v["ACTIVE"])))
            else:
                self.plant_active.append((now, bool(v["VALVES_ACTIVE"])))


class EventRunner:
    """Fires the scenario's [[events]] at their plant time and keeps the current controller process."""

    def __init__(self, scn: ScenarioConfig, dt: float, start_controller: Callable[[], Child]):
        self.scn = scn
        self.dt = dt
        self._start = start_controller
        self.todo: list[EventConfig] = sorted(scn.events, key=lambda e: e.t)
        self.tap = Tap(scn.clock)
        self.ctrl: Child | None = None
        self.plant: Child | None = None
        self.fired: list[dict[str, Any]] = []
        self.controller_down = False
        self.plant_killed = False
        self._restart_at: float | None = None

    def start_controller(self) -> Child:
        self.ctrl = self._start()
        return self.ctrl

    def poll(self, step: int) -> Child:
        """Fire what is due at plant step `step`; returns the controller process now running (or dead)."""
        assert self.ctrl is not None
        if self._restart_at is not None and time.monotonic() >= self._restart_at:
            self._restart_at = None
            with self.tap.lock:
                self.tap.generation += 1
            self.start_controller()
            self.controller_down = False
            self.fired.append({"kind": "controller_started", "step": step, "wall": time.monotonic()})
        while self.todo and step * self.dt >= self.todo[0].t - 1e-9:
            e = self.todo.pop(0)
            rec = {"kind": e.kind, "t": e.t, "step": step, "wall": time.monotonic()}
            if e.kind in ("kill_controller", "restart_controller"):
                self.ctrl.send_signal(signal.SIGKILL)
                self.ctrl.wait(10)
                self.controller_down = True
                if e.kind == "restart_controller":
                    self._restart_at = time.monotonic() + e.down
            elif self.plant is not None:
                self.plant.send_signal(signal.SIGKILL)
                self.plant.wait(10)
                self.plant_killed = True
            self.fired.append(rec)
        return self.ctrl

    def after_plant_death(self, timeout: float = 30.0) -> None:
        """The emulator was killed: give the controller until its status leaves ENABLED (or `timeout`)."""
        deadline = time.monotonic() + timeout
        t_kill = next(f["wall"] for f in self.fired if f["kind"] == "kill_plant")
        while time.monotonic() < deadline:
            with self.tap.lock:
                after = [s for s in self.tap.statuses if s.wall > t_kill]
            if any(s.state != "ENABLED" for s in after):
                return
            time.sleep(0.02)  # polling the tap's record for a condition, with a deadline

    def info(self) -> dict[str, Any]:
        return {"events": self.fired}

    def neutral_after_plant_death(self) -> dict[str, Any]:
        """Wall-clock ms from the emulator's SIGKILL to the controller's first neutral VALVE_CMD and its
        first status out of ENABLED (None: never seen)."""
        t_kill = next((f["wall"] for f in self.fired if f["kind"] == "kill_plant"), None)
        if t_kill is None:
            return {}
        with self.tap.lock:
            neutral = next((w for w, _, a in self.tap.valve_cmds if w > t_kill and not a), None)
            left = next((s.wall for s in self.tap.statuses if s.wall > t_kill and s.state != "ENABLED"), None)
        return {
            "neutral_cmd_after_kill_ms": None if neutral is None else 1e3 * (neutral - t_kill),
            "left_enabled_after_kill_ms": None if left is None else 1e3 * (left - t_kill),
        }


def fault_time(scn: ScenarioConfig) -> float | None:
    if scn.expect.fault_at is not None:
        return scn.expect.fault_at
    ts = [f.start for f in scn.faults] + [e.t for e in scn.events]
    return min(ts) if ts else None


def judge_outcome(
    scn: ScenarioConfig,
    truth: dict[str, np.ndarray] | None,
    states: np.ndarray | None,
    faults: np.ndarray | None,
    tap: Tap | None = None,
    runner: EventRunner | None = None,
) -> list[str]:
    """The fault-scenario expectations of `scn.expect` against the plant's ground truth (valves), the
    controller's record (states and latched faults of each cycle) and, on the bench, the wire tap."""
    from controller.safety import Fault

    e = scn.expect
    fails: list[str] = []
    t0 = fault_time(scn)
    for f in runner.fired if runner is not None and tap is not None else []:
        if f["kind"] in ("kill_plant", "kill_controller", "restart_controller"):
            before = [s.state for s in tap.statuses if s.wall < f["wall"]]  # type: ignore[union-attr]
            if not before or before[-1] != "ENABLED":
                fails.append(f"{f['kind']} at {f['t']} s: the controller was {before[-1] if before else 'silent'}, "
                             "not ENABLED (the event tests nothing)")  # fmt: skip
    if e.valves_neutral_within_ms is not None:
        if truth is None and runner is not None:  # the emulator is dead: the controller's own command
            ms = runner.neutral_after_plant_death().get("neutral_cmd_after_kill_ms")
            if ms is None or ms > e.valves_neutral_within_ms:
                fails.append(f"controller's neutral command {ms} ms after the emulator died "
                             f"(allowed {e.valves_neutral_within_ms:g} ms)")  # fmt: skip
        elif truth is None or t0 is None:
            fails.append("valves_neutral_within_ms needs the plant's ground truth and a fault time")
        else:
            fails += _valves_neutral(scn, truth, t0, e.valves_neutral_within_ms * 1e-3, e.valves_stay_neutral)
    seen = 0
    if faults is not None and len(faults):
        seen |= int(np.bitwise_or.reduce(faults.astype(np.int64)))
    if tap is not None:
        for s in tap.statuses:
            seen |= s.faults
    for name in e.faults_latched:
        flag = Fault[name]
        if not seen & flag:
            fails.append(f"fault {name} never latched (latched: {Fault(seen)!r})")
    if e.restarted_never:
        after = [s for s in tap.statuses if s.generation >= 1] if tap is not None else []
        if not after:
            fails.append("no status from a restarted controller")
        bad = sorted({s.state for s in after} & set(e.restarted_never))
        if states is not None:
            bad = sorted(set(bad) | ({STATES[int(x)] for x in states} & set(e.restarted_never)))
        if bad:
            fails.append(f"the restarted controller reported {', '.join(bad)}")
    return fails


def _valves_neutral(scn: ScenarioConfig, truth: dict[str, np.ndarray], t0: float, within: float,
                    stay: bool) -> list[str]:  # fmt: skip
    t, active = truth["t"], truth["valves_active"] > 0.5
    if scn.events and scn.clock == "lockstep" and "lockstep_timeout" in truth:
        # a process event: the fault begins with the first step the plant took without a command
        late = np.flatnonzero((t >= t0 - 1e-9) & (truth["lockstep_timeout"] > 0.5))
        if len(late):
            t0 = float(t[late[0]])
    after = t >= t0 - 1e-9
    idx = np.flatnonzero(after & ~active)
    if not len(idx):
        return [f"valves never neutral after the fault at {t0:.3f} s"]
    t_n = float(t[idx[0]])
    fails = []
    if t_n - t0 > within + 1e-9:
        fails.append(
            f"valves neutral {1e3 * (t_n - t0):.1f} ms after the fault (allowed {1e3 * within:g} ms)"
        )
    if stay and np.any(active & (t > t_n)):
        t_back = float(t[np.flatnonzero(active & (t > t_n))[0]])
        fails.append(f"valves active again at {t_back:.3f} s (expected to stay neutral)")
    return fails
