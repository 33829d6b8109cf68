"""Plant benchmark: both plant engines side by side, the lockstep speed and the bus's floor (a script, not a
test: it measures this machine).

    .venv/bin/python benchmarks/plant.py [--out results/bench/plant.json] [--steps 5000] [--repeats 3]
                                         [--process-steps 3000] [--runs 5] [--process-runs 3] [--quick]
                                         [--no-two-process] [--profile F]

Reports, as JSON (--out; the keys the issue names are marked *) and a markdown table on stdout:
* `step_us.{compiled,python}`*: one plant cycle with frames, as a runner calls it (`engine.cycle`: a SecOC
  VALVE_CMD record in, its decode and checks, valve unit, RK4 step, sensors, truth row, the next step's ~9
  frames encoded out), p50/p99 of wall time per call, `--repeats` rounds interleaving the two engines, and
  `.cpu`: the thread's CPU time per call (what preemption on a shared machine does not inflate);
* `codec_us_per_frame.compiled`*: the compiled codec's encode + decode of one frame (hil._native.bench_codec);
* `dynamics_step`: the reference's `PlantDynamics.step` alone;
* `rtf.inprocess`*: plant time / wall time of the in-process lockstep harness's steps (hil.bench.inprocess, the
  engines of the default configuration and the loop that ran them: see `rtf.inprocess_engines`, whose `driver`
  is "compiled" for hil._native.lockstep; `rtf.inprocess_with_startup` counts the engines' construction too),
  the paper's move with ideal sensing; `rtf.inprocess_python_loop`: the same engines under the harness's Python
  loop (the reference driver);
* `rtf.plant_process.{compiled,python}`: `hil-plant run` as a process in lockstep on a private udp_multicast
  group against a minimal responder (one SecOC VALVE_CMD per BENCH_SYNC);
* `rtf.two_process`*: plant and controller processes in lockstep over udp_multicast on the compiled edge
  (hil.udp_edge, the default; `rtf.two_process_python_edge`: the same on python-can's bus) (`hil bench run` of the
  paper's jt-ideal case: benchmarks/hil_loop.py's measurement), with the engines it ran;
  `rtf.two_process_kalman`: the same for the Kalman case (6-jt-limited-kalman: the real sensor frames
  only, the deployable sensing, fewer frames a step than jt-ideal's bench-only truth);
* `floor.bus_roundtrip_us`*: a frame to another process and back on udp_multicast, p50/p99, on the edge the
  two-process runs used (`floor.bus_edge`; both edges in `floor.bus_roundtrip_by_edge`);
  `floor.frame_cpu_us`: its CPU per frame, a send to three sockets on the group and a queued receive;
  `rtf.two_process_bound`: the two-process lockstep's factor from those costs alone (two_process_bound).
The lockstep factors are medians: `--runs` in-process runs per driver (5), `--process-runs` two-process runs per
case (3), alternating, every run's factor beside the median (`*_runs`); one in-process run steps for ~0.1 s.
Figures depend on the machine and its load: compare runs made on the same machine, back to back.
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
for p in (str(REPO), str(HERE)):
    if p not in sys.path:
        sys.path.append(p)  # appended: PYTHONPATH=DIR benchmarks an older copy of plant_emulator in DIR

from _plant_bus import _stats, _timed, bench_bus_roundtrip, bench_frame_costs, two_process_bound  # noqa: E402
from _report import machine, write  # noqa: E402

from hil import frames  # noqa: E402
from hil.bus import open_bus  # noqa: E402
from hil.codec import Codec, Frame  # noqa: E402
from hil.config.plant import PlantConfig  # noqa: E402
from hil.contract import default_contract  # noqa: E402
from hil.secoc import generate_keys, load_keys  # noqa: E402
from plant_emulator.dynamics import PlantDynamics  # noqa: E402
from plant_emulator.engine import make_engine  # noqa: E402

DT = 0.001
TARGET = {"step_us.compiled.p99": 30.0, "codec_us_per_frame.compiled": 2.0, "rtf.inprocess": 50.0,
          "rtf.two_process": 5.0}  # fmt: skip


def _keys(tmp: Path) -> Path:
    return generate_keys(tmp / "keys.toml", [n for n, i in default_contract().info.items() if i.secured])


def _hold_pct() -> tuple[float, float]:
    """Shoulder and elbow commands that carry the arm's weight at the start pose (percent of rated torque)."""
    from plant_emulator.core import PlantCore

    core = PlantCore(PlantConfig())
    h, g = core.dyn.hyd, core.state.tau
    pct = np.sign(g) * (h.db + np.abs(g) / h.rated * (100.0 - h.db))
    return float(pct[1]), float(pct[2])


