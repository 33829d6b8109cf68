"""The feasibility bound (controller.feasibility) against hand calculations, and where the controller
applies it: operator goals (the Zenoh interface's path, ControllerCore.request_goal) and bus moves.

The issue's goal, [0.9, 0, 0.3] from the shoulder in 0.5 s after the paper move, was accepted and ended in
TRACKING_ERROR: it needs more shoulder torque than the valve has. tests/bench/test_preflight.py checks in
the closed loop that the bound's line falls between what faults and what tracks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.feasibility import Feasibility, InfeasibleError
from controller.goals import Goal
from controller.safety import State
from hil.config.controller import ControllerConfig, MoveConfig
from hil.model.params import ArmParams
from tests.controller.rig import Rig

G = 9.81


def _feas(**limits: float) -> Feasibility:
    cfg = ControllerConfig()
    return Feasibility(cfg.model_copy(update={"limits": cfg.limits.model_copy(update=limits)}))


BENT = np.array([0.0, 0.0, -math.pi / 2])  # upper arm horizontal, forearm hanging straight down


def test_a_held_pose_needs_the_gravity_torque_a_hand_calculation_gives() -> None:
    """Upper arm horizontal, forearm hanging (q = [0, 0, -pi/2]), holding still: the shoulder carries the
    upper arm's weight at its centre (a uniform rod) and the forearm's and the payload's at the elbow; the
    elbow carries nothing (the forearm hangs plumb)."""
    f = _feas()
    a = ArmParams()
    l1 = a.upper_arm.length
    shoulder = G * (a.upper_arm.mass * l1 / 2 + (a.forearm.mass + a.payload_mass) * l1)
    rel = f.ee_rel(BENT)
    d = f.move(rel, rel, 1.0, "one_minus_cos", BENT)
    assert d.tau[1] == pytest.approx(shoulder, rel=1e-6)  # 882.9 N m
    assert d.tau[2] == pytest.approx(0.0, abs=1e-6)
    assert np.all(d.qd == 0.0)


def test_the_inertial_torque_of_a_yaw_swing_is_the_hand_calculation() -> None:
    """A short sideways line with the arm bent as above is a turn of the yaw joint at radius l1: tau_1 =
    I_z theta_ddot (+ friction), I_z of the upper arm (a rod turning about its end), the forearm, the payload
    (at l1) and the turret and the rods' own axial terms. The 1 - cos line's peak acceleration is
    2 pi d / T^2, so the peak yaw torque is I_z 2 pi d / (T^2 l1)."""
    f = _feas(feasibility_headroom=0.0)
    a = ArmParams()
    l1 = a.upper_arm.length
    Iz = (a.upper_arm.mass * (l1**2 / 3 + a.upper_arm.radius**2 / 4) + (a.forearm.mass + a.payload_mass) * l1**2
          + 0.5 * a.forearm.mass * a.forearm.radius**2 + 0.5 * a.turret.mass * a.turret.radius**2)  # fmt: skip
    d_len, T = 0.02, 0.5  # 2 cm at 1 m: a 1.1 degree turn, the radius grows by 0.2 mm
    rel = f.ee_rel(BENT)
    out = f.move(rel, rel + np.array([0.0, d_len, 0.0]), T, "one_minus_cos", BENT)
    expected = Iz * 2 * math.pi * d_len / (T**2 * l1)  # 41 N m
    friction = ControllerConfig().actuators.viscous_friction[0] * 2 * d_len / (T * l1)  # V x the peak rate
    assert out.tau[0] == pytest.approx(expected, rel=0.02, abs=friction)
    assert out.qd[0] == pytest.approx(2 * d_len / (T * l1), rel=0.02)  # the line's peak speed 2 d / T


def test_the_issues_goal_is_refused_by_its_shoulder_torque_and_a_slower_one_is_not() -> None:
    f = _feas()
    q = f.joints_at((1.6, 0.0, -0.2), (0.0, 1.4, -2.2), "start")
    with pytest.raises(
        InfeasibleError, match=r"j2 \(shoulder\) needs 27\d\d N m, above the valve's 2400 N m"
    ):
        f.move((1.6, 0.0, -0.2), (0.9, 0.0, 0.3), 0.5, "one_minus_cos", q)
    d = f.move((1.6, 0.0, -0.2), (0.9, 0.0, 0.3), 1.0, "one_minus_cos", q)
    assert d.tau[1] < 0.8 * 3000.0


def test_a_pose_past_a_limit_and_a_target_past_the_reach_are_refused_with_the_numbers() -> None:
    f = _feas()
    with pytest.raises(
        InfeasibleError, match=r"j2 \(shoulder\) at 1.954 rad, past its upper limit 1.900 rad"
    ):
        f.pose(np.array([0.0, 1.954, -2.4]), "the start pose")
    with pytest.raises(
        InfeasibleError, match=r"2.200 m from the shoulder, beyond the arm's reach of 1.900 m"
    ):
        f.joints_at((2.2, 0.0, 0.0), (0.0, 1.4, -2.2), "target")


def _rig_at(rel: tuple[float, float, float]) -> Rig:
    """An enabled rig (ideal sensing) holding the end-effector at `rel` from the shoulder."""
    rig = Rig()
    f = Feasibility(rig.cfg)
    rig.set_pose(f.joints_at(rel, (0.0, 1.4, -2.2), "pose"))
    rig.run(0.05)
    rig.enable()
    assert rig.core.safety.state == State.ENABLED
    return rig


def test_an_operator_goal_the_valves_cannot_drive_is_refused_before_it_starts() -> None:
    """The Zenoh operator interface's path (GoalInbox -> ControllerCore.request_goal)."""
    rig = _rig_at((1.6, 0.0, -0.2))
    v = rig.core.request_goal(Goal("target", target=(0.9, 0.0, 0.3), duration=0.5), rig.now)
    assert not v.accepted and "j2 (shoulder) needs" in v.reason and "feasibility_headroom" in v.reason
    assert not rig.step().record.move_active
    v = rig.core.request_goal(Goal("target", target=(0.9, 0.0, 0.3), duration=1.5), rig.now)
    assert v.accepted, v.reason
    assert rig.step().record.move_active


