"""benchmarks/telemetry.py's interleaved measurement (the budget's figures): one lockstep closed loop in
this process, the telemetry variant switched every block of cycles, and the pooled p99 ratio with its
resampled interval; with the subscriber children every variant but "off" publishes to (the script itself,
`--subscriber`)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

SCRIPT = Path(__file__).with_name("telemetry.py")  # its `--subscriber` mode is `subscriber` below
# live_nocache: history_s = 0 (no zenoh.ext cache)
INPROC_VARIANTS = ("off", "live", "live_nocache", "stalled")
BLOCK_S = 5.0  # s a stalled subscriber blocks in each callback
WARMUP_S = 1.0  # s of plant time left out of the interleaved statistics
BUS_WAIT_S = 5e-4  # s between cycles: the daemon waits about this long in bus.recv for the plant (lockstep)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


def start_subscriber(endpoint: str, vehicle: str, block: float) -> subprocess.Popen[str]:
    child = subprocess.Popen([sys.executable, str(SCRIPT), "--subscriber", endpoint, vehicle, str(block)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert child.stdout is not None and child.stdout.readline().strip() == "ready"
    return child


def published(link: Any) -> bool:
    """Whether the sidecar has published every sample the link's ring took."""
    c = link.counters()
    return bool(c["published_raw"] + c["errors"] >= c["offered"] - c["dropped"])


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
