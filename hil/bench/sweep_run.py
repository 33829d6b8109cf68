"""Running a sweep's samples: one sample is one deterministic lockstep run in one process, judged as
`hil bench run` judges it; many run on a local process pool or on a Dask `distributed` cluster.

A sample travels as (index, the scenario's JSON form), so a Dask worker needs only the installed package,
not the sweep file. What comes back is one row: the parameters, the metrics, the verdict and its reason. A
sample that raises, or whose process dies, is a row too (ERROR and why), never a crashed sweep.

Each row is appended to `rows.jsonl` in the output folder as it arrives, so an interrupted sweep loses
nothing and `--resume` runs only the samples not there yet.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from hil.bench.sweep import Sweep

Row = dict[str, Any]
Task = tuple[int, dict[str, Any]]  # (sample index, the sample's scenario, JSON form)
# the valves' chatter over the hold (hil.bench.chatter): the worst valve's, a scalar a sweep can rank
METRICS = ("max_error_mm", "steady_state_mm", "settling_s", "error_at_start_mm", "peak_heave_mm",
           "peak_pitch_mrad", "peak_roll_mrad", "pitch_est_error_mrad", "valve_hf_rms_max_pct",
           "valve_chatter_max_hz")  # fmt: skip
PITCH = 4  # est_delta = (x, y, z, roll, pitch, yaw) of the vehicle about its reference (controller.estimator)
JOURNAL = "rows.jsonl"


def lockstep(scn: Any) -> tuple[dict[str, Any], dict[str, Any], Any, Any]:
    """The closed loop of `scn` on the plant's and the controller's engine APIs (compiled by default, as
    their configs say), frame for frame as hil.bench.inprocess.run_inprocess and the two-process lockstep
    bench exchange them: (truth columns, plant meta, controller record, controller engine)."""
    from controller.engine import make_engine as make_controller
    from controller.record import CycleLog
    from hil.bench.run import effective_configs
    from hil.bench.verdict import ControllerRecord
    from plant_emulator.engine import make_engine as make_plant

    plant_cfg, ctrl_cfg = effective_configs(scn, Path("."), "none (in process)")
    plant_cfg = plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None})})
    plant, ctrl = make_plant(plant_cfg, secure=False), make_controller(ctrl_cfg)
    log = CycleLog()
    dt = plant_cfg.dt
    sample, receive, advance, step = plant.sample, plant.receive, plant.advance, ctrl.step
    record_raw, append = ctrl.record_raw, log.append_raw
    for k in range(round(scn.duration / dt)):
        receive(step(sample(True), k * dt))
        append(record_raw(0), 0.0, ctrl.refused)
        advance()
    return plant.truth.columns(), plant.meta(), ControllerRecord(log.columns(), log.refusals), ctrl


def pitch_estimate_error(truth: dict[str, Any], rec: Any, t_from: float) -> float:
    """max |pitch estimate - true pitch| (mrad) over the controller's cycles from `t_from` on; NaN when the
    controller ran no estimator (its sigmas are all zero: ideal or fixed-base sensing)."""
    c = rec.cols
    if not len(rec):
        return float("nan")
    use = (c["t"] >= t_from - 1e-9) & np.any(c["est_sigma"] != 0.0, axis=1)
    if not np.any(use):
        return float("nan")
    true = np.interp(c["t"][use], truth["t"], truth["rpy"][:, 1])
    return float(np.abs(c["est_delta"][use, PITCH] - true).max() * 1e3)


def run_sample(index: int, data: dict[str, Any]) -> Row:
    """One sample, judged; never raises (an exception is the row's ERROR and its reason)."""
    from hil.bench.run import judge_run
    from hil.bench.verdict import EXIT_FAIL, RunResult, outcome_of, reference
    from hil.config.base import parse_config
    from hil.config.scenario import ScenarioConfig

    t0, c0 = time.perf_counter(), time.thread_time()
    row: Row = {"index": index, **{m: float("nan") for m in METRICS}, "settled": False}
    try:
        scn = parse_config(ScenarioConfig, data, f"sample {index}")
        truth, meta, rec, ctrl = lockstep(scn)
        final = rec.final_state
        ref = reference(scn, scn.plant, np.array(meta["shoulder_V"]))
        r = RunResult(scn.name, Path("."), EXIT_FAIL, False)
        judge_run(scn, r, truth, ref, rec, final, int(ctrl.rejected_total))
        r.passed = not r.failures
        o = outcome_of(r)
        if r.metrics is not None:
            row |= {k: v for k, v in r.metrics.as_dict().items() if k in row}
            rms, hz = r.metrics.valve_hf_rms_pct, r.metrics.valve_chatter_hz
            if rms is not None and hz is not None:  # None: no hold after the move in this run
                row |= {"valve_hf_rms_max_pct": max(rms), "valve_chatter_max_hz": max(hz)}
        at = scn.move.at if scn.move is not None else scn.enable.at
        row |= {"pitch_est_error_mrad": pitch_estimate_error(truth, rec, at), "verdict": o.kind,
                "reason": o.reason, "final_state": final or ""}  # fmt: skip
    except Exception as exc:  # a sample that cannot run is a row with its reason, not a crashed sweep
        row |= {
            "verdict": "ERROR",
            "reason": f"{type(exc).__name__}: {exc}".splitlines()[0],
            "final_state": "",
        }
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.thread_time() - c0  # its own CPU time: what it costs on a quiet machine
    return row


def crashed(index: int, why: str) -> Row:
    return {"index": index, **{m: float("nan") for m in METRICS}, "settled": False, "verdict": "ERROR",
            "reason": why, "final_state": "", "wall_s": float("nan"), "cpu_s": float("nan")}  # fmt: skip


def tasks(sweep: Sweep, indices: Iterable[int]) -> Iterator[tuple[Task, dict[str, Any]]]:
    """((index, scenario JSON), parameter values) of each sample, built here (the client)."""
    for i in indices:
        s = sweep.sample(i)
        yield (i, sweep.scenario(s).model_dump(mode="json")), s.values


SampleFn = Callable[[int, dict[str, Any]], Row]


def run_local(
    todo: list[Task], workers: int, on_row: Callable[[Row], None], fn: SampleFn = run_sample
) -> None:
    """A process pool of `workers` (`fn` runs a sample: a module-level function, for the pool). A worker
    that dies (a crash in an engine) breaks the pool: its samples in flight are then rerun one by one in a
    pool of their own, and the one that kills it again is a row 'ERROR the sample's process died'."""
    if workers <= 1 and fn is run_sample:
        for i, data in todo:
            on_row(run_sample(i, data))
        return
    suspects = _pool(todo, max(workers, 1), on_row, fn)
    for task in suspects:
        if _pool([task], 1, on_row, fn):
            on_row(crashed(task[0], "the sample's process died (a crash in an engine; rerun it with --only)"))


def _pool(todo: list[Task], workers: int, on_row: Callable[[Row], None], fn: SampleFn) -> list[Task]:
    """Run `todo`; the tasks lost to a broken pool (returned), after the pool is rebuilt for the rest."""
    lost: list[Task] = []
    pending = list(todo)
    while pending:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as ex:
            futs: dict[Future[Row], Task] = {}
            queue = iter(pending)
            pending = []
            broken = False
            for t in _take(queue, 2 * workers):
                futs[ex.submit(fn, *t)] = t
            while futs:
                done, _ = wait(futs, return_when="FIRST_COMPLETED")
                for f in done:
                    t = futs.pop(f)
                    try:
                        on_row(f.result())
                    except BrokenProcessPool:
                        lost.append(t)
                        broken = True
                if broken:
                    lost += list(futs.values())
                    pending = list(queue)
                    break
                for t in _take(queue, len(done)):
                    futs[ex.submit(fn, *t)] = t
    return lost


def _take(it: Iterator[Task], n: int) -> list[Task]:
    out = []
    for _ in range(n):
        try:
            out.append(next(it))
        except StopIteration:
            break
    return out


def run_dask(todo: list[Task], scheduler: str, on_row: Callable[[Row], None]) -> None:
    """The same samples on a Dask `distributed` cluster; a sample that fails there (its worker killed
    repeatedly: distributed's KilledWorker) is a row with that reason."""
    from distributed import Client, as_completed

    from hil.config.base import ConfigError

    try:
        client = Client(scheduler, timeout="30s")  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect: {exc}".splitlines()[0]) from None
    with client:
        futs = {client.submit(run_sample, i, d, pure=False, key=f"hil-sweep-sample-{i}-{time.time_ns()}"): i
                for i, d in todo}  # fmt: skip
        for f in as_completed(futs):  # type: ignore[no-untyped-call]
            try:
                on_row(f.result())
            except Exception as exc:
                on_row(crashed(futs[f], f"{type(exc).__name__} on the cluster: {exc}".splitlines()[0]))


def read_journal(out: Path) -> dict[int, Row]:
    """The rows already in `out` (a torn last line, from an interrupted sweep, is left out)."""
    rows: dict[int, Row] = {}
    p = out / JOURNAL
    if p.exists():
        for line in p.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            rows[int(r["index"])] = r
    return rows


def row_json(r: Row) -> str:
    """One journal line; NaN as null (JSON has no NaN)."""
    return json.dumps({k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()})
