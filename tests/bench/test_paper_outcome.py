"""The paper's outcome (section IV), asserted on the shipped paper suite run through the same cores.

The in-process harness joins the plant and controller cores through their codecs frame for frame, exactly
as the two processes do over the bus (test_bench_process.py checks that the two agree), so this runs the
seven cases in about a minute instead of two. The spec is the paper's: < 20 mm during the move, < 10 mm
steady state, settled into 0.5 mm within 0.4 s.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.inprocess import InprocessRun, run_scenario_inprocess

PAPER = sorted(p.name for p in (scenario_dir() / "paper").glob("*.toml"))
SPEC_MAX_MM, SPEC_SS_MM, SPEC_SETTLE_S = 20.0, 10.0, 0.4


@pytest.fixture(scope="module")
def suite(tmp_path_factory: pytest.TempPathFactory) -> dict[str, InprocessRun]:
    out: dict[str, InprocessRun] = {}
    for name in PAPER:
        scn = load_scenario(name)
        out[scn.name] = run_scenario_inprocess(scn, Path(tmp_path_factory.mktemp(scn.name)))
    return out


def test_the_suite_is_the_papers_seven_cases_and_the_compensated_rows() -> None:
    assert len(PAPER) == 9
    assert sum("compensated" in n for n in PAPER) == 2


def test_each_case_meets_its_own_expectations(suite: dict[str, InprocessRun]) -> None:
    failed = {n: r.failures for n, r in suite.items() if not r.passed}
    assert not failed


def test_joint_pd_with_the_vehicle_free_fails_by_an_order_of_magnitude(
    suite: dict[str, InprocessRun],
) -> None:
    locked, free = suite["pd-locked"].metrics, suite["pd-free"].metrics
    assert locked is not None and free is not None
    assert free.max_error_mm > 3 * SPEC_MAX_MM  # the paper: 73 mm against the 20 mm spec
    ratio = free.max_error_mm / locked.max_error_mm
    assert 5.0 < ratio < 20.0, f"free/locked = {ratio:.1f} (paper: 73/8.5 = 8.6)"


def test_every_jacobian_transpose_variant_meets_the_spec(suite: dict[str, InprocessRun]) -> None:
    jt = {n: r.metrics for n, r in suite.items() if n.startswith("jt-")}
    assert len(jt) == 7
    for name, m in jt.items():
        assert m is not None
        assert m.max_error_mm < SPEC_MAX_MM, name
        assert m.steady_state_mm < SPEC_SS_MM, name
        assert m.settled and m.settling_s < SPEC_SETTLE_S, name


def test_the_extended_jt_beats_the_baseline_on_the_free_vehicle(suite: dict[str, InprocessRun]) -> None:
    pd_free, jt = suite["pd-free"].metrics, suite["jt-ideal"].metrics
    assert pd_free is not None and jt is not None
    assert jt.max_error_mm < pd_free.max_error_mm / 10


@pytest.mark.parametrize("case", ["jt-ideal-model-errors", "jt-limited-kalman-model-errors"])
def test_the_learnt_masses_take_the_model_errors_steady_state_below_half_a_millimetre(
    suite: dict[str, InprocessRun], case: str
) -> None:
    """Issue 15: with the estimator's mass error and payload in eq. 8's G the steady state falls below 0.5 mm;
    the paper's law (the model's G) keeps the K_p^-1 J^-T dG of the unmodelled masses (the paper: 2.3 mm)."""
    paper_law, learnt = suite[case].metrics, suite[f"{case}-compensated"].metrics
    assert paper_law is not None and learnt is not None
    assert learnt.steady_state_mm < 0.5
    assert paper_law.steady_state_mm > 1.0


@pytest.mark.parametrize(
    "case",
    ["jt-limited-exact", "jt-limited-kalman", "jt-limited-kalman-model-errors",
     "jt-limited-kalman-model-errors-compensated", "pd-locked"],
)  # fmt: skip
def test_the_valves_hold_without_chattering_after_the_move(suite: dict[str, InprocessRun], case: str) -> None:
    """The cases whose damping term sees the encoders (all but the ideal ones, which take the end-effector's
    velocity from the bench frames). With the joint observer at 40 Hz a single count moved the damping torque
    by more than K_p's own count (yaw: 69 against 12 N m) and the hold became a limit cycle across a count
    boundary: yaw 3.3-3.7 % RMS above 20 Hz, 39-45 reversals a second in the Kalman cases, shoulder and elbow
    0.9-1.7 % (docs/controller.md, "Joint observer bandwidth"); at 10 Hz: yaw <= 0.75 % and 14-17 Hz, the
    others <= 0.43 %. The bounds sit between the two, at 1.6-2 times the figures measured with the fix."""
    m = suite[case].metrics
    assert m is not None and m.valve_hf_rms_pct is not None and m.valve_chatter_hz is not None
    yaw, shoulder, elbow = m.valve_hf_rms_pct
    assert yaw < 1.5, m.valve_hf_rms_pct
    assert shoulder < 0.7 and elbow < 0.7, m.valve_hf_rms_pct
    assert m.valve_chatter_hz[0] < 30.0, m.valve_chatter_hz
