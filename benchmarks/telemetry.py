"""What telemetry costs the control loop, with no subscriber, a live one, and one blocking 5 s inside
every callback; what the publishers' cache (zenoh.ext, `history_s`) adds; the hand-off's own cost
(`TelemetryLink.offer`, the copy into the sidecar's ring) alone; and how late a tool started before the
daemon joins (what the cache must hold). Every variant uses the daemon's own hand-off: hil.telemetry.link, a
shared-memory ring read by the telemetry sidecar process (hil.telemetry.sidecar).

    python benchmarks/telemetry.py [--out results/bench/telemetry.json] [--repeats 2] [--quick]

Two measurements, because a shared machine's load drifts more than telemetry costs:
* interleaved (the budget's figures): one lockstep closed loop in this process on the engines of the default
  configuration (compiled: what the daemon runs), the variant switched every `--block` cycles, so all see the
  same load. The cycle time is what the daemon times (frames in, command, the rest of the cycle, the
  hand-off of the binary record into the sidecar's ring); between cycles the loop waits as the daemon
  waits on its bus;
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


def interleaved(duration: float, block: int) -> dict[str, Any]:
    """One lockstep closed loop in this process (hil.bench.inprocess's cores and codecs, no bus), the
    telemetry variant switched every `block` cycles: off, full rate to a live subscriber, full rate to a
    subscriber stuck in its callback. The same run for all three, so machine load drifts alike. Each
    telemetry variant has its own sidecar process (hil.telemetry.link), as the daemon has. Between cycles
    the loop waits BUS_WAIT_S as the daemon waits on its bus, and after each block until that block's
    samples are published, so no block pays for another."""
    from controller.engine import RING_MAIL
    from controller.engine import make_engine as make_controller
    from hil.bench.cli import load_scenario
    from hil.bench.run import effective_configs
    from hil.config.common import TelemetryConfig, ZenohConfig
    from hil.config.scenario import ScenarioConfig
    from hil.telemetry.link import TelemetryLink
    from plant_emulator.engine import make_engine as make_plant

    d = load_scenario("ci-vcan-short.toml").model_dump(mode="json") | {
        "security": False,
        "duration": duration,
    }
    with tempfile.TemporaryDirectory() as tmp:
        plant_cfg, ctrl_cfg = effective_configs(ScenarioConfig.model_validate(d), Path(tmp), "virtual:x")
    sinks: dict[str, TelemetryLink | None] = {"off": None}
    children = []
    for variant, wait, history in (("live", 0.0, 2.0), ("live_nocache", 0.0, 0.0), ("stalled", BLOCK_S, 2.0)):
        ep, vehicle = f"tcp/127.0.0.1:{free_port()}", f"inproc-{variant}"
        children.append(start_subscriber(ep, vehicle, wait))
        tcfg = TelemetryConfig(vehicle=vehicle, history_s=history, zenoh=ZenohConfig(connect=(ep,)))
        sinks[variant] = TelemetryLink(tcfg)
    # the engines the configurations name (compiled by default), driven as the daemon drives its engine:
    # the frames in, the command, the rest of the cycle, then the telemetry hand-off of the binary record
    plant, ctrl = make_plant(plant_cfg, secure=False), make_controller(ctrl_cfg)
    steps = round(duration / plant_cfg.dt)
    warmup = round(WARMUP_S / plant_cfg.dt)  # start, enable at 0.2 s, the move of 0.3-0.9 s: not steady
    times: dict[str, list[float]] = {v: [] for v in INPROC_VARIANTS}
    tx = plant.sample(True)
    attached = None
    for k in range(steps):
        variant = INPROC_VARIANTS[((k - warmup) // block) % len(INPROC_VARIANTS)] if k >= warmup else "warmup"
        sink = sinks.get(variant)
        if sink is not None and sink is not attached:  # untimed: the engine writes into this block's ring
            sink.attach(ctrl)
            attached = sink
        t0 = time.perf_counter()
        ctrl.receive(tx)
        rx = ctrl.command(k * plant_cfg.dt)
        tail = ctrl.finish()
        _ = ctrl.state, ctrl.refused  # the daemon reads both every cycle (its journal)
        if sink is not None and (ctrl.offer_ring() & RING_MAIL or sink.pending):  # the daemon's hand-off
            sink.service()
        if k >= warmup:
            times[variant].append(time.perf_counter() - t0)
        time.sleep(BUS_WAIT_S)  # the daemon waits on the bus here
        if k >= warmup and (k - warmup + 1) % block == 0 and sink is not None:
            while not published(sink):  # untimed: the next block must not pay for this one's publishing
                time.sleep(1e-3)
        tx = plant.cycle(rx + tail if tail else rx, True)
    counters = {}
    for v, sink in sinks.items():
        if sink is not None:
            sink.close()
            counters[v] = sink.counters()
    for c in children:
        c.kill()
        c.wait(30)
    out: dict[str, Any] = {"duration_s": duration, "warmup_s": WARMUP_S, "block_cycles": block,
                           "telemetry": counters, "engines": {"controller": ctrl.name, "plant": plant.kind}}  # fmt: skip
    for v, ts in times.items():
        a = np.array(ts) * 1e6
        out[v] = {
            "cycles": len(a),
            "p50_us": float(np.percentile(a, 50)),
            "p99_us": float(np.percentile(a, 99)),
        }
    return out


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
        rep = f.report()[raw_key]
        out.append({"gap_cycles": first[0] if first else None, "connected_after_s": holder["t_connected"] - t_up,
                    "follower": rep})  # fmt: skip
        tel.close()
        f.close()
        release(holder["plain"], holder["session"])
    gaps = [o["gap_cycles"] for o in out if o["gap_cycles"] is not None]
    return {"trials": out, "max_gap_cycles": max(gaps) if gaps else None,
            "median_gap_cycles": median(gaps) if gaps else None,
            "follower_lost_total": sum(o["follower"]["lost"] for o in out)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench/telemetry.json")
    ap.add_argument("--repeats", type=int, default=2, help="bench runs per variant (two processes on a bus)")
    ap.add_argument("--inproc-s", type=float, default=16.0, help="s of plant time of the interleaved run")
    ap.add_argument("--join-trials", type=int, default=8, help="tool-before-daemon trials (the join gap)")
    ap.add_argument("--inproc-repeats", type=int, default=3, help="interleaved runs (the figures: medians)")
    ap.add_argument("--block", type=int, default=200, help="cycles per variant block in the interleaved run")
    ap.add_argument("--duration", type=float, default=3.0, help="s of plant time per run")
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
    repeats, duration = (1, 1.6) if a.quick else (a.repeats, a.duration)
    inprocs = []
    for r in range(1 if a.quick else a.inproc_repeats):
        inprocs.append(interleaved(4.0 if a.quick else a.inproc_s, a.block))
        print(
            f"  interleaved {r + 1}: " + ", ".join(f"{v} p99 {inprocs[-1][v]['p99_us']:.0f} us" for v in INPROC_VARIANTS),
            file=sys.stderr, flush=True,
        )  # fmt: skip
    inproc = inprocs[0]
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
    b99 = {v: median(x["p99_us"] for x in rs) if rs else float("nan") for v, rs in bench.items()}
    b50 = {v: median(x["p50_us"] for x in rs) if rs else float("nan") for v, rs in bench.items()}
    offer = offer_cost(2000 if a.quick else 20000)
    join = join_gap(2 if a.quick else a.join_trials)
    print(f"  join gap: max {join['max_gap_cycles']} cycles, follower lost {join['follower_lost_total']}",
          file=sys.stderr, flush=True)  # fmt: skip
    i99 = {v: median(r[v]["p99_us"] for r in inprocs) for v in INPROC_VARIANTS}
    i50 = {v: median(r[v]["p50_us"] for r in inprocs) for v in INPROC_VARIANTS}
    # each run's own ratio (the variants of one run share its load), then the median over the runs
    stalled_rise = median(r["stalled"]["p99_us"] / r["off"]["p99_us"] - 1.0 for r in inprocs)
    publish_cost = median(r["live"]["p99_us"] / r["off"]["p99_us"] - 1.0 for r in inprocs)
    nocache_cost = median(r["live_nocache"]["p99_us"] / r["off"]["p99_us"] - 1.0 for r in inprocs)
    doc = {
        "interleaved": inprocs, "stalled_vs_off_p99": stalled_rise, "live_vs_off_p99": publish_cost,
        "live_nocache_vs_off_p99": nocache_cost, "join_gap": join,
        "offer": offer, "offer_p99_over_loop_p99": offer["p99_us"] / i99["off"],
        "bench": {"duration_s": duration, "repeats": repeats, "p99_us": b99, "p50_us": b50, "runs": runs,
                  "failed_runs": failed},
        "block_s": BLOCK_S, "budget": {"stalled_vs_off_p99": 0.10, "live_vs_off_p99": 0.10},
    }  # fmt: skip
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))

    def ok(x: float) -> str:
        return "ok" if x <= 0.10 else "OVER"

    print("| telemetry | loop p50 (us) | loop p99 (us) | p99 vs off | budget | bench p50 / p99 (us) |")
    print("|---|---:|---:|---:|---|---:|")
    rows = (("off", "off", ""), ("live", "full rate, live subscriber, cache on (history_s 2)", ok(publish_cost)),
            ("live_nocache", "full rate, live subscriber, cache off (history_s 0)", ""),
            ("stalled", f"full rate, subscriber blocking {BLOCK_S:g} s per callback", ok(stalled_rise)))  # fmt: skip
    for v, label, verdict in rows:
        rise = {"live": publish_cost, "live_nocache": nocache_cost, "stalled": stalled_rise}.get(v)
        bench_cell = f"{b50[v]:.0f} / {b99[v]:.0f}" if v in b50 else "—"
        print(f"| {label} | {i50[v]:.0f} | {i99[v]:.0f} | {f'{100 * rise:+.1f} %' if rise is not None else 'reference'} | "
              f"{'<= 10 %: ' + verdict if verdict else ''} | {bench_cell} |")  # fmt: skip
    print(f"| `TelemetryLink.offer` alone | {offer['p50_us']:.1f} | {offer['p99_us']:.1f} | "
          f"{100 * doc['offer_p99_over_loop_p99']:.2f} % of loop p99 | | |")  # fmt: skip
    print(
        f"\nLoop p50/p99: medians over {len(inprocs)} in-process lockstep runs of {inproc['duration_s']:g} s plant "
        f"time (JT holding after the first {WARMUP_S:g} s), the variant switched every {a.block} cycles (the same run "
        f"for all four; 'p99 vs off' is the median of each run's own ratio). Bench: median over {repeats} "
        f"two-process runs of {duration:g} s each (machine load shows there). JSON: {out}"
    )
    print(
        f"Join gap (tool waiting before the daemon, {len(join['trials'])} trials): a plain subscriber's first cycle "
        f"median {join['median_gap_cycles']}, max {join['max_gap_cycles']} (ms at 1 kHz); the Follower lost "
        f"{join['follower_lost_total']} in all"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
