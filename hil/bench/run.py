"""Run one bench scenario: the emulator and the controller as separate processes on one bus.

`run_scenario` writes the run's effective configurations and a fresh key file into its results folder,
starts the CAN logger (python-can's BLF writer) and a progress listener on the bus, starts hil-controller
and hil-plant, waits for the plant to finish the scenario, stops the controller with SIGTERM, and judges
the plant's ground truth against the scenario's expectations. The results folder then holds: plant.toml,
controller.toml, keys.toml (mode 600), can.blf, truth.npz, controller.npz, *.log, metrics.json, run.png.
Unless the scenario or `--bus` names one, each run takes a udp_multicast address of its own
(hil.bench.busaddr); the verdict's classes and reasons are hil.bench.verdict's.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.bench import launch
from hil.bench.busaddr import own_udp_bus
from hil.bench.buslog import BusTap
from hil.bench.events import EventRunner, judge_outcome
from hil.bench.metrics import compute
from hil.bench.tomlio import write_config
from hil.bench.verdict import (
    EXIT_CONFIG,
    EXIT_FAIL,
    EXIT_INFRA,
    EXIT_PASS,
    STATES,
    ControllerRecord,
    Outcome,
    RunResult,
    classify,
    judge,
    outcome_of,
    reference,
    write_metrics,
)
from hil.bus import open_bus
from hil.codec import Codec, Frame
from hil.config.common import BusEdge, ZenohConfig
from hil.config.controller import ControllerConfig
from hil.config.plant import BENCH_FRAMES, OperatorEvent, PlantConfig
from hil.config.scenario import ScenarioConfig
from hil.contract import default_contract
from hil.secoc import generate_keys

__all__ = ["EXIT_CONFIG", "EXIT_FAIL", "EXIT_INFRA", "EXIT_PASS", "STATES", "RunResult", "judge", "reference",
           "run_many", "run_scenario"]  # fmt: skip


def effective_configs(scn: ScenarioConfig, out: Path, bus: str) -> tuple[PlantConfig, ControllerConfig]:
    """The plant's and the controller's configurations for this run (scripted operator, paths, keys)."""
    ev = operator_events(scn)
    sec: dict[str, Any] = {"mode": "off"}
    if scn.security:
        keys = generate_keys(out / "keys.toml", [n for n, i in default_contract().info.items() if i.secured])
        sec = {"mode": "secoc", "key_file": str(keys), "state_dir": str(out / "state")}
    p = scn.plant.model_dump()
    p.update(
        bus=bus,
        operator={"events": [e.model_dump() for e in sorted(ev, key=lambda e: e.t)], "heartbeat": True},
        faults=[f.model_dump() for f in (*scn.plant.faults, *scn.faults)],
        truth={"path": str(out / "truth.npz"), "zenoh": scn.plant.truth.zenoh},
        security=sec,
    )
    p["clock"].update(mode=scn.clock, duration=scn.duration)
    if "bench_frames" not in scn.plant.sensors.model_fields_set:
        p["sensors"]["bench_frames"] = bench_frames_read(ev)
    c = scn.controller.model_dump()
    c["daemon"].update(bus=bus, record=str(out / "controller.npz"))
    c["cycle"]["clock"] = scn.clock
    c["security"] = sec
    c["telemetry"]["enabled"] = scn.telemetry
    return PlantConfig.model_validate(p), ControllerConfig.model_validate(c)


def with_bus_edge(scn: ScenarioConfig, edge: BusEdge) -> ScenarioConfig:
    """The scenario with both nodes' `bus_edge` set (the bench's tap follows the plant's). Copies, so that the
    fields the scenario left out stay unset (a dump and validate would set them all: `bench_frames` then)."""
    daemon = scn.controller.daemon.model_copy(update={"bus_edge": edge})
    return scn.model_copy(update={"plant": scn.plant.model_copy(update={"bus_edge": edge}),
                                  "controller": scn.controller.model_copy(update={"daemon": daemon})})  # fmt: skip


def operator_events(scn: ScenarioConfig) -> list[OperatorEvent]:
    """The scripted operator of a run: the scenario's enable and move, then its own events."""
    ev = [OperatorEvent(t=0.0, enable=False, law=scn.enable.law, sensing=scn.enable.sensing),
          OperatorEvent(t=scn.enable.at, enable=True)]  # fmt: skip
    if scn.move is not None:
        ev.append(OperatorEvent(t=scn.move.at, move_id=scn.move.id))
    ev += list(scn.plant.operator.events) if scn.plant.operator else []
    return ev


