"""What telemetry costs the control loop, with no subscriber, a live one, and one blocking 5 s inside
every callback; what the publishers' cache (zenoh.ext, `history_s`) adds; the hand-off's own cost
(`TelemetryLink.offer`, the copy into the sidecar's ring) alone; and how late a tool started before the
daemon joins (what the cache must hold). Every variant uses the daemon's own hand-off: hil.telemetry.link, a
shared-memory ring read by the telemetry sidecar process (hil.telemetry.sidecar).

    python benchmarks/telemetry.py [--out results/bench/telemetry.json] [--repeats 2] [--quick]
                                   [--only interleaved bench offer join] [--loop-cpus deployed|any|N ...]

Two measurements, because a shared machine's load drifts more than telemetry costs:
* interleaved (the budget's figures): one lockstep closed loop in this process on the engines of the default
  configuration (compiled: what the daemon runs), the variant switched every `--block` cycles, so all see the
  same load. The cycle time is what the daemon times (frames in, command, the rest of the cycle, the
  hand-off of the binary record into the sidecar's ring); between cycles the loop waits as the daemon
  waits on its bus. The loop runs where the shipped configuration puts the daemon's (config/controller.toml,
  [daemon.realtime] cpu_affinity; `--loop-cpus any`: not pinned) and the sidecars as the daemon starts its
  own ([telemetry.sidecar]: below the loop, off its CPUs); the subscribers are tools, not pinned. The JSON's
  `cost` is the budget's figure: the loop's p99 with telemetry to a live subscriber against off, over every
  cycle of the runs, with a 95 % interval (blocks resampled) and each run's own ratio;
* bench: two-process bench runs (`hil bench run` machinery), alternating the variants; `compute_us` of
  the daemon's own record. End to end, but at the mercy of the machine's load.
* join gap: a tool waits for a daemon that is not up (hil.telemetry.session.wait_session, the tools' back-off);
  the daemon appears after a random delay and publishes at 1 kHz at once; the first cycle a plain
  subscriber of the tool gets is how many the tool would have lost without history, and a Follower
  beside it shows the history filled them (`before_first` 0).
Budgets (issues 6, 10, 18): a stalled subscriber raises the loop's p99 by <= 10 %, full-rate publishing to a
live (zenoh.ext) subscriber with the cache on costs <= 10 % of it (both against telemetry off). Wall-clock
figures: on a quiet, ideally isolated core.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
VARIANTS = ("off", "live", "stalled")
INPROC_VARIANTS = (
    "off",
    "live",
    "live_nocache",
    "stalled",
)  # live_nocache: history_s = 0 (no zenoh.ext cache)
BLOCK_S = 5.0
WARMUP_S = 1.0  # s of plant time left out of the interleaved statistics
BUS_WAIT_S = 5e-4  # s between cycles: the daemon waits about this long in bus.recv for the plant (lockstep)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bus_for(base: str, i: int) -> str:
    """A udp_multicast bus of this run alone (port offset), so a lingering process cannot cross runs."""
    head, port = base.rsplit(":", 1)
    return f"{head}:{int(port) + i}"


def subscriber(endpoint: str, vehicle: str, block: float) -> int:
    """Child: listen on `endpoint`, follow every telemetry key as the tools do (zenoh.ext history and
    recovery, hil.telemetry.reliable.Follower); each callback blocks `block` s."""
    from hil.config.common import ZenohConfig
    from hil.telemetry.keys import Keys
    from hil.telemetry.reliable import Follower
    from hil.telemetry.session import open_session, release

    keys = Keys("mobman", vehicle)
    session = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    n = [0]

    def cb(_: str, __: Any) -> None:
        n[0] += 1
        if block > 0:
            time.sleep(block)  # the point of the benchmark: a subscriber stuck in its callback

    follower = Follower(session, (*keys.json_topics, keys.raw), cb)
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    print(json.dumps({"received": n[0], "samples": follower.report()}), flush=True)
    follower.close()
    release(session)
    return 0


def bench_run(variant: str, duration: float, bus: str, work: Path) -> dict[str, Any]:
    from hil.bench.cli import load_scenario
    from hil.bench.run import run_scenario
    from hil.config.scenario import ScenarioConfig

    vehicle = f"bench-{variant}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    d = load_scenario("ci-vcan-short.toml").model_dump(mode="json")
    d |= {"telemetry": variant != "off", "duration": duration}
    d["expect"]["settling_s"] = False
    d["controller"]["telemetry"] |= {"vehicle": vehicle, "zenoh": {"connect": [endpoint]}}
    scn = ScenarioConfig.model_validate(d)
    child = None
    if variant != "off":
        child = subprocess.Popen([sys.executable, __file__, "--subscriber", endpoint, vehicle,
                                  str(BLOCK_S if variant == "stalled" else 0.0)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
    out = work / f"{variant}-{time.monotonic_ns()}"
    try:
        res = run_scenario(scn, out, bus=bus, progress=False, plots=False)
    except ValueError as exc:  # a run the bench cannot judge (e.g. the plant stopped early): report, skip
        if child is not None:
            child.kill()
            child.wait(30)
        tails = {
            n: (out / f"{n}.log").read_text()[-800:]
            for n in ("plant", "controller")
            if (out / f"{n}.log").exists()
        }
        return {"variant": variant, "failed": str(exc), "logs": tails}
    received = None
    if child is not None:
        assert child.stdin is not None and child.stdout is not None
        child.stdin.close()
        if variant == "live":
            received = json.loads(child.stdout.readline())["received"]
        else:  # stuck in a callback for BLOCK_S: no need to wait for it
            child.kill()
        child.wait(30)
    with np.load(out / "controller.npz") as z:
        cu = z["compute_us"]
    counters = {}
    m = re.search(r"telemetry closed: (\{.*\})", (out / "controller.log").read_text())
    if m:
        counters = json.loads(m.group(1).replace("'", '"'))
    return {"variant": variant, "cycles": len(cu), "p50_us": float(np.percentile(cu, 50)),
            "p99_us": float(np.percentile(cu, 99)), "max_us": float(cu.max()), "passed": res.passed,
            "telemetry": counters, "subscriber_received": received}  # fmt: skip


def start_subscriber(endpoint: str, vehicle: str, block: float) -> subprocess.Popen[str]:
    child = subprocess.Popen([sys.executable, __file__, "--subscriber", endpoint, vehicle, str(block)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert child.stdout is not None and child.stdout.readline().strip() == "ready"
    return child


PERCENTILES = (50, 90, 99, 99.9)


def interleaved(
    duration: float,
    block: int,
    sidecar: Any = None,
    compare: bool = False,
    loop_cpus: tuple[int, ...] = (),
    isolate: bool = True,
) -> dict[str, Any]:
    """One lockstep closed loop in this process (hil.bench.inprocess's cores and codecs, no bus), the
    telemetry variant switched every `block` cycles: off, full rate to a live subscriber, full rate to a
    subscriber stuck in its callback. The same run for all three, so machine load drifts alike. Each
    telemetry variant has its own sidecar process (hil.telemetry.link), as the daemon has. Between cycles
    the loop waits BUS_WAIT_S as the daemon waits on its bus, and after each block until that block's
    samples are published, so no block pays for another. `compare` adds a variant "live_other": live, with
    its sidecar at the daemon's own priority (policy "other", nice 0), to compare under the same load.
    `loop_cpus`: the loop's thread moves there once the sidecars and subscribers have started (the daemon's
    `[daemon.realtime] cpu_affinity`); with `isolate` the subscribers start on the other CPUs, as
    `isolcpus=` keeps every other task off the loop's core on a vehicle (config/controller.toml), else on
    any (the sidecars follow the daemon's rule either way).
    Per variant also `preempted`: cycles during which the loop's thread was switched out involuntarily
    (getrusage, read outside the timed span), the mechanism by which other processes' work reaches its p99."""
    import resource

    from controller.engine import RING_MAIL
    from controller.engine import make_engine as make_controller
    from hil.bench.cli import load_scenario
    from hil.bench.run import effective_configs
    from hil.config.common import SidecarConfig, TelemetryConfig, ZenohConfig
    from hil.config.scenario import ScenarioConfig
    from hil.telemetry.link import TelemetryLink, off_the_loop
    from plant_emulator.engine import make_engine as make_plant

    sidecar = sidecar or SidecarConfig()  # the daemon's default unless the command line says otherwise
    # the daemon's rule (hil.telemetry.link.start_publisher): the sidecar off the loop's CPUs
    sidecar = off_the_loop(TelemetryConfig(sidecar=sidecar), loop_cpus).sidecar

    d = load_scenario("ci-vcan-short.toml").model_dump(mode="json") | {
        "security": False,
        "duration": duration,
    }
    with tempfile.TemporaryDirectory() as tmp:
        plant_cfg, ctrl_cfg = effective_configs(ScenarioConfig.model_validate(d), Path(tmp), "virtual:x")
    cpus_before = os.sched_getaffinity(0)
    if loop_cpus and isolate and cpus_before - set(loop_cpus):  # the tools keep off the loop's core
        os.sched_setaffinity(0, cpus_before - set(loop_cpus))
    sinks: dict[str, TelemetryLink | None] = {"off": None}
    children = []
    variants = INPROC_VARIANTS + (("live_other",) if compare else ())
    specs = [
        ("live", 0.0, 2.0, sidecar),
        ("live_nocache", 0.0, 0.0, sidecar),
        ("stalled", BLOCK_S, 2.0, sidecar),
    ]
    if compare:
        specs.append(("live_other", 0.0, 2.0, sidecar.model_copy(update={"policy": "other", "nice": 0})))
    for variant, wait, history, sc in specs:
        ep, vehicle = f"tcp/127.0.0.1:{free_port()}", f"inproc-{variant.replace('_', '-')}"
        children.append(start_subscriber(ep, vehicle, wait))
        tcfg = TelemetryConfig(
            vehicle=vehicle, history_s=history, zenoh=ZenohConfig(connect=(ep,)), sidecar=sc
        )
        sinks[variant] = TelemetryLink(tcfg)
    # the engines the configurations name (compiled by default), driven as the daemon drives its engine:
    # the frames in, the command, the rest of the cycle, then the telemetry hand-off of the binary record
    plant, ctrl = make_plant(plant_cfg, secure=False), make_controller(ctrl_cfg)
    os.sched_setaffinity(0, set(loop_cpus) if loop_cpus else cpus_before)
    steps = round(duration / plant_cfg.dt)
    warmup = round(WARMUP_S / plant_cfg.dt)  # start, enable at 0.2 s, the move of 0.3-0.9 s: not steady
    times: dict[str, list[float]] = {v: [] for v in variants}
    preempted = dict.fromkeys(variants, 0)
    tx = plant.sample(True)
    attached = None
    rusage, thread = resource.getrusage, resource.RUSAGE_THREAD
    for k in range(steps):
        variant = variants[((k - warmup) // block) % len(variants)] if k >= warmup else "warmup"
        sink = sinks.get(variant)
        if sink is not None and sink is not attached:  # untimed: the engine writes into this block's ring
            sink.attach(ctrl)
            attached = sink
        nivcsw = rusage(thread).ru_nivcsw
        t0 = time.perf_counter()
        ctrl.receive(tx)
        rx = ctrl.command(k * plant_cfg.dt)
        tail = ctrl.finish()
        _ = ctrl.state, ctrl.refused  # the daemon reads both every cycle (its journal)
        if sink is not None and (ctrl.offer_ring() & RING_MAIL or sink.pending):  # the daemon's hand-off
            sink.service()
        if k >= warmup:
            times[variant].append(time.perf_counter() - t0)
            preempted[variant] += rusage(thread).ru_nivcsw != nivcsw
        time.sleep(BUS_WAIT_S)  # the daemon waits on the bus here
        if k >= warmup and (k - warmup + 1) % block == 0 and sink is not None:
            while not published(sink):  # untimed: the next block must not pay for this one's publishing
                time.sleep(1e-3)
        tx = plant.cycle(rx + tail if tail else rx, True)
    os.sched_setaffinity(0, cpus_before)
    counters = {}
    for v, sink in sinks.items():
        if sink is not None:
            sink.close()
            counters[v] = sink.counters()
    for c in children:
        c.kill()
        c.wait(30)
    out: dict[str, Any] = {"duration_s": duration, "warmup_s": WARMUP_S, "block_cycles": block,
                           "telemetry": counters, "engines": {"controller": ctrl.name, "plant": plant.kind},
                           "sidecar": sidecar.model_dump(mode="json"), "loop_cpus": list(loop_cpus),
                           "tools_off_the_loop_cpus": bool(loop_cpus and isolate)}  # fmt: skip
    for v, ts in times.items():
        a = np.array(ts) * 1e6
        out[v] = {"cycles": len(a), "max_us": float(a.max()), "preempted": preempted[v]} | {
            f"p{q:g}_us": float(np.percentile(a, q)) for q in PERCENTILES
        }
    for v in variants[1:]:  # the cost: this run's own ratio (its variants shared the run's load)
        out[f"{v}_vs_off_p99"] = out[v]["p99_us"] / out["off"]["p99_us"] - 1.0
    n = {v: len(ts) // block * block for v, ts in times.items()}  # whole blocks only, for the pooled figure
    out["_blocks"] = {v: np.array(ts[: n[v]]).reshape(-1, block) * 1e6 for v, ts in times.items()}
    return out


def pooled(inprocs: list[dict[str, Any]], variant: str, boot: int = 2000, seed: int = 10) -> dict[str, Any]:
    """p99 of `variant` against off over every cycle of every run (each variant's blocks pooled: they ran
    interleaved, under the same load), and a 95 % interval of that ratio by resampling whole blocks
    (a block's cycles are not independent of each other; the blocks nearly are)."""
    on = np.concatenate([r["_blocks"][variant] for r in inprocs])
    off = np.concatenate([r["_blocks"]["off"] for r in inprocs])
    ratio = float(np.percentile(on, 99) / np.percentile(off, 99) - 1.0)
    rng = np.random.default_rng(seed)
    draws = [
        np.percentile(on[rng.integers(0, len(on), len(on))], 99)
        / np.percentile(off[rng.integers(0, len(off), len(off))], 99)
        - 1.0
        for _ in range(boot)
    ]
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return {"ratio": ratio, "ci95": [float(lo), float(hi)], "cycles": [int(on.size), int(off.size)],
            "p99_us": [float(np.percentile(on, 99)), float(np.percentile(off, 99))]}  # fmt: skip


def published(link: Any) -> bool:
    """Whether the sidecar has published every sample the link's ring took."""
    c = link.counters()
    return bool(c["published_raw"] + c["errors"] >= c["offered"] - c["dropped"])


def offer_cost(n: int) -> dict[str, float]:
    """TelemetryLink.offer alone (pack the record, copy it into the ring), with its sidecar publishing to a
    live subscriber in this process."""
    from controller.record import CycleRecord
    from hil.config.common import TelemetryConfig, ZenohConfig
    from hil.telemetry.keys import Keys
    from hil.telemetry.link import TelemetryLink
    from hil.telemetry.session import open_session, release

    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("mobman", "bench-offer")
    sub_s = open_session(ZenohConfig(listen=(ep,)), "tool")
    got = [0]
    sub = sub_s.declare_subscriber(keys.raw, lambda _: got.__setitem__(0, got[0] + 1))
    tcfg = TelemetryConfig(vehicle="bench-offer", queue=100000, zenoh=ZenohConfig(connect=(ep,)))
    tel = TelemetryLink(tcfg)
    rec = CycleRecord()
    ts = np.empty(n)
    for i in range(n):
        rec.t = i * 1e-3
        t0 = time.perf_counter()
        tel.offer(rec)
        ts[i] = time.perf_counter() - t0
    tel.close()
    release(sub, sub_s)
    return {"n": n, "p50_us": float(np.percentile(ts, 50) * 1e6), "p99_us": float(np.percentile(ts, 99) * 1e6),
            "max_us": float(ts.max() * 1e6), "received": got[0]}  # fmt: skip


def join_gap(trials: int, seed: int = 18) -> dict[str, Any]:
    """A tool that waits for the daemon (the tools' back-off, hil.telemetry.session.TOOL_RETRY) and a daemon
    that appears after a random 0.3-2.5 s and publishes at 1 kHz at once: the first cycle a plain subscriber
    of the tool gets is the number the tool would have lost without history. A Follower in the same session
    gets them from the cache (`before_first` 0 while the gap is within history_s)."""
    import random
    import threading

    from controller.record import CycleRecord
    from hil.config.common import TelemetryConfig, ZenohConfig
    from hil.telemetry.keys import Keys
    from hil.telemetry.link import TelemetryLink
    from hil.telemetry.reliable import Follower
    from hil.telemetry.schema import unpack_raw
    from hil.telemetry.session import release, wait_session

    rng = random.Random(seed)
    out: list[dict[str, Any]] = []
    for i in range(trials):
        ep, keys = f"tcp/127.0.0.1:{free_port()}", Keys("mobman", f"bench-join-{i}")
        first: list[int] = []
        ready = threading.Event()
        holder: dict[str, Any] = {}

        def tool(ep: str = ep, keys: Keys = keys, first: list[int] = first, ready: threading.Event = ready,
                 holder: dict[str, Any] = holder) -> None:  # fmt: skip
            s = wait_session(ZenohConfig(connect=(ep,)), deadline_s=30.0)
            holder["t_connected"] = time.monotonic()

            def on_first(smp: Any, first: list[int] = first) -> None:
                if not first:
                    first.append(unpack_raw(smp.payload.to_bytes())["seq"])

            plain = s.declare_subscriber(keys.raw, on_first)
            holder.update(session=s, plain=plain, follower=Follower(s, (keys.raw,), lambda *_: None))
            ready.set()

        th = threading.Thread(target=tool, daemon=True)
        th.start()
        time.sleep(rng.uniform(0.3, 2.5))  # the daemon starts some time after the tool began waiting
        tcfg = TelemetryConfig(vehicle=keys.vehicle, queue=100000, zenoh=ZenohConfig(listen=(ep,)))
        tel = TelemetryLink(tcfg)
        t_up, rec = time.monotonic(), CycleRecord()
        for k in range(3000):  # 3 s at 1 kHz from the daemon's first instant
            rec.t = k * 1e-3
            tel.offer(rec)
            time.sleep(max(0.0, t_up + (k + 1) * 1e-3 - time.monotonic()))
        ready.wait(30)
        f = holder["follower"]
        raw_key = keys.raw
        f.wait(lambda c: c[raw_key].accounted >= 3000, 10)  # noqa: B023 (used here, in this iteration)
        rep = f.report()[raw_key] | {"late": f.counts[raw_key].late}  # late: a short history fetched again
        out.append({"gap_cycles": first[0] if first else None, "connected_after_s": holder["t_connected"] - t_up,
                    "follower": rep})  # fmt: skip
        tel.close()
        f.close()
        release(holder["plain"], holder["session"])
    gaps = [o["gap_cycles"] for o in out if o["gap_cycles"] is not None]
    return {"trials": out, "max_gap_cycles": max(gaps) if gaps else None,
            "median_gap_cycles": median(gaps) if gaps else None,
            "follower_lost_total": sum(o["follower"]["lost"] for o in out),
            "follower_late_total": sum(o["follower"]["late"] for o in out),
            "trials_history_short": sum(o["follower"]["late"] > 0 for o in out)}  # fmt: skip


PARTS = ("interleaved", "bench", "offer", "join")


def loop_cpus(arg: list[str]) -> tuple[int, ...]:
    """The loop's CPUs for the interleaved runs: as the shipped configuration pins the daemon's loop
    (config/controller.toml, [daemon.realtime] cpu_affinity), the CPUs named, or none (not pinned)."""
    if arg == ["any"]:
        return ()
    if arg == ["deployed"]:
        from hil.config.base import load_toml
        from hil.config.controller import ControllerConfig

        cfg = load_toml(ControllerConfig, REPO / "config" / "controller.toml")
        cpus = tuple(c for c in cfg.daemon.realtime.cpu_affinity or () if c in os.sched_getaffinity(0))
        return cpus if len(cpus) < len(os.sched_getaffinity(0)) else ()
    return tuple(int(c) for c in arg)


def main(argv: list[str] | None = None) -> int:
    from hil.config.common import SidecarConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench/telemetry.json")
    ap.add_argument("--only", nargs="+", choices=PARTS, default=PARTS, help="measure only these parts")
    ap.add_argument("--repeats", type=int, default=2, help="bench runs per variant (two processes on a bus)")
    ap.add_argument("--inproc-s", type=float, default=16.0, help="s of plant time of the interleaved run")
    ap.add_argument("--join-trials", type=int, default=8, help="tool-before-daemon trials (the join gap)")
    ap.add_argument("--inproc-repeats", type=int, default=3, help="interleaved runs (the figures: medians)")
    ap.add_argument("--block", type=int, default=200, help="cycles per variant block in the interleaved run")
    ap.add_argument("--duration", type=float, default=3.0, help="s of plant time per run")
    d = SidecarConfig()
    ap.add_argument("--sidecar-policy", choices=("other", "batch", "idle"), default=d.policy,
                    help=f"[telemetry.sidecar] policy of the interleaved runs' sidecars (default {d.policy})")  # fmt: skip
    ap.add_argument("--sidecar-nice", type=int, default=d.nice, help=f"[telemetry.sidecar] nice ({d.nice})")
    ap.add_argument(
        "--poll-ms", type=float, default=d.poll_ms, help=f"[telemetry.sidecar] poll_ms ({d.poll_ms:g})"
    )
    ap.add_argument("--loop-cpus", nargs="+", default=["deployed"],
                    help="the loop's CPUs: numbers, 'deployed' (config/controller.toml's [daemon.realtime] "
                         "cpu_affinity, the default) or 'any' (not pinned)")  # fmt: skip
    ap.add_argument("--no-isolate", action="store_true",
                    help="with a pinned loop, start the subscribers on any CPU (no isolcpus= emulated)")  # fmt: skip
    ap.add_argument("--sidecar-cpus", type=int, nargs="+", help="[telemetry.sidecar] cpu_affinity")
    ap.add_argument("--compare-sidecar", action="store_true",
                    help="interleave a fifth variant: live, its sidecar at the daemon's priority (other, nice 0)")  # fmt: skip
    ap.add_argument(
        "--bus", default="udp_multicast:239.74.171.7:44600", help="base; the port goes up per run"
    )
    ap.add_argument("--quick", action="store_true", help="one 1.6 s run per variant (a smoke test)")
    ap.add_argument(
        "--subscriber", nargs=3, metavar=("ENDPOINT", "VEHICLE", "BLOCK_S"), help=argparse.SUPPRESS
    )
    a = ap.parse_args(argv)
    if a.subscriber:
        return subscriber(a.subscriber[0], a.subscriber[1], float(a.subscriber[2]))
    a.loop_cpus = loop_cpus(a.loop_cpus)
    sidecar = SidecarConfig(policy=a.sidecar_policy, nice=a.sidecar_nice, poll_ms=a.poll_ms,
                            cpu_affinity=tuple(a.sidecar_cpus) if a.sidecar_cpus else None)  # fmt: skip
    doc: dict[str, Any] = {"parts": list(a.only), "block_s": BLOCK_S,
                           "budget": {"stalled_vs_off_p99": 0.10, "live_vs_off_p99": 0.10}}  # fmt: skip
    if "interleaved" in a.only:
        doc |= interleaved_part(a, sidecar)
    if "bench" in a.only:
        doc["bench"] = bench_part(a)
    if "offer" in a.only:
        doc["offer"] = offer_cost(2000 if a.quick else 20000)
    if "join" in a.only:
        doc["join_gap"] = join = join_gap(2 if a.quick else a.join_trials)
        print(f"  join gap: max {join['max_gap_cycles']} cycles, follower lost {join['follower_lost_total']}",
              file=sys.stderr, flush=True)  # fmt: skip
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))
    report(doc, a, out)
    return 0


def interleaved_part(a: argparse.Namespace, sidecar: Any) -> dict[str, Any]:
    """The budget's figure: `cost` is the loop's p99 with telemetry to a live subscriber (cache on) against
    off over every cycle of the runs (their blocks pooled; 95 % interval by resampling blocks), each run's
    own ratio and their median beside it."""
    inprocs = []
    for r in range(1 if a.quick else a.inproc_repeats):
        inprocs.append(
            interleaved(
                4.0 if a.quick else a.inproc_s,
                a.block,
                sidecar,
                a.compare_sidecar,
                a.loop_cpus,
                not a.no_isolate,
            )
        )
        x = inprocs[-1]
        vs = [v for v in x if isinstance(x[v], dict) and "p99_us" in x[v]]
        print(f"  interleaved {r + 1}: " + ", ".join(f"{v} p99 {x[v]['p99_us']:.0f} us ({x[v]['preempted']} preempted)"
              for v in vs) + f"; live vs off {100 * x['live_vs_off_p99']:+.1f} %"
              + (f", live_other {100 * x['live_other_vs_off_p99']:+.1f} %" if a.compare_sidecar else ""),
              file=sys.stderr, flush=True)  # fmt: skip
    vs = INPROC_VARIANTS[1:] + (("live_other",) if a.compare_sidecar else ())
    rises = {v: [r[f"{v}_vs_off_p99"] for r in inprocs] for v in vs}
    pools = {v: pooled(inprocs, v) for v in vs}
    for r in inprocs:
        del r["_blocks"]
    live = pools["live"]
    return {f"{v}_vs_off_p99": median(rises[v]) for v in vs} | {
        "interleaved": inprocs, "pooled": pools,
        "cost": {"measure": "the loop's p99 with full-rate telemetry to a live zenoh.ext subscriber (cache on) "
                            "against telemetry off, over every cycle of the interleaved runs (95 % interval by "
                            "resampling blocks); runs: each run's own ratio",
                 "loop_p99_live_vs_off": live["ratio"], "ci95": live["ci95"], "runs": rises["live"],
                 "median_of_runs": median(rises["live"]), "budget": 0.10, "within_budget": live["ratio"] <= 0.10,
                 "sidecar": inprocs[0]["sidecar"], "loop_cpus": inprocs[0]["loop_cpus"],
                 "tools_off_the_loop_cpus": inprocs[0]["tools_off_the_loop_cpus"]},
    }  # fmt: skip


def bench_part(a: argparse.Namespace) -> dict[str, Any]:
    repeats, duration = (1, 1.6) if a.quick else (a.repeats, a.duration)
    runs: list[dict[str, Any]] = []
    failed: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="telemetry-bench-") as tmp:
        for r in range(repeats):
            for v in VARIANTS:
                run = bench_run(v, duration, bus_for(a.bus, len(runs) + len(failed)), Path(tmp))
                if "failed" in run:
                    print(
                        f"  run {r + 1}/{repeats} {v:<8} FAILED: {run['failed']}\n{run['logs']}",
                        file=sys.stderr,
                    )
                    failed.append(run)
                    continue
                runs.append(run)
                print(
                    f"  run {r + 1}/{repeats} {v:<8} p99 {run['p99_us']:8.0f} us", file=sys.stderr, flush=True
                )
    bench = {v: [x for x in runs if x["variant"] == v] for v in VARIANTS}
    return {"duration_s": duration, "repeats": repeats, "runs": runs, "failed_runs": failed,
            "p99_us": {v: median(x["p99_us"] for x in rs) if rs else float("nan") for v, rs in bench.items()},
            "p50_us": {v: median(x["p50_us"] for x in rs) if rs else float("nan") for v, rs in bench.items()}}  # fmt: skip


def report(doc: dict[str, Any], a: argparse.Namespace, out: Path) -> None:
    def ok(x: float) -> str:
        return "ok" if x <= 0.10 else "OVER"

    b = doc.get("bench", {})
    b50, b99 = b.get("p50_us", {}), b.get("p99_us", {})
    if "interleaved" in doc:
        inprocs, pools = doc["interleaved"], doc["pooled"]
        print("| telemetry | loop p50 / p90 / p99 / p99.9 (us) | p99 vs off, all cycles [95 % interval] | each run's | budget | bench p50 / p99 (us) |")  # fmt: skip
        print("|---|---:|---:|---:|---|---:|")
        rows = (("off", "off"), ("live", "full rate, live subscriber, cache on (history_s 2)"),
                ("live_nocache", "full rate, live subscriber, cache off (history_s 0)"),
                ("stalled", f"full rate, subscriber blocking {BLOCK_S:g} s per callback"),
                ("live_other", "live, cache on, the sidecar at the daemon's priority (other, nice 0)"))  # fmt: skip
        for v, label in rows:
            if v not in inprocs[0]:
                continue
            p = {q: median(r[v][q] for r in inprocs) for q in ("p50_us", "p90_us", "p99_us", "p99.9_us")}
            if v in pools:
                x = pools[v]
                cell = f"{100 * x['ratio']:+.1f} % [{100 * x['ci95'][0]:+.1f}, {100 * x['ci95'][1]:+.1f}]"
                runs = ", ".join(f"{100 * r[f'{v}_vs_off_p99']:+.1f}" for r in inprocs)
            else:
                cell, runs = "reference", ""
            verdict = "<= 10 %: " + ok(pools[v]["ratio"]) if v in ("live", "stalled") else ""
            bench_cell = f"{b50[v]:.0f} / {b99[v]:.0f}" if v in b50 else "—"
            print(f"| {label} | {p['p50_us']:.0f} / {p['p90_us']:.0f} / {p['p99_us']:.0f} / {p['p99.9_us']:.0f} | "
                  f"{cell} | {runs} | {verdict} | {bench_cell} |")  # fmt: skip
        r0 = inprocs[0]
        sc = r0["sidecar"]  # as the daemon would settle it (off the loop's CPUs)
        where = (f"the loop on CPU {r0['loop_cpus']}, " + ("the subscribers off it (isolcpus= emulated), "
                 if r0["tools_off_the_loop_cpus"] else "the subscribers anywhere, ")) if r0["loop_cpus"] else "nothing pinned, "  # fmt: skip
        print(f"\nLoop percentiles: medians over {len(inprocs)} in-process lockstep runs of {inprocs[0]['duration_s']:g} s "
              f"plant time (JT holding after the first {WARMUP_S:g} s), the variant switched every {a.block} cycles "
              f"(the same runs for all); 'p99 vs off' over every cycle of the runs, its interval by resampling "
              f"blocks; each run's own ratio beside it. {where}sidecar: {sc['policy']}, nice +{sc['nice']}, poll "
              f"{sc['poll_ms']:g} ms, CPUs {sc['cpu_affinity'] or 'any'}.")  # fmt: skip
    if "offer" in doc:
        o = doc["offer"]
        print(f"`TelemetryLink.offer` alone: p50 {o['p50_us']:.1f} us, p99 {o['p99_us']:.1f} us")
    if b:
        print(f"Bench: median over {b['repeats']} two-process runs of {b['duration_s']:g} s each (machine load shows "
              f"there).")  # fmt: skip
    if "join_gap" in doc:
        j = doc["join_gap"]
        print(f"Join gap (tool waiting before the daemon, {len(j['trials'])} trials): a plain subscriber's first cycle "
              f"median {j['median_gap_cycles']}, max {j['max_gap_cycles']} (ms at 1 kHz); the Follower lost "
              f"{j['follower_lost_total']} in all ({j['trials_history_short']} trials' history came back short and "
              f"was fetched again: {j['follower_late_total']} samples)")  # fmt: skip
    print(f"JSON: {out}")


if __name__ == "__main__":
    sys.exit(main())
