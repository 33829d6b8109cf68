"""A sweep's outputs: the table (Parquet and CSV), summary.md, the histograms and the pass/fail map.

The pass rate's interval is Wilson's score interval at 95 % (it stays inside [0, 1] and is honest at 0 or n
passes, where the normal approximation claims zero width). The worst samples are ranked by class (ERROR,
FAULT, REFUSED, FAIL before PASS) and then by the largest metric-to-limit ratio; each comes with the
command that re-runs it alone and a scenario TOML of its own for the two-process bench.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hil.bench.sweep import Sweep
from hil.bench.sweep_run import METRICS, Row

ORDER = {"ERROR": 0, "FAULT": 1, "REFUSED": 2, "FAIL": 3, "PASS": 4}
TAIL = ("settled", "judged", "verdict", "reason", "final_state", "wall_s", "cpu_s")
JUDGED = (
    "PASS",
    "FAIL",
)  # a FAULT or REFUSED run's metrics are not a move's (hil.bench.verdict); ERROR has none
PERCENTILES = (5, 25, 50, 75, 95)
WORST = 10
LABELS = {"max_error_mm": "max error during the move (mm)", "steady_state_mm": "steady-state error (mm)",
          "settling_s": "settling time (s)", "error_at_start_mm": "error at the move's start (mm)",
          "peak_heave_mm": "peak heave (mm)", "peak_pitch_mrad": "peak pitch (mrad)",
          "peak_roll_mrad": "peak roll (mrad)", "pitch_est_error_mrad": "max |pitch estimate - true| (mrad)",
          "valve_hf_rms_max_pct": "worst valve's RMS above 20 Hz over the hold (%)",
          "valve_chatter_max_hz": "worst valve's reversals over the hold (1/s)"}  # fmt: skip


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson's score interval of a binomial proportion k/n (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def columns(sweep: Sweep) -> list[str]:
    return ["index", *(p.name for p in sweep.params), *METRICS, *TAIL]


def normalise(r: Row) -> Row:
    """A journal row as a table row: JSON nulls back to NaN, `judged` from its class."""
    out = {k: (float("nan") if v is None and k in (*METRICS, "wall_s", "cpu_s") else v) for k, v in r.items()}
    out["judged"] = out["verdict"] in JUDGED
    return out


def limits(sweep: Sweep) -> dict[str, float]:
    """The spec limits of the base scenario's [expect] (the metrics it judges)."""
    e = sweep.base.get("expect", {})
    return {k: float(e[k]) for k in ("max_error_mm", "steady_state_mm", "settling_s") if e.get(k)}


def write_table(rows: list[Row], sweep: Sweep, out: Path) -> tuple[Path, Path]:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    cols = columns(sweep)
    data = {c: [r.get(c) for r in rows] for c in cols}
    for m in (*METRICS, "wall_s", "cpu_s"):
        data[m] = [float("nan") if v is None else float(v) for v in data[m]]
    table = pa.table({c: _column(v) for c, v in data.items()})
    pq.write_table(table, out / "samples.parquet")
    pacsv.write_csv(table, out / "samples.csv")
    return out / "samples.parquet", out / "samples.csv"


def _column(v: list[Any]) -> Any:
    """One Arrow column; a parameter whose values mix strings and numbers (a `choice`) as strings."""
    import pyarrow as pa

    try:
        return pa.array(v)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([str(x) for x in v])


def _ratio(r: Row, lim: dict[str, float]) -> float:
    vals = [float(r[k]) / v for k, v in lim.items() if r.get(k) is not None and np.isfinite(r[k])]
    return max(vals) if vals else math.inf


