"""The compiled plant engine against the Python reference, closed loop, every step of every scenario.

Both plant engines run side by side in lockstep, each with its own codec (the cantools one for the
reference, the compiled one inside C++), SecOC on as in a bench run. One controller closes the loop on the
reference's frames; the compiled plant receives the very same command frames. Asserted at every step: the
two plants put the same bytes on the wire (every sensor, bench and status frame after quantisation, counter,
CRC and MAC) and accept the same frames; at the end, their ground truths agree to 1e-9 at every step and their
event flags (valves, watchdog, e-stop, authentication, lockstep timeouts) and valve-unit counters are equal.
Since the frames are equal at every step, a controller driven by the compiled plant would have done exactly
the same: this is the closed loop through either engine.

The paper suite's seven cases run whole; the fault scenarios too, their process events played in process
(a killed controller sends nothing more and the plant's steps time out; a restarted one is a new
controller after a gap; a killed plant ends the run). Each fault scenario asserts its fault visibly
happened, so a fault the harness failed to inject cannot pass for equality.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from controller.core import ControllerCore
from hil import frames
from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.run import effective_configs
from hil.codec import Frame, Rejection
from hil.codec_compiled import CompiledCodec
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig
from hil.secoc import TripStore, load_keys
from plant_emulator.engine import PlantEngine, make_engine

PAPER = sorted((scenario_dir() / "paper").glob("*.toml"))
FAULTS = sorted((scenario_dir() / "faults").glob("*.toml"))
FLAGS = ("valves_active", "watchdog", "estop", "auth_fault", "ctrl_state", "lockstep_timeout", "cmd")
RESTART_GAP_STEPS = 300  # plant steps without a controller between a kill and the new process's first frame


@dataclass
class TwinRun:
    plant_cfg: PlantConfig
    truth: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]
    engines: tuple[PlantEngine, PlantEngine]
    duration_steps: int = 0  # the scenario's duration in steps (a killed plant stops before)
    tx: list[bytes] = field(default_factory=list)  # what the plants sent, per step
    rx: list[bytes | None] = field(default_factory=list)  # what they received (None: the step timed out)
    states: list[int] = field(default_factory=list)  # the controller's state, per step it ran


def _engine(cfg: PlantConfig, kind: str, state_dir: Path) -> PlantEngine:
    # each plant keeps its own SecOC trip counters (a second engine on the same file would start a new trip)
    sec = (
        cfg.security.model_copy(update={"state_dir": state_dir})
        if cfg.security.mode == "secoc"
        else cfg.security
    )
    return make_engine(cfg.model_copy(update={"engine": kind, "security": sec}))


def run_twin(scn: ScenarioConfig, tmp: Path) -> TwinRun:
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp, "virtual:unused")
    ref, comp = _engine(plant_cfg, "python", tmp / "py"), _engine(plant_cfg, "compiled", tmp / "c")
    assert (ref.kind, comp.kind) == ("python", "compiled")
    keys = load_keys(plant_cfg.security.key_file) if plant_cfg.security.key_file else {}
    store = TripStore(None)  # the controller's trips, kept across a restart as its state_dir keeps them

    def controller() -> tuple[ControllerCore, CompiledCodec]:
        return ControllerCore(ctrl_cfg), CompiledCodec(
            "CTRL", keys=keys, trip_store=store, require_auth=bool(keys)
        )

    ctrl, ccod = controller()
    dt, steps = plant_cfg.dt, round(scn.duration / plant_cfg.dt)
    ev = {e.kind: round(e.t / dt) for e in scn.events}
    kill = ev.get("kill_controller", ev.get("restart_controller", steps))
    back = ev["restart_controller"] + RESTART_GAP_STEPS if "restart_controller" in ev else steps
    out = TwinRun(plant_cfg, truth=({}, {}), engines=(ref, comp), duration_steps=steps)
    steps = min(steps, ev.get("kill_plant", steps))
    for k in range(steps):
        tx = ref.sample(lockstep=True)
        assert comp.sample(lockstep=True) == tx, f"{scn.name}: the plants' frames differ at step {k}"
        out.tx.append(tx)
        if kill <= k < back:  # no controller: the lockstep runner's wait times out
            ref.lockstep_timeout()
            comp.lockstep_timeout()
            out.rx.append(None)
        else:
            if k == back:
                ctrl, ccod = controller()
            got: list[Frame] = []
            bad: list[Rejection] = []
            for m in frames.unpack(tx):
                item = ccod.decode(m)
                (got if isinstance(item, Frame) else bad).append(item)  # type: ignore[arg-type]
            cyc = ctrl.step(got, k * dt, bad)
            out.states.append(int(ctrl.safety.state))
            msgs = [ccod.encode("VALVE_CMD", cyc.valve)]
            if cyc.status is not None:
                msgs.append(ccod.encode("CTRL_STATUS", cyc.status))
            rx = frames.pack(msgs)
            out.rx.append(rx)
            assert comp.receive(rx) == ref.receive(rx), (
                f"{scn.name}: the plants accept different frames at step {k}"
            )
        ref.advance()
        comp.advance()
    out.truth = (ref.truth.columns(), comp.truth.columns())
    return out


def assert_same_plant(run: TwinRun, name: str) -> None:
    a, b = run.truth
    assert a.keys() == b.keys() and len(a["t"]) == len(b["t"]) > 0
    for k in a:
        d = np.abs(a[k] - b[k])
        assert np.all(d <= 1e-9), (
            f"{name}: truth {k} differs by {d.max():.3g} (first at step {np.argmax(d > 1e-9)})"
        )
    for k in FLAGS:
        assert np.array_equal(a[k], b[k]), f"{name}: {k} differs"
    ref, comp = run.engines
    assert comp.codec_stats() == ref.codec_stats()
    assert comp.auth_state() == ref.auth_state()
    for key in ("steps", "lockstep_timeouts", "valve_rejected", "overruns", "q_m0", "shoulder_V"):
        assert comp.meta()[key] == ref.meta()[key], key


@pytest.mark.slow
@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_case_through_both_plant_engines(path: Path, tmp_path: Path) -> None:
    scn = load_scenario(path)
    run = run_twin(scn, tmp_path)
    assert_same_plant(run, scn.name)
    truth = run.truth[0]
    assert truth["valves_active"][-1] == 1.0, "the case never closed the loop"
    moved = np.linalg.norm(truth["ee"][-1] - truth["ee"][0])
    assert moved > 0.1, f"the arm moved {moved:.3f} m: the move never ran"


def first_difference_without_faults(run: TwinRun, tmp: Path) -> int | None:
    """Replay the run's received frames to a compiled plant without the scenario's [[faults]]: the first
    step at which its frames differ from the run's (None: the faults changed nothing on the wire)."""
    cfg = run.plant_cfg.model_copy(update={"faults": ()})
    clean = _engine(cfg, "compiled", tmp / "clean")
    for k, (tx, rx) in enumerate(zip(run.tx, run.rx, strict=True)):
        if clean.sample(lockstep=True) != tx:
            return k
        if rx is None:
            clean.lockstep_timeout()
        else:
            clean.receive(rx)
        clean.advance()
    return None


