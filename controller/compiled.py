"""The compiled controller engine (controller.engine's API over native/controller, `controller._native`):
the codec and the whole cycle in C++, the Python reference's rules for goals shared with it (controller.engine's
`_Common`).

What stays in Python is set-up and the rare call, not the cycle: the configuration as the C++ core reads it
(`native_config`, with the constants that need a library the core does not link), the vehicle body's weight,
and the move-feasibility check the core calls once per move request (`MoveCheck`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np
import pinocchio as pin

from controller.engine import _STATES, PROFILE_NAMES, PROFILES, Array, EngineName, _Common
from controller.feasibility import Feasibility, InfeasibleError
from controller.model_cache import CachedModel
from controller.record import CycleRecord
from controller.safety import Fault, State
from controller.sensing import Law, Sensing
from controller.vehicle_model import mass_shape_models
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.secoc import TripStore
from hil.trajectory import Profile


def native_config(cfg: ControllerConfig) -> dict[str, object]:
    """The configuration as native/controller/config.hpp reads it, with the constants derived here that need a
    library the compiled core does not link (the contract's per-message timeouts; the chi-square gates come from
    Boost.Math there)."""
    contract = default_contract()
    dt = cfg.cycle.dt
    e, a, lim = cfg.estimator, cfg.actuators, cfg.limits
    if len(lim.cmd_max) != 3:
        raise ValueError(f"limits.cmd_max: one limit per valve (3), got {len(lim.cmd_max)}")
    est = e.model_dump()
    est["suspension"] = {
        "corners": [list(c) for c in e.suspension.corners],
        "stiffness": list(e.suspension.stiffness),
        "damping": list(e.suspension.damping),
    }
    est["degrade_to_sensing"] = int(Sensing[e.degrade_to])
    return {
        "dt": dt,
        "max_rejected_per_s": cfg.cycle.max_rejected_per_s,
        "timeouts": [cfg.cycle.timeout_factor * max(i.cycle_time_s, dt) for i in contract.info.values()],
        "gravity": cfg.model.gravity,
        "estimator": est,
        "pd": cfg.pd.model_dump(),
        "jt": cfg.jt.model_dump(),
        "actuators": a.model_dump(),
        "limits": lim.model_dump(),
        "moves": [m.model_dump() | {"profile": PROFILES[m.profile]} for m in cfg.moves],
        "operator_heartbeat": cfg.safety.operator_heartbeat,
        "plant_status_required": cfg.safety.plant_status_required,
        "mass_models": [m.saveToString() for m in mass_shape_models(CachedModel(cfg.model).model)],
    }


def vehicle_body_gravity(mm: CachedModel) -> Array:
    """VehicleModel.G_body: the vehicle body's own weight on its coordinates (the arm's inertias zeroed)."""
    body = pin.Model(mm.model)
    for i in range(2, body.njoints):
        body.inertias[i] = pin.Inertia.Zero()
    q = mm.q_full(np.zeros(3), np.zeros(3), np.zeros(3))
    return np.array(pin.computeGeneralizedGravity(body, body.createData(), q))[0:6]


class MoveCheck:
    """controller.feasibility for the compiled core's move requests (goals.check_move's second half): called
    from C++ once per move request with the line's start and target relative to the shoulder, inside the
    cycle: its own model is built here, at start-up, not at the first request (a stall of the real-time loop
    at the first move). The check itself is Python, ~4-5 ms (its solves at half numpy.linalg.solve's cost: see
    controller.feasibility): a move request costs the real-time loop that many cycles. (Holds nothing of the
    engine: no cycle.)"""

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self.feasibility = Feasibility(cfg)

    def __call__(self, start_rel: Array, target_rel: Array, duration: float, profile: int, q: Array,
                 law: int) -> str:  # fmt: skip
        try:
            self.feasibility.move(start_rel, target_rel, duration, PROFILE_NAMES[profile], q, Law(law).name,
                                  "the line")  # fmt: skip
        except InfeasibleError as exc:
            return str(exc)
        return ""


class CompiledEngine(_Common):
    """native/controller: the compiled codec (hil::Codec) and cycle (ControllerCore) in one object; one call per
    half cycle, raw frames in and out."""

    name: EngineName = "compiled"
    core: Any  # controller._native.Engine

    def __init__(self, cfg: ControllerConfig, keys: Mapping[str, bytes] | None, trip_store: TripStore | None,
                 require_auth: bool) -> None:  # fmt: skip
        from controller._native import Engine

        self.cfg = cfg
        contract = default_contract()
        self.consumed = frozenset(contract.receives("CTRL"))
        mm = CachedModel(cfg.model)
        store = trip_store or TripStore(None)
        self.core = Engine(native_config(cfg), mm.model.saveToString(), vehicle_body_gravity(mm),
                                   sorted(self.consumed), dict(keys or {}), require_auth, 4, store.get,
                                   store.set)  # fmt: skip
        self._index = {m.name: k for k, m in enumerate(contract.db.messages)}
        self._signals = {m.name: tuple(s.name for s in m.signals) for m in contract.db.messages}
        self._status_signals = self._signals["CTRL_STATUS"]
        self.core.set_feasibility(MoveCheck(cfg))
        # the hot path: the bound methods themselves (no Python frame of ours around them)
        self.receive = self.core.receive  # type: ignore[method-assign]
        self.command = self.core.command  # type: ignore[method-assign]
        self.finish = self.core.finish  # type: ignore[method-assign]
        self.step = self.core.step  # type: ignore[method-assign]
        self.hello = self.core.hello  # type: ignore[method-assign]
        self.neutral = self.core.neutral  # type: ignore[method-assign]
        self.record_raw = self.core.record_raw  # type: ignore[method-assign]
        self.offer_ring = self.core.offer_ring  # type: ignore[method-assign]
        self.start_log = self.core.start_log  # type: ignore[method-assign]

    def receive(self, frames: bytes) -> int:
        return int(self.core.receive(frames))

    @property
    def sync_step(self) -> float:
        return float(self.core.sync_step)

    def command(self, now: float) -> bytes:
        return bytes(self.core.command(now))

    def finish(self) -> bytes:
        return bytes(self.core.finish())

    def step(self, frames: bytes, now: float) -> bytes:
        return bytes(self.core.step(frames, now))

    def hello(self) -> bytes:
        return bytes(self.core.hello())

    def neutral(self) -> bytes:
        return bytes(self.core.neutral())

    def codec_stats(self) -> Counter[tuple[str, str]]:
        return Counter(self.core.codec_stats())

    @property
    def record(self) -> CycleRecord:
        from hil.telemetry.schema import unpack_raw

        c = unpack_raw(self.core.record_raw(0))
        vec = {
            k: np.array(c[k]) for k in ("q", "qd", "x_des", "x_e", "torque", "cmd", "est_delta", "est_sigma")
        }
        return CycleRecord(t=c["t"], state=c["state"], law=c["law"], sensing=c["sensing"], move_id=c["move_id"],
                           move_active=c["move_active"], faults=c["faults"], estimator=c["estimator"],
                           active=c["active"], nis_incl=c["nis_incl"], nis_usnd=c["nis_usnd"],
                           rejected=self.core.rejected_total, refused=self.core.refused, **vec)  # fmt: skip

    def record_raw(self, seq: int = 0) -> bytes:
        return bytes(self.core.record_raw(seq))

    def attach_ring(self, ring: Any) -> None:
        """Write each cycle's record into `ring` (hil.telemetry.ring.Ring) from C++; the ring's mapping must
        stay open until detached (None), which the ring's owner (hil.telemetry.link) does before closing it."""
        if ring is None:
            self.core.detach_ring()
        else:
            self.core.attach_ring(ring.buffer, ring.slots)

    def offer_ring(self) -> int:
        return int(self.core.offer_ring())

    def start_log(self, cycles: int = 0) -> None:
        self.core.start_log(cycles)

    def lockstep_port(self) -> object:
        """The in-process driver's handle on this engine (hil._native.lockstep; hil.bench.inprocess)."""
        return self.core.lockstep_port()

    def take_log(self) -> tuple[bytes, list[tuple[float, str]]]:
        records, refusals = self.core.take_log()
        return bytes(records), [(float(t), str(x)) for t, x in refusals]

    def status(self) -> dict[str, float]:
        return {
            k: v
            for k, v in zip(self._status_signals, self.core.status(), strict=True)
            if k not in ("CRC", "COUNTER")
        }

    @property
    def state(self) -> State:
        state: State = _STATES[self.core.state]
        return state

    @property
    def latched(self) -> Fault:
        return Fault(self.core.latched)

    @property
    def refused(self) -> str:
        return str(self.core.refused)

    @property
    def rejected_total(self) -> int:
        return int(self.core.rejected_total)

    def latest(self, name: str) -> dict[str, float] | None:
        v = self.core.latest(self._index[name])
        return None if v is None else dict(zip(self._signals[name], v, strict=True))

    # controller.goals.GoalTarget
    @property
    def console_enable(self) -> bool:
        return bool(self.core.console_enable)

    @property
    def shoulder_V(self) -> Array:
        return np.asarray(self.core.shoulder_V)

    def goal_blocker(self, now: float) -> str | None:
        return self.core.goal_blocker(now) or None

    def move_blocker(self, target_V: Array, duration: float, profile: Profile, now: float) -> str | None:
        return (
            self.core.move_blocker(np.asarray(target_V, dtype=float), duration, PROFILES[profile], now)
            or None
        )

    def start_line(
        self, target_V: Array, now: float, duration: float, profile: Profile, move_id: int
    ) -> None:
        self.core.start_line(np.asarray(target_V, dtype=float), now, duration, PROFILES[profile], move_id)
