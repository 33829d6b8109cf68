"""One test per row of docs/reliability.md's fault table: each fault scenario's outcome against the spec.

The expected outcome of a row is stated twice on purpose: in its scenario's [expect] (what `hil bench run`
judges) and here from the contract (input timeouts = timeout_factor x the DBC cycle time, the valve
watchdog = 20 ms), so a scenario file edited to pass cannot hide a regression. Faults that need no process
run in the in-process lockstep harness (same cores and codecs as the bench); process death runs the real
bench: two processes on a udp_multicast bus of this test alone.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.safety import State
from hil.bench.cli import load_scenario
from hil.bench.events import judge_outcome
from hil.bench.inprocess import run_scenario_inprocess
from hil.config.controller import ControllerConfig
from hil.config.plant import PlantConfig
from hil.contract import default_contract

REPO = Path(__file__).resolve().parents[2]
FAULTS = REPO / "hil" / "scenarios" / "faults"
DOC = REPO / "docs" / "reliability.md"
STEP = PlantConfig().dt
FACTOR = ControllerConfig().cycle.timeout_factor
WATCHDOG = PlantConfig().watchdog.timeout


def timeout_of(message: str) -> float:
    """The controller's input timeout of `message` by the spec: factor x its DBC cycle time."""
    return FACTOR * default_contract().info[message].cycle_time_s


# row -> (scenario, final state, fault flag that must latch or None, valves neutral within s or None)
INPROCESS: dict[str, tuple[str, str, str | None, float | None]] = {
    "encoder dropout": (
        "encoders-dropout",
        "ENABLED",
        "ENC_TIMEOUT",
        timeout_of("JOINT_ENCODERS") + 2 * STEP,
    ),
    "inclinometer dropout": (
        "inclinometer-dropout",
        "ENABLED",
        "INCL_TIMEOUT",
        timeout_of("INCLINOMETER") + 2 * STEP,
    ),
    "ultrasonic dropout": (
        "ultrasonic-dropout",
        "ENABLED",
        "USND_TIMEOUT",
        timeout_of("ULTRASONIC") + 2 * STEP,
    ),
    "encoders stuck": ("encoders-stuck", "FAULT", "TRACKING_ERROR", None),
    "inclinometer stuck": ("inclinometer-stuck", "ENABLED", None, None),
    "inclinometer bias step": ("inclinometer-bias", "ENABLED", None, None),
    "inclinometer noise burst": ("inclinometer-noise-burst", "ENABLED", None, None),
    # a notice, not a fault: degraded to FIXED_BASE sensing, holding, ENABLED (tests/controller/test_consistency.py)
    "inclinometer knocked": ("inclinometer-knocked", "ENABLED", "ESTIMATOR_DIVERGED", None),
    "bus silence": ("bus-silence", "FAULT", "ENC_TIMEOUT", timeout_of("JOINT_ENCODERS") + 2 * STEP),
    "e-stop": ("estop", "ENABLED", None, STEP),  # the same cycle on both sides
}


def _run(name: str, tmp: Path) -> tuple[Any, Any, np.ndarray, np.ndarray]:
    scn = load_scenario(FAULTS / f"{name}.toml")
    r = run_scenario_inprocess(scn, tmp)
    states, faults = r.cycles["state"].astype(int), r.cycles["faults"].astype(int)
    return scn, r, states, faults


