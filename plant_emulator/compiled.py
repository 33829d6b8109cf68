"""The compiled plant engine: the whole `PlantCore` cycle in C++ (native/plant_emulator, `plant_emulator._native`).

What stays in Python is set-up, not cycle: the model from the URDF (hil.model.model, handed over as
`pin.Model.saveToString()`), the start pose (IK) and the equilibrium (gravity, suspension preloads, lock
references, the reduced model of a locked vehicle), all from the reference's own `PlantDynamics`, so both
engines start from the very same numbers. Random numbers come from the same numpy Generators as the
reference's (`SeedSequence(seed).spawn(4)`), drawn here in blocks and consumed in C++ in the reference's order.
"""

from __future__ import annotations

import typing
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

import plant_emulator._native as _native
from hil.config.plant import BENCH_FRAMES, FaultKind, FaultTarget, PlantConfig, SensorsConfig
from hil.contract import ESTOP_RELEASE_S
from hil.secoc import TripStore
from plant_emulator.core import initial_joints
from plant_emulator.dynamics import PlantDynamics
from plant_emulator.operator import LAWS, SENSING
from plant_emulator.truth import CHUNK, COLUMNS, save_columns

if TYPE_CHECKING:
    from plant_emulator.engine import Truth

Array = NDArray[np.float64]
KINDS = typing.get_args(FaultKind)  # the order of native/plant_emulator/params.hpp FaultKind
TARGETS = typing.get_args(FaultTarget)
assert sum(COLUMNS.values()) == _native.TRUTH_WIDTH, (
    "plant_emulator.truth.COLUMNS and native truth.hpp differ"
)


def _sensor(
    cfg: Any, bias: list[float], position: tuple[float, ...] = (0.0, 0.0, 0.0)
) -> _native.SensorParams:
    s = _native.SensorParams()
    s.rate_hz, s.noise, s.bias, s.latency_steps = cfg.rate_hz, cfg.noise, bias, cfg.latency_steps
    s.position = list(position)
    return s


def _sensors(p: _native.PlantParams, sc: SensorsConfig) -> None:
    p.encoders = _sensor(sc.encoders, list(sc.encoders.bias))
    incl = _sensor(sc.inclinometer, list(sc.inclinometer.bias), sc.inclinometer.position)
    incl.cutoff_hz = sc.inclinometer.cutoff_hz
    p.inclinometer = incl
    us = _sensor(sc.ultrasonic, [sc.ultrasonic.bias], sc.ultrasonic.position)
    us.ground_clearance = sc.ultrasonic.ground_clearance
    p.ultrasonic = us
    p.bench_mask = sum(1 << i for i, n in enumerate(BENCH_FRAMES) if n in sc.bench_selection())


def _tri(x: bool | None) -> int:
    return -1 if x is None else int(x)


def native_params(cfg: PlantConfig, dyn: PlantDynamics, q_m0: Array) -> _native.PlantParams:
    """`cfg` flattened for the C++ core; `dyn` is the reference's dynamics after `equilibrium(q_m0)`."""
    st = dyn.equilibrium(q_m0)
    p = _native.PlantParams()
    p.model = dyn.model.saveToString()
    p.reduced_model = dyn._reduced[0].saveToString() if dyn._reduced is not None else ""
    p.ee_frame, p.root_joint = dyn.mm.ee_id, dyn.mm.root_id
    p.dt, p.gravity = cfg.dt, cfg.model.gravity
    p.corners = [float(x) for c in cfg.suspension.corners for x in c]
    p.stiffness, p.damping = list(cfg.suspension.stiffness), list(cfg.suspension.damping)
    p.preload = dyn.susp.preload.tolist()
    h = cfg.hydraulics
    p.rated_torque, p.lag, p.friction = list(h.rated_torque), list(h.lag), list(h.friction)
    p.lock_stiffness, p.lock_damping, p.deadband = list(h.lock_stiffness), list(h.lock_damping), h.deadband
    p.q0, p.tau0, p.q_lock0, p.q_m0 = st.q.tolist(), st.tau.tolist(), st.q_lock.tolist(), q_m0.tolist()
    _sensors(p, cfg.sensors)
    faults = []
    for f in cfg.faults:
        fp = _native.FaultParams()
        fp.kind, fp.target = KINDS.index(f.kind), TARGETS.index(f.target)
        fp.start, fp.duration, fp.magnitude = f.start, f.duration, f.magnitude
        faults.append(fp)
    p.faults = faults
    p.has_operator = cfg.operator is not None
    if cfg.operator is not None:
        p.heartbeat = cfg.operator.heartbeat
        events = []
        for e in cfg.operator.events:
            ev = _native.OperatorEvent()
            ev.t, ev.enable, ev.fault_reset, ev.estop = (
                e.t,
                _tri(e.enable),
                _tri(e.fault_reset),
                _tri(e.estop),
            )
            ev.law = LAWS[e.law] if e.law is not None else -1
            ev.sensing = SENSING[e.sensing] if e.sensing is not None else -1
            ev.move_id = -1 if e.move_id is None else e.move_id
            events.append(ev)
        p.events = events
    w = cfg.watchdog
    p.watchdog_timeout, p.auth_fail_limit, p.auth_window = w.timeout, w.auth_fail_limit, w.auth_window
    p.estop_release_s = ESTOP_RELEASE_S
    return p


