"""The joint observer (controller.joint_observer) against motions whose answer is known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from controller.joint_observer import JointObserver
from hil.config.controller import ActuatorModelConfig, JTConfig

DT = 1e-3
COUNT = 2 * np.pi / 2**17  # the encoder's resolution (JOINT_ENCODERS: 17 bits a turn)
H_MM = np.diag([100.0, 100.0, 30.0])
B_M = np.zeros(3)


def _moving(rate: np.ndarray, seconds: float = 1.0) -> tuple[JointObserver, np.ndarray]:
    """An observer driven (valves open, no torque in its model) along a ramp at `rate`: its a_d learns the
    ramp's zero acceleration, its velocity the rate."""
    obs = JointObserver(ActuatorModelConfig(), DT, ActuatorModelConfig().observer_bandwidth_hz)
    obs.start(np.zeros(3), np.zeros(3))
    q = np.zeros(3)
    for k in range(1, round(seconds / DT) + 1):
        q = rate * k * DT
        obs.update(q, H_MM, B_M, held=False)
    return obs, q


def test_a_driven_observer_tracks_a_ramp() -> None:
    rate = np.array([0.2, -0.6, 0.3])
    obs, q = _moving(rate)
    assert obs.qd == pytest.approx(rate, abs=1e-6)
    assert obs.q == pytest.approx(q, abs=1e-6)


def test_held_joints_stand_still_through_an_encoder_gap_and_after_it() -> None:
    """The valves close mid-move (a fault) and the encoders fall silent (the dropout that caused it): the
    trapped oil holds the joints, so the estimate stays where the last frame put it, at rest, instead of
    running on at the move's rate (0.18 rad in the 0.3 s gap at 0.6 rad/s) and ringing when the frames
    return."""
    obs, q = _moving(np.array([0.2, -0.6, 0.3]))
    q_at_close = obs.q
    for _ in range(300):
        obs.update(None, H_MM, None, held=True)
    assert obs.q == pytest.approx(q_at_close, abs=1e-12)
    assert np.all(obs.qd == 0.0) and np.all(obs.qdd == 0.0)
    for _ in range(50):  # the frames return: the joints stood where they stopped
        obs.update(q, H_MM, None, held=True)
        assert np.all(obs.qd == 0.0)
    assert obs.q == pytest.approx(q, abs=1e-9)


def test_one_encoder_count_through_the_default_damping_stays_below_the_stiffness_step() -> None:
    """The default bandwidth's rule (docs/controller.md, "Joint observer bandwidth"): one count moves the
    observer's velocity by l2 = 3 w^2 dt, which K_d turns into a kick no larger than K_p's own count; at the
    former 40 Hz the kick was 5.7 times the step, and the hold chattered."""
    w = 2 * np.pi * ActuatorModelConfig().observer_bandwidth_hz
    l2 = 3 * w * w * DT
    jt = JTConfig()
    for kp, kd in zip(jt.kp, jt.kd, strict=True):
        assert kd * l2 * COUNT < kp * COUNT
    # the observer's own response to one count, from rest, is that l2
    obs = JointObserver(ActuatorModelConfig(), DT, ActuatorModelConfig().observer_bandwidth_hz)
    obs.start(np.zeros(3), np.zeros(3))
    obs.update(np.full(3, COUNT), H_MM, B_M, held=False)
    assert obs.qd == pytest.approx(np.full(3, l2 * COUNT), rel=1e-12)
