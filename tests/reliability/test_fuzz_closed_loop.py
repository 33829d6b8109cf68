"""The CI subset of benchmarks/fuzz.py: 2e4 random and hostile frames into the closed lockstep loop.

Judged against what must hold, not against a recorded run: no crash, no corrupt frame acted on (an
accepted injected frame whose bytes no genuine sender produced, counted outside the codec), no replay
acted on on a SecOC id, and the move still meets the seed paper's spec with the same outcome as the clean
run (same final state, max error within 1 mm of it).
"""

from __future__ import annotations

from pathlib import Path

from hil.bench.fuzz import run_fuzz
from hil.bench.metrics import compute
from hil.bench.run import effective_configs, reference
from hil.config.scenario import ScenarioConfig

SHORT = {
    "name": "fuzz-ci", "duration": 1.6, "enable": {"at": 0.2, "law": "JT", "sensing": "IDEAL"},
    "move": {"id": 4, "at": 0.3},
    "controller": {"moves": [{"id": 4, "name": "short", "target": [1.0, 0.0, 0.3], "duration": 0.6}]},
}  # fmt: skip
NO_RATE_FAULT = {"cycle.max_rejected_per_s": 1e12}  # the garbage rate is far above the budget by design


def _max_error(scn: ScenarioConfig, truth: dict, tmp: Path) -> float:  # type: ignore[type-arg]
    plant_cfg, _ = effective_configs(scn.model_copy(update={"security": False}), tmp, scn.bus)
    ref = reference(scn, plant_cfg, truth["_shoulder_V"])
    assert ref is not None
    return compute(truth, ref).max_error_mm


def test_fuzz_2e4_frames_closed_loop(tmp_path: Path) -> None:
    scn = ScenarioConfig.model_validate(SHORT)
    clean = run_fuzz(scn, 0, 0, ctrl_overrides=NO_RATE_FAULT)
    rep = run_fuzz(scn, 20_000, 11, ctrl_overrides=NO_RATE_FAULT)
    print(rep.as_dict())
    assert rep.frames_injected == 20_000
    assert rep.crashes == 0, rep.crash_traces[:1]
    assert rep.corrupt_acted_on == 0, rep.acted_on
    assert rep.replay_acted_on_secured == 0
    assert sum(rep.rejected_by_reason.values()) > 0.9 * rep.frames_injected  # nearly all refused outright
    assert rep.final_state == clean.final_state == "ENABLED"
    e_clean, e_fuzz = _max_error(scn, clean.truth, tmp_path), _max_error(scn, rep.truth, tmp_path)
    assert e_fuzz < scn.expect.max_error_mm  # type: ignore[operator]
    assert abs(e_fuzz - e_clean) < 1.0


def test_fuzz_with_the_default_bad_frame_budget_fails_safe() -> None:
    """At the fuzz's garbage rate the controller's bad-frame budget (50/s) trips: FAULT, valves neutral."""
    scn = ScenarioConfig.model_validate(SHORT)
    rep = run_fuzz(scn, 20_000, 12)
    from controller.safety import Fault

    assert rep.crashes == 0 and rep.corrupt_acted_on == 0
    assert rep.final_state == "FAULT" and rep.faults & Fault.BAD_FRAMES
    active = rep.truth["valves_active"] > 0.5
    assert not active[-100:].any()
