"""Rigid-body dynamics of the vehicle + arm (Pinocchio ABA) with suspension and hydraulics; RK4 at 1 kHz.

The state is (q, v, tau): Pinocchio's free-flyer configuration and velocity and the actuators' realised
torques. One `step` holds the valve command constant over dt (zero-order hold, as the CAN frame does) and
integrates with classical RK4 on the configuration manifold (`pin.integrate`). The energy test
(tests/plant/test_dynamics.py) justifies the step: with damping and actuators off, energy drifts < 0.1 %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hil.config.plant import PlantConfig
from hil.model.model import MobileManipulator
from hil.model.suspension import Suspension
from plant_emulator.hydraulics import Hydraulics

Array = NDArray[np.float64]


@dataclass
class PlantState:
    q: Array
    v: Array
    tau: Array  # realised actuator torques, N m
    q_lock: Array  # lock reference of each joint (valid while `locked`)
    locked: bool = True
    t: float = 0.0
    a: Array = field(default_factory=lambda: np.zeros(9))  # mean acceleration over the last step


class PlantDynamics:
    """The plant's physics, pure: no clock, no bus. `step` advances the state by dt."""

    def __init__(self, cfg: PlantConfig) -> None:
        self.cfg = cfg
        self.mm = MobileManipulator(cfg.model)
        self.model, self.data = self.mm.model, self.mm.data
        self.susp = Suspension(cfg.suspension)
        self.hyd = Hydraulics(cfg.hydraulics)
        self.dt = cfg.dt
        self.idx = self.mm.idx
        self._fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            self._fext.append(pin.Force.Zero())
        self._f_root = self._fext[self.mm.root_id]  # a reference into _fext: the suspension writes here
        self._tau_full = np.zeros(self.model.nv)  # joint torques in the full velocity space (vehicle rows 0)
        self._reduced: tuple[pin.Model, pin.Data] | None = None
        self.damping_on = True
        self.actuators_on = True

    # -- initial state ---------------------------------------------------------------------------------
    def equilibrium(self, q_m0: Array) -> PlantState:
        """The loaded vehicle level at the origin, at rest, the arm held by its closed valves at `q_m0`.

        Preloads balance the static load; the lock references make each joint carry its gravity torque.
        """
        q = self.mm.q_full(np.zeros(3), np.zeros(3), q_m0)
        g = np.array(pin.computeGeneralizedGravity(self.model, self.data, q))
        self.susp.solve_preloads(g[self.idx.v_v])
        tau = g[self.idx.v_m].copy()
        if self.cfg.lock_vehicle:
            red = pin.buildReducedModel(self.model, [self.mm.root_id], q)
            self._reduced = (red, red.createData())
        return PlantState(q=q, v=np.zeros(self.nv), tau=tau, q_lock=self.hyd.lock_reference(q_m0, tau))

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    # -- the vector field ------------------------------------------------------------------------------
    def _joint_torque(self, s_q: Array, s_v: Array, tau: Array, locked: bool, q_lock: Array) -> Array:
        """Torque at the joints: trapped oil when the valves are closed, else the actuators; minus V qd."""
        q_m, qd_m = s_q[self.idx.q_m], s_v[self.idx.v_m]
        if locked:
            t = self.hyd.k_lock * (q_lock - q_m)
            if self.damping_on:
                t = t - self.hyd.c_lock * qd_m
        elif self.actuators_on:
            t = tau.copy()
        else:
            t = np.zeros(3)
        if self.damping_on:
            t = t - self.hyd.V * qd_m
        return t

    def acceleration(self, q: Array, v: Array, tau_joint: Array) -> Array:
        """Forward dynamics (ABA) with the suspension wrench on the vehicle: eq. 5 solved for q_ddot."""
        if self._reduced is not None:
            red, rdata = self._reduced
            a = np.zeros(self.nv)
            a[self.idx.v_m] = pin.aba(red, rdata, q[self.idx.q_m], v[self.idx.v_m], tau_joint)
            return a
        self._f_root.vector[:] = self.susp.wrench_free_flyer(q, v, damped=self.damping_on)
        self._tau_full[self.idx.v_m] = tau_joint
        return np.array(pin.aba(self.model, self.data, q, v, self._tau_full, self._fext))

    def _deriv(
        self, q: Array, v: Array, tau: Array, demand: Array, st: PlantState
    ) -> tuple[Array, Array, Array]:
        tj = self._joint_torque(q, v, tau, st.locked, st.q_lock)
        return v, self.acceleration(q, v, tj), self.hyd.lag_rate(tau, demand)

    def step(self, st: PlantState, demand: Array) -> PlantState:
        """Advance by dt with the torque demand held constant (RK4 on the manifold)."""
        h = self.dt
        m = self.model
        q, v, tau = st.q, st.v, st.tau
        v1, a1, t1 = self._deriv(q, v, tau, demand, st)
        q2 = pin.integrate(m, q, v1 * (h / 2))
        v2, a2, t2 = self._deriv(q2, v + a1 * (h / 2), tau + t1 * (h / 2), demand, st)
        q3 = pin.integrate(m, q, v2 * (h / 2))
        v3, a3, t3 = self._deriv(q3, v + a2 * (h / 2), tau + t2 * (h / 2), demand, st)
        q4 = pin.integrate(m, q, v3 * h)
        v4, a4, t4 = self._deriv(q4, v + a3 * h, tau + t3 * h, demand, st)
        dv = (a1 + 2 * a2 + 2 * a3 + a4) * (h / 6)
        st.q = pin.integrate(m, q, (v1 + 2 * v2 + 2 * v3 + v4) * (h / 6))
        st.v = v + dv
        st.tau = tau + (t1 + 2 * t2 + 2 * t3 + t4) * (h / 6)
        st.a = dv / h
        st.t += h
        return st

    # -- valves open / close ---------------------------------------------------------------------------
    def set_locked(self, st: PlantState, locked: bool) -> None:
        """Close (or open) the load-holding valves without a torque jump."""
        if locked == st.locked:
            return
        q_m, qd_m = st.q[self.idx.q_m], st.v[self.idx.v_m]
        if locked:
            st.q_lock = self.hyd.lock_reference(q_m, st.tau)
        else:
            st.tau = self.hyd.lock_torque(st.q_lock, q_m, qd_m)
        st.locked = locked

    # -- bookkeeping -----------------------------------------------------------------------------------
    def energy(self, st: PlantState) -> float:
        """Kinetic + gravity + suspension + trapped-oil potential energy, J (for the integrator check)."""
        ke = pin.computeKineticEnergy(self.model, self.data, st.q, st.v)
        pe = pin.computePotentialEnergy(self.model, self.data, st.q)
        R = pin.Quaternion(st.q[3:7]).matrix()
        e = float(ke + pe + self.susp.potential(st.q[0:3], R))
        if st.locked:
            e += self.hyd.lock_potential(st.q_lock, st.q[self.idx.q_m])
        return e
