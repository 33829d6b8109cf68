"""Issue 15's acceptance as a scripted loop (until `hil bench sweep` exists): JT with limited sensing through
the Kalman filter, the paper's move, over random model errors, in process (hil.bench.inprocess, lockstep).

Each sample i draws, from its own generator (seed i, so any sample can be rerun alone with --first i -n 1):
  * a mass scale uniform(lo, hi) for each link of the controller's model (vehicle, turret, upper_arm, forearm:
    `[controller.model] link_mass_scale`), the model's payload left out (`payload_mass = 0`);
  * the plant's payload uniform(0, payload_max) kg (`[plant.model] payload_mass`), unknown to the controller;
  * the plant's sensor noise seed (`[plant.sensors] seed = i + 1`).
Each run is judged exactly as `hil bench run` judges the scenario (the paper's spec: < 20 mm during the move,
< 10 mm steady state, settled into 0.5 mm within 0.4 s, ENABLED at the end), and the filter's pitch estimate
is compared with the true pitch over the whole enabled run.

    nice -n 10 .venv/bin/python benchmarks/model_error_sweep.py -n 200 --jobs 2 --out results/sweep.json

JSON: `sweep.pass_rate`, `sweep.max_pitch_error_mrad`, one row per sample.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _report

LINKS = ("vehicle", "turret", "upper_arm", "forearm")
BASE = "6-jt-limited-kalman.toml"


def sample_errors(i: int, lo: float, hi: float, payload_max: float) -> tuple[dict[str, float], float]:
    rng = np.random.default_rng(i)
    scales = {name: float(rng.uniform(lo, hi)) for name in LINKS}
    return scales, float(rng.uniform(0.0, payload_max))


def run_sample(i: int, lo: float, hi: float, payload_max: float, compensation: bool | None,
               overrides: tuple[str, ...] = ()) -> dict[str, Any]:  # fmt: skip
    from hil.bench.cli import load_scenario
    from hil.bench.inprocess import run_scenario_inprocess

    scales, payload = sample_errors(i, lo, hi, payload_max)
    base = load_scenario(BASE)
    d = base.model_dump()
    d["security"] = False
    d["controller"]["model"].update(link_mass_scale=scales, payload_mass=0.0)
    if compensation is not None:
        d["controller"]["jt"]["mass_compensation"] = compensation
    d["plant"]["model"]["payload_mass"] = payload
    d["plant"]["sensors"]["seed"] = i + 1
    for item in overrides:  # "estimator.sigma_disturbance=30": a controller setting, for tuning
        path, value = item.split("=", 1)
        *parents, leaf = path.split(".")
        node = d["controller"]
        for k in parents:
            node = node[k]
        node[leaf] = json.loads(value)
    scn = type(base).model_validate(d)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        run = run_scenario_inprocess(scn, Path(tmp), record=True)
    recs, truth = run.records, run.truth
    enabled = np.array([r["state"] == 2 for r in recs])
    est_pitch = np.array([r["est_delta"][4] for r in recs])
    n = min(len(est_pitch), len(truth["rpy"]))
    err = np.abs(est_pitch[:n] - truth["rpy"][:n, 1])[enabled[:n]]
    m = run.metrics
    return {
        "sample": i, "scales": scales, "payload_kg": payload, "seed": i + 1, "passed": run.passed,
        "failures": run.failures, "final_state": run.final_state,
        "max_error_mm": m.max_error_mm if m else None, "steady_state_mm": m.steady_state_mm if m else None,
        "settling_s": m.settling_s if m else None,
        "max_pitch_error_mrad": float(err.max() * 1e3) if err.size else None,
        "sensing_at_end": recs[-1]["sensing"], "wall_s": time.monotonic() - t0,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=30, help="samples")
    ap.add_argument("--first", type=int, default=0, help="index of the first sample (its seed)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--scale", type=float, nargs=2, default=(0.8, 1.2), metavar=("LO", "HI"))
    ap.add_argument("--payload-max", type=float, default=25.0)
    ap.add_argument("--compensation", choices=("on", "off", "config"), default="config",
                    help="[controller.jt] mass_compensation (default: the scenario's)")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="a controller setting for every sample, e.g. estimator.sigma_disturbance=30")  # fmt: skip
    ap.add_argument("--samples", type=int, nargs="*", help="run these sample indices instead of a range")
    ap.add_argument("--out", default="results/model_error_sweep.json")
    a = ap.parse_args(argv)
    comp = {"on": True, "off": False, "config": None}[a.compensation]
    t0 = time.monotonic()
    idx = a.samples if a.samples else range(a.first, a.first + a.n)
    args = [(i, a.scale[0], a.scale[1], a.payload_max, comp, tuple(a.set)) for i in idx]
    rows: list[dict[str, Any]] = []
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            for row in ex.map(run_sample, *zip(*args, strict=True)):
                rows.append(row)
                _progress(row)
    else:
        for arg in args:
            rows.append(run_sample(*arg))
            _progress(rows[-1])
    passed = sum(r["passed"] for r in rows)
    pitch = [r["max_pitch_error_mrad"] for r in rows if r["max_pitch_error_mrad"] is not None]
    worst = max(pitch) if pitch else float("nan")
    over = sum(p > 10.0 for p in pitch)
    fin = [r for r in rows if r["max_error_mm"] is not None]
    doc = {
        "machine": _report.machine(), "wall_s": time.monotonic() - t0, "samples": len(rows),
        "scale": a.scale, "payload_max_kg": a.payload_max, "compensation": a.compensation,
        "sweep": {"pass_rate": passed / len(rows), "passed": passed, "max_pitch_error_mrad": worst,
                  "samples_pitch_over_10mrad": over,
                  "max_error_mm": max(r["max_error_mm"] for r in fin) if fin else None,
                  "max_steady_state_mm": max(r["steady_state_mm"] for r in fin) if fin else None,
                  "max_settling_s": max(r["settling_s"] for r in fin) if fin else None},
        "rows": rows,
    }  # fmt: skip
    s = doc["sweep"]
    md = (
        f"| samples | passed | pass rate | max pitch error [mrad] | > 10 mrad | max error [mm] | max ss [mm] "
        f"| max settling [s] |\n|---|---|---|---|---|---|---|---|\n| {len(rows)} | {passed} | "
        f"{100 * s['pass_rate']:.1f} % | {worst:.2f} | {over} | {_f(s['max_error_mm'])} | "
        f"{_f(s['max_steady_state_mm'])} | {_f(s['max_settling_s'], 3)} |"
    )
    _report.write(a.out, doc, md)
    return 0


def _f(x: float | None, nd: int = 2) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def _progress(r: dict[str, Any]) -> None:
    sc = " ".join(f"{v:.3f}" for v in r["scales"].values())
    print(f"#{r['sample']:3d} scales {sc} payload {r['payload_kg']:5.1f} kg: "
          f"{'PASS' if r['passed'] else 'FAIL'} max {_f(r['max_error_mm'])} mm ss {_f(r['steady_state_mm'])} "
          f"settle {_f(r['settling_s'], 3)} s pitch err {_f(r['max_pitch_error_mrad'])} mrad "
          f"{'; '.join(r['failures'])}", file=sys.stderr, flush=True)  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
