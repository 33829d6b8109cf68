"""Every benchmark, one command: `make bench` (or `python benchmarks/run_all.py`).

Runs each script of this folder as its own process (so one's imports and threads cannot colour another's
figures), each writing its JSON into results/bench/, and collects their markdown tables with the date and
the machine into results/bench/summary.md, and their JSON documents side by side in results/bench/summary.json
(keys for automation such as core.compiled.p99_us and realtime.missed_pct at its top level). Run it on a quiet
machine: these are wall-clock measurements.

    python benchmarks/run_all.py [--quick] [--out results/bench] [--only core,plant,...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from _report import machine

HERE = Path(__file__).resolve().parent

# name -> (script, extra arguments, extra arguments with --quick)
SUITE: dict[str, tuple[str, list[str], list[str]]] = {
    "core": ("core.py", [], ["--quick"]),
    "plant": ("plant.py", [], ["--quick"]),
    # the controller as deployed: SCHED_FIFO 50 and mlockall (a warning, not an error, where not permitted)
    "hil_loop": (
        "hil_loop.py",
        ["--realtime-s", "60", "--rt-priority", "50"],
        ["--realtime-s", "10", "--rt-priority", "50"],
    ),
    "telemetry": ("telemetry.py", ["--repeats", "1"], ["--quick"]),
    "watchdog": ("watchdog.py", ["--trials", "30"], ["--quick"]),
    "fuzz": ("fuzz.py", ["--frames", "100000", "--seeds", "2"], ["--quick"]),
}


def machine_line() -> str:
    m = machine()
    return f"{m['date'][:10]}, {m['cpu']}, {m['cores']} cores, Linux {m['kernel']}, Python {m['python']}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test of the scripts)")
    ap.add_argument("--only", default="", help="comma-separated subset of: " + ", ".join(SUITE))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [s for s in SUITE if not a.only or s in a.only.split(",")]
    sections = [f"# Benchmarks\n\nMeasured {machine_line()}.\n"]
    failed = []
    merged: dict[str, object] = {"machine": machine()}
    for name in chosen:
        script, args, quick = SUITE[name]
        path = HERE / script
        if not path.exists():
            sections.append(f"## {name}\n\n(not available: {script} missing)\n")
            continue
        cmd = [sys.executable, str(path), "--out", str(out / f"{name}.json"), *(quick if a.quick else args)]
        print(f"== {' '.join(cmd)}", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if p.returncode != 0:
            failed.append(name)
            sections.append(f"## {name}\n\nfailed (exit {p.returncode}):\n\n```\n{p.stderr[-2000:]}\n```\n")
            continue
        sections.append(f"## {name}\n\n{p.stdout.strip()}\n\n({script}, {wall:.0f} s)\n")
        result = json.loads((out / f"{name}.json").read_text())
        for key in ("core", "realtime"):  # the keys at the top level; each script's whole doc by name
            if key in result:
                merged[key] = result[key]
        merged[name] = result
    doc = "\n".join(sections)
    (out / "summary.md").write_text(doc)
    (out / "summary.json").write_text(json.dumps(merged, indent=2))
    print(doc)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
