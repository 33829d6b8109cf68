"""The lockstep closed loop in one process: the plant core and the controller core joined through their
codecs, frame for frame as the two processes exchange them over the bus (sample -> decode -> cycle ->
encode -> plant). Fast enough for tests and tuning; the bench proper runs two processes on a real bus.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller.core import CycleOutput
from controller.engine import ControllerEngine
from controller.engine import make_engine as make_controller_engine
from controller.record import CycleLog, CycleRecord
from hil.bench.metrics import Metrics
from hil.bench.verdict import EXIT_FAIL, EXIT_PASS, ControllerRecord, Outcome, RunResult, outcome_of
from hil.codec import Codec, Frame, Rejection
from hil.config.controller import ControllerConfig
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig
from plant_emulator.core import PlantCore
from plant_emulator.engine import CONSUMES, PLANT_NODES, PlantEngine
from plant_emulator.engine import make_engine as make_plant_engine

Array = NDArray[np.float64]


Driver = Literal["auto", "python", "compiled"]


def _ports(plant: PlantEngine, ctrl: ControllerEngine) -> tuple[object, object] | None:
    """Both engines' ports for the compiled driver, or None when either engine is the Python one."""
    plant_port = getattr(plant, "lockstep_port", None)
    ctrl_port = getattr(ctrl, "lockstep_port", None)
    if plant_port is None or ctrl_port is None:
        return None
    return plant_port(), ctrl_port()


@dataclass
class InprocessResult:
    truth: dict[str, Array]
    records: list[dict[str, Any]] = field(default_factory=list)
    plant: PlantEngine | None = None
    controller: ControllerEngine | None = None
    stepping_s: float = 0.0  # wall time of the steps alone (the engines' construction excluded)
    driver: str = "python"  # the loop that ran the steps: "python" (the reference) or "compiled"


def _snapshot(r: CycleRecord) -> dict[str, Any]:
    return {
        k: (v.copy() if isinstance(v, np.ndarray) else v)
        for k, v in ((s, getattr(r, s)) for s in r.__slots__)
    }


class Wire:
    """The Python cores joined through their codecs, frame for frame as between the two processes: for the
    benchmarks that time one side of the reference engines (the harness itself runs the engine API)."""

    def __init__(self, plant: PlantCore) -> None:
        self.plant = plant
        self.pcod = Codec(PLANT_NODES, consume=CONSUMES, require_auth=False)
        self.ccod = Codec("CTRL", require_auth=False)

    def to_controller(self) -> tuple[list[Frame], list[Rejection]]:
        """The frames the plant sends this step, as the controller receives them."""
        frames: list[Frame] = []
        rejections: list[Rejection] = []
        for o in self.plant.sample(lockstep=True):
            item = self.ccod.decode(self.pcod.encode(o.name, o.values))
            if isinstance(item, Frame):
                frames.append(item)
            else:
                rejections.append(item)
        return frames, rejections

    def to_plant(self, cyc: CycleOutput) -> None:
        """The cycle's valve command, and its status frame when due, as the plant receives them."""
        self.plant.receive(self.pcod.decode(self.ccod.encode("VALVE_CMD", cyc.valve)))
        if cyc.status is not None:
            self.plant.receive(self.pcod.decode(self.ccod.encode("CTRL_STATUS", cyc.status)))


def _python_loop(plant: PlantEngine, ctrl: ControllerEngine, steps: int, dt: float,
                 tamper: Callable[[int, bytes], bytes] | None, records: list[dict[str, Any]] | None) -> None:  # fmt: skip
    """The lockstep loop, the reference (native/hil/bench/inprocess.cpp is the same loop compiled)."""
    tx = plant.sample(True)
    for k in range(steps):
        if tamper is not None:
            tx = tamper(k, tx)
        rx = ctrl.step(tx, k * dt)
        if records is not None:
            records.append(_snapshot(ctrl.record))
        if k + 1 < steps:
            tx = plant.cycle(rx, True)  # receive, step to t_k+1, the frames due there
        else:
            plant.receive(rx)
            plant.advance()


