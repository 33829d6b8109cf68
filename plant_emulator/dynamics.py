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
        # the fast step's scratch: stage derivatives, and the hydraulic constants as floats
        self._S = np.zeros((4, 24))
        self._inv_lag = self.hyd.inv_lag.tolist()
        self._k_lock = self.hyd.k_lock.tolist()
        self._c_lock = self.hyd.c_lock.tolist()
        self._V = self.hyd.V.tolist()
        self._stage_count = 0
        self.last_joint_torque: list[float] = [0.0, 0.0, 0.0]  # at the start of the last step (the truth's)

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

    def step_reference(self, st: PlantState, demand: Array) -> PlantState:
        """The textbook form of `step` (kept as its specification: tests/plant compare the two bit for bit)."""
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

    def _stage(self, q: Array, s: Array, demand: list[float], locked: bool, q_lock: list[float]) -> None:
        """One RK4 stage in place on a row s = [v (9), tau (3) | a (9), tau rate (3)]: the first half is the
        stage's input, the second half its derivatives (so the RK4 sums below also carry v, which the
        configuration's increment needs, and the tau half of the sum is simply not used).

        The same operations, in the same order, as `_deriv` (joint torque, suspension wrench, ABA, lag), with
        the 3-vectors as Python floats (a numpy call on three numbers costs ~1 us, the arithmetic ~30 ns)."""
        qm, qd, tau = q[7:10].tolist(), s[6:9].tolist(), s[9:12].tolist()
        damped = self.damping_on
        if locked:
            k, c = self._k_lock, self._c_lock
            tj = [k[0] * (q_lock[0] - qm[0]), k[1] * (q_lock[1] - qm[1]), k[2] * (q_lock[2] - qm[2])]
            if damped:
                tj = [tj[0] - c[0] * qd[0], tj[1] - c[1] * qd[1], tj[2] - c[2] * qd[2]]
        elif self.actuators_on:
            tj = tau
        else:
            tj = [0.0, 0.0, 0.0]
        if damped:
            V = self._V
            tj = [tj[0] - V[0] * qd[0], tj[1] - V[1] * qd[1], tj[2] - V[2] * qd[2]]
        if self._stage_count == 0:
            self.last_joint_torque = tj
        self._stage_count += 1
        v = s[0:9]
        if self._reduced is not None:
            red, rdata = self._reduced
            s[12:18] = 0.0
            s[18:21] = pin.aba(red, rdata, q[7:10], v[6:9], np.array(tj))
        else:
            self._f_root.vector[:] = self.susp.wrench_free_flyer(q, v, damped=damped)
            self._tau_full[6:9] = tj
            s[12:21] = pin.aba(self.model, self.data, q, v, self._tau_full, self._fext)
        il = self._inv_lag
        s[21:24] = [(demand[0] - tau[0]) * il[0], (demand[1] - tau[1]) * il[1], (demand[2] - tau[2]) * il[2]]

    def step(self, st: PlantState, demand: Array) -> PlantState:
        """Advance by dt with the torque demand held constant (RK4 on the manifold).

        Exactly `step_reference` (bit for bit, tests/plant/test_plant_dynamics.py), arranged for speed: the
        velocity and the actuator torques travel as one vector, each stage as one row of S, so the RK4
        combinations are a few numpy calls on 12- and 24-vectors instead of three each on 9- and 3-vectors.
        """
        h = self.dt
        m = self.model
        q = st.q
        S = self._S
        S[0, 0:9] = st.v
        S[0, 9:12] = st.tau
        w0 = S[0, 0:12].copy()
        d = np.asarray(demand, dtype=float).tolist()
        self._stage_count = 0
        locked, q_lock = st.locked, st.q_lock.tolist()
        stage = self._stage
        stage(q, S[0], d, locked, q_lock)
        np.add(w0, S[0, 12:24] * (h / 2), out=S[1, 0:12])
        stage(pin.integrate(m, q, S[0, 0:9] * (h / 2)), S[1], d, locked, q_lock)
        np.add(w0, S[1, 12:24] * (h / 2), out=S[2, 0:12])
        stage(pin.integrate(m, q, S[1, 0:9] * (h / 2)), S[2], d, locked, q_lock)
        np.add(w0, S[2, 12:24] * h, out=S[3, 0:12])
        stage(pin.integrate(m, q, S[2, 0:9] * h), S[3], d, locked, q_lock)
        inc = (S[0] + 2 * S[1] + 2 * S[2] + S[3]) * (h / 6)
        st.q = pin.integrate(m, q, inc[0:9])
        w = w0 + inc[12:24]
        st.v = w[0:9]
        st.tau = w[9:12]
        st.a = inc[12:21] / h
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
