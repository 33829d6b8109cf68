"""The control laws against independent calculations.

JT (eq. 8-9): m = J_fb^T diag(R_v^T, R_v^T) F_e_des + G(v, q_m) with F_e_des = K_p (x_des - x_e) + K_d
(xd_des - xd_e). Here J_fb is a central difference of Pinocchio's forward kinematics, R_v is composed from
elementary rotations, and G is the gradient of Pinocchio's potential energy; none of them goes through the
controller's or the shared model's helpers. Checked on the law function and on a whole core cycle.

Joint PD: the gains must put the closed-loop poles of the linearised joint (inertia from Pinocchio's CRBA,
viscous friction V, K_p, K_d, and the valve lag when modelled) at the requested bandwidth and damping ratio,
within 5 %.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray
from rig import Q_START, Rig

from controller.laws import F_e_des, jt_torque, pd_gains
from controller.safety import State
from hil.config.controller import ActuatorModelConfig, ControllerConfig, JointPDConfig, JTConfig
from hil.model.model import MobileManipulator, build_pinocchio_model

Array = NDArray[np.float64]


def _rx(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


class Independent:
    """Eq. 8's ingredients from Pinocchio's kinematics and energy directly."""

    def __init__(self, cfg: ControllerConfig) -> None:
        self.model = build_pinocchio_model(cfg.model)
        self.data = self.model.createData()
        self.ee = self.model.getFrameId("ee")

    def _q(self, rpy: Array, q_m: Array) -> Array:
        q = pin.neutral(self.model)
        q[3:7] = pin.Quaternion(self.R_v(rpy)).coeffs()
        q[7:10] = q_m
        return q

    @staticmethod
    def R_v(rpy: Array) -> Array:
        """R_v = Rz(yaw) Ry(pitch) Rx(roll), eq. 2-3."""
        return _rz(rpy[2]) @ _ry(rpy[1]) @ _rx(rpy[0])

    def r_e_V(self, q_m: Array) -> Array:
        pin.framesForwardKinematics(self.model, self.data, self._q(np.zeros(3), q_m))
        return np.array(self.data.oMf[self.ee].translation)

    def J_fb(self, q_m: Array, h: float = 1e-6) -> Array:
        """Linear rows of J_fb (eq. 3): d r_e^V / d q_m by central differences."""
        J = np.zeros((3, 3))
        for j in range(3):
            dq = np.zeros(3)
            dq[j] = h
            J[:, j] = (self.r_e_V(q_m + dq) - self.r_e_V(q_m - dq)) / (2 * h)
        return J

    def G_m(self, rpy: Array, q_m: Array, h: float = 1e-6) -> Array:
        """Arm rows of G(v, q_m) (eq. 5): the gradient of the potential energy at the tilted base."""
        G = np.zeros(3)
        for j in range(3):
            dq = np.zeros(3)
            dq[j] = h
            up = pin.computePotentialEnergy(self.model, self.data, self._q(rpy, q_m + dq))
            down = pin.computePotentialEnergy(self.model, self.data, self._q(rpy, q_m - dq))
            G[j] = (up - down) / (2 * h)
        return G


CASES = [
    (np.array(Q_START), np.zeros(3), np.array([120.0, -40.0, 300.0])),
    (np.array([0.3, 1.2, -2.0]), np.array([0.02, -0.03, 0.1]), np.array([-500.0, 250.0, 80.0])),
    (np.array([-0.2, 0.6, -1.1]), np.array([-0.05, 0.04, -0.3]), np.array([0.0, 0.0, -1000.0])),
]


@pytest.mark.parametrize(("q_m", "rpy", "F"), CASES)
def test_jt_torque_is_eq8(q_m: Array, rpy: Array, F: Array) -> None:
    cfg = ControllerConfig()
    ind = Independent(cfg)
    expected = ind.J_fb(q_m).T @ (ind.R_v(rpy).T @ F) + ind.G_m(rpy, q_m)
    got = jt_torque(MobileManipulator(cfg.model), cfg.jt, rpy, q_m, F)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-4)


def test_F_e_des_is_eq9() -> None:
    jt = JTConfig(kp=(1e5, 2e5, 3e5), kd=(1e3, 2e3, 3e3))
    F = F_e_des(jt, np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, -0.1]), np.array([1.001, 1.998, 3.0]),
                np.array([0.0, 0.01, 0.0]))  # fmt: skip
    np.testing.assert_allclose(F, [1e5 * -0.001 + 1e3 * 0.1, 2e5 * 0.002 - 2e3 * 0.01, 3e3 * -0.1], atol=1e-9)


def test_a_core_cycle_commands_eq8_for_the_measured_endpoint_error() -> None:
    """Ideal sensing, held at the enable pose, then the endpoint reads 3 mm off: the torque the core
    commands is eq. 8 with F_e_des = K_p x (3 mm) (the arm still, the vehicle level)."""
    cfg = ControllerConfig()
    rig = Rig(cfg)
    rig.run(0.05)
    rig.enable(0.05)
    assert rig.core.safety.state == State.ENABLED
    offset = np.array([0.0003, -0.0002, 0.0003])  # small enough for the rate limit to pass it at once
    rig.ee_offset = offset
    out = rig.step()
    ind = Independent(cfg)
    F = -np.asarray(cfg.jt.kp) * offset  # x_des - x_e; all velocities zero
    expected = ind.J_fb(rig.q).T @ F + ind.G_m(np.zeros(3), rig.q)
    np.testing.assert_allclose(out.record.torque, expected, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(
        out.record.cmd, 100.0 * expected / np.array(cfg.actuators.rated_torque), rtol=1e-6
    )


# -- joint PD -------------------------------------------------------------------------------------------
def _joint_inertia(cfg: ControllerConfig, q_m: Array) -> Array:
    model = build_pinocchio_model(cfg.model)
    q = pin.neutral(model)
    q[7:10] = q_m
    return np.array(np.diag(pin.crba(model, model.createData(), q))[6:9])


def _pair(p: Array) -> tuple[float, float]:
    """Natural frequency and damping ratio of a pole pair (complex, or real when overdamped)."""
    w = float(np.sqrt(np.real(p[0] * p[1])))
    return w, float(-np.real(p[0] + p[1]) / (2.0 * w))


def _closed_loop_pair(coeffs: Array, w_req: float, z_req: float) -> tuple[float, float]:
    """(w, zeta) of the closed-loop pole pair nearest the requested one; every pole must be stable.

    With the valve lag there is a third, real pole; for an overdamped request it may lie between the two
    poles of the pair, so the pair is the one of the three pairings that matches best."""
    p = np.roots(coeffs)
    assert np.all(np.real(p) < 0.0), p
    pairs = [_pair(p[[i, j]]) for i in range(len(p)) for j in range(i + 1, len(p))]
    pairs = [(w, z) for w, z in pairs if np.isfinite(w) and w > 0]
    return min(pairs, key=lambda wz: abs(wz[0] / w_req - 1.0) + abs(wz[1] / z_req - 1.0))


PD_CASES = [(4.0, 1.0, False), (10.0, 1.0, False), (6.0, 1.5, False), (10.0, 2.0, False),
            (4.0, 1.0, True), (10.0, 1.0, True), (6.0, 1.5, True)]  # fmt: skip


@pytest.mark.parametrize(("bw", "zeta", "lag"), PD_CASES)
def test_pd_gains_give_the_requested_bandwidth_and_damping(bw: float, zeta: float, lag: bool) -> None:
    cfg = ControllerConfig()
    pd = JointPDConfig(bandwidth_hz=bw, zeta=zeta, valve_lag_in_design=lag)
    act = ActuatorModelConfig()
    q_m = np.array(Q_START)
    g = pd_gains(MobileManipulator(cfg.model), pd, act, q_m)
    inertia, V, T = _joint_inertia(cfg, q_m), np.array(act.viscous_friction), np.array(act.lag)
    for j in range(3):
        if lag:  # torque lags the command: T I s^3 + (I + T V) s^2 + (V + K_d) s + K_p
            coeffs = np.array([T[j] * inertia[j], inertia[j] + T[j] * V[j], V[j] + g.kd[j], g.kp[j]])
        else:  # I s^2 + (V + K_d) s + K_p
            coeffs = np.array([inertia[j], V[j] + g.kd[j], g.kp[j]])
        w, z = _closed_loop_pair(coeffs, 2 * np.pi * bw, zeta)
        assert w == pytest.approx(2 * np.pi * bw, rel=0.05), f"joint {j + 1}"
        assert z == pytest.approx(zeta, rel=0.05), f"joint {j + 1}"