def bench_frames_read(events: list[OperatorEvent]) -> list[str]:
    """The bench-only truth frames the controller can read in this run: those of every sensing mode the
    scripted operator selects (controller.sensing.REQUIRED_INPUTS). The plant sends only these: the six of
    them are most of a step's frames, and each frame costs every process on the bus its receive."""
    from controller.sensing import REQUIRED_INPUTS, Sensing

    modes = {Sensing[e.sensing] for e in events if e.sensing is not None}
    return [n for n in BENCH_FRAMES if any(n in REQUIRED_INPUTS[m] for m in modes)]


class Progress(can.Listener):
    """Counts every frame on the bus, the plant's steps (BENCH_SYNC frames in lockstep, JOINT_ENCODERS in
    real time) and the controller's state."""

    def __init__(self, clock: str) -> None:
        self.codec = Codec(None)
        self.frames = 0
        self.step = 0
        self.tick_id = (
            default_contract().info["BENCH_SYNC" if clock == "lockstep" else "JOINT_ENCODERS"].frame_id
        )
        self.status_id = default_contract().info["CTRL_STATUS"].frame_id
        self.ctrl_state: str | None = None

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.arbitration_id == self.tick_id:
            self.step += 1
        elif msg.arbitration_id == self.status_id:
            f = self.codec.decode(msg)
            if isinstance(f, Frame):
                self.ctrl_state = STATES[int(f.values["STATE"])]


def _unset(z: ZenohConfig) -> bool:
    return not (z.listen or z.connect or z.config_file or z.multicast_scouting)


def _telemetry_endpoint(plant: PlantConfig, ctrl: ControllerConfig) -> tuple[PlantConfig, ControllerConfig]:
    """A run with telemetry and no Zenoh endpoints of its own: the daemon's default endpoint if it is
    free, else a free loopback port (a daemon or another bench already has it: two runs no longer clash),
    and the plant's truth publisher connects there (run_scenario prints it for `hil telemetry echo`)."""
    from hil.telemetry.session import DAEMON_ENDPOINT  # (zenoh itself only for runs with telemetry)

    tz = ctrl.telemetry.zenoh
    if not ctrl.telemetry.enabled or not _unset(tz):
        return plant, ctrl
    host, port = DAEMON_ENDPOINT.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as sk:
        try:
            sk.bind((host, int(port)))
        except OSError:
            sk.bind((host, 0))
        endpoint = f"tcp/{host}:{sk.getsockname()[1]}"
    ctrl = ctrl.model_copy(update={"telemetry": ctrl.telemetry.model_copy(
        update={"zenoh": tz.model_copy(update={"listen": (endpoint,)})})})  # fmt: skip
    if plant.truth.zenoh and _unset(plant.telemetry.zenoh):
        pz = plant.telemetry.zenoh.model_copy(update={"connect": (endpoint,)})
        plant = plant.model_copy(update={"telemetry": plant.telemetry.model_copy(update={"zenoh": pz})})
    return plant, ctrl


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def run_scenario(
    scn: ScenarioConfig, out: Path, bus: str | None = None, progress: bool = True, plots: bool = True
) -> RunResult:
    out.mkdir(parents=True, exist_ok=True)
    bus_spec = run_bus(scn, bus)
    if progress:
        print(f"{scn.name}: bus {bus_spec}", file=sys.stderr)
    plant_cfg, ctrl_cfg = effective_configs(scn, out, bus_spec)
    plant_cfg, ctrl_cfg = _telemetry_endpoint(plant_cfg, ctrl_cfg)
    if progress and ctrl_cfg.telemetry.enabled and ctrl_cfg.telemetry.zenoh.listen:
        ep, vehicle = ctrl_cfg.telemetry.zenoh.listen[0], ctrl_cfg.telemetry.vehicle
        print(f"telemetry: hil telemetry echo --connect {ep} --vehicle {vehicle}", file=sys.stderr)
    write_config(plant_cfg, out / "plant.toml")
    write_config(ctrl_cfg, out / "controller.toml")
    (out / "scenario.json").write_text(scn.model_dump_json(indent=2))
    t_wall = time.monotonic()
    listener = Progress(scn.clock)
    # the tap reads as the plant does, on a receive thread of its own: its Python thread may wait for the GIL
    # behind the other run's figures for longer than the socket's queue lasts at 6x real time
    logbus = open_bus(bus_spec, edge=plant_cfg.bus_edge, reader=True)
    writer = can.Logger(str(out / "can.blf"))
    logs = {n: out / f"{n}.log" for n in ("controller", "plant")}
    for path in logs.values():
        path.write_text("")
    events = EventRunner(scn, plant_cfg.dt, lambda: launch.start(
        "controller.daemon", ["--config", str(out / "controller.toml")], logs["controller"]))  # fmt: skip
    tap = BusTap(logbus, [writer, listener, events.tap])
    ctrl = events.start_controller()
    plant = launch.start(
        "plant_emulator.process", ["run", "--config", str(out / "plant.toml")], logs["plant"]
    )
    events.plant = plant
    steps = round(scn.duration / plant_cfg.dt)
    bar = _progress_bar(scn.name, steps) if progress else None
    deadline = time.monotonic() + plant_cfg.clock.start_timeout + 60.0 + scn.duration * 200.0
    infra: list[str] = []
    try:
        while plant.poll() is None:
            ctrl = events.poll(listener.step)
            if ctrl.poll() is not None and not infra and not events.controller_down:
                infra.append(
                    f"controller exited early with {ctrl.returncode}:\n{_tail(out / 'controller.log')}"
                )
                plant.send_signal(signal.SIGTERM)
            if time.monotonic() > deadline:
                infra.append("the run did not finish in time")
                plant.send_signal(signal.SIGTERM)
            if bar is not None:
                bar.update(min(listener.step, steps) - bar.n)
            time.sleep(0.05)  # polling the progress counter, not synchronising anything
        plant.wait(30)
        if events.plant_killed:
            events.after_plant_death()
        elif plant.returncode != 0:
            infra.append(f"plant exited with {plant.returncode}:\n{_tail(out / 'plant.log')}")
    finally:
        if ctrl.poll() is None:
            ctrl.send_signal(signal.SIGTERM)
            try:
                ctrl.wait(20)
            except subprocess.TimeoutExpired:
                ctrl.kill()
                infra.append("controller did not stop on SIGTERM")
        for p in (plant, ctrl):
            if p.poll() is None:
                p.kill()
        tap.stop()
        logbus.shutdown()
        if tap.error is not None:
            infra.append(f"the bench's bus tap failed: {tap.error!r}")
        if bar is not None:
            bar.update(min(listener.step, steps) - bar.n)
            bar.close()
    res = _evaluate(scn, out, plant_cfg, listener, infra, time.monotonic() - t_wall, plots, events)
    res.info["bus"] = bus_spec
    write_metrics(res, scn)
    return res