def test_a_bus_move_the_valves_cannot_drive_is_refused_and_named_a_move_refusal() -> None:
    cfg = ControllerConfig(moves=(MoveConfig(id=5, name="quick", target=(0.9, 0.0, 0.3), duration=0.5),))
    rig = Rig(cfg)
    rig.set_pose(Feasibility(cfg).joints_at((1.6, 0.0, -0.2), (0.0, 1.4, -2.2), "pose"))
    rig.run(0.05)
    rig.enable()
    rig.operator(MOVE_ID=5)
    out = rig.run(0.02)
    assert out.record.refused.startswith("move 5 (quick) refused: ")
    assert "j2 (shoulder) needs" in out.record.refused
    assert out.record.state == State.ENABLED and not out.record.move_active  # holding, not faulted


def test_the_checks_solver_is_numpys_solve_bit_for_bit_and_raises_on_a_singular_matrix() -> None:
    """The move check's solves (numpy.linalg.solve's gufunc inside solve's own floating-point policy, once per
    check): the same bits as np.linalg.solve, and LinAlgError on a singular system as np.linalg.solve."""
    from controller.feasibility import _lin_solve, _solve_policy

    rng = np.random.default_rng(7)
    with _solve_policy():
        for _ in range(200):
            a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
            assert np.linalg.solve(a, b).tobytes() == _lin_solve(a, b).tobytes()
            assert np.linalg.solve(a.T, b).tobytes() == _lin_solve(a.T, b).tobytes()  # (a view, as J.T)
        singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.solve(singular, np.ones(3))
        with pytest.raises(np.linalg.LinAlgError):
            _lin_solve(singular, np.ones(3))
