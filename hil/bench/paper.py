"""`hil bench paper`: the seed paper's section IV as a suite of lockstep scenarios, with a markdown table
side by side with the paper's numbers and the equivalents of its Fig. 3, 4, 6 and 7."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.run import RunResult, reference, run_many
from hil.bench.verdict import outcome_of
from hil.bus import DEFAULT_UDP_PORT, parse_spec
from hil.config.scenario import ScenarioConfig
from hil.preflight import check_scenario

FIGURES = {
    "fig3_pd_error.png": ("Fig. 3: joint PD, end-effector error (vehicle locked vs free)", ["pd-locked", "pd-free"], "error"),
    "fig4_pd_vehicle.png": ("Fig. 4: vehicle linear motion during the joint-PD move", ["pd-free"], "vehicle"),
    "fig6_jt_model_errors.png": ("Fig. 6: extended JT, with and without model errors",
                                 ["jt-ideal", "jt-ideal-model-errors", "jt-ideal-model-errors-compensated"], "error"),
    "fig7_jt_sensing.png": ("Fig. 7: extended JT with and without endpoint sensing",
                            ["jt-ideal", "jt-limited-exact", "jt-limited-kalman", "jt-limited-kalman-model-errors",
                             "jt-limited-kalman-model-errors-compensated"],
                            "error"),
}  # fmt: skip


def paper_scenarios() -> list[ScenarioConfig]:
    return [load_scenario(p) for p in sorted((scenario_dir() / "paper").glob("*.toml"))]


def _bus_for(base: str | None, i: int) -> str | None:
    """Each scenario on its own bus: by default an address of its own (hil.bench.busaddr, so two suites
    side by side do not meet either), else udp_multicast ports offset by the scenario's index."""
    if base is None:
        return None
    s = parse_spec(base)
    if s.kind == "udp_multicast":
        return f"udp_multicast:{s.channel}:{(s.port or DEFAULT_UDP_PORT) + i}"
    return base  # socketcan / virtual: one bus, so run one scenario at a time


def _fmt(x: float | None, nd: int = 1) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def table(results: list[RunResult], scns: list[ScenarioConfig]) -> str:
    rows = [
        "| case | max error [mm] (paper) | steady state [mm] (paper) | settling [s] (paper) | peak pitch [mrad] | spec |",
        "|---|---|---|---|---|---|",
    ]
    for r, s in zip(results, scns, strict=True):
        m, p = r.metrics, s.paper
        if m is None or r.metrics_note:
            rows.append(f"| {s.name} | {outcome_of(r)} | | | | |")
            continue
        settle = _fmt(m.settling_s, 2) if m.settled else f">{_fmt(m.settling_s, 2)}"
        verdict = "meets" if not _spec_failures(m) else "fails"
        rows.append(
            f"| {s.name} | {_fmt(m.max_error_mm)} ({_fmt(p.get('max_error_mm'))}) | {_fmt(m.steady_state_mm)} "
            f"({_fmt(p.get('steady_state_mm'))}) | {settle} ({_fmt(p.get('settling_s'), 2)}) | "
            f"{_fmt(m.peak_pitch_mrad)} | {verdict} |"
        )
    return "\n".join(rows)


def _spec_failures(m: object) -> list[str]:
    from hil.bench.metrics import Metrics

    assert isinstance(m, Metrics)
    out = []
    if m.max_error_mm >= 20.0:
        out.append("max")
    if m.steady_state_mm >= 10.0:
        out.append("ss")
    if m.settling_s >= 0.4 or not m.settled:
        out.append("settle")
    return out


def run_paper(out: Path, jobs: int = 2, bus: str | None = None, plots: bool = True) -> int:
    scns = paper_scenarios()
    for s in scns:
        check_scenario(s, s.name)
    out.mkdir(parents=True, exist_ok=True)
    if bus is not None and parse_spec(bus).kind != "udp_multicast":
        jobs = 1
    t0 = time.monotonic()
    print(f"hil bench paper: {len(scns)} lockstep scenarios, {jobs} at a time -> {out}", file=sys.stderr)
    results = run_many([(s, out / s.name, _bus_for(bus, i)) for i, s in enumerate(scns)], jobs, plots)
    wall = time.monotonic() - t0
    md = table(results, scns)
    stamp = time.strftime("%Y-%m-%d %H:%M")
    (out / "table.md").write_text(f"<!-- hil bench paper, {stamp}, {wall:.0f} s -->\n{md}\n")
    (out / "summary.json").write_text(json.dumps(
        {r.name: {"verdict": outcome_of(r).kind, "reason": outcome_of(r).reason, "passed": r.passed,
                  "failures": r.failures, "metrics": r.metrics.as_dict() if r.metrics else None,
                  "metrics_judged": r.metrics is not None and not r.metrics_note}
         for r in results}, indent=2))  # fmt: skip
    if plots:
        _figures(results, scns, out)
    print(md)
    print(f"\n{sum(r.passed for r in results)}/{len(results)} scenarios met their expectations in {wall:.0f} s; "
          f"table: {out / 'table.md'}")  # fmt: skip
    return 0 if all(r.passed for r in results) else 1


def _figures(results: list[RunResult], scns: list[ScenarioConfig], out: Path) -> None:
    from hil.bench.figures import compare_figure
    from plant_emulator.truth import load_truth

    runs = {}
    for r, s in zip(results, scns, strict=True):
        if (r.out / "truth.npz").exists():
            cols, meta = load_truth(r.out / "truth.npz")
            ref = reference(s, s.plant, np.array(meta["shoulder_V"]))
            if ref is not None:
                runs[s.name] = (s.name, cols, ref)
    for fname, (title, names, what) in FIGURES.items():
        chosen = [runs[n] for n in names if n in runs]
        if chosen:
            compare_figure(chosen, title, out / fname, what)
