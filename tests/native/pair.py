"""Both controller engines on one frame stream, cycle for cycle (tests/native/test_controller_native.py).

The stream is the one a shipped scenario puts on the bus in lockstep: the plant emulator's engine (with the
scenario's faults, its wire corruption and the bench's events) closed around the reference engine. The compiled engine gets the same raw frames in the same cycles, so the
plant's response to one engine can never reach the other.

Why the continuous state is aligned before each cycle: the controller's own feedback, with the frames fixed,
is unstable (the arm's command drives the estimator's model of the vehicle, which moves x_e, which drives the
command, and a frozen stream does not close the loop through the arm): a difference of one rounding, 1e-15, in
the reference against itself grows tenfold every 60 ms and reaches 1e-9 in a fifth of a second (numpy's BLAS
and Eigen sum in different orders, so two engines always differ by roundings). So before each cycle the compiled
engine takes the reference's filter state, covariance, observer, limiter and setpoint: each cycle's outputs then
measure that cycle's computation alone. Everything discrete (states, latched faults, requests and their edges,
gating counters, timers, the line, refusals) evolves in each engine on its own over the whole run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.compiled import CompiledEngine
from controller.core import ControllerCore
from controller.engine import PythonEngine, make_engine
from controller.record import CycleRecord
from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.run import effective_configs
from plant_emulator.engine import make_engine as make_plant

# A pose sigma (m, rad) beyond this is a filter that has diverged: its covariance grows without bound and the two
# engines' roundings with it, so such cycles' sigmas are not compared (the reference diverged so after a
# controller restart mid-move and after stuck encoders faulted it, until issue 15; none does now).
SIGMA_DIVERGED = 10.0


def continuous_state(core: ControllerCore) -> dict[str, Any]:
    """The reference's continuous state, as CompiledEngine.core.set_continuous takes it."""
    est, obs = core.est, core.obs
    d: dict[str, Any] = {
        "obs_q": obs.q, "obs_qd": obs.qd, "obs_qdd": obs.qdd, "obs_a_d": obs.a_d, "obs_tau": obs.tau_hat,
        "limiter_prev": core.limiter.prev, "q_des": core.q_des,
        "qs_prev": core._qs_prev if core._qs_prev is not None else np.zeros(6), "qs_rate": core._qs_rate,
    }  # fmt: skip
    if est is not None:
        d |= {"x": est.kf.x, "P": est.kf.P, "usnd_hist": list(est._usnd_hist)}
    return d


@dataclass
class Comparison:
    scenario: str
    cycles: int = 0
    max_cmd_diff: float = 0.0  # percent
    max_torque_diff: float = 0.0  # N m
    max_x_e_diff: float = 0.0  # m
    max_sigma_rel: float = 0.0  # relative difference of the posterior sigmas
    mismatches: list[str] = field(default_factory=list)  # discrete differences, with the cycle
    states: set[int] = field(default_factory=set)
    faults: int = 0  # every fault bit latched during the run
    diverged: bool = (
        False  # the reference's filter diverged (sigmas beyond SIGMA_DIVERGED): not compared there
    )


def _compare(k: int, a: CycleRecord, b: CycleRecord, out: Comparison) -> None:
    for name in ("state", "faults", "active", "estimator", "law", "sensing", "move_id", "move_active",
                 "rejected", "refused"):  # fmt: skip
        va, vb = getattr(a, name), getattr(b, name)
        if va != vb and len(out.mismatches) < 10:
            out.mismatches.append(f"cycle {k} t={a.t:.3f}: {name} {va!r} (python) vs {vb!r} (compiled)")
    out.max_cmd_diff = max(out.max_cmd_diff, float(np.max(np.abs(a.cmd - b.cmd))))
    out.max_torque_diff = max(out.max_torque_diff, float(np.max(np.abs(a.torque - b.torque))))
    out.max_x_e_diff = max(out.max_x_e_diff, float(np.max(np.abs(a.x_e - b.x_e))))
    if np.any(a.est_sigma >= SIGMA_DIVERGED):  # the whole covariance is then beyond comparison
        out.diverged = True
    elif a.est_sigma.all():
        rel = np.abs(a.est_sigma - b.est_sigma) / a.est_sigma
        out.max_sigma_rel = max(out.max_sigma_rel, float(rel.max()))
    out.states.add(a.state)
    out.faults |= a.faults


def _pair(cfg: Any) -> tuple[PythonEngine, CompiledEngine]:
    a = make_engine(cfg.model_copy(update={"engine": "python"}))
    b = make_engine(cfg.model_copy(update={"engine": "compiled"}))
    assert isinstance(a, PythonEngine) and isinstance(b, CompiledEngine)
    return a, b


def run_pair(name: str, tmp: Path, duration: float | None = None,
             on_cycle: Callable[[int, bytes], None] | None = None) -> Comparison:  # fmt: skip
    """Run scenario `name` (lockstep) with both engines on its frame stream; the comparison of every cycle."""
    shipped = scenario_dir() / name
    scn = load_scenario(shipped if shipped.exists() else name).model_copy(update={"security": False})
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp, "virtual:unused")
    plant_cfg = plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None})})
    plant = make_plant(plant_cfg, secure=False)  # (the plant's engine from its config: compiled by default)
    dt = plant_cfg.dt
    a, b = _pair(ctrl_cfg)
    events = sorted(scn.events, key=lambda e: e.t)
    out = Comparison(scn.name)
    plant_alive = True
    for k in range(round((duration or scn.duration) / dt)):
        now = k * dt
        while events and events[0].t <= now + 1e-9:
            kind = events.pop(0).kind
            if kind == "kill_controller":
                return out  # nothing runs the valves any more: the controllers' part is over
            if kind == "restart_controller":
                a, b = _pair(ctrl_cfg)  # a new daemon: READY, fresh codec and filter
            if kind == "kill_plant":
                plant_alive = False
        # the plant's frames with the scenario's wire corruption; after a plant kill nothing (the daemon's
        # fallback cycles: the inputs time out)
        blob = plant.sample(lockstep=True) if plant_alive else b""
        if on_cycle is not None:
            on_cycle(k, blob)
        b.core.set_continuous(continuous_state(a.core))
        sent_a, sent_b = a.step(blob, now), b.step(blob, now)
        _compare(k, a.record, b.record, out)
        if len(sent_a) != len(sent_b) and len(out.mismatches) < 10:
            out.mismatches.append(
                f"cycle {k}: {len(sent_a) // 24} frames sent (python) vs {len(sent_b) // 24}"
            )
        out.cycles += 1
        if plant_alive:
            plant.receive(sent_a)
            plant.advance()
    return out