@pytest.mark.parametrize("row", list(INPROCESS))
def test_fault_row_inprocess(row: str, tmp_path: Path) -> None:
    name, final, flag, neutral_within = INPROCESS[row]
    scn, r, states, faults = _run(name, tmp_path)
    assert r.passed, r.failures
    assert judge_outcome(scn, r.truth, states, faults) == []
    assert r.final_state == final
    seen = int(np.bitwise_or.reduce(faults))
    from controller.safety import Fault

    if flag is None:
        assert seen == 0, f"{row}: no fault expected, got {Fault(seen)!r}"
    else:
        assert seen & Fault[flag], f"{row}: {flag} never latched"
    t, active = r.truth["t"], r.truth["valves_active"] > 0.5
    t0 = scn.expect.fault_at if scn.expect.fault_at is not None else min(f.start for f in scn.faults)
    if neutral_within is None:
        if flag is None:  # tolerated: the valves keep following the controller through the fault
            assert active[(t >= t0) & (t < t0 + 0.3)].all()
    else:
        closed = np.flatnonzero((t >= t0) & ~active)
        assert len(closed) and t[closed[0]] - t0 <= neutral_within + 1e-9
    if row == "e-stop":  # ESTOP in the cycle of the press; READY only 40 ms after the last active frame
        rt = r.cycles["t"]
        period = default_contract().info["ESTOP"].cycle_time_s
        t_release = next(e.t for e in scn.plant.operator.events if e.estop is False)  # type: ignore[union-attr]
        last_active = np.floor(t_release / period - 1e-9) * period  # the console's last cyclic active frame
        assert states[np.searchsorted(rt, t0)] == State.ESTOP  # at t0 itself
        first_ready = rt[np.flatnonzero((rt > t0) & (states == State.READY))[0]]
        release = 2 * period  # the contract's rule (DBC comment of ESTOP): 40 ms without an active frame
        assert last_active + release - 1e-9 <= first_ready <= last_active + release + period
    if row == "inclinometer bias step":  # undetectable: the error grows by about reach x bias, no more
        reach = 2.6  # m, shoulder to end-effector at the move's target, upper bound
        assert (
            r.metrics is not None and r.metrics.steady_state_mm <= reach * 1e3 * scn.faults[0].magnitude + 1.0
        )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("row", "scenario"),
    [("corrupt frame burst", "bus-corrupt-burst"), ("controller SIGKILL", "controller-kill"),
     ("controller restart", "controller-restart"), ("emulator SIGKILL", "plant-kill")],
)  # fmt: skip
def test_fault_row_on_the_bench(row: str, scenario: str, tmp_path: Path, udp_spec: str) -> None:
    from hil.bench.run import run_scenario

    scn = load_scenario(FAULTS / f"{scenario}.toml")
    res = run_scenario(scn, tmp_path / scenario, bus=udp_spec, progress=False, plots=False)
    assert res.passed, res.failures
    if scenario in ("controller-kill", "controller-restart"):
        from plant_emulator.truth import load_truth

        cols, _ = load_truth(tmp_path / scenario / "truth.npz")
        t = cols["t"]
        late = np.flatnonzero((t >= scn.events[0].t - 1e-9) & (cols["lockstep_timeout"] > 0.5))
        t_last = t[late[0]] - STEP  # the last step the plant got a command in
        closed = np.flatnonzero((t > t_last) & (cols["valves_active"] < 0.5))
        assert t[closed[0]] - t_last <= WATCHDOG + 1e-9  # at the latest the watchdog, 20 ms after it
        if scenario == "controller-kill":  # nobody else: it is the watchdog that closed them, latched
            assert cols["watchdog"][closed[0]] > 0.5 and np.all(cols["watchdog"][closed[0] :] > 0.5)
    if scenario == "controller-restart":
        assert res.info["final_state"] == "READY"
        assert not np.any(cols["valves_active"][t > t[closed[0]]] > 0.5)  # never driven again
    if scenario == "plant-kill":
        assert res.info["neutral_cmd_after_kill_ms"] is not None
        assert res.info["final_state"] == "FAULT"


def test_every_fault_scenario_is_a_row_of_the_table_and_tested() -> None:
    files = {p.stem for p in FAULTS.glob("*.toml")}
    tested = {v[0] for v in INPROCESS.values()} | {"bus-corrupt-burst", "controller-kill",
                                                    "controller-restart", "plant-kill"}  # fmt: skip
    assert files == tested
    table = DOC.read_text()
    for name in files:
        assert re.search(rf"`{re.escape(name)}`", table), f"{name} missing from {DOC.name}'s fault table"
