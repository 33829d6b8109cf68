"""Plant emulator benchmark: step time and lockstep speed (a script, not a test: it measures this machine).

    .venv/bin/python benchmarks/plant.py [--out results/bench/plant.json] [--steps 5000] [--process-steps 3000]
                                         [--quick] [--profile plant.prof]

Reports, as JSON (--out) and a markdown table on stdout:
* `PlantDynamics.step` alone (RK4 + 4 Pinocchio ABA + suspension, valves open), p50/p99 per 1 ms step;
* one full `PlantCore` cycle (frames due, a valve command received, valve unit, step, sensors, ground
  truth), p50/p99, and the pure core loop's speed as a multiple of real time;
* the lockstep emulator alone: `hil-plant run` as a process on a private udp_multicast group against a
  minimal responder that answers each BENCH_SYNC with a VALVE_CMD (SecOC on, as in a bench run), as plant
  time over wall time from the first to the last BENCH_SYNC.
The issue's target is >= 20x real time. Figures depend on the machine and its load: compare runs made on
the same machine, back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import tomli_w

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))  # appended: PYTHONPATH=DIR benchmarks an older copy of plant_emulator in DIR

from hil.bus import open_bus  # noqa: E402
from hil.codec import Codec, Frame  # noqa: E402
from hil.config.plant import PlantConfig  # noqa: E402
from hil.contract import default_contract  # noqa: E402
from hil.secoc import generate_keys, load_keys  # noqa: E402
from plant_emulator.core import PlantCore  # noqa: E402
from plant_emulator.dynamics import PlantDynamics  # noqa: E402

DT = 0.001
TARGET_RTF = 20.0


def _stats(ns: list[int]) -> dict[str, float]:
    us = np.array(ns, dtype=float) / 1e3
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(np.mean(us)),
        "n": len(ns),
    }


def _timed(fn: Callable[[int], None], n: int, warmup: int = 200) -> tuple[list[int], float]:
    for k in range(warmup):
        fn(k)
    clock = time.perf_counter_ns
    out = []
    t0 = clock()
    for k in range(n):
        a = clock()
        fn(warmup + k)
        out.append(clock() - a)
    return out, (clock() - t0) / 1e9


def _hold_pct() -> tuple[float, float]:
    """Shoulder and elbow commands that carry the arm's weight at the start pose (DBC: percent of rated
    torque, outside the deadband)."""
    core = PlantCore(PlantConfig())
    h, g = core.dyn.hyd, core.state.tau
    pct = np.sign(g) * (h.db + np.abs(g) / h.rated * (100.0 - h.db))
    return float(pct[1]), float(pct[2])


HOLD = _hold_pct()


def _command(k: int) -> dict[str, float]:
    """A moving command around the hold: every valve open and changing, so no branch of the plant idles."""
    s = float(np.sin(2 * np.pi * 1.0 * k * DT))
    return {"ACTIVE": 1.0, "VALVE_J1": 2.0 * s, "VALVE_J2": HOLD[0] + 1.0 * s, "VALVE_J3": HOLD[1] - 1.0 * s}


def bench_step(n: int) -> tuple[dict[str, float], float]:
    cfg = PlantConfig()
    core = PlantCore(cfg)  # for the start pose and the valve characteristic
    dyn = PlantDynamics(cfg)
    st = dyn.equilibrium(core.q_m0)
    st.q[2] += 0.010
    dyn.set_locked(st, False)
    demands = [dyn.hyd.demand(np.array([_command(k)[f"VALVE_J{j}"] for j in (1, 2, 3)])) for k in range(500)]
    ns, wall = _timed(lambda k: (dyn.step(st, demands[k % 500]), None)[1], n)
    return _stats(ns), n * DT / wall


def bench_core(n: int) -> tuple[dict[str, float], float]:
    core = PlantCore(PlantConfig())
    frames = [Frame("VALVE_CMD", _command(k), 0.0) for k in range(1000)]

    def cycle(k: int) -> None:
        core.sample(lockstep=True)
        core.receive(frames[k % 1000])
        core.advance()

    ns, wall = _timed(cycle, n)
    return _stats(ns), n * DT / wall


def bench_process(steps: int, port: int, profile: Path | None = None) -> dict[str, float | int | str]:
    """hil-plant in lockstep against a responder that only answers BENCH_SYNC."""
    spec = f"udp_multicast:239.74.163.250:{port}"
    contract = default_contract()
    with tempfile.TemporaryDirectory() as tmp:
        keys = generate_keys(Path(tmp) / "keys.toml", [n for n, i in contract.info.items() if i.secured])
        cfg = {
            "bus": spec,
            "security": {"mode": "secoc", "key_file": str(keys)},
            "clock": {"mode": "lockstep", "duration": steps * DT, "start_timeout": 120.0},
        }
        (Path(tmp) / "plant.toml").write_text(tomli_w.dumps(cfg))
        codec = Codec("CTRL", keys=load_keys(keys))
        status = {s.name: 0.0 for s in contract.by_name["CTRL_STATUS"].signals} | {"STATE": 1.0}
        with open_bus(spec, receive=["BENCH_SYNC"]) as bus:
            prof = ["-m", "cProfile", "-o", str(profile.resolve())] if profile is not None else []
            proc = subprocess.Popen(
                [
                    sys.executable,
                    *prof,
                    "-m",
                    "plant_emulator.process",
                    "run",
                    "--config",
                    str(Path(tmp) / "plant.toml"),
                ],
                cwd=tmp,  # not the checkout: the plant is the one this interpreter imports (PYTHONPATH first)
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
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
                    err = buf + proc.stderr.read()
                    raise RuntimeError(f"plant silent after step {k}: {err.decode(errors='replace')[-2000:]}")
                f = codec.decode(m)
                if not isinstance(f, Frame):
                    continue
                k = int(f.values["STEP"])
                now = time.perf_counter()
                t_first = now if t_first is None else t_first
                t_last = now
                bus.send(codec.encode("VALVE_CMD", _command(k)))
            proc.wait(timeout=60.0)
    assert t_first is not None and t_last is not None
    wall = t_last - t_first
    return {
        "bus": "udp_multicast (loopback)",
        "steps": steps,
        "wall_s": wall,
        "step_us": wall / (steps - 1) * 1e6,
        "rtf": (steps - 1) * DT / wall,
    }


def library_floor(n: int, port: int) -> dict[str, object]:
    """What the libraries the lockstep emulator must call cost alone, per step: cantools' encode of every
    frame it sends (strict, as the codec calls it) and python-can's send of it on a udp_multicast group
    with nobody else on it, cantools' decode of the one VALVE_CMD it receives, and Pinocchio's four ABA
    and five integrate calls of an RK4 step. Frames per step: counted from PlantCore's lockstep schedule.
    At each call's p50: a lower bound of any emulator step in this stack, before its own work."""
    import can
    import pinocchio as pin

    contract = default_contract()
    core = PlantCore(PlantConfig())
    sent = 0
    for _ in range(1000):
        sent += len(core.sample(lockstep=True))
        core.advance()
    frames = sent / 1000
    enc = contract.by_name["JOINT_ENCODERS"]
    values = {s.name: 0 for s in enc.signals}
    vc = contract.by_name["VALVE_CMD"]
    vc_data = vc.encode({s.name: 0 for s in vc.signals}, strict=True)
    msg = can.Message(arbitration_id=enc.frame_id, data=enc.encode(values, strict=True), is_extended_id=False)
    dyn = PlantDynamics(PlantConfig())
    st = dyn.equilibrium(core.q_m0)
    model, data = dyn.model, dyn.data
    q, v, tau = st.q.copy(), np.zeros(model.nv), np.zeros(model.nv)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    with can.Bus(interface="udp_multicast", channel="239.74.163.251", port=port + 1) as bus:
        calls = {
            "cantools encode (strict), per frame": _timed(lambda k: enc.encode(values, strict=True), n)[0],
            "python-can send (udp_multicast), per frame": _timed(lambda k: bus.send(msg), n)[0],
            "cantools decode VALVE_CMD": _timed(lambda k: vc.decode(vc_data, decode_choices=False), n)[0],
            "pin.aba": _timed(lambda k: pin.aba(model, data, q, v, tau, fext), n)[0],
            "pin.integrate": _timed(lambda k: pin.integrate(model, q, v), n)[0],
        }
    p50 = {name: _stats(ns) for name, ns in calls.items()}
    per_frame = p50["cantools encode (strict), per frame"]["p50_us"] + p50[
        "python-can send (udp_multicast), per frame"]["p50_us"]  # fmt: skip
    per_step = (frames * per_frame + p50["cantools decode VALVE_CMD"]["p50_us"]
                + 4 * p50["pin.aba"]["p50_us"] + 5 * p50["pin.integrate"]["p50_us"])  # fmt: skip
    return {
        "frames_per_step": frames,
        "calls": p50,
        "per_step_us": per_step,
        "rtf_ceiling": DT * 1e6 / per_step,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=REPO / "results" / "bench" / "plant.json")
    p.add_argument("--steps", type=int, default=5000, help="timed steps of the pure benchmarks")
    p.add_argument("--process-steps", type=int, default=3000, help="lockstep steps of the process (0: skip)")
    p.add_argument(
        "--port",
        type=int,
        default=44100,
        help="udp_multicast port of the process benchmark (outside the tests' range)",
    )
    p.add_argument("--quick", action="store_true", help="1000 timed steps, 500 lockstep steps (a smoke test)")
    p.add_argument("--profile", type=Path, help="run the plant process under cProfile, stats to this file")
    args = p.parse_args()
    if args.quick:
        args.steps, args.process_steps = min(args.steps, 1000), min(args.process_steps, 500)

    step, step_rtf = bench_step(args.steps)
    core, core_rtf = bench_core(args.steps)
    proc = bench_process(args.process_steps, args.port, args.profile) if args.process_steps > 1 else None
    floor = library_floor(min(args.steps, 3000), args.port)
    import plant_emulator

    doc = {
        "plant_emulator": str(Path(plant_emulator.__file__).parent),
        "machine": {
            "python": platform.python_version(),
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "load_1min": os.getloadavg()[0],
        },
        "dt_s": DT,
        "target_rtf": TARGET_RTF,
        "dynamics_step": step | {"rtf_p50": DT * 1e6 / step["p50_us"], "loop_rtf": step_rtf},
        "core_cycle": core | {"rtf_p50": DT * 1e6 / core["p50_us"], "loop_rtf": core_rtf},
        "lockstep_process": proc,
        "library_floor": floor,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")

    rows = [
        ("`PlantDynamics.step` (RK4, 4x ABA)", step, step_rtf),
        ("`PlantCore` cycle (frames, valves, step, sensors, truth)", core, core_rtf),
    ]
    print(f"plant benchmark, {args.steps} steps; load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print()
    print("| what | p50 [us] | p99 [us] | x real time at p50 | x real time, whole loop |")
    print("|---|---:|---:|---:|---:|")
    for name, st, rtf in rows:
        print(
            f"| {name} | {st['p50_us']:.1f} | {st['p99_us']:.1f} | {DT * 1e6 / st['p50_us']:.1f} | {rtf:.1f} |"
        )
    if proc is not None:
        print(
            f"| lockstep `hil-plant run` + minimal responder, udp_multicast, {proc['steps']} steps "
            f"| {proc['step_us']:.0f} (mean) | - | - | {proc['rtf']:.2f} |"
        )
    print()
    print(f"target >= {TARGET_RTF:.0f}x real time; JSON: {args.out}")
    print()
    print("| library call alone | p50 [us] | p99 [us] |\n|---|---:|---:|")
    for name, c in floor["calls"].items():  # type: ignore[attr-defined]
        print(f"| {name} | {c['p50_us']:.1f} | {c['p99_us']:.1f} |")
    print(
        f"\nLibraries alone per lockstep step ({floor['frames_per_step']:.2f} frames sent, 1 received, RK4): "
        f"{floor['per_step_us']:.0f} us at p50, a ceiling of {floor['rtf_ceiling']:.1f}x real time"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
