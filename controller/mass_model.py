"""The payload as the controller has learnt it: eq. 8's gravity term with the estimated end-effector force
(JT `mass_compensation`).

The paper's law adds the model's G(v, q_m) to J_fb^T F_e_des; with the masses wrong or a payload unmodelled,
the difference G_true - G is held by K_p (x_e_des - x_e) alone: a steady-state error of K_p^-1 J_fb^-T dG
(3 mm on the reference system with the masses 10 % low and the 25 kg payload unknown). The vehicle
estimator's force states F (controller.estimator: an unmodelled force at the end-effector, vehicle axes) are
fused from the joint observer's torque discrepancy while the arm is driven, d_tau = H_mm a_d = J_fb^T F: the
torque the model's G misses on the joints, in the shape of a payload (a mass error of the links shows there
as the end-effector force with the same joint torques, three components for three joints). So the law can
hold the arm with what it has learnt:

    G_comp(v, q_m) = G(v, q_m) - J_fb^T(q_m) F                                       (eq. 8, learnt)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def learnt_torque(J_fb: Array, ee_force: Array) -> Array:
    """J_fb^T F: the joint torque of the estimated end-effector force (the negated part of G_true that the
    model's G misses)."""
    return np.asarray(J_fb[0:3].T @ ee_force)


def compensated_gravity(G_m: Array, learnt: Array) -> Array:
    """G(v, q_m) - J_fb^T F: the arm rows of eq. 8's gravity term with the learnt payload."""
    return np.asarray(G_m - learnt)


def payload_mass(ee_force: Array, g: float) -> float:
    """The payload an end-effector force amounts to, kg (its downward part over g): for the operator."""
    return float(-ee_force[2] / g)
