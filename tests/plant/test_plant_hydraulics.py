"""The servo-valve/actuator model against the DBC's definition of a valve command and independent physics.

VALVE_Jn (DBC): commanded load pressure in percent of rated, i.e. percent of the rated joint torque; a small
spool overlap (deadband) passes no flow; the realised torque follows the demand with a first-order lag; the
joints carry viscous friction V (eq. 5 of the paper: H q_dd + C + G = m - V q_d for the arm rows).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from hil.config.plant import PlantConfig
from hil.model.params import RobotParams
from plant_emulator.dynamics import PlantDynamics, PlantState
from plant_emulator.hydraulics import Hydraulics

Array = NDArray[np.float64]
H = PlantConfig().hydraulics
RATED = np.array(H.rated_torque)
DB = H.deadband  # percent


def _held(cfg: PlantConfig, q_m0: Array) -> tuple[PlantDynamics, PlantState]:
    """The vehicle held stationary (the paper's case), valves open, actuators carrying the arm's weight."""
    dyn = PlantDynamics(cfg.model_copy(update={"lock_vehicle": True}))
    st = dyn.equilibrium(q_m0)
    dyn.set_locked(st, False)
    return dyn, st


def test_full_command_is_rated_torque_and_saturates_beyond() -> None:
    hyd = Hydraulics(H)
    assert np.allclose(hyd.demand(np.full(3, 100.0)), RATED, rtol=1e-15)
    assert np.allclose(hyd.demand(np.full(3, -100.0)), -RATED, rtol=1e-15)
    for u in (100.5, 150.0, 1e6):
        assert np.allclose(hyd.demand(np.full(3, u)), RATED, rtol=1e-15)
        assert np.allclose(hyd.demand(np.full(3, -u)), -RATED, rtol=1e-15)


def test_deadband_passes_nothing_then_the_characteristic_is_linear() -> None:
    hyd = Hydraulics(H)
    for u in (0.0, 0.1, DB * 0.999, DB, -DB):
        assert np.all(hyd.demand(np.full(3, u)) == 0.0), u
    # outside the overlap: linear from (deadband, 0) to (100 %, rated), odd in u
    for u in (DB + 0.1, 10.0, 50.0, 99.0):
        expected = RATED * (u - DB) / (100.0 - DB)
        assert np.allclose(hyd.demand(np.full(3, u)), expected, rtol=1e-12)
        assert np.allclose(hyd.demand(np.full(3, -u)), -expected, rtol=1e-12)
    # half command is half the rated torque to within the overlap's share (0.3 %)
    assert np.allclose(hyd.demand(np.full(3, 50.0)) / RATED, 0.5, atol=DB / 100.0)


def test_realised_torque_lags_the_demand_with_the_configured_time_constant(q_m0: Array) -> None:
    """A step of demand: tau(t) = d + (tau0 - d) exp(-t/T); 63.2 % of the step after one time constant."""
    dyn, st = _held(PlantConfig(), q_m0)
    tau0 = st.tau.copy()
    step = np.array([200.0, -300.0, 150.0])  # N m, well inside saturation
    demand = tau0 + step
    T = np.array(H.lag)
    for k in range(1, 31):
        dyn.step(st, demand)
        expected = demand - step * np.exp(-k * dyn.dt / T)
        assert np.allclose(st.tau, expected, rtol=0, atol=1e-4 * np.abs(step).max()), k
    # one time constant (5 steps of 1 ms for the default 5 ms) reaches 1 - 1/e of the step
    dyn2, st2 = _held(PlantConfig(), q_m0)  # joint 1's time constant (all three are 5 ms by default)
    for _ in range(round(T[0] / dyn2.dt)):
        dyn2.step(st2, demand)
    assert np.allclose((st2.tau - tau0)[0] / step[0], 1.0 - math.exp(-1.0), atol=1e-5)


def test_saturated_command_settles_at_rated_torque(q_m0: Array) -> None:
    dyn, st = _held(PlantConfig(), q_m0)
    demand = dyn.hyd.demand(np.array([120.0, 100.0, -130.0]))
    for _ in range(100):  # 20 time constants
        dyn.step(st, demand)
    assert np.allclose(st.tau, [RATED[0], RATED[1], -RATED[2]], rtol=1e-8)


def _yaw_inertia_by_hand(q: Array) -> float:
    """Inertia of the arm about the yaw axis (joint 1) at joint angles q, from the reference geometry:
    turret cylinder on the axis, two rods inclined in the arm plane, the payload a point at the tip."""
    a = RobotParams().arm
    q2, q3 = q[1], q[1] + q[2]
    inertia = 0.5 * a.turret.mass * a.turret.radius**2
    r_elbow = a.upper_arm.length * math.cos(q2)
    r_tip = r_elbow + a.forearm.length * math.cos(q3)
    for link, r0, angle in ((a.upper_arm, 0.0, q2), (a.forearm, r_elbow, q3)):
        m, L, rad = link.mass, link.length, link.radius
        centre = r0 + 0.5 * L * math.cos(angle)  # horizontal distance of the rod's centre from the axis
        axial, transverse = 0.5 * m * rad**2, m * (3 * rad**2 + L**2) / 12.0
        inertia += m * centre**2 + axial * math.sin(angle) ** 2 + transverse * math.cos(angle) ** 2
    return inertia + a.payload_mass * r_tip**2


def test_viscous_joint_friction_decays_a_free_yaw_rotation(q_m0: Array) -> None:
    """No yaw torque, a small initial yaw rate: I q1_dd = -V1 q1_d, so the rate decays as exp(-V1 t / I1)."""
    dyn, st = _held(PlantConfig(), q_m0)
    w0 = 0.01  # rad/s: centrifugal loads on the pitch joints stay negligible (~0.01 N m)
    st.v[6] = w0
    t_end = 1.0
    for _ in range(round(t_end / dyn.dt)):
        dyn.step(st, st.tau)  # demand = the gravity torques the valves already carry
    I1 = _yaw_inertia_by_hand(q_m0)
    expected = w0 * math.exp(-H.friction[0] * t_end / I1)
    assert expected < 0.8 * w0  # the friction is visible at all
    assert st.v[6] == pytest.approx(expected, rel=0.01)


def test_viscous_friction_sets_the_terminal_rate_under_constant_torque(q_m0: Array) -> None:
    """A constant yaw torque m1 against friction alone: the rate tends to m1 / V1 with time constant I1/V1."""
    dyn, st = _held(PlantConfig(), q_m0)
    m1 = 0.3  # N m: terminal rate 0.01 rad/s
    demand = st.tau.copy()
    demand[0] = m1
    st.tau[0] = m1  # the valve already at its steady pressure: no lag transient
    I1 = _yaw_inertia_by_hand(q_m0)
    T = I1 / H.friction[0]
    t_end = 2.0
    for _ in range(round(t_end / dyn.dt)):
        dyn.step(st, demand)
    expected = m1 / H.friction[0] * (1.0 - math.exp(-t_end / T))
    assert st.v[6] == pytest.approx(expected, rel=0.01)