def generators(cfg: PlantConfig) -> list[np.random.Generator]:
    """The reference's four streams (plant_emulator.core.PlantCore): encoders, inclinometer, ultrasonic, wire."""
    ss = np.random.SeedSequence(cfg.sensors.seed)
    return [np.random.default_rng(s) for s in ss.spawn(4)]


def streams(cfg: PlantConfig, gens: list[np.random.Generator]) -> list[np.random.Generator | None]:
    """The streams the C++ core draws from (None: never drawn, so no block is drawn for nothing)."""
    s = cfg.sensors
    wire = any(f.kind == "corrupt" for f in cfg.faults)
    used = (s.encoders.noise > 0.0, s.inclinometer.noise > 0.0, s.ultrasonic.noise > 0.0, wire)
    return [g if u else None for g, u in zip(gens, used, strict=True)]


class TruthView:
    """The compiled core's ground truth as a `TruthRecorder` shows it (n, columns, save): rows are taken from
    C++ when asked for, so a run's truth is copied once, in blocks."""

    def __init__(self, core: _native.PlantCore) -> None:
        self._core = core
        self._rows = np.zeros((CHUNK, _native.TRUTH_WIDTH))
        self._n = 0

    @property
    def n(self) -> int:
        return int(self._core.truth_n)

    def _sync(self) -> None:
        new = self._core.take_truth()
        k = len(new)
        if self._n + k > len(self._rows):  # doubling: a long run copies its record a few times
            grow = max(len(self._rows), self._n + k - len(self._rows))
            self._rows = np.concatenate((self._rows, np.zeros((grow, _native.TRUTH_WIDTH))))
        self._rows[self._n : self._n + k] = new
        self._n += k

    def columns(self) -> dict[str, Array]:
        self._sync()
        out: dict[str, Array] = {}
        i = 0
        for k, w in COLUMNS.items():
            a = self._rows[: self._n, i : i + w]
            out[k] = a[:, 0] if w == 1 else a
            i += w
        return out

    def save(self, path: str | Path, meta: dict[str, Any]) -> Path:
        return save_columns(path, self.columns(), meta)


class CompiledEngine:
    """The compiled engine (plant_emulator.engine's API): the codec and the whole cycle in C++.

    The hot methods are the C++ object's own (no Python frame between the runner and the cycle)."""

    kind = "compiled"

    def __init__(
        self, cfg: PlantConfig, keys: dict[str, bytes], store: TripStore, require_auth: bool
    ) -> None:
        from plant_emulator.engine import CONSUMES, PLANT_NODES

        dyn = PlantDynamics(cfg)
        self.q_m0 = initial_joints(cfg, dyn)
        self._meta = {"dt": cfg.dt, "q_m0": self.q_m0.tolist(), "shoulder_V": dyn.mm.shoulder_V().tolist(),
                      "config": cfg.model_dump(mode="json")}  # fmt: skip
        params = native_params(cfg, dyn, self.q_m0)
        self._e = _native.PlantEngine(
            params, streams(cfg, generators(cfg)), list(PLANT_NODES), sorted(CONSUMES), keys, require_auth, 4,
            "+".join(PLANT_NODES), store.get, store.set,
        )  # fmt: skip
        self.dt = cfg.dt
        self.truth: Truth = TruthView(self._e)
        self.sample: Callable[[bool], bytes] = self._e.sample
        self.receive: Callable[[bytes], int] = self._e.receive
        self.cycle: Callable[[bytes, bool], bytes] = self._e.cycle
        self.advance: Callable[[], None] = self._e.advance
        self.lockstep_timeout: Callable[[], None] = self._e.lockstep_timeout
        # the in-process driver's handle on this engine (hil._native.lockstep; hil.bench.inprocess)
        self.lockstep_port: Callable[[], object] = self._e.lockstep_port

    @property
    def step_index(self) -> int:
        return int(self._e.step_index)

    @property
    def t(self) -> float:
        return float(self._e.t)

    @property
    def overruns(self) -> int:
        return int(self._e.overruns)

    @overruns.setter
    def overruns(self, n: int) -> None:
        self._e.overruns = n

    @property
    def lockstep_timeouts(self) -> int:
        return int(self._e.lockstep_timeouts)

    def reserve(self, steps: int) -> None:
        """Room for `steps` more truth rows in C++ now (the chunks made and their pages mapped before the run:
        the in-process lockstep took a new 1.6 MB chunk's faults inside its steps at step 4096)."""
        self._e.reserve_truth(steps)

    def meta(self) -> dict[str, object]:
        """As plant_emulator.core.PlantCore.meta."""
        e = self._e
        return self._meta | {"steps": self.step_index, "lockstep_timeouts": self.lockstep_timeouts,
                             "valve_rejected": int(e.valve_rejected), "overruns": self.overruns}  # fmt: skip

    def codec_stats(self) -> dict[tuple[str, str], int]:
        return dict(self._e.codec_stats())

    def rejected_by_reason(self) -> dict[str, int]:
        from plant_emulator.engine import by_reason

        return by_reason(self.codec_stats())

    def auth_state(self) -> dict[str, dict[str, int | bool]]:
        state: dict[str, dict[str, int | bool]] = self._e.codec_auth_state()
        return state
