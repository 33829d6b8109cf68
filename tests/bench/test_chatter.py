"""The valve-chatter figures (hil.bench.chatter) against signals whose answer is known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from hil.bench.chatter import CUTOFF_HZ, HYSTERESIS_PCT, MIN_WINDOW, hf_rms, reversal_hz, valve_chatter

DT = 1e-3
T = np.arange(0.0, 2.0, DT)


def _sine(f: float, a: float) -> np.ndarray:
    return np.asarray(a * np.sin(2 * np.pi * f * T))


def test_a_sine_reverses_twice_a_period() -> None:
    assert reversal_hz(_sine(30.0, 2.0), DT, HYSTERESIS_PCT) == pytest.approx(30.0, abs=0.5)
    assert reversal_hz(_sine(7.0, 2.0), DT, HYSTERESIS_PCT) == pytest.approx(7.0, abs=0.5)


def test_drift_quantisation_and_dither_below_the_hysteresis_are_no_reversals() -> None:
    rng = np.random.default_rng(3)
    dither = rng.uniform(-0.2, 0.2, len(T))  # swings of at most 0.4 % < 0.5 %
    quantised = np.round((40.0 + 3.0 * T + dither) / 0.1) * 0.1  # a ramp at VALVE_CMD's 0.1 % resolution
    assert reversal_hz(quantised, DT, HYSTERESIS_PCT) == 0.0
    assert reversal_hz(_sine(30.0, 0.2), DT, HYSTERESIS_PCT) == 0.0  # 0.4 % peak to peak
    # the same dither on a 30 Hz swing of 4 % peak to peak still counts 30 cycles a second
    noisy = np.round((_sine(30.0, 2.0) + 0.3 * dither) / 0.1) * 0.1
    assert reversal_hz(noisy, DT, HYSTERESIS_PCT) == pytest.approx(30.0, abs=0.5)


def test_hf_rms_is_the_rms_of_what_lies_above_the_cutoff() -> None:
    slow = 30.0 + _sine(2.0, 10.0)  # a mean and a 2 Hz swing: below 20 Hz
    fast = _sine(50.0, 2.0)  # RMS 2 / sqrt(2)
    assert hf_rms(slow + fast, DT, CUTOFF_HZ) == pytest.approx(np.sqrt(2.0), rel=0.02)
    assert hf_rms(slow, DT, CUTOFF_HZ) < 0.01
    assert hf_rms(fast, DT, CUTOFF_HZ) == pytest.approx(np.sqrt(2.0), rel=0.02)


def _cols(cmd: np.ndarray, active: np.ndarray) -> dict[str, np.ndarray]:
    return {"t": T, "cmd": cmd, "valves_active": active.astype(float)}


def test_valve_chatter_reads_each_valve_over_the_hold_with_the_valves_active() -> None:
    cmd = np.column_stack((_sine(40.0, 3.0), 50.0 + _sine(1.0, 5.0), 20.0 + _sine(60.0, 1.0)))
    active = np.ones(len(T), dtype=bool)
    active[T >= 1.5] = False  # neutral valves after 1.5 s: not part of the hold
    cmd[~active] = 0.0
    c = valve_chatter(_cols(cmd, active), 0.5)
    assert c is not None
    assert c.hz == pytest.approx((40.0, 1.0, 60.0), abs=1.0)
    assert c.hf_rms_pct == pytest.approx((3.0 / np.sqrt(2), 0.0, 1.0 / np.sqrt(2)), abs=0.03)


def test_a_hold_shorter_than_the_minimum_has_no_figure() -> None:
    cmd = np.zeros((len(T), 3))
    assert valve_chatter(_cols(cmd, np.ones(len(T), dtype=bool)), T[-1] - MIN_WINDOW / 2) is None
    assert valve_chatter(_cols(cmd, np.zeros(len(T), dtype=bool)), 0.0) is None
