"""Closed loop with the plant emulator in lockstep, in one process (hil.bench.inprocess: the two cores joined
through their codecs, frame for frame as on the bus). Judged on the plant's ground truth (hil.bench.metrics)
against the seed paper's spec: max tracking error < 20 mm, steady-state error < 10 mm, settling into 0.5 mm
within 0.4 s of the end of the commanded motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.safety import State
from hil.bench.cli import load_scenario
from hil.bench.inprocess import run_inprocess
from hil.bench.metrics import Metrics, compute
from hil.bench.run import effective_configs, reference

pytestmark = pytest.mark.slow

MAX_MM, SS_MM, SETTLE_S = 20.0, 10.0, 0.4  # the paper's spec (section IV)


def _run(name: str, tmp: Path, seed: int = 1) -> tuple[Metrics, State]:
    scn = load_scenario(name).model_copy(update={"security": False})
    plant, ctrl = effective_configs(scn, tmp, "virtual:unused")
    plant = plant.model_copy(
        update={
            "sensors": plant.sensors.model_copy(update={"seed": seed}),
            "truth": plant.truth.model_copy(update={"path": None}),
        }
    )
    res = run_inprocess(plant, ctrl, scn.duration)
    assert res.plant is not None and res.controller is not None
    ref = reference(scn, plant, np.array(res.plant.meta()["shoulder_V"]))
    assert ref is not None
    return compute(res.truth, ref, band=scn.expect.band_mm * 1e-3), res.controller.state


def _meets_spec(m: Metrics) -> None:
    assert m.max_error_mm < MAX_MM, m
    assert m.steady_state_mm < SS_MM, m
    assert m.settled and m.settling_s < SETTLE_S, m


def test_jt_with_ideal_sensing_meets_the_paper_spec(tmp_path: Path) -> None:
    m, state = _run("3-jt-ideal.toml", tmp_path)
    assert state == State.ENABLED
    _meets_spec(m)


@pytest.mark.parametrize("seed", [2, 3])
def test_jt_with_kalman_and_model_errors_meets_the_spec_for_other_sensor_noise(
    tmp_path: Path, seed: int
) -> None:
    """Masses 10 % low and the 25 kg payload unmodelled, the vehicle estimated from the inclinometer and the
    ultrasonic; other noise draws than the shipped scenario's (which the paper suite runs)."""
    m, state = _run("7-jt-limited-kalman-model-errors.toml", tmp_path, seed)
    assert state == State.ENABLED
    _meets_spec(m)