def worst(rows: list[Row], lim: dict[str, float], n: int = WORST) -> list[Row]:
    """Up to n/2 of the samples whose metrics are not judged (ERROR, FAULT, REFUSED: the earliest classes
    first), then the judged ones with the largest metric / limit, n in all."""
    ranked = sorted(rows, key=lambda r: (ORDER.get(r["verdict"], 0), -_ratio(r, lim), r["index"]))
    other = [r for r in ranked if not r["judged"]]
    judged = [r for r in ranked if r["judged"]]
    head = other[: max(n // 2, n - len(judged))]
    return head + judged[: n - len(head)]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "–" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def _pattern(reason: str) -> str:
    """A reason with its numbers masked, so samples failing the same way count together."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason) or "(none)"


def summary(rows: list[Row], sweep: Sweep, out: Path, command: str, info: dict[str, Any]) -> str:
    """summary.md's text."""
    lim = limits(sweep)
    n = len(rows)
    k = sum(r["verdict"] == "PASS" for r in rows)
    lo, hi = wilson(k, n)
    cfg = sweep.cfg.sweep
    lines = [f"# Sweep `{cfg.name}`", ""]
    if cfg.description:
        lines += [cfg.description, ""]
    lines += [f"- sweep file: `{sweep.path}`, base scenario `{cfg.scenario}`, seed {cfg.seed}, {n} samples",
              "- varied: " + ", ".join(f"`{p.name}` ({_describe(p)})" for p in sweep.params),
              f"- engine: {info.get('engine', '?')}, {info.get('workers', '?')} workers; "
              f"{info.get('ran', n)} samples run here in {info.get('wall_s', 0.0):.1f} s = "
              f"{info.get('rate', 0.0):.2f} samples/s" + (f" ({info['resumed']} resumed from the output)"
                                                            if info.get("resumed") else ""),
              f"- CPU time per sample: median {_median(rows, 'cpu_s'):.3f} s (its own thread CPU time; "
              f"with N idle cores a sweep runs at about N / that samples/s)",
              "", "## Pass rate", "",
              f"**{k} / {n} pass = {100.0 * k / max(n, 1):.1f} %** (95 % Wilson interval "
              f"{100 * lo:.1f} – {100 * hi:.1f} %)", ""]  # fmt: skip
    counts = Counter(r["verdict"] for r in rows)
    lines += ["| class | samples |", "|---|---|"]
    lines += [f"| {c} | {counts[c]} |" for c in sorted(counts, key=lambda c: ORDER.get(c, 0))]
    reasons = Counter(_pattern(str(r.get("reason") or "")) for r in rows if r["verdict"] != "PASS")
    if reasons:
        lines += ["", "Reasons (numbers masked), most common first:", ""]
        lines += [f"- {c} x `{why}`" for why, c in reasons.most_common(8)]
    judged = [r for r in rows if r["judged"]]
    lines += ["", "## Metrics", "", f"Over the {len(judged)} judged samples (PASS and FAIL: a FAULT's or a "
              "REFUSED run's errors are not a move's; they stay in the table, `judged` false).", "",
              "| metric | limit | " + " | ".join(f"p{p}" for p in PERCENTILES)
              + " | max | samples |", "|---|---|" + "---|" * (len(PERCENTILES) + 2)]  # fmt: skip
    for m in METRICS:
        v = np.array([r[m] for r in judged if r.get(m) is not None], dtype=float)
        v = v[np.isfinite(v)]
        if not len(v):
            continue
        pct = " | ".join(f"{x:.4g}" for x in np.percentile(v, PERCENTILES))
        lines.append(f"| {LABELS[m]} | {_fmt(lim.get(m, float('nan')))} | {pct} | {v.max():.4g} | {len(v)} |")
    names = [p.name for p in sweep.params]
    lines += ["", f"## The {min(WORST, n)} worst samples", "",
              "The samples not judged (ERROR, FAULT, REFUSED: their errors are not a move's, shown –), then the "
              "judged ones with the largest metric / limit. Re-run one alone with its command (in "
              "process, as the sweep ran it) or its scenario on the two-process bench (`hil bench run`).", "",
              "| # | " + " | ".join(names) + " | max error mm | steady mm | settling s | verdict | re-run |",
              "|---|" + "---|" * (len(names) + 5)]  # fmt: skip
    for r in worst(rows, lim):
        i = r["index"]
        scn = f"scenarios/{cfg.name}-{i:04d}.toml"
        cells = [_fmt(r.get(p)) for p in names] + [
            _fmt(r.get(m)) if r["judged"] else "–" for m in METRICS[:3]
        ]
        verdict = f"{r['verdict']} {r.get('reason') or ''}".strip().replace("|", "/")
        lines.append(f"| {i} | " + " | ".join(cells) + f" | {verdict} | `{command} --only {i}`, `{scn}` |")
    figs = [f for f in ("histograms.png", "map.png") if (out / f).exists()]
    if figs:
        lines += ["", "## Figures", "", *(f"![{f}]({f})" for f in figs)]
    return "\n".join(lines) + "\n"


def _median(rows: list[Row], key: str) -> float:
    v = np.array([r.get(key) for r in rows if r.get(key) is not None], dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else float("nan")


def _describe(p: Any) -> str:
    if p.dist == "uniform":
        return f"uniform {p.low:g}..{p.high:g}"
    if p.dist == "integers":
        return f"integers {int(p.low)}..{int(p.high)}"
    if p.dist == "normal":
        return f"normal {p.mean:g} ± {p.std:g}"
    vals = p.values if p.values is not None else p.grid()
    return f"{p.dist} of {len(vals)}"


def figures(rows: list[Row], sweep: Sweep, out: Path) -> list[Path]:
    """histograms.png (one panel per metric, the spec limit in red) and map.png (pass/fail over the two
    axes the sweep names)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = limits(sweep)
    made: list[Path] = []
    judged = [r for r in rows if r["judged"]]
    shown = [m for m in METRICS if np.isfinite(np.array([r.get(m) for r in judged], dtype=float)).any()]
    if shown:
        ncol = min(4, len(shown))
        nrow = math.ceil(len(shown) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.9 * nrow), squeeze=False)
        for ax, m in zip(axes.flat, shown, strict=False):
            v = np.array([r.get(m) for r in judged], dtype=float)
            v = v[np.isfinite(v)]
            ax.hist(v, bins=min(40, max(5, len(v) // 5)), color="#4c72b0")
            if m in lim:
                ax.axvline(lim[m], color="red", lw=1.5, label=f"limit {lim[m]:g}")
                ax.legend(fontsize=7)
            ax.set_xlabel(LABELS[m], fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(shown) :]:
            ax.set_visible(False)
        fig.suptitle(f"{sweep.cfg.sweep.name}: the {len(judged)} judged of {len(rows)} samples", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "histograms.png", dpi=110)
        plt.close(fig)
        made.append(out / "histograms.png")
    axes_names = sweep.axes
    if axes_names is not None:
        a, b = axes_names
        fig, ax = plt.subplots(figsize=(6.0, 4.6))
        style = {"PASS": ("o", "#2ca02c"), "FAIL": ("x", "#d62728"), "FAULT": ("^", "#9467bd"),
                 "REFUSED": ("s", "#ff7f0e"), "ERROR": ("D", "black")}  # fmt: skip
        for c, (mk, col) in style.items():
            sel = [r for r in rows if r["verdict"] == c]
            if sel:
                ax.scatter([r[a] for r in sel], [r[b] for r in sel], marker=mk, c=col, s=22,
                           label=f"{c} ({len(sel)})")  # fmt: skip
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend(fontsize=8, loc="best")
        k = sum(r["verdict"] == "PASS" for r in rows)
        ax.set_title(f"{sweep.cfg.sweep.name}: {k}/{len(rows)} pass", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "map.png", dpi=110)
        plt.close(fig)
        made.append(out / "map.png")
    return made


def emit_scenarios(sweep: Sweep, indices: list[int], out: Path) -> list[Path]:
    """Each sample's scenario as a TOML of its own (`hil bench run FILE`)."""
    from hil.bench.tomlio import write_config

    d = out / "scenarios"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in indices:
        scn = sweep.scenario(sweep.sample(i))
        paths.append(write_config(scn, d / f"{scn.name}.toml", exclude_unset=True))  # all but `bus`
    return paths
