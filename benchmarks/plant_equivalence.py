"""Before/after check of a plant optimisation: run one scenario and save everything the plant emits.

    python benchmarks/plant_equivalence.py OUT.npz [--steps 3000]       # with the plant_emulator on sys.path
    python benchmarks/plant_equivalence.py --compare A.npz B.npz         # max |difference| of every output

To compare against an earlier version, copy its plant_emulator/ to DIR and run the first form with
PYTHONPATH=DIR (its plant_emulator shadows this checkout's). The scenario exercises every path of the plant:
valves closed at rest, a moving command with the vehicle free, a watchdog trip, an e-stop, sensor noise and
latency, and an injected bias step and dropout; every frame's values and the whole ground truth are saved.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))  # appended: a PYTHONPATH copy of plant_emulator comes first


def run(out: Path, steps: int) -> None:
    import plant_emulator
    from hil.codec import Frame
    from hil.config.plant import FaultConfig, PlantConfig
    from plant_emulator.core import PlantCore

    cfg = PlantConfig(
        faults=(
            FaultConfig(kind="bias_step", target="inclinometer", start=0.8, duration=0.3, magnitude=0.01),
            FaultConfig(kind="dropout", target="ultrasonic", start=1.2, duration=0.1),
        )
    )
    core = PlantCore(cfg)
    h, g = core.dyn.hyd, core.state.tau
    hold = np.sign(g) * (h.db + np.abs(g) / h.rated * (100.0 - h.db))
    frames: list[list[float]] = []
    for k in range(steps):
        for o in core.sample(lockstep=True):
            frames.append([k, sum(map(ord, o.name)), *sorted(o.values.values())])
        s = np.sin(2 * np.pi * 1.5 * k * core.dt)
        if 100 <= k < 1500 or k >= 1600:  # a gap: the watchdog trips at ~1520 and stays latched
            active = 0.0 if k == 1600 else 1.0  # acknowledge neutral once, then drive again
            cmd = {
                "ACTIVE": active,
                "VALVE_J1": 3.0 * s,
                "VALVE_J2": hold[1] + 4 * s,
                "VALVE_J3": hold[2] - 3 * s,
            }
            core.receive(Frame("VALVE_CMD", cmd, 0.0))
        if k == 2500:
            core.receive(Frame("ESTOP", {"ESTOP_ACTIVE": 1.0}, 0.0))
        core.advance()
    width = max(len(f) for f in frames)
    table = np.array([f + [np.nan] * (width - len(f)) for f in frames])
    arrays: dict[str, Any] = {"frames": table, "version": str(Path(plant_emulator.__file__).parent)}
    arrays.update(core.truth.columns())
    np.savez(out, **arrays)


def compare(a: Path, b: Path) -> int:
    za, zb = np.load(a), np.load(b)
    print(f"A: {za['version']}\nB: {zb['version']}")
    worst = 0.0
    for k in za.files:
        if k == "version":
            continue
        x, y = za[k], zb[k]
        assert x.shape == y.shape, (k, x.shape, y.shape)
        d = float(np.nanmax(np.abs(x - y))) if x.size else 0.0
        same = np.array_equal(x, y, equal_nan=True)
        worst = max(worst, d)
        print(f"{k:16s} {x.shape!s:14s} {'identical' if same else f'max |diff| {d:.3g}'}")
    print(f"worst difference: {worst:.3g}")
    return 0 if worst <= 1e-12 else 1


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", nargs="?", type=Path)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--compare", nargs=2, type=Path)
    args = p.parse_args()
    if args.compare:
        return compare(*args.compare)
    run(args.out, args.steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
