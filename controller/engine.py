"""The controller's engine API: one cycle, raw frames in and out, on either implementation.

Runners (the daemon, log replay, the in-process bench, the benchmarks) drive a controller through this API
only and do not care which engine runs it (`ControllerConfig.engine`):

  compiled  native/controller (C++ over Pinocchio's C++ API and Eigen), the default (controller.compiled);
  python    controller.core.ControllerCore with filterpy: the reference the compiled one is tested against
            (tests/native/test_controller_native.py: filter to 1e-12, valve commands to 1e-9, states and faults
            exactly, cycle for cycle on the paper suite and every fault scenario).

Frames cross as hil.frames blobs (24-byte records; only the runner that owns a python-can bus converts):

    flags = engine.receive(blob)     # decode and queue what arrived (RX_ENCODER / RX_SYNC: an accepted one)
    out = engine.command(now)        # the cycle up to its command: one VALVE_CMD frame, send it at once
    tail = engine.finish()           # the rest: late measurement updates, record; CTRL_STATUS frame when due
    out = engine.step(blob, now)     # all three (lockstep, replay, the in-process bench)

`record` is the last cycle's CycleRecord (built on demand for the compiled engine), `record_raw(seq)` its
binary telemetry form (hil.telemetry.schema, what the publisher and the daemon's log store); after
`start_log()` the engine keeps every cycle's binary record itself and `take_log()` hands them over in one
piece (the lockstep bench: no call into the engine per cycle for its record).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.goals import Goal, Verdict, apply_enable, apply_goal
from controller.record import CycleRecord
from controller.safety import Fault, State
from hil.codec import Codec, Frame, Rejection
from hil.codec_setup import check_sends, security_parts
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.frames import pack, unpack
from hil.secoc import TripStore
from hil.trajectory import Profile

if TYPE_CHECKING:
    from controller.core import ControllerCore

Array = NDArray[np.float64]
EngineName = Literal["compiled", "python"]
RX_ENCODER, RX_SYNC = 1, 2
RING_WRITTEN, RING_MAIL = 1, 2  # offer_ring's flags (native/hil/telemetry_ring.hpp: RingProducer)
NODE = "CTRL"
SENDS = ("VALVE_CMD", "CTRL_STATUS")  # what the controller sends: checked against the DBC at start-up
NEUTRAL = {"ACTIVE": 0.0, "VALVE_J1": 0.0, "VALVE_J2": 0.0, "VALVE_J3": 0.0}
PROFILES: dict[str, int] = {"one_minus_cos": 0, "half_sine": 1}
PROFILE_NAMES: dict[int, Profile] = {0: "one_minus_cos", 1: "half_sine"}
_STATES = tuple(State)  # by value (0..4): the compiled core's state read every cycle without an enum lookup


class ControllerEngine(Protocol):
    """The API both engines implement (see the module docstring)."""

    name: EngineName
    cfg: ControllerConfig
    consumed: frozenset[str]  # the messages the controller reads (the bus's receive filter)

    def receive(self, frames: bytes) -> int: ...
    @property
    def sync_step(self) -> float: ...
    def command(self, now: float) -> bytes: ...
    def finish(self) -> bytes: ...
    def step(self, frames: bytes, now: float) -> bytes: ...
    def hello(self) -> bytes: ...
    def neutral(self) -> bytes: ...
    @property
    def record(self) -> CycleRecord: ...
    def record_raw(self, seq: int = 0) -> bytes: ...
    def start_log(self, cycles: int = 0) -> None: ...
    def take_log(self) -> tuple[bytes, list[tuple[float, str]]]: ...
    def status(self) -> dict[str, float]: ...
    @property
    def state(self) -> State: ...
    @property
    def latched(self) -> Fault: ...
    @property
    def refused(self) -> str: ...  # why the last enable request was refused ("": it was not)
    @property
    def rejected_total(self) -> int: ...

    overruns: int
    bus_fault: bool  # set by the runner from the bus edge (hil.busguard) before each cycle

    def latest(self, name: str) -> dict[str, float] | None: ...
    def codec_stats(self) -> Counter[tuple[str, str]]: ...  # (message or 0x..id, reason) -> count
    def request_goal(self, goal: Goal, now: float) -> Verdict: ...
    def request_enable(self, on: bool, now: float) -> Verdict | None: ...
    def attach_ring(self, ring: Any) -> None: ...  # a hil.telemetry.ring.Ring, or None to detach
    def offer_ring(self) -> int: ...  # the last cycle's record into that ring: RING_WRITTEN | RING_MAIL


def make_engine(
    cfg: ControllerConfig,
    keys: Mapping[str, bytes] | None = None,
    trip_store: TripStore | None = None,
    require_auth: bool = False,
) -> ControllerEngine:
    """The engine `cfg.engine` names, with the codec's keys, trip counters and authentication rule (default:
    no keys, nothing persisted, unauthenticated frames accepted: tests, benches; the daemon passes its
    `[security]`, `engine_from_security`)."""
    if cfg.engine == "python":
        return PythonEngine(cfg, Codec("CTRL", keys=keys, trip_store=trip_store, require_auth=require_auth))
    from controller.compiled import CompiledEngine  # imports controller._native: only when it is asked for

    return CompiledEngine(cfg, keys, trip_store, require_auth)


def engine_from_security(
    cfg: ControllerConfig, state_file: str = "controller_freshness.json"
) -> ControllerEngine:
    """The daemon's engine: keys and trip counters from `[security]` (hil.codec_setup.security_parts); a DBC that
    does not let CTRL send what it sends is a ConfigError (one line, exit 2)."""
    check_sends(default_contract(), (NODE,), SENDS, "hil-controller")
    keys, store, require_auth = security_parts(cfg.security, state_file)
    return make_engine(cfg, keys, store, require_auth)


class _SharedCore(Protocol):
    """What both cores (controller.core.ControllerCore, the compiled one) have under the same names."""

    overruns: int
    bus_fault: bool

    def remote_disable(self) -> None: ...
    def remote_enable_edge(self) -> None: ...


class _Common:
    """The goal rules both engines share (controller.goals), and what both pass to their core as it is."""

    cfg: ControllerConfig
    core: _SharedCore  # each engine narrows it to its own core

    @property
    def overruns(self) -> int:
        return int(self.core.overruns)

    @overruns.setter
    def overruns(self, n: int) -> None:
        self.core.overruns = n

    @property
    def bus_fault(self) -> bool:
        """The bus edge's verdict (hil.busguard) for the coming cycles: BUS_FAULT while set."""
        return bool(self.core.bus_fault)

    @bus_fault.setter
    def bus_fault(self, on: bool) -> None:
        self.core.bus_fault = on

    def remote_disable(self) -> None:
        self.core.remote_disable()

    def remote_enable_edge(self) -> None:
        self.core.remote_enable_edge()

    def request_goal(self, goal: Goal, now: float) -> Verdict:
        """Start a target or named-move goal at `now` (the coming cycle's time), or reject it with a reason."""
        return apply_goal(self, goal, now)  # type: ignore[arg-type]

    def request_enable(self, on: bool, now: float) -> Verdict | None:
        """Enable or disable for the coming cycle; None = decided by that cycle's state machine."""
        return apply_enable(self, on, now)  # type: ignore[arg-type]


