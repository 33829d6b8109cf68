"""Inject >= 10^6 random and hostile frames into the closed lockstep loop and report what happened.

    python benchmarks/fuzz.py [--frames 1000000] [--seeds 10] [--out results/bench/fuzz.json] [--quick]

The scenario runs once clean, then once per injector seed with frames / seeds injected frames spread evenly
over its steps (hil.bench.fuzz: random ids/DLCs/payloads, bad CRCs, stale or repeated counters,
out-of-range values, replays, into both directions of the stream). The metric delta of a seed is fuzzed -
clean. The clean lockstep run is deterministic (ideal sensing has no noise source), so "within the noise"
is judged against the metrics' own resolution and the spec margin: both are in the table.
Counted independently of the codec: crashes, corrupt frames acted on (an accepted injected frame whose
bytes no legitimate sender produced), replays acted on (secured ids: must be 0; other ids: E2E profile 2
cannot tell an old frame whose COUNTER fits, reported). The controller's bad-frame-rate fault is raised out
of the way in these runs (the garbage rate is far above it by design); `policy` is one run with the
default policy, and `attack` one with the SecOC-level attack on VALVE_CMD / OPERATOR_CMD (random MACs,
replays, a rogue key), where 0 forged frames may be accepted and the system must end with valves neutral.
Writes JSON (--out) and a markdown table beside it, and prints the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from _report import write  # benchmarks/, on sys.path as the script's folder

from hil.bench.fuzz import REPLAY_MIX, FuzzReport, run_fuzz
from hil.bench.metrics import compute
from hil.bench.run import effective_configs, reference
from hil.config.scenario import ScenarioConfig

METRICS = ("max_error_mm", "steady_state_mm", "settling_s", "peak_heave_mm", "peak_pitch_mrad")
NO_RATE_FAULT = {"cycle.max_rejected_per_s": 1e12}


def scenario(quick: bool) -> ScenarioConfig:
    """The paper's extended-JT case with ideal sensing (6 s), or the short CI move with --quick."""
    base: dict[str, Any] = {"name": "fuzz"}
    if quick:
        base |= {
            "duration": 1.6,
            "enable": {"at": 0.2, "law": "JT", "sensing": "IDEAL"},
            "move": {"id": 4, "at": 0.3},
            "controller": {"moves": [{"id": 4, "name": "short", "target": [1.0, 0.0, 0.3], "duration": 0.6}]},
        }
    return ScenarioConfig.model_validate(base)


