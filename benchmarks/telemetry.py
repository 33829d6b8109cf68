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
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling modules below
from _telemetry_join import join_gap, offer_cost
from _telemetry_loop import (
    BLOCK_S,
    INPROC_VARIANTS,
    WARMUP_S,
    free_port,
    interleaved,
    pooled,
    subscriber,
)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
VARIANTS = ("off", "live", "stalled")  # of the two-process bench runs


def bus_for(base: str, i: int) -> str:
    """A udp_multicast bus of this run alone (port offset), so a lingering process cannot cross runs."""
    head, port = base.rsplit(":", 1)
    return f"{head}:{int(port) + i}"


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
