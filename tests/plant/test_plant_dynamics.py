"""The integrator and the solved equilibrium, judged by physics: energy conservation and statics.

With damping and actuators off the plant is a conservative system (rigid bodies, gravity, suspension
springs, the trapped-oil springs of the closed valves), so any change of its total energy is the integrator's
error; the issue's bound is 0.1 % over 5 s. The drift is measured against the energy that actually moves
through the integrator (the perturbation above the static equilibrium, or the peak kinetic energy of a
falling arm), not against the total, whose gravity part has an arbitrary reference and would hide any error.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from hil.codec import Frame
from hil.config.plant import PlantConfig
from plant_emulator.core import PlantCore
from plant_emulator.dynamics import PlantDynamics, PlantState

Array = NDArray[np.float64]
DRIFT_LIMIT = 1e-3  # 0.1 %
T_ENERGY = 5.0  # s
STATIC_LIMIT = 1e-5  # m: 0.01 mm


def _perturbed(dyn: PlantDynamics, q_m0: Array) -> tuple[float, PlantState]:
    """The equilibrium's energy, and a state 10 mm above it moving in surge, sway and yaw."""
    st = dyn.equilibrium(q_m0)
    e_eq = dyn.energy(st)
    st.q[2] += 0.010
    st.v[0], st.v[1], st.v[5] = 0.05, 0.02, 0.02  # m/s, m/s, rad/s (body frame)
    return e_eq, st


def test_energy_is_conserved_with_the_arm_held_by_its_valves(dyn: PlantDynamics, q_m0: Array) -> None:
    """Vehicle on its springs, arm on its trapped oil (~30 Hz, the stiffest mode): drift < 0.1 % in 5 s."""
    dyn.damping_on = dyn.actuators_on = False
    e_eq, st = _perturbed(dyn, q_m0)
    assert st.locked
    e0 = dyn.energy(st)
    excitation = e0 - e_eq
    # a real excitation: 10 mm on 4 x 7.7 kN/m is 1.5 J, the initial motion ~1 J more
    assert excitation > 1.5
    worst = 0.0
    for _ in range(round(T_ENERGY / dyn.dt)):
        dyn.step(st, st.tau)
        worst = max(worst, abs(dyn.energy(st) - e0))
    assert worst / excitation < DRIFT_LIMIT


def test_energy_is_conserved_with_the_arm_falling_freely(dyn: PlantDynamics, q_m0: Array) -> None:
    """Valves open and no actuator torque: the arm falls and swings through large angles while the vehicle
    rocks under it; drift < 0.1 % of the largest kinetic energy reached."""
    dyn.damping_on = dyn.actuators_on = False
    _, st = _perturbed(dyn, q_m0)
    st.locked = False
    e0 = dyn.energy(st)
    worst = peak_ke = 0.0
    for _ in range(round(T_ENERGY / dyn.dt)):
        dyn.step(st, st.tau)
        worst = max(worst, abs(dyn.energy(st) - e0))
        peak_ke = max(peak_ke, float(pin.computeKineticEnergy(dyn.model, dyn.data, st.q, st.v)))
    assert peak_ke > 200.0  # J: the forearm and payload fell and swung through large angles
    assert worst / peak_ke < DRIFT_LIMIT


def test_released_at_rest_the_vehicle_stays_within_0_01_mm(cfg: PlantConfig, q_m0: Array) -> None:
    """The solved preloads and lock references are a true equilibrium: no first-second transient.

    Runs the whole plant (damping, actuator lag, sensors), as a bench run starts: valves closed, no command.
    """
    core = PlantCore(cfg)
    r0 = core.state.q[0:3].copy()
    rpy0 = core._rpy.copy()
    worst = worst_att = 0.0
    for _ in range(round(1.0 / cfg.dt)):
        core.sample(lockstep=True)
        core.advance()
        worst = max(worst, float(np.linalg.norm(core.state.q[0:3] - r0)))
        worst_att = max(worst_att, float(np.max(np.abs(core._rpy - rpy0))))
    assert worst < STATIC_LIMIT
    # and the rotation is as still: 0.01 mm at the 1.1 m half wheelbase
    assert worst_att < STATIC_LIMIT / 1.1
    assert np.max(np.abs(core.state.q[7:10] - q_m0)) < STATIC_LIMIT / 1.9  # rad, 0.01 mm at full reach


def test_the_start_pose_is_level_at_the_origin(cfg: PlantConfig, q_m0: Array) -> None:
    core = PlantCore(cfg)
    assert np.all(core.state.q[0:3] == 0.0) and np.all(core._rpy == 0.0)
    # the preloads carry the whole 650 kg vehicle and arm
    assert float(np.sum(core.dyn.susp.preload)) == pytest.approx(650.0 * 9.81, rel=1e-9)


def _drive(core: PlantCore, steps: int) -> None:
    """A fixed command sequence, fed to the valve unit as the codec would hand it over."""
    for k in range(steps):
        core.sample(lockstep=True)
        u = 20.0 * np.sin(2 * np.pi * 2.0 * k * core.dt)
        core.receive(
            Frame("VALVE_CMD", {"ACTIVE": 1.0, "VALVE_J1": u, "VALVE_J2": 50.0, "VALVE_J3": 30.0}, 0.0)
        )
        core.advance()


def test_the_same_scenario_gives_identical_results(cfg: PlantConfig) -> None:
    """Lockstep determinism at the core: same configuration and inputs, bit-identical truth and frames."""
    a, b = PlantCore(cfg), PlantCore(cfg)
    _drive(a, 300)
    _drive(b, 300)
    ca, cb = a.truth.columns(), b.truth.columns()
    for k in ca:
        assert np.array_equal(ca[k], cb[k]), k
    assert a.sample(True) == b.sample(True)


@pytest.mark.parametrize("lock_vehicle", [False, True])
@pytest.mark.parametrize("locked", [True, False])
@pytest.mark.parametrize(("damping", "actuators"), [(True, True), (False, False), (True, False)])
def test_the_fast_step_is_the_reference_rk4_bit_for_bit(
    q_m0: Array, lock_vehicle: bool, locked: bool, damping: bool, actuators: bool
) -> None:
    """`step` is arranged for speed; `step_reference` is RK4 as written in the textbook. Same bits."""
    dyn = PlantDynamics(PlantConfig(lock_vehicle=lock_vehicle))
    dyn.damping_on, dyn.actuators_on = damping, actuators
    a = dyn.equilibrium(q_m0)
    a.q[2] += 0.01
    a.v[0], a.v[5], a.v[6] = 0.05, 0.02, 0.1
    a.locked = locked
    b = PlantState(a.q.copy(), a.v.copy(), a.tau.copy(), a.q_lock.copy(), a.locked)
    for k in range(200):
        demand = a.tau + np.array([50.0 * np.sin(k / 30), 100.0, -80.0])
        dyn.step(a, demand)
        dyn.step_reference(b, demand)
        assert np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v), k
        assert np.array_equal(a.tau, b.tau) and np.array_equal(a.a, b.a), k