def metrics_of(scn: ScenarioConfig, rep: FuzzReport) -> dict[str, float]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        plant_cfg, _ = effective_configs(scn.model_copy(update={"security": False}), Path(tmp), scn.bus)
    ref = reference(scn, plant_cfg, rep.truth["_shoulder_V"])
    assert ref is not None
    m = compute(rep.truth, ref, band=scn.expect.band_mm * 1e-3).as_dict()
    return {k: float(m[k]) for k in METRICS}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default="results/bench/fuzz.json")
    ap.add_argument("--quick", action="store_true", help="2e4 frames, one short run (a smoke test)")
    a = ap.parse_args(argv)
    if a.quick:
        a.frames, a.seeds = 20_000, 1
    t0 = time.monotonic()
    total = FuzzReport()
    runs: list[dict[str, Any]] = []
    scn = scenario(a.quick)
    clean = run_fuzz(scn, 0, 0, ctrl_overrides=NO_RATE_FAULT)
    mc = metrics_of(scn, clean)
    for seed in range(1, a.seeds + 1):
        fuzz = run_fuzz(scn, a.frames // a.seeds, seed, ctrl_overrides=NO_RATE_FAULT)
        mf = metrics_of(scn, fuzz)
        runs.append({"seed": seed, "clean": mc, "fuzzed": mf, "report": fuzz.as_dict(),
                     "clean_final_state": clean.final_state})  # fmt: skip
        _add(total, fuzz)
        print(f"seed {seed}: {fuzz.frames_injected} frames, final {fuzz.final_state}, "
              f"max err {mc['max_error_mm']:.2f} -> {mf['max_error_mm']:.2f} mm", file=sys.stderr, flush=True)  # fmt: skip
    short = scenario(True)
    policy = run_fuzz(short, 20_000, 1)
    replay = run_fuzz(scn, 50_000 if not a.quick else 20_000, 1, ctrl_overrides=NO_RATE_FAULT, mix=REPLAY_MIX)
    replay_m = metrics_of(scn, replay)
    attack = run_fuzz(short, 20_000, 1, attack=True)
    clean_m = np.array([[r["clean"][k] for k in METRICS] for r in runs])
    fuzz_m = np.array([[r["fuzzed"][k] for k in METRICS] for r in runs])
    delta = fuzz_m - clean_m
    doc = {
        "frames_injected": total.frames_injected,
        "seeds": a.seeds,
        "scenario": "short CI move (1.6 s)" if a.quick else "jt-ideal, paper move (6 s)",
        "by_class": dict(total.by_class),
        "rejected_by_reason": dict(total.rejected_by_reason),
        "crashes": total.crashes,
        "corrupt_acted_on": total.corrupt_acted_on,
        "replay_acted_on_secured": total.replay_acted_on_secured,
        "replay_acted_on_unsecured": total.replay_acted_on_unsecured,
        "genuine_rejected": dict(total.genuine_rejected),
        "replays_by_message": dict(total.replays_by_message),
        "final_states": dict(Counter(r["report"]["final_state"] for r in runs)),
        "metric_delta_mean": dict(zip(METRICS, delta.mean(axis=0).tolist(), strict=True)),
        "metric_delta_max_abs": dict(zip(METRICS, np.abs(delta).max(axis=0).tolist(), strict=True)),
        "metric_clean": mc,
        "metric_fuzzed_std": dict(zip(METRICS, fuzz_m.std(axis=0).tolist(), strict=True)),
        "runs": runs,
        "policy": policy.as_dict(),
        "replay": replay.as_dict() | {"metrics": replay_m},
        "attack": attack.as_dict(),
        "wall_s": time.monotonic() - t0,
    }
    write(a.out, doc, markdown(doc))
    ok = (total.crashes + replay.crashes + attack.crashes == 0 and total.corrupt_acted_on == 0
          and total.replay_acted_on_secured == 0 and replay.corrupt_acted_on == 0
          and attack.corrupt_acted_on + attack.replay_acted_on_secured == 0)  # fmt: skip
    return 0 if ok else 1


def _add(total: FuzzReport, r: FuzzReport) -> None:
    total.frames_injected += r.frames_injected
    total.by_class.update(r.by_class)
    total.rejected_by_reason.update(r.rejected_by_reason)
    total.crashes += r.crashes
    total.corrupt_acted_on += r.corrupt_acted_on
    total.replay_acted_on_secured += r.replay_acted_on_secured
    total.replay_acted_on_unsecured += r.replay_acted_on_unsecured
    total.genuine_rejected.update(r.genuine_rejected)
    total.replays_by_message.update(r.replays_by_message)


def markdown(d: dict[str, Any]) -> str:
    rows = [
        f"Fuzz: {d['frames_injected']:,} injected frames over {d['seeds']} runs of {d['scenario']} "
        f"({d['wall_s']:.0f} s wall).",
        "",
        "| outcome | count |",
        "|---|---:|",
        f"| crashes | {d['crashes']} |",
        f"| corrupt frames acted on | {d['corrupt_acted_on']} |",
        f"| replays acted on, SecOC ids | {d['replay_acted_on_secured']} |",
        f"| replays acted on, E2E-only ids (not detectable by E2E P02) | {d['replay_acted_on_unsecured']} |",
        f"| genuine frames refused (collateral) | {sum(d['genuine_rejected'].values())} |",
        f"| E2E-only replays acted on, by message -> receiver | {d['replays_by_message']} |",
        f"| final states (fuzzed runs) | {d['final_states']} |",
        "",
        "| rejected by reason | frames |",
        "|---|---:|",
        *[f"| {k} | {v:,} |" for k, v in sorted(d["rejected_by_reason"].items(), key=lambda kv: -kv[1])],
        "",
        "| metric | clean | mean delta (fuzzed - clean) | max abs delta | spread of fuzzed runs (std) |",
        "|---|---:|---:|---:|---:|",
        *[
            f"| {k} | {d['metric_clean'][k]:.3f} | {d['metric_delta_mean'][k]:+.3f} | "
            f"{d['metric_delta_max_abs'][k]:.3f} | {d['metric_fuzzed_std'][k]:.3f} |"
            for k in METRICS
        ],
        "",
        f"Default bad-frame policy (2e4 frames, short move): final state {d['policy']['final_state']}, "
        f"faults 0x{d['policy']['faults']:X}, corrupt acted on {d['policy']['corrupt_acted_on']}.",
        f"With 1 % old replays ({d['replay']['frames_injected']:,} frames, E2E P02's known limit): "
        f"{d['replay']['replay_acted_on_unsecured']} replays of E2E-only frames accepted, corrupt acted on "
        f"{d['replay']['corrupt_acted_on']}, final state {d['replay']['final_state']} (faults "
        f"0x{d['replay']['faults']:X}), max error {d['replay']['metrics']['max_error_mm']:.1f} mm.",
        f"SecOC attack on VALVE_CMD/OPERATOR_CMD (2e4 frames): forged accepted "
        f"{d['attack']['corrupt_acted_on'] + d['attack']['replay_acted_on_secured']}, final state "
        f"{d['attack']['final_state']}, valves active {d['attack']['valves_active_steps']} of "
        f"{d['attack']['steps']} steps; rejected {d['attack']['rejected_by_reason']}.",
    ]
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
