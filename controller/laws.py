"""Control laws: the paper's joint-PD baseline and the extended Jacobian-transpose law (eq. 8-9),
and the sensing modes that tell the JT law where the vehicle and the end-effector are.

All quantities in the inertial frame unless named _V (vehicle frame). The task is translational: three
joints control the three coordinates of the end-effector, so F_e = [f; 0] and only the linear rows of
J_fb act (the zero moment rows of eq. 8 contribute nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.mass_model import compensated_gravity
from controller.model_cache import CachedModel
from hil.config.controller import ActuatorModelConfig, JointPDConfig, JTConfig
from hil.model.model import MobileManipulator, R_v

Array = NDArray[np.float64]


@dataclass
class VehicleView:
    """What a sensing mode says about the vehicle this cycle (x, y, yaw are zero where not sensed)."""

    r_v: Array = field(default_factory=lambda: np.zeros(3))  # position of O, m
    rpy: Array = field(default_factory=lambda: np.zeros(3))  # roll, pitch, yaw, rad
    v: Array = field(default_factory=lambda: np.zeros(3))  # velocity of O, m/s
    w: Array = field(default_factory=lambda: np.zeros(3))  # angular velocity, rad/s


def _kin(mm: MobileManipulator, q_m: Array) -> tuple[Array, Array]:
    """(r_e^V, J_fb): the controller's CachedModel gives both from one Pinocchio pass, without copies."""
    if isinstance(mm, CachedModel):
        return mm.kin(q_m)
    return mm.r_e_V(q_m), mm.J_fb(q_m)


def _R(mm: MobileManipulator, rpy: Array) -> Array:
    return mm.R(rpy) if isinstance(mm, CachedModel) else R_v(rpy)


def ee_from_view(mm: MobileManipulator, view: VehicleView, q_m: Array, qd_m: Array) -> tuple[Array, Array]:
    """x_e = r_v + R_v r_e^V(q_m) and x_e_dot = J_v x_v_dot + J_m qd_m (eq. 1-3, linear rows).

    Written out: the linear rows of J_v x_v_dot are v - [R_v r_e^V]x w = v + w x (R_v r_e^V), those of
    J_m qd_m are R_v J_fb qd_m; one R_v, one r_e^V and one J_fb instead of the full 6 x 6 and 6 x 3 products.
    The products stay numpy's; the elementwise sums are done on floats (the same IEEE operations in the same
    order, without numpy's per-call overhead on 3-vectors).
    """
    R = _R(mm, view.rpy)
    r_V, J = _kin(mm, q_m)
    r0, r1, r2 = (R @ r_V).tolist()
    w0, w1, w2 = view.w.tolist()
    v0, v1, v2 = view.v.tolist()
    p0, p1, p2 = view.r_v.tolist()
    j0, j1, j2 = (R @ (J[0:3] @ qd_m)).tolist()
    x_e = np.array((p0 + r0, p1 + r1, p2 + r2))
    xd_e = np.array(
        (v0 + (w1 * r2 - w2 * r1) + j0, v1 + (w2 * r0 - w0 * r2) + j1, v2 + (w0 * r1 - w1 * r0) + j2)
    )
    return x_e, xd_e


def distance(a: Array, b: Array) -> float:
    """|a - b| of 3-vectors, the tracking error (as np.linalg.norm: the squares summed in order, the root)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    d0, d1, d2 = a0 - b0, a1 - b1, a2 - b2
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


def F_e_des(jt: JTConfig, x_des: Array, xd_des: Array, x_e: Array, xd_e: Array) -> Array:
    """F_e_des = K_p (x_e_des - x_e) + K_d (x_e_des_dot - x_e_dot), eq. 9 (elementwise, on floats)."""
    kp, kd = jt.kp, jt.kd
    a, b, c, d = x_des.tolist(), x_e.tolist(), xd_des.tolist(), xd_e.tolist()
    return np.array([kp[i] * (a[i] - b[i]) + kd[i] * (c[i] - d[i]) for i in range(3)])


def jt_torque(mm: MobileManipulator, jt: JTConfig, rpy: Array, q_m: Array, F: Array,
              learnt: Array | None = None) -> Array:  # fmt: skip
    """m = J_fb^T diag(R_v^T, R_v^T) F_e_des + G(v, q_m), eq. 8 (translational F_e); with `learnt` (the joint
    torque the estimator says the model's G misses) G is the learnt one (controller.mass_model)."""
    _, J = _kin(mm, q_m)
    m = J[0:3].T @ (_R(mm, rpy).T @ F)  # J_fb^T diag(R_v^T, R_v^T) [F; 0]
    if jt.gravity_compensation:
        G = mm.G_arm(rpy, q_m) if isinstance(mm, CachedModel) else mm.G_m(rpy, q_m)
        if learnt is not None:
            G = compensated_gravity(G, learnt)
        m = m + G
    return np.asarray(m)


@dataclass(frozen=True)
class PDGains:
    kp: Array  # N m/rad
    kd: Array  # N m s/rad


def pd_gains(mm: MobileManipulator, cfg: JointPDConfig, act: ActuatorModelConfig, q_m: Array) -> PDGains:
    """Per-joint PD gains for the requested bandwidth (natural frequency w) and damping ratio zeta.

    Each joint is its own inertia I (diagonal of the fixed-base H at q_m) with viscous friction V.
    Conventional (industrial) tuning, the paper's baseline: the rigid joint I s^2 + (V + K_d) s + K_p gets
    both poles at the requested pair: K_p = I w^2, K_d = 2 zeta I w - V.
    With `valve_lag_in_design`, the valve's first-order lag T is part of the joint,
    T I s^3 + (I + T V) s^2 + (V + K_d) s + K_p, matched to (s^2 + 2 zeta w s + w^2)(T I s + c):
    c = I + T V - 2 zeta w T I, K_p = c w^2, K_d = w^2 T I + 2 zeta w c - V (third pole -c / (T I)).
    """
    H = mm.H(np.zeros(3), q_m)[mm.idx.v_m, mm.idx.v_m]
    inertia = np.diag(H).copy()
    w = 2.0 * np.pi * cfg.bandwidth_hz
    z = cfg.zeta
    V = np.asarray(act.viscous_friction)
    if not cfg.valve_lag_in_design:
        return PDGains(kp=inertia * w * w, kd=2.0 * z * inertia * w - V)
    T = np.asarray(act.lag)
    c = inertia + T * V - 2.0 * z * w * T * inertia
    if np.any(c <= 0.0):
        raise ValueError(
            f"PD bandwidth {cfg.bandwidth_hz} Hz with zeta {z} is not reachable through valve lags {act.lag} s"
        )
    return PDGains(kp=c * w * w, kd=w * w * T * inertia + 2.0 * z * w * c - V)


def pd_torque(g: PDGains, q_des: Array, qd_des: Array, q_m: Array, qd_m: Array) -> Array:
    """The baseline joint PD: m = K_p (q_des - q) + K_d (qd_des - qd)."""
    return np.asarray(g.kp * (q_des - q_m) + g.kd * (qd_des - qd_m))


def torque_to_valve(act: ActuatorModelConfig, m: Array) -> Array:
    """Valve command in percent through the inverse of the valve's static gain (saturation is the limits')."""
    r = act.rated_torque
    m0, m1, m2 = np.asarray(m, dtype=float).tolist()
    return np.array((100.0 * m0 / r[0], 100.0 * m1 / r[1], 100.0 * m2 / r[2]))