def run_bus(scn: ScenarioConfig, bus: str | None) -> str:
    """The bus of a run: `--bus`, else the scenario's explicit `bus`, else an address of its own."""
    if bus:
        return bus
    return scn.bus if "bus" in scn.model_fields_set else own_udp_bus()


def _progress_bar(name: str, total: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit="step", leave=False, file=sys.stderr, dynamic_ncols=True)


def _evaluate(scn: ScenarioConfig, out: Path, plant_cfg: PlantConfig, listener: Progress, infra: list[str],
              wall: float, plots: bool, events: EventRunner | None = None) -> RunResult:  # fmt: skip
    from plant_emulator.truth import load_truth

    res = RunResult(scn.name, out, EXIT_INFRA, False, list(infra))
    rec = ControllerRecord.load(out / "controller.npz")
    if events is not None and events.plant_killed:  # no ground truth: judged from the controller alone
        return _evaluate_plant_killed(scn, res, events, listener, rec, wall)
    if not (out / "truth.npz").exists():
        res.failures.append("no ground truth was written")
        return res
    cols, meta = load_truth(out / "truth.npz")
    final = rec.final_state if rec is not None else listener.ctrl_state
    rejected = rec.rejected if rec is not None else 0
    res.info = run_info(rec, meta, wall, scn.duration) | {
        "final_state": final,
        "frames_logged": listener.frames,
    }
    if events is not None and events.fired:
        res.info |= events.info()
    if scn.clock == "lockstep" and listener.step < res.info["plant_steps"]:  # BENCH_SYNC is never faulted
        lost = (f"the bench's CAN log lost frames: {listener.step} of the plant's {res.info['plant_steps']} "
                "BENCH_SYNC frames (its tap's receive queue overflowed)")  # fmt: skip
        infra.append(lost)  # an infrastructure failure: the run is ERROR, below
        res.failures.append(lost)
    ref = reference(scn, plant_cfg, np.array(meta["shoulder_V"]))
    judged = judge_run(scn, res, cols, ref, rec, final, rejected)
    if judged:
        res.failures += judge_outcome(scn, cols, rec.cols.get("state") if rec else None,
                                      rec.cols.get("faults") if rec else None, events.tap if events else None, events)  # fmt: skip
    res.passed = not res.failures
    res.rc = EXIT_INFRA if infra else (EXIT_PASS if res.passed else EXIT_FAIL)
    if infra:
        res.outcome = None  # ERROR with the first infrastructure failure (verdict.outcome_of)
    if plots and ref is not None:
        from hil.bench.figures import run_figure

        run_figure(cols, ref, scn.name, out / "run.png", rec.cols if rec is not None else {})
    return res