def run_inprocess(
    plant_cfg: PlantConfig,
    ctrl_cfg: ControllerConfig,
    duration: float,
    record: bool = False,
    tamper: Callable[[int, bytes], bytes] | None = None,
    log: CycleLog | None = None,
    driver: Driver = "auto",
) -> InprocessResult:
    """Run `duration` seconds of plant time on the engines the configurations name (compiled by default,
    hil.frames blobs between them as on the wire: the plant's frames of step k, the controller's cycle, its
    VALVE_CMD (and CTRL_STATUS) back, the plant's step to k+1). `tamper(step, blob)` may alter what the
    controller gets; `log` gets every cycle's binary record (the daemon's own record, controller.npz: kept by the engine, handed over at the end);
    `record` keeps every cycle's CycleRecord as a dict (slow on the compiled engine: tests only).

    `driver`: "python" runs the loop below, the reference; "compiled" the same loop in C++ over both compiled
    engines (hil._native.lockstep: one call for the run, no bytes objects between the steps); "auto" the
    compiled one when both engines are compiled and nothing per step is asked of Python (no tamper, no record).
    tests/bench/test_inprocess_driver.py holds the two equal."""
    plant = make_plant_engine(plant_cfg, secure=False)
    ctrl = make_controller_engine(ctrl_cfg)
    out = InprocessResult(truth={}, plant=plant, controller=ctrl)
    steps = round(duration / plant_cfg.dt)
    plant.reserve(steps)  # the run's memory made before its steps (stepping_s times the steps alone)
    if log is not None:
        ctrl.start_log(steps)
    ports = _ports(plant, ctrl) if driver != "python" and tamper is None and not record else None
    if driver == "compiled" and ports is None:
        raise ValueError("the compiled driver runs two compiled engines, without tamper or record")
    t0 = time.perf_counter()
    if ports is not None:
        from hil._native import lockstep

        lockstep(*ports, steps, plant_cfg.dt)
        out.driver = "compiled"
    else:
        _python_loop(plant, ctrl, steps, plant_cfg.dt, tamper, out.records if record else None)
    out.stepping_s = time.perf_counter() - t0
    if log is not None:
        log.extend_raw(*ctrl.take_log())
    out.truth = plant.truth.columns()
    return out


@dataclass
class InprocessRun:
    """A scenario judged exactly as `hil bench run` judges it, but run in this process without a bus."""

    name: str
    passed: bool
    failures: list[str]
    metrics: Metrics | None
    final_state: str
    truth: dict[str, Array]
    records: list[dict[str, Any]]
    result: RunResult | None = None
    cycles: dict[str, Array] = field(
        default_factory=dict
    )  # the controller's record (controller.npz columns)  # the verdict as the bench reports it (class, reason, metrics note)

    @property
    def outcome(self) -> Outcome:
        return (
            outcome_of(self.result) if self.result is not None else Outcome("PASS" if self.passed else "FAIL")
        )


def run_scenario_inprocess(scn: ScenarioConfig, out: Path, record: bool = False, write: bool = False,
                           plots: bool = False, driver: Driver = "auto") -> InprocessRun:  # fmt: skip
    """`out` holds the run's key files; with `write` also what `hil bench run` writes there (configs,
    truth.npz, controller.npz, metrics.json, run.png with `plots`). For tests and tuning: fast,
    deterministic, the same cores and codecs as the two-process bench, so the metrics agree with it to the
    bit in lockstep, and the same verdict (hil.bench.verdict)."""
    from controller.safety import State
    from hil.bench.run import effective_configs, judge_run, run_info
    from hil.bench.tomlio import write_config
    from hil.bench.verdict import reference, write_metrics

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    plant_cfg, ctrl_cfg = effective_configs(scn, out, scn.bus)
    log = CycleLog()
    res = run_inprocess(plant_cfg, ctrl_cfg, scn.duration, record=record, log=log, driver=driver)
    assert res.plant is not None and res.controller is not None
    meta = res.plant.meta()
    ref = reference(scn, plant_cfg, np.array(meta["shoulder_V"]))
    final = State(int(res.controller.state)).name
    cycles = log.columns()
    rec = ControllerRecord(cycles, log.refusals)
    r = RunResult(scn.name, out, EXIT_FAIL, False, info={"final_state": final, "bus": "none (in process)"})
    judge_run(scn, r, res.truth, ref, rec, final, res.controller.rejected_total)
    r.passed = not r.failures
    r.rc = EXIT_PASS if r.passed else EXIT_FAIL
    if write:
        r.info |= run_info(rec, meta, time.monotonic() - t0, scn.duration)
        write_config(plant_cfg, out / "plant.toml")
        write_config(ctrl_cfg, out / "controller.toml")
        res.plant.truth.save(out / "truth.npz", meta)
        log.save(out / "controller.npz")
        if plots and ref is not None:
            from hil.bench.figures import run_figure

            run_figure(res.truth, ref, scn.name, out / "run.png", rec.cols)
        write_metrics(r, scn)
    return InprocessRun(scn.name, r.passed, r.failures, r.metrics, final, res.truth, res.records, r, cycles)