HOLD = _hold_pct()


def _command(k: int) -> dict[str, float]:
    """A moving command around the hold: every valve open and changing, so no branch of the plant idles."""
    s = float(np.sin(2 * np.pi * 1.0 * k * DT))
    return {"ACTIVE": 1.0, "VALVE_J1": 2.0 * s, "VALVE_J2": HOLD[0] + 1.0 * s, "VALVE_J3": HOLD[1] - 1.0 * s}


def bench_cycles(steps: int, repeats: int, python_steps: int, tmp: Path) -> dict[str, dict[str, Any]]:
    """`engine.cycle` of both engines, SecOC on (the bench's configuration), interleaved by rounds."""
    keys = _keys(tmp)
    cfg = PlantConfig.model_validate({"security": {"mode": "secoc", "key_file": str(keys)}})
    ns: dict[str, list[int]] = {"compiled": [], "python": []}
    cpu: dict[str, list[int]] = {"compiled": [], "python": []}
    p99s: dict[str, list[float]] = {"compiled": [], "python": []}
    for _ in range(repeats):
        for kind, n in (("compiled", steps), ("python", python_steps)):
            engine = make_engine(cfg.model_copy(update={"engine": kind}))
            ctrl = Codec("CTRL", keys=load_keys(keys))
            warm = 200
            rx = [frames.pack([ctrl.encode("VALVE_CMD", _command(k))]) for k in range(warm + n)]
            engine.sample(lockstep=True)
            for k in range(warm):
                engine.cycle(rx[k], True)
            got = _timed(lambda k, e=engine, rx=rx: e.cycle(rx[k], True), n, warm, cpu[kind])  # type: ignore[misc]
            ns[kind] += got
            p99s[kind].append(_stats(got)["p99"])
    return {kind: _stats(ns[kind]) | {"p99_per_round": p99s[kind], "cpu": _stats(cpu[kind])} for kind in ns}


def bench_codec(n: int) -> dict[str, Any]:
    """The compiled codec alone, encode + decode per frame (secured VALVE_CMD, plain JOINT_ENCODERS)."""
    from hil._native import bench_codec as native_bench
    from hil.codec_compiled import CompiledCodec

    with tempfile.TemporaryDirectory() as tmp:
        keys = load_keys(_keys(Path(tmp)))
    tx, rx = CompiledCodec("CTRL", keys=keys), CompiledCodec("VALVE", keys=keys)
    enc_tx, enc_rx = CompiledCodec("ENC"), CompiledCodec("CTRL")
    secured = _stats(np.array(native_bench(tx._c, rx._c, "VALVE_CMD", _command(0), n)))
    plain = _stats(
        np.array(native_bench(enc_tx._c, enc_rx._c, "JOINT_ENCODERS", {"Q1": 0.1, "Q2": 0.2, "Q3": -0.3}, n))
    )
    return {"compiled": secured["p50"], "secured_valve_cmd_us": secured, "plain_joint_encoders_us": plain,
            "note": "p50 of the secured VALVE_CMD (the dearer frame), hil._native.bench_codec"}  # fmt: skip


def bench_dynamics(n: int) -> dict[str, float]:
    cfg = PlantConfig()
    dyn = PlantDynamics(cfg)
    from plant_emulator.core import initial_joints

    st = dyn.equilibrium(initial_joints(cfg, dyn))
    st.q[2] += 0.010
    dyn.set_locked(st, False)
    demands = [dyn.hyd.demand(np.array([_command(k)[f"VALVE_J{j}"] for j in (1, 2, 3)])) for k in range(500)]
    return _stats(_timed(lambda k: dyn.step(st, demands[k % 500]), n))


def bench_inprocess(tmp: Path, name: str = "3-jt-ideal.toml", driver: str = "auto") -> dict[str, Any]:
    """The in-process lockstep harness as the bench runs it (hil.bench.inprocess.run_inprocess: both engines
    from their default configuration, every cycle's record logged), plant time / wall time."""
    from controller.record import CycleLog
    from hil.bench.cli import load_scenario
    from hil.bench.inprocess import run_inprocess
    from hil.bench.run import effective_configs

    scn = load_scenario(name)
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp / "inprocess", "virtual:unused")
    t0 = time.perf_counter()
    res = run_inprocess(plant_cfg, ctrl_cfg, scn.duration, log=CycleLog(), driver=driver)  # type: ignore[arg-type]
    wall = time.perf_counter() - t0
    assert res.plant is not None and res.controller is not None
    return {"rtf": scn.duration / res.stepping_s, "rtf_with_startup": scn.duration / wall,
            "steps": res.plant.truth.n, "scenario": scn.name,
            "engines": {"plant": res.plant.kind, "controller": res.controller.name, "driver": res.driver}}  # fmt: skip