def judge_run(scn: ScenarioConfig, res: RunResult, cols: dict[str, np.ndarray], ref: Any,
              rec: ControllerRecord | None, final: str | None, rejected: int) -> bool:  # fmt: skip
    """Metrics, class and spec failures into `res`; False when the run is FAULT or REFUSED (not judged as
    a move: its one failure is its class and reason)."""
    res.metrics = compute(cols, ref, band=scn.expect.band_mm * 1e-3) if ref is not None else None
    special = classify(scn, rec)
    if special is not None:
        res.outcome, res.metrics_note = special
        res.failures.append(str(res.outcome))
        return False
    res.failures += judge(scn, res.metrics, final, rejected)
    return True


def run_info(
    rec: ControllerRecord | None, meta: dict[str, Any], wall: float, duration: float
) -> dict[str, Any]:
    """The run's counts for metrics.json, each named for what it counts."""
    cu = rec.cols.get("compute_us") if rec is not None else None
    return {
        "controller_rejected_frames": rec.rejected if rec is not None else 0,
        "controller_cycles": len(rec) if rec is not None else 0,
        "controller_compute_us": (
            {"p50": float(np.percentile(cu, 50)), "p99": float(np.percentile(cu, 99)), "max": float(cu.max())}
            if cu is not None and len(cu) and float(cu.max()) > 0.0
            else {}
        ),
        "plant_steps": int(meta.get("steps", 0)),
        "lockstep_timeout_steps": int(meta.get("lockstep_timeouts", 0)),
        "plant_overrun_steps": int(meta.get("overruns", 0)),
        "plant_rejected_frames": meta.get("codec_rejected", {}),
        "wall_s": wall,
        "realtime_factor": (duration / wall) if wall > 0 else 0.0,
    } | ({"plant_frames_sent": int(meta["frames_sent"])} if "frames_sent" in meta else {})


def _evaluate_plant_killed(scn: ScenarioConfig, res: RunResult, events: EventRunner, listener: Progress,
                           rec: ControllerRecord | None, wall: float) -> RunResult:  # fmt: skip
    final = rec.final_state if rec is not None else listener.ctrl_state
    e = scn.expect
    if e.final_state is not None and final != e.final_state:
        res.failures.append(f"controller ended {final}, expected {e.final_state}")
    res.failures += judge_outcome(scn, None, rec.cols.get("state") if rec else None,
                                  rec.cols.get("faults") if rec else None, events.tap, events)  # fmt: skip
    res.passed = not res.failures
    res.rc = EXIT_INFRA if res.failures and rec is None else (EXIT_PASS if res.passed else EXIT_FAIL)
    res.info = {"final_state": final, "frames_logged": listener.frames, "wall_s": wall} | events.info()
    res.info |= events.neutral_after_plant_death()
    return res


def _expected_cost(scn: ScenarioConfig) -> float:
    """A run's relative cost: its plant time x the frames of a step (encoders, BENCH_SYNC, the command, the
    truth frames sent)."""
    sensors = scn.plant.sensors
    if "bench_frames" in sensors.model_fields_set:
        truth = len(sensors.bench_selection())
    else:
        truth = len(bench_frames_read(operator_events(scn)))
    return scn.duration * (3 + truth)


def run_many(
    items: list[tuple[ScenarioConfig, Path, str | None]], jobs: int, plots: bool = True
) -> list[RunResult]:
    """Run scenarios `jobs` at a time (each on its own bus), the longest first (plant time x frames a step:
    the suite's last run then is a short one, not a long one alone on an idle core); results in list order."""
    results: list[RunResult | None] = [None] * len(items)
    lock = threading.Lock()
    todo = sorted(enumerate(items), key=lambda it: -_expected_cost(it[1][0]))

    def worker() -> None:
        while True:
            with lock:
                if not todo:
                    return
                i, (scn, out, bus) = todo.pop(0)
            try:
                r = run_scenario(scn, out, bus, progress=False, plots=plots)
            except Exception as exc:  # a bench bug: this run is an ERROR with the reason, the others go on
                traceback.print_exc()
                r = RunResult(scn.name, out, EXIT_INFRA, False, [f"bench error: {type(exc).__name__}: {exc}"])
                r.outcome = Outcome("ERROR", f"bench error: {type(exc).__name__}: {exc}")
            results[i] = r
            o, m = outcome_of(r), r.metrics
            figs = (f" max {m.max_error_mm:.1f} mm, ss {m.steady_state_mm:.1f} mm, settle {m.settling_s:.2f} s, "
                    f"peak roll {m.peak_roll_mrad:.1f} mrad" if m and not r.metrics_note else "")  # fmt: skip
            why = f" {o.reason}" if o.kind != "PASS" and o.reason else ""
            print(f"  {o.kind:7} {scn.name:<26}{figs}{why}  ({r.info.get('wall_s', 0):.1f} s, {r.info.get('bus', bus)})",
                  file=sys.stderr, flush=True)  # fmt: skip

    threads = [threading.Thread(target=worker) for _ in range(max(1, jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return [r for r in results if r is not None]
