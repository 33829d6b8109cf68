"""The closed loop's speed: sensor -> command latency, missed cycles in real time, the lockstep HIL's
real-time factor and the cost of telemetry, measured on two real processes over a real bus.

    python benchmarks/hil_loop.py [--bus udp_multicast:239.74.171.1:43990] [--realtime-s 60] [--out DIR]
                                  [--engines compiled,python]
    python benchmarks/hil_loop.py --only latency --bus socketcan:vcan0 --label emulated   # in the guest

JSON keys for automation: realtime.missed_pct, realtime.latency_us.p99 (telemetry off), realtime.telemetry_on.
missed_pct, realtime.telemetry_on.latency_us.p99 (telemetry on, a live subscriber: the bench's own), all for
the first engine of --engines (compiled by default); the others under engines.<name>.

Everything is measured from outside the processes under test where it can be: the bench's own bus
listener timestamps every frame as it arrives (the CAN log of the run), so latency is the time from a
JOINT_ENCODERS frame on the bus to the VALVE_CMD it triggered, and a missed cycle is an encoder frame the
controller did not answer before the next one. The controller's own cycle record gives compute times.
Writes JSON (--out) and a markdown table beside it, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import can
import numpy as np
from _report import machine, write  # benchmarks/, on sys.path as the script's folder

from hil.bench.cli import load_scenario
from hil.bench.run import run_scenario, with_bus_edge
from hil.config.common import BusEdge
from hil.config.scenario import ScenarioConfig
from hil.contract import default_contract

ID = {n: i.frame_id for n, i in default_contract().info.items()}
RT_PRIORITY: int | None = None  # --rt-priority: the controller's SCHED_FIFO priority in the real-time runs


def pct(x: np.ndarray, ps: tuple[float, ...] = (50, 99, 99.9)) -> dict[str, float]:
    if len(x) == 0:
        return {}
    return {f"p{p:g}": float(np.percentile(x, p)) for p in ps} | {"max": float(np.max(x)), "n": len(x)}


def read_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    ts, ids = [], []
    with can.BLFReader(str(path)) as r:
        for m in r:
            ts.append(m.timestamp)
            ids.append(m.arbitration_id)
    return np.array(ts), np.array(ids)


def loop_latency(ts: np.ndarray, ids: np.ndarray, period: float = 1e-3) -> tuple[np.ndarray, int, int]:
    """The controller answers every JOINT_ENCODERS frame with one VALVE_CMD, in order: pair them first in,
    first out. Latency = command time - encoder frame time; a missed cycle is a frame answered later than
    one period (1 ms), or never. Returns (latencies s, cycles, missed)."""
    pending: list[float] = []
    lat: list[float] = []
    enc, valve = ID["JOINT_ENCODERS"], ID["VALVE_CMD"]
    head = 0
    for t, i in zip(ts.tolist(), ids.tolist(), strict=True):
        if i == enc:
            pending.append(t)
        elif i == valve and head < len(pending):
            lat.append(t - pending[head])
            head += 1
    cycles = len(pending)
    a = np.array(lat)
    missed = int(np.sum(a > period)) + (cycles - len(lat))
    return a, cycles, missed


def scenario(
    name: str,
    clock: str,
    duration: float,
    telemetry: bool,
    deployable: bool = False,
    engine: str = "compiled",
) -> ScenarioConfig:
    """The paper's move; `deployable`: limited sensing through the Kalman filter on the deployable frames only
    (no bench-only frames: the schedule of a vehicle), as the real-time figures are meant for the vehicle."""
    base = load_scenario("6-jt-limited-kalman.toml" if deployable else "3-jt-ideal.toml").as_dict()
    if deployable:
        base["plant"]["sensors"]["bench_frames"] = False
    base.update(name=name, clock=clock, duration=duration, telemetry=telemetry)
    base["controller"]["engine"] = engine
    if RT_PRIORITY:  # the daemon's [daemon.realtime] as deployed (deploy/hil-controller.service), and the
        # emulated hardware's runner likewise (a real valve unit and sensors keep their own time)
        rt = {"sched_fifo_priority": RT_PRIORITY, "mlockall": True}
        base["controller"]["daemon"]["realtime"] = rt
        base["plant"].setdefault("clock", {})["realtime"] = rt
    base["expect"].update(final_state=None, max_rejected=False, max_error_mm=False, steady_state_mm=False,
                          settling_s=False)  # fmt: skip
    if duration < base["move"]["at"] + 3.0:
        base["move"] = None
    return ScenarioConfig.model_validate(base)


def controller_compute(out: Path) -> np.ndarray:
    with np.load(out / "controller.npz") as z:
        return np.array(z["compute_us"]) if "compute_us" in z.files else np.zeros(0)


def realtime_run(
    bus: str, seconds: float, telemetry: bool, work: Path, engine: str = "compiled"
) -> dict[str, Any]:
    """A real-time run of the deployable schedule; with telemetry, a live subscriber to every key (a process of
    its own, benchmarks/telemetry.py's) receives everything the daemon publishes."""
    out = work / f"rt-{engine}-{'tel' if telemetry else 'notel'}"
    scn = scenario(f"bench-rt-{int(telemetry)}", "realtime", seconds, telemetry, True, engine)
    child, received = None, None
    if telemetry:
        from _telemetry_loop import free_port, start_subscriber  # benchmarks/telemetry.py's subscriber child

        endpoint, vehicle = f"tcp/127.0.0.1:{free_port()}", f"bench-rt-{engine}"
        d = scn.as_dict()
        d["controller"]["telemetry"] |= {"vehicle": vehicle, "zenoh": {"connect": [endpoint]}}
        scn = ScenarioConfig.model_validate(d)
        child = start_subscriber(endpoint, vehicle, 0.0)
    try:
        r = run_scenario(scn, out, bus=bus, progress=False, plots=False)
    finally:
        if child is not None:
            assert child.stdin is not None and child.stdout is not None
            child.stdin.close()
            line = child.stdout.readline()
            received = json.loads(line)["received"] if line else None
            child.wait(30)
    ts, ids = read_log(out / "can.blf")
    lat, cycles, missed = loop_latency(ts, ids)
    meta = json.loads((out / "metrics.json").read_text())["info"]
    cu = controller_compute(out)
    return {
        "seconds": seconds,
        "telemetry": telemetry,
        "final_state": r.info.get("final_state"),
        "latency_us": pct(lat * 1e6),
        "encoder_frames": cycles,
        "missed_cycles": missed,
        "missed_fraction": missed / cycles if cycles else None,
        "missed_pct": 100.0 * missed / cycles if cycles else None,
        "engine": engine,
        "subscriber_received": received,
        "controller_compute_us": pct(cu),
        "controller_over_1ms": int(np.sum(cu > 1000.0)),
        "plant_overruns": meta.get("plant_overrun_steps"),
        "controller_rejected": meta.get("controller_rejected_frames"),
    }


def lockstep_factor(
    bus: str, work: Path, scenario: str = "3-jt-ideal.toml", edge: BusEdge = "compiled"
) -> dict[str, Any]:
    out = work / f"lockstep-{scenario.removesuffix('.toml')}-{edge}"
    scn = with_bus_edge(load_scenario(scenario), edge)
    run_scenario(scn, out, bus=bus, progress=False, plots=False)
    ts, ids = read_log(out / "can.blf")
    sync = ts[ids == ID["BENCH_SYNC"]]
    stepping = float(sync[-1] - sync[0]) if len(sync) > 1 else float("nan")
    sim = (len(sync) - 1) * 1e-3
    info = json.loads((out / "metrics.json").read_text())["info"]
    return {
        "scenario": scn.name,
        "bus_edge": edge,
        "sim_s": sim,
        "stepping_wall_s": stepping,
        "realtime_factor_stepping": sim / stepping,
        "realtime_factor_with_startup": info["realtime_factor"],
        "step_wall_us": pct(np.diff(sync) * 1e6),
        # the plant's frames of a step (its sensors, the truth frames the sensing reads, BENCH_SYNC)
        "plant_frames_per_step": info.get("plant_frames_sent", 0) / max(1, info.get("plant_steps", 1)),
    }


def table(doc: dict[str, Any]) -> str:
    rows = [f"Measured {doc['machine']['date']} on {doc['machine']['cpu']} ({doc['machine']['cores']} cores), "
            f"Python {doc['machine']['python']}, bus {doc['bus']} ({doc['label']}).", "",
            "| measure | value | target |", "|---|---|---|"]  # fmt: skip
    runs = []
    for name, eng in doc.get("engines", {}).items():
        runs += [(f"{name}, telemetry off", eng), (f"{name}, telemetry on", eng.get("telemetry_on"))]
    for tag, rt in runs:
        if not rt:
            continue
        lat = rt["latency_us"]
        if lat:
            rows.append(f"| sensor → command latency p50 / p99 / max ({tag}) | {lat['p50']:.0f} / {lat['p99']:.0f}"
                        f" / {lat['max']:.0f} µs | p99 ≤ 500 µs |")  # fmt: skip
        mf = rt["missed_fraction"]
        rows.append(f"| missed cycles over {rt['seconds']:.0f} s at 1 kHz ({tag}) | {rt['missed_cycles']} of "
                    f"{rt['encoder_frames']} ({100 * (mf or 0):.3f} %) | < 0.1 % |")  # fmt: skip
        cu = rt["controller_compute_us"]
        if cu:
            rows.append(f"| controller cycle compute p50 / p99 in real time ({tag}) | {cu['p50']:.0f} / "
                        f"{cu['p99']:.0f} µs | |")  # fmt: skip
    if doc.get("realtime") and doc["realtime"].get("telemetry_on"):
        a, b = (
            doc["realtime"]["controller_compute_us"],
            doc["realtime"]["telemetry_on"]["controller_compute_us"],
        )
        if a and b:
            rows.append(
                f"| full-rate telemetry: cycle p99 with / without | {b['p99'] / a['p99']:.2f} | ≤ 1.10 |"
            )
    ls = doc.get("lockstep")
    if ls:
        rows.append(f"| lockstep two-process HIL real-time factor | {ls['realtime_factor_stepping']:.2f}× "
                    f"(step p50 {ls['step_wall_us']['p50']:.0f} µs) | ≥ 20× |")  # fmt: skip
    bl = doc.get("busload")
    if bl:
        rows.append(f"| bus load, deployable schedule at 1 Mbit/s | {bl['deployable_pct']:.1f} % | ≤ 50 % |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bus", default="udp_multicast:239.74.171.1:43990")
    ap.add_argument("--label", default="host", help="e.g. 'emulated' for the QEMU guest's vcan0")
    ap.add_argument("--realtime-s", type=float, default=60.0)
    ap.add_argument("--only", choices=("latency", "lockstep", "all"), default="all")
    ap.add_argument("--no-telemetry", action="store_true", help="skip the run with telemetry on")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="the controller with SCHED_FIFO at this priority and mlockall, as deployed (CAP_SYS_NICE)")  # fmt: skip
    ap.add_argument(
        "--engines", default="compiled", help="controller engines, comma-separated (the first: realtime.*)"
    )
    ap.add_argument(
        "--out", default="results/bench/hil_loop.json", help="JSON path (the .md table beside it)"
    )
    a = ap.parse_args(argv)
    global RT_PRIORITY
    RT_PRIORITY = a.rt_priority
    out = Path(a.out)
    doc: dict[str, Any] = {
        "machine": machine(),
        "bus": a.bus,
        "label": a.label,
        "controller_rt_priority": a.rt_priority,
    }
    from hil.busload import schedule, totals

    dep, full = totals(schedule())
    doc["busload"] = {"deployable_pct": 100 * dep, "with_bench_pct": 100 * full}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if a.only in ("latency", "all"):
            doc["engines"] = {}
            for engine in a.engines.split(","):
                print(
                    f"real-time run, {engine} engine, {a.realtime_s:.0f} s, telemetry off ...",
                    file=sys.stderr,
                )
                rt = realtime_run(a.bus, a.realtime_s, False, work, engine)
                if not a.no_telemetry:
                    print(
                        f"real-time run, {engine} engine, {a.realtime_s:.0f} s, telemetry on ...",
                        file=sys.stderr,
                    )
                    rt["telemetry_on"] = realtime_run(a.bus, a.realtime_s, True, work, engine)
                doc["engines"][engine] = rt
            doc["realtime"] = doc["engines"][a.engines.split(",")[0]]
        if a.only in ("lockstep", "all"):
            print("lockstep run (3-jt-ideal, 6 s) ...", file=sys.stderr)
            doc["lockstep"] = lockstep_factor(a.bus, work)
    write(out, doc, table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