def bench_plant_process(steps: int, port: int, kind: str, profile: Path | None = None) -> dict[str, Any]:
    """`hil-plant run` (engine `kind`) in lockstep against a responder that only answers BENCH_SYNC."""
    from hil.codec_compiled import CompiledCodec

    spec = f"udp_multicast:239.74.163.250:{port}"
    contract = default_contract()
    with tempfile.TemporaryDirectory() as tmp:
        keys = _keys(Path(tmp))
        cfg = {"engine": kind, "bus": spec, "security": {"mode": "secoc", "key_file": str(keys)},
               "clock": {"mode": "lockstep", "duration": steps * DT, "start_timeout": 120.0}}  # fmt: skip
        (Path(tmp) / "plant.toml").write_text(tomli_w.dumps(cfg))
        codec = CompiledCodec(
            "CTRL", keys=load_keys(keys)
        )  # the responder costs the plant as little as it can
        status = {s.name: 0.0 for s in contract.by_name["CTRL_STATUS"].signals} | {"STATE": 1.0}
        with open_bus(spec, receive=["BENCH_SYNC"]) as bus:
            prof = ["-m", "cProfile", "-o", str(profile.resolve())] if profile is not None else []
            proc = subprocess.Popen(
                [sys.executable, *prof, "-m", "plant_emulator.process", "run", "--config", str(Path(tmp) / "plant.toml")],
                cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            )  # fmt: skip
            assert proc.stderr is not None
            buf = b""
            while b"plant on" not in buf:  # the plant's bus is open (its log line), no sleep
                if not select.select([proc.stderr], [], [], 120.0)[0]:
                    raise RuntimeError("plant did not start")
                chunk = os.read(proc.stderr.fileno(), 65536)
                if not chunk:
                    raise RuntimeError(f"plant exited: {buf.decode()}")
                buf += chunk
            bus.send(codec.encode("CTRL_STATUS", status))
            t_first = t_last = None
            k = -1
            while k < steps - 1:
                m = bus.recv(timeout=30.0)
                if m is None:
                    proc.kill()
                    raise RuntimeError(
                        f"plant silent after step {k}: {(buf + proc.stderr.read()).decode()[-2000:]}"
                    )
                f = codec.decode(m)
                if not isinstance(f, Frame):
                    continue
                k = int(f.values["STEP"])
                t_last = time.perf_counter()
                t_first = t_last if t_first is None else t_first
                bus.send(codec.encode("VALVE_CMD", _command(k)))
            proc.wait(timeout=60.0)
    assert t_first is not None and t_last is not None
    wall = t_last - t_first
    return {
        "steps": steps,
        "wall_s": wall,
        "step_us": wall / (steps - 1) * 1e6,
        "rtf": (steps - 1) * DT / wall,
    }


