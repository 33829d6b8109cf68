"""Controller cycle benchmark: one cycle of each engine (controller.engine), frames in to frames out (a script,
not a test: it measures this machine).

    .venv/bin/python benchmarks/core.py [--out results/bench/core.json] [--scenario NAME] [--duration S]
                                        [--quick] [--engines compiled,python]

A realistic closed loop per engine: the shipped paper scenario (default: JT, limited sensing through the
Kalman filter, model errors: the most expensive path) in lockstep in this process, the plant emulator's frames
from its engine (plant_emulator.engine, compiled) as one raw-frame blob per step, as on the bus. Timed: `engine.step(blob, now)`, i.e. the
compiled cycle as the daemon runs it (decode and check every frame, the core, encode and MAC the valve command
and the status), in wall time (perf_counter_ns) and in thread CPU time (what the cycle costs, without the
preemption a shared machine adds), with the garbage collector frozen and off as in the daemon's enabled loop;
and `command` alone (the part before the valve frame can go out); then the same frames replayed into a fresh
engine of the same kind (the same cycles again, deterministic) with nothing in between: the controller alone
in its process, as the daemon runs it (the closed loop's plant evicts the cycle's data between calls). Reports p50/p99/max over the enabled cycles
as JSON (--out; keys core.compiled.p99_us, core.python.p99_us, ...) and a markdown table on stdout. Targets
(issue 13): compiled CPU p50 <= 20 us, p99 <= 50 us. On a shared machine the figures are indicative: repeat.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))

from _report import machine, write  # noqa: E402

from controller.engine import make_engine  # noqa: E402
from hil.bench.cli import load_scenario  # noqa: E402
from hil.bench.run import effective_configs  # noqa: E402
from hil.codec import Codec, Frame  # noqa: E402
from hil.frames import unpack  # noqa: E402
from plant_emulator.engine import make_engine as make_plant  # noqa: E402

TARGET_CPU_P50_US, TARGET_CPU_P99_US = 20.0, 50.0
DEFAULT_SCENARIO = "7-jt-limited-kalman-model-errors.toml"


def _stats(us: np.ndarray) -> dict[str, float]:
    if len(us) == 0:
        return {}
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "mean_us": float(us.mean()), "n": len(us)}  # fmt: skip


def run(scenario: str, duration: float | None, engine: str) -> dict[str, Any]:
    scn = load_scenario(scenario).model_copy(update={"security": False})
    plant_cfg, ctrl_cfg = effective_configs(scn, Path("/nonexistent"), "virtual:bench-core")
    plant_cfg = plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None})})
    plant = make_plant(plant_cfg, secure=False)  # the plant's engine (compiled unless the scenario says)
    wire = Codec(None, require_auth=False)  # reads the commands' ACTIVE, outside the timed calls
    eng = make_engine(ctrl_cfg.model_copy(update={"engine": engine}))
    steps = round((duration or scn.duration) / plant_cfg.dt)
    wall, cpu, cmd_cpu = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    active = np.zeros(steps, dtype=bool)
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    blobs: list[bytes] = []
    gc.collect()
    gc.freeze()
    gc.disable()  # as the daemon's loop (controller.daemon): no collection inside a cycle
    try:
        for k in range(steps):
            blob = plant.sample(lockstep=True)
            blobs.append(blob)
            now = k * plant_cfg.dt
            if k % 2:  # the whole cycle
                c0, t0 = cpu_clock(), clock()
                out = eng.step(blob, now)
                wall[k], cpu[k] = clock() - t0, cpu_clock() - c0
            else:  # the daemon's order: receive, command (timed alone), send, finish
                c0, t0 = cpu_clock(), clock()
                eng.receive(blob)
                out = eng.command(now)
                cmd_cpu[k] = cpu_clock() - c0
                out += eng.finish()
                wall[k], cpu[k] = clock() - t0, cpu_clock() - c0
            plant.receive(out)
            item = wire.decode(unpack(out)[0])
            active[k] = isinstance(item, Frame) and item.name == "VALVE_CMD" and item.values["ACTIVE"] == 1.0
            plant.advance()
            if k % 2000 == 0:
                gc.collect()  # the plant's garbage, between timed calls
        # the same run again, replayed into a fresh engine of the same kind (deterministic: the same cycles)
        # with nothing between two calls: a process that runs the controller only, as the daemon's
        fresh = make_engine(ctrl_cfg.model_copy(update={"engine": engine}))
        replay = np.zeros(steps)
        step = fresh.step
        for k, blob in enumerate(blobs):
            c0 = cpu_clock()
            step(blob, k * plant_cfg.dt)
            replay[k] = cpu_clock() - c0
    finally:
        gc.enable()
        gc.unfreeze()
    on = active & (np.arange(steps) > 0)
    return {
        "replayed_cpu": _stats(replay[on] / 1e3),
        "cycles": steps,
        "enabled_cycles": int(on.sum()),
        "wall": _stats(wall[on] / 1e3),
        "cpu": _stats(cpu[on] / 1e3),
        "command_cpu": _stats(cmd_cpu[on & (np.arange(steps) % 2 == 0)] / 1e3),
        "final_state": eng.state.name,
        # the headline figures: the cycle alone in its process (the daemon's situation), CPU time; the closed
        # loop's (the plant's Python work between two calls) beside them
        "p50_us": _stats(replay[on] / 1e3).get("p50_us"),
        "p99_us": _stats(replay[on] / 1e3).get("p99_us"),
        "closed_loop_p50_us": _stats(cpu[on] / 1e3).get("p50_us"),
        "closed_loop_p99_us": _stats(cpu[on] / 1e3).get("p99_us"),
    }


def table(doc: dict[str, Any]) -> str:
    rows = [f"Measured {doc['machine']['date']} on {doc['machine']['cpu']} ({doc['machine']['cores']} cores), "
            f"load {doc['load_avg_1min']}; scenario {doc['scenario']}: one cycle, frames in to frames out "
            "(thread CPU time; wall in brackets).", "",
            "| engine | cycle p50 / p99 / max (µs) | command alone p50 / p99 (µs) | replayed alone p50 / p99 (µs) "
            "| enabled cycles | target (CPU) |", "|---|---|---|---|---:|---|"]  # fmt: skip
    for name, r in doc["core"].items():
        if not isinstance(r, dict) or "cpu" not in r:
            continue
        c, w, m, rp = r["cpu"], r["wall"], r["command_cpu"], r["replayed_cpu"]

        def verdict(x: dict[str, float]) -> str:
            return (
                "meets" if x["p50_us"] <= TARGET_CPU_P50_US and x["p99_us"] <= TARGET_CPU_P99_US else "misses"
            )

        target = (f"p50 ≤ {TARGET_CPU_P50_US:.0f}, p99 ≤ {TARGET_CPU_P99_US:.0f}: alone {verdict(rp)}, "
                  f"closed loop {verdict(c)}") if name == "compiled" else "reference"  # fmt: skip
        rows.append(f"| {name} | {c['p50_us']:.1f} / {c['p99_us']:.1f} / {c['max_us']:.0f} "
                    f"({w['p50_us']:.1f} / {w['p99_us']:.1f}) | {m['p50_us']:.1f} / {m['p99_us']:.1f} "
                    f"| {rp['p50_us']:.1f} / {rp['p99_us']:.1f} | {r['enabled_cycles']} | {target} |")  # fmt: skip
    if "speedup_p50" in doc["core"]:
        rows.append(f"\nCompiled against the Python reference: {doc['core']['speedup_p50']:.0f}× at p50, "
                    f"{doc['core']['speedup_p99']:.0f}× at p99.")  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench/core.json")
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO, help="a shipped scenario (name or path)")
    ap.add_argument("--duration", type=float, default=None, help="s of plant time (default: the scenario's)")
    ap.add_argument("--quick", action="store_true", help="2.5 s of plant time (a smoke test)")
    ap.add_argument("--engines", default="compiled,python")
    a = ap.parse_args(argv)
    duration = 2.5 if a.quick else a.duration
    core: dict[str, Any] = {}
    for engine in a.engines.split(","):
        print(f"{engine} engine ...", file=sys.stderr, flush=True)
        core[engine] = run(a.scenario, duration, engine)
    if "compiled" in core and "python" in core:
        core["speedup_p50"] = core["python"]["p50_us"] / core["compiled"]["p50_us"]
        core["speedup_p99"] = core["python"]["p99_us"] / core["compiled"]["p99_us"]
    loadavg = Path("/proc/loadavg")
    doc = {"core": core, "scenario": a.scenario, "machine": machine(),
           "load_avg_1min": float(loadavg.read_text().split()[0]) if loadavg.exists() else None,
           "targets": {"compiled_cpu_p50_us": TARGET_CPU_P50_US, "compiled_cpu_p99_us": TARGET_CPU_P99_US}}  # fmt: skip
    write(a.out, doc, table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
