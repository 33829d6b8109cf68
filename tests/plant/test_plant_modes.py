"""Arm-locked vehicle modes against the paper, and the simulated free response against the modes.

The seed paper (REFERENCE_SYSTEM.md) gives the combined vehicle + arm natural frequencies: about 1 Hz
vertical, 2.5 Hz forward, 10 Hz sideward, effective damping ratios 0.5-0.6. The free-response test measures
frequency and damping from the simulated heave time series alone (zero crossings and logarithmic decrement,
computed here), so it checks the modal analysis against the integrated nonlinear plant, not against itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from plant_emulator.dynamics import PlantDynamics
from plant_emulator.modes import DOF_NAMES, mode_of, modes

Array = NDArray[np.float64]
PAPER = {"vertical": 1.0, "forward": 2.5, "sideward": 10.0}  # Hz
DOMINANT = {"vertical": "vertical z", "forward": "forward x", "sideward": "sideward y"}


@pytest.mark.parametrize("direction", list(PAPER))
def test_arm_locked_modes_match_the_paper(dyn: PlantDynamics, q_m0: Array, direction: str) -> None:
    m = mode_of(modes(dyn, q_m0), direction)
    assert m.freq_hz == pytest.approx(PAPER[direction], rel=0.10)
    assert 0.5 <= m.zeta <= 0.6
    assert m.dominant == DOMINANT[direction]


def test_modes_are_six_and_distinct(dyn: PlantDynamics, q_m0: Array) -> None:
    """Six vehicle modes, each an underdamped oscillation, the three targets distinct modes."""
    ms = modes(dyn, q_m0)
    assert len(ms) == 6 and len(DOF_NAMES) == 6
    assert all(0.0 < m.zeta < 1.0 for m in ms)
    assert all(sum(m.participation) == pytest.approx(1.0) for m in ms)
    assert len({id(mode_of(ms, d)) for d in PAPER}) == 3


def _crossings(t: Array, x: Array) -> Array:
    """Times of the sign changes of x, linearly interpolated."""
    i = np.nonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))[0]
    return np.asarray(t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i]))


def _extrema(x: Array) -> Array:
    """|x| at its interior extrema, refined by a parabola through the three samples around each."""
    i = np.nonzero((np.abs(x[1:-1]) >= np.abs(x[:-2])) & (np.abs(x[1:-1]) > np.abs(x[2:])))[0] + 1
    a, b, c = x[i - 1], x[i], x[i + 1]
    return np.asarray(np.abs(b - 0.25 * (a - c) ** 2 / (a - 2 * b + c)))


def test_free_heave_response_agrees_with_the_modal_analysis(dyn: PlantDynamics, q_m0: Array) -> None:
    """Released from a 10 mm heave offset (arm held by its valves, full damping), the vehicle's vertical
    motion rings at the vertical mode's damped frequency and decays at its damping ratio, within 10 %."""
    st = dyn.equilibrium(q_m0)
    st.q[2] += 0.010
    n = round(3.0 / dyn.dt)
    t = np.arange(n, dtype=np.float64) * dyn.dt
    z = np.empty(n)
    for k in range(n):
        z[k] = st.q[2]
        dyn.step(st, st.tau)
    tc = _crossings(t, z)
    peaks = _extrema(z)
    peaks = peaks[peaks > 1e-7]  # m: well above the numerical floor (the decay is ~10x per half cycle)
    assert len(tc) >= 3 and len(peaks) >= 3
    half_period = float(np.mean(np.diff(tc[:4])))
    f_d = 1.0 / (2.0 * half_period)
    delta = float(np.mean(np.log(peaks[:-1] / peaks[1:])[:3]))  # per half cycle: pi zeta / sqrt(1 - zeta^2)
    zeta = delta / math.hypot(math.pi, delta)
    f_n = f_d / math.sqrt(1.0 - zeta**2)

    m = mode_of(modes(dyn, q_m0), "vertical")
    assert f_n == pytest.approx(m.freq_hz, rel=0.10)
    assert zeta == pytest.approx(m.zeta, rel=0.10)
    print(f"free heave: f_n = {f_n:.4f} Hz, zeta = {zeta:.4f}; modal: {m.freq_hz:.4f} Hz, {m.zeta:.4f}")
