"""Controller core benchmark: the compute time of one `ControllerCore.step` (a script, not a test: it measures
this machine).

    .venv/bin/python benchmarks/core.py [--out results/bench/core.json] [--scenario NAME] [--duration S]
                                        [--quick] [--profile core.html]

A realistic closed loop: the shipped paper scenario (default: JT, limited sensing through the Kalman filter,
model errors: the most expensive path) runs in the in-process lockstep harness, plant and controller joined
through their codecs as on the bus; only the controller's `step` is timed (perf_counter_ns around the call,
garbage collector left on as in the daemon). Reports p50/p99/max over the enabled cycles and over all cycles,
and the same in thread CPU time (what the step costs, without the preemption a shared machine adds), as JSON
(--out) and one markdown line on stdout. The target (issue 8) is p99 <= 100 us. Compare runs made on
the same machine, back to back; PYTHONPATH=DIR benchmarks an older copy of `controller` in DIR.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))  # appended: PYTHONPATH=DIR benchmarks an older copy of controller in DIR

from controller.core import ControllerCore  # noqa: E402
from hil.bench.cli import load_scenario  # noqa: E402
from hil.bench.inprocess import Wire  # noqa: E402
from hil.bench.run import effective_configs  # noqa: E402
from plant_emulator.core import PlantCore  # noqa: E402

TARGET_P99_US = 100.0
DEFAULT_SCENARIO = "7-jt-limited-kalman-model-errors.toml"


def _stats(us: np.ndarray) -> dict[str, float]:
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
        "n": len(us),
    }


def _time(f: Callable[[], object], n: int = 3000) -> dict[str, float]:
    ts = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        f()
        ts[i] = clock() - t0
    us = ts / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def library_floor(ctrl: ControllerCore, updates: np.ndarray) -> dict[str, Any]:
    """What the libraries the cycle must call cost alone, on the controller's own model and filter after
    the run: filterpy's predict (every cycle) and update (one per measurement), and the Pinocchio calls
    of one cycle (crba, nonLinearEffects, two computeGeneralizedGravity, computeFrameJacobian with the
    frame placement, centerOfMass). Summed per cycle over the run's own mix of measurement updates, at
    each call's p50: a lower bound of any cycle in this stack, before the controller's own work."""
    import pinocchio as pin
    from filterpy.kalman import predict as kf_predict

    est, vm, mm = ctrl.est, ctrl.vm, ctrl.mm
    assert est is not None and vm is not None
    kf = est.kf
    x0, P0 = kf.x.copy(), kf.P.copy()

    def update(z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        kf.x, kf.P = x0.copy(), P0.copy()
        kf.dim_z = len(z)
        kf.update(z, R=R, H=H)

    H_arm = np.zeros((3, est.F.shape[0]))
    H_arm[:, 17:20] = np.eye(3)
    u = np.zeros(6)
    calls = {
        "filterpy predict (21 states)": _time(lambda: kf_predict(x0, P0, est.F, est.Q, u, est.B)),
        "filterpy update, inclinometer (2)": _time(lambda: update(np.zeros(2), est.R_incl, est.H_incl)),
        "filterpy update, ultrasonic (1)": _time(lambda: update(np.zeros(1), est.R_usnd, est.H_usnd)),
        "filterpy update, arm force (3)": _time(lambda: update(np.zeros(3), est.R_force, H_arm)),
    }
    kf.x, kf.P = x0, P0
    q = vm._q.copy()
    v = np.zeros(mm.model.nv)
    model, data, ee = mm.model, mm.data, mm.ee_id
    pin_calls = {
        "pin.crba": lambda: pin.crba(model, data, q),
        "pin.nonLinearEffects": lambda: pin.nonLinearEffects(model, data, q, v),
        "pin.computeGeneralizedGravity": lambda: pin.computeGeneralizedGravity(model, data, q),
        "pin.computeFrameJacobian + updateFramePlacement": lambda: (
            pin.computeFrameJacobian(model, data, q, ee, pin.LOCAL_WORLD_ALIGNED),
            pin.updateFramePlacement(model, data, ee),
        ),
        "pin.centerOfMass": lambda: pin.centerOfMass(model, data, q),
    }
    calls |= {name: _time(f) for name, f in pin_calls.items()}
    p50 = {name: c["p50_us"] for name, c in calls.items()}
    pin_cycle = sum(p50[n] for n in pin_calls) + p50["pin.computeGeneralizedGravity"]  # G and arm weight
    mean_update = float(np.mean([v for n, v in p50.items() if "update" in n]))
    per_cycle = p50["filterpy predict (21 states)"] + pin_cycle + updates * mean_update
    return {
        "calls": calls,
        "per_cycle_p50_us": float(np.percentile(per_cycle, 50)) if len(per_cycle) else None,
        "per_cycle_p99_us": float(np.percentile(per_cycle, 99)) if len(per_cycle) else None,
    }


def run(scenario: str, duration: float | None, profile: str | None) -> dict[str, Any]:
    scn = load_scenario(scenario).model_copy(update={"security": False})
    plant_cfg, ctrl_cfg = effective_configs(scn, Path("/nonexistent"), "virtual:bench-core")
    plant_cfg = plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None})})
    plant = PlantCore(plant_cfg)
    ctrl = ControllerCore(ctrl_cfg)
    wire = Wire(plant)
    steps = round((duration or scn.duration) / plant_cfg.dt)
    ns = np.zeros(steps)
    cpu = np.zeros(steps)
    active = np.zeros(steps, dtype=bool)
    updates = np.zeros(steps, dtype=int)  # Kalman measurement updates (taken or gated) in each cycle
    seen = 0
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    profiler = None
    if profile:
        from pyinstrument import Profiler

        profiler = Profiler(interval=0.0001)
    for k in range(steps):
        frames, rejections = wire.to_controller()
        if profiler is not None:
            profiler.start()
        c0, t0 = cpu_clock(), clock()
        cyc = ctrl.step(frames, k * plant_cfg.dt, rejections)
        ns[k], cpu[k] = clock() - t0, cpu_clock() - c0
        if profiler is not None:
            profiler.stop()
        active[k] = cyc.record.active
        if ctrl.est is not None:
            n = sum(t.accepted + t.gated for t in (ctrl.est.incl, ctrl.est.usnd, ctrl.est.arm))
            updates[k], seen = n - seen, n
        wire.to_plant(cyc)
        plant.advance()
    if profiler is not None and profile:
        Path(profile).write_text(profiler.output_html())
        print(profiler.output_text(unicode=True, color=False, show_all=False), file=sys.stderr)
    us, cpu_us = ns / 1e3, cpu / 1e3
    return {
        "scenario": scn.name,
        "law": scn.enable.law,
        "sensing": scn.enable.sensing,
        "cycles": steps,
        "enabled": _stats(us[active]) if active.any() else None,
        "all": _stats(us),
        "enabled_cpu": _stats(cpu_us[active]) if active.any() else None,
        "load_avg_1min": float(Path("/proc/loadavg").read_text().split()[0])
        if Path("/proc/loadavg").exists()
        else None,
        "updates_per_cycle": {str(i): int((updates[active] == i).sum()) for i in range(4)},
        "library_floor": library_floor(ctrl, updates[active]),
        "final_state": ctrl.safety.state.name,
        "target_p99_us": TARGET_P99_US,
        "machine": f"{platform.machine()} {platform.processor()}, Python {platform.python_version()}",
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench/core.json")
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO, help="a shipped scenario (name or path)")
    ap.add_argument("--duration", type=float, default=None, help="s of plant time (default: the scenario's)")
    ap.add_argument("--quick", action="store_true", help="2.5 s of plant time (a smoke test)")
    ap.add_argument("--profile", default=None, help="write a pyinstrument HTML profile of the steps here")
    a = ap.parse_args(argv)
    res = run(a.scenario, 2.5 if a.quick else a.duration, a.profile)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    s = res["enabled"] or res["all"]
    c = res["enabled_cpu"] or s
    verdict = "meets" if s["p99_us"] <= TARGET_P99_US else f"misses ({s['p99_us'] / TARGET_P99_US:.1f}x)"
    print(
        f"| controller core step ({res['scenario']}, {res['law']}/{res['sensing']}, {s['n']} enabled cycles) "
        f"| p50 {s['p50_us']:.0f} us | p99 {s['p99_us']:.0f} us | max {s['max_us']:.0f} us "
        f"| CPU p50 {c['p50_us']:.0f} us, p99 {c['p99_us']:.0f} us | load {res['load_avg_1min']} "
        f"| target p99 <= {TARGET_P99_US:.0f} us: {verdict} |"
    )
    fl = res["library_floor"]
    print(f"\nMeasurement updates per enabled cycle (count of cycles): {res['updates_per_cycle']}")
    print("| library call alone | p50 (us) | p99 (us) |\n|---|---:|---:|")
    for name, c in fl["calls"].items():
        print(f"| {name} | {c['p50_us']:.1f} | {c['p99_us']:.1f} |")
    print(
        f"\nLibraries alone, per cycle of this run (at each call's p50): p50 {fl['per_cycle_p50_us']:.0f} us, "
        f"p99 {fl['per_cycle_p99_us']:.0f} us, of the {TARGET_P99_US:.0f} us budget"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