def _median_run(runs: list[dict[str, Any]], key: str = "rtf") -> dict[str, Any]:
    """The run whose `key` is the median (the lower of the middle two), all runs' `key` beside it as `runs`."""
    ordered = sorted(runs, key=lambda r: float(r[key]))
    return ordered[(len(ordered) - 1) // 2] | {"runs": [float(r[key]) for r in runs]}


def two_process(port: int, tmp: Path, n_runs: int = 3) -> dict[str, Any]:
    """Plant and controller processes in lockstep: benchmarks/hil_loop.py's measurement of `hil bench run`,
    on the compiled udp_multicast edge (the default), and jt-ideal once more on python-can's own bus; each case
    `n_runs` times, the cases alternating, the median run reported."""
    from hil_loop import lockstep_factor

    from hil.config.controller import ControllerConfig

    key = "realtime_factor_stepping"
    cases = {"jt-ideal": ("3-jt-ideal.toml", "compiled"), "kalman": ("6-jt-limited-kalman.toml", "compiled"),
             "python_edge": ("3-jt-ideal.toml", "python")}  # fmt: skip
    done: dict[str, list[dict[str, Any]]] = {c: [] for c in cases}
    for k in range(n_runs):
        (tmp / f"two-{k}").mkdir()
        for i, (case, (scenario, edge)) in enumerate(cases.items()):
            bus = f"udp_multicast:239.74.163.{254 - i}:{port + i}"
            done[case].append(lockstep_factor(bus, tmp / f"two-{k}", scenario, edge=edge))  # type: ignore[arg-type]
    r = _median_run(done["jt-ideal"], key)
    r["engines"] = {
        "plant": PlantConfig().engine,
        "controller": ControllerConfig().engine,
        "bus_edge": PlantConfig().bus_edge,
    }
    # the deployable sensing: the Kalman filter on the real sensor frames, no bench-only truth frames
    r["kalman"] = _median_run(done["kalman"], key)
    r["python_edge"] = _median_run(done["python_edge"], key)
    return r


def _span(runs: list[float]) -> str:
    return f"of {len(runs)}: {min(runs):.1f}-{max(runs):.1f}"


def table(doc: dict[str, Any]) -> str:
    st, rtf = doc["step_us"], doc["rtf"]
    lines = [f"plant benchmark; load {doc['machine']['load_1min']:.2f} on {doc['machine']['cores']} cores",
             "", "| what | p50 [us] | p99 [us] | target |", "|---|---:|---:|---|"]  # fmt: skip
    for kind in ("compiled", "python"):
        lines.append(f"| plant cycle with frames, {kind} engine (`engine.cycle`) | {st[kind]['p50']:.1f} "
                     f"| {st[kind]['p99']:.1f} | {'p99 <= 30 us' if kind == 'compiled' else 'reference'} |")  # fmt: skip
        lines.append(f"| ... its thread CPU time per call | {st[kind]['cpu']['p50']:.1f} | {st[kind]['cpu']['p99']:.1f} "
                     "| |")  # fmt: skip
    lines.append(f"| `PlantDynamics.step` (Python reference) | {doc['dynamics_step']['p50']:.1f} | "
                 f"{doc['dynamics_step']['p99']:.1f} | - |")  # fmt: skip
    c = doc["codec_us_per_frame"]
    lines.append(f"| compiled codec, encode + decode (secured VALVE_CMD) | {c['secured_valve_cmd_us']['p50']:.2f} | "
                 f"{c['secured_valve_cmd_us']['p99']:.2f} | <= 2 us |")  # fmt: skip
    for edge in ("compiled", "python"):
        f = doc["floor"]["bus_roundtrip_by_edge"][edge]
        lines.append(
            f"| bus round trip, udp_multicast, {edge} edge (the floor) | {f['p50']:.1f} | {f['p99']:.1f} | - |"
        )
        fc = doc["floor"]["frame_cpu_us_by_edge"][edge]
        batch = f", {fc['send_batch_us']:.1f} a frame in a step's batch" if "send_batch_us" in fc else ""
        lines.append(f"| ... CPU per frame, {edge} edge: send (3 sockets on the group{batch}) / receive | "
                     f"{fc['send_us']:.1f} / {fc['recv_us']:.1f} | | - |")  # fmt: skip
    lines += ["", "| lockstep | x real time | engines |", "|---|---:|---|"]
    lines.append(f"| in process (median {_span(rtf['inprocess_runs'])}) | {rtf['inprocess']:.1f} | {rtf['inprocess_engines']} |")  # fmt: skip
    if "inprocess_python_loop" in rtf:
        lines.append(f"| ... the same engines under the harness's Python loop ({_span(rtf['inprocess_python_loop_runs'])}) "
                     f"| {rtf['inprocess_python_loop']:.1f} | |")  # fmt: skip
    for kind, r in rtf["plant_process"].items():
        lines.append(
            f"| `hil-plant run` + minimal responder, udp_multicast | {r['rtf']:.2f} | plant: {kind} |"
        )
    if rtf["two_process"] is not None:
        lines.append(f"| plant + controller processes, udp_multicast (median {_span(rtf['two_process_runs'])}) "
                     f"| {rtf['two_process']:.2f} | "
                     f"{rtf['two_process_detail']['engines']} |")  # fmt: skip
        if "two_process_bound" in rtf:
            lines.append(f"| ... its bound from the frame costs alone ({rtf['two_process_detail']['plant_frames_per_step']:.2f} "
                         f"plant frames a step, no compute, no wake-ups) | {rtf['two_process_bound']:.2f} | |")  # fmt: skip
        k = rtf["two_process_detail"]["kalman"]
        lines.append(f"| plant + controller processes, the Kalman case ({k['plant_frames_per_step']:.2f} plant frames "
                     f"a step; {_span(rtf['two_process_kalman_runs'])}) | {rtf['two_process_kalman']:.2f} | |")  # fmt: skip
        lines.append(f"| plant + controller processes, jt-ideal on python-can's bus (the reference edge; "
                     f"{_span(rtf['two_process_detail']['python_edge']['runs'])}) | {rtf['two_process_python_edge']:.2f} | |")  # fmt: skip
    lines.append(
        f"\nspeed-up of the compiled plant cycle at p50: {st['python']['p50'] / st['compiled']['p50']:.0f}x"
    )
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=REPO / "results" / "bench" / "plant.json")
    p.add_argument("--steps", type=int, default=5000, help="timed compiled steps per round")
    p.add_argument("--python-steps", type=int, default=1000, help="timed Python-engine steps per round")
    p.add_argument("--repeats", type=int, default=3, help="rounds, the two engines interleaved")
    p.add_argument(
        "--process-steps", type=int, default=3000, help="lockstep steps of the plant process (0: skip)"
    )
    p.add_argument("--port", type=int, default=44100, help="udp_multicast port (outside the tests' range)")
    p.add_argument("--no-two-process", action="store_true", help="skip the plant + controller process run")
    p.add_argument(
        "--runs", type=int, default=5, help="in-process lockstep runs per driver (the median reported)"
    )
    p.add_argument("--process-runs", type=int, default=3,
                   help="two-process lockstep runs per case (the median reported)")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="short runs (a smoke test)")
    p.add_argument(
        "--profile", type=Path, help="run the compiled plant process under cProfile, stats to this file"
    )
    args = p.parse_args()
    if args.quick:
        args.steps, args.python_steps, args.repeats, args.runs = 1000, 200, 1, 1
        args.process_steps, args.no_two_process = min(args.process_steps, 500), True
    import plant_emulator

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        steps = bench_cycles(args.steps, args.repeats, args.python_steps, tmp)
        # the lockstep factors are medians of several runs, the drivers alternating: one in-process run steps for
        # ~0.1 s, and a neighbour's burst on the VM halved single runs (31 and 56-61x in one quarter hour)
        runs: dict[str, list[dict[str, Any]]] = {"compiled": [], "python": []}
        for _ in range(args.runs):
            for driver in runs:
                runs[driver].append(bench_inprocess(tmp, driver=driver))
        inproc, inproc_py = _median_run(runs["compiled"]), _median_run(runs["python"])
        procs = {kind: bench_plant_process(args.process_steps, args.port, kind, args.profile if kind == "compiled" else None)
                 for kind in ("compiled", "python") if args.process_steps > 1}  # fmt: skip
        two = None if args.no_two_process else two_process(args.port + 2, tmp, args.process_runs)
    doc: dict[str, Any] = {
        "plant_emulator": str(Path(plant_emulator.__file__).parent),
        "machine": machine() | {"load_1min": os.getloadavg()[0]},
        "indicative": "wall-clock figures of a shared machine: compare runs made back to back",
        "targets": TARGET,
        "step_us": steps,
        "codec_us_per_frame": bench_codec(20000 if not args.quick else 2000),
        "dynamics_step": bench_dynamics(min(args.steps, 2000)),
        "rtf": {
            "inprocess": inproc["rtf"],
            "inprocess_runs": [r["rtf"] for r in runs["compiled"]],
            "inprocess_with_startup": inproc["rtf_with_startup"],
            "inprocess_engines": inproc["engines"],
            "inprocess_python_loop": inproc_py["rtf"],
            "inprocess_python_loop_runs": [r["rtf"] for r in runs["python"]],
            "plant_process": procs,
            "two_process": None if two is None else two["realtime_factor_stepping"],
            "two_process_runs": None if two is None else two["runs"],
            "two_process_detail": two,
            "two_process_kalman": None if two is None else two["kalman"]["realtime_factor_stepping"],
            "two_process_kalman_runs": None if two is None else two["kalman"]["runs"],
            "two_process_python_edge": None
            if two is None
            else two["python_edge"]["realtime_factor_stepping"],
        },
        "floor": {},
    }
    n = 2000 if not args.quick else 300
    rt = {e: bench_bus_roundtrip(n, args.port + 4, e) for e in ("compiled", "python")}
    fc = {e: bench_frame_costs(n, args.port + 6, e) for e in ("compiled", "python")}
    edge = PlantConfig().bus_edge  # what the two-process runs used
    doc["floor"] = {"bus_roundtrip_us": rt[edge]["p50"], "bus_roundtrip": rt[edge], "frame_cpu_us": fc[edge],
                    "bus_edge": edge, "bus_roundtrip_by_edge": rt, "frame_cpu_us_by_edge": fc}  # fmt: skip
    if two is not None:
        doc["rtf"]["two_process_bound"] = two_process_bound(two["plant_frames_per_step"], fc[edge])
    write(args.out, doc, table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