# what the scenarios without [[faults]] must visibly do to the plant (the harness cannot skip them and pass)
EVENT_SIGNS = {
    "controller-kill": lambda r: r.truth[0]["watchdog"].max() == 1.0,
    "controller-restart": lambda r: r.truth[0]["watchdog"].max() == 1.0 and r.states[-1] == 1,  # READY
    "estop": lambda r: r.truth[0]["estop"].max() == 1.0,
    "plant-kill": lambda r: 0 < len(r.tx) < r.duration_steps,
}


@pytest.mark.slow
@pytest.mark.parametrize("path", FAULTS, ids=[p.stem for p in FAULTS])
def test_fault_scenario_gives_the_same_events(path: Path, tmp_path: Path) -> None:
    scn = load_scenario(path)
    run = run_twin(scn, tmp_path)
    assert_same_plant(run, scn.name)
    if scn.faults:  # the fault is on the wire from its start, and not before
        dt = run.plant_cfg.dt
        start = min(round(f.start / dt) for f in scn.faults)
        end = max(round((f.start + f.duration) / dt) for f in scn.faults)
        k = first_difference_without_faults(run, tmp_path)
        assert k is not None and start <= k < end, (
            f"{scn.name}: the fault shows at step {k}, not in [{start}, {end})"
        )
    else:
        assert EVENT_SIGNS[scn.name](run), f"{scn.name}: the event left no trace"