class PythonEngine(_Common):
    """The reference: hil.codec.Codec and controller.core.ControllerCore (filterpy inside)."""

    name: EngineName = "python"
    core: ControllerCore

    def __init__(self, cfg: ControllerConfig, codec: Codec) -> None:
        self.cfg, self.codec = cfg, codec
        self.consumed = codec.consumed
        # the reference core (filterpy, scipy.stats: 2 s to import here) only when this engine is chosen
        from controller.core import ControllerCore

        self.core = ControllerCore(cfg)
        self._frames: list[Frame] = []
        self._rejections: list[Rejection] = []
        self._sync_step = 0.0
        self._log: list[bytes] | None = None
        self._refusals: list[tuple[float, str]] = []
        self._refused = ""
        self._ring: Any = None  # hil.telemetry.ring.Ring (attach_ring)

    def receive(self, frames: bytes) -> int:
        flags = 0
        for m in unpack(frames):
            item = self.codec.decode(m)
            if isinstance(item, Frame):
                self._frames.append(item)
                if item.name == "JOINT_ENCODERS":
                    flags |= RX_ENCODER
                elif item.name == "BENCH_SYNC":
                    flags |= RX_SYNC
                    self._sync_step = item.values["STEP"]
            else:
                self._rejections.append(item)
        return flags

    @property
    def sync_step(self) -> float:
        return self._sync_step

    def command(self, now: float) -> bytes:
        valve = self.core.command(self._frames, now, self._rejections)
        self._frames, self._rejections = [], []
        return pack([self.codec.encode("VALVE_CMD", valve)])

    def finish(self) -> bytes:
        status = self.core.finish()
        if self._log is not None:
            r = self.core.record
            self._log.append(self.record_raw(len(self._log)))
            if r.refused != self._refused:
                self._refused = r.refused
                self._refusals.append((r.t, r.refused))
        return b"" if status is None else pack([self.codec.encode("CTRL_STATUS", status)])

    def start_log(self, cycles: int = 0) -> None:
        """Record every cycle from now on (taken with `take_log`, for controller.record.CycleLog.extend_raw);
        `cycles`: how many are expected (the compiled engine makes room for them up front)."""
        self._log, self._refusals, self._refused = [], [], ""

    def take_log(self) -> tuple[bytes, list[tuple[float, str]]]:
        """The binary records since `start_log` (or the last take), and the refusal texts at their changes."""
        out = (b"".join(self._log or ()), self._refusals)
        self._log, self._refusals = ([] if self._log is not None else None), []
        return out

    def step(self, frames: bytes, now: float) -> bytes:
        self.receive(frames)
        return self.command(now) + self.finish()

    def hello(self) -> bytes:
        """A CTRL_STATUS frame now (lockstep: the controller's hello until the first BENCH_SYNC)."""
        return pack([self.codec.encode("CTRL_STATUS", self.status())])

    def neutral(self) -> bytes:
        """A neutral VALVE_CMD frame (ACTIVE = 0: the valve unit holds the arm), e.g. at shutdown."""
        return pack([self.codec.encode("VALVE_CMD", NEUTRAL)])

    def codec_stats(self) -> Counter[tuple[str, str]]:
        return Counter(self.codec.stats)

    @property
    def record(self) -> CycleRecord:
        return self.core.record

    def record_raw(self, seq: int = 0) -> bytes:
        from hil.telemetry.schema import pack_raw

        return pack_raw(seq, self.core.record)

    def attach_ring(self, ring: Any) -> None:
        self._ring = ring

    def offer_ring(self) -> int:
        ring = self._ring
        if ring is None:
            return 0
        flags = RING_WRITTEN if ring.put(self.record_raw(ring.offered & 0xFFFFFFFF), self.refused) else 0
        return flags | (RING_MAIL if ring.mail() else 0)

    def status(self) -> dict[str, float]:
        return self.core.status()

    @property
    def state(self) -> State:
        return self.core.safety.state

    @property
    def latched(self) -> Fault:
        return self.core.safety.latched

    @property
    def refused(self) -> str:
        return self.core.record.refused

    @property
    def rejected_total(self) -> int:
        return self.core.rejected_total

    def latest(self, name: str) -> dict[str, float] | None:
        return self.core.latest.get(name)

    # controller.goals.GoalTarget
    @property
    def console_enable(self) -> bool:
        return self.core.req.enable

    @property
    def shoulder_V(self) -> Array:
        return self.core.shoulder_V

    def goal_blocker(self, now: float) -> str | None:
        return self.core.goal_blocker(now)

    def move_blocker(self, target_V: Array, duration: float, profile: Profile, now: float) -> str | None:
        return self.core.move_blocker(target_V, duration, profile, now)

    def start_line(
        self, target_V: Array, now: float, duration: float, profile: Profile, move_id: int
    ) -> None:
        self.core.start_line(target_V, now, duration, profile, move_id)
