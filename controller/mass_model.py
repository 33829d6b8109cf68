"""The masses as the controller has learnt them: eq. 8's gravity term with the estimator's mass parameters
(JT `mass_compensation`).

The paper's law adds the model's G(v, q_m) to J_fb^T F_e_des; with the masses wrong or a payload unmodelled,
the difference G_true - G is held by K_p (x_e_des - x_e) alone: a steady-state error of K_p^-1 J_fb^-T dG
(3 mm on the reference system with the masses 10 % low and the 25 kg payload unknown). The vehicle
estimator's mass parameters theta (controller.estimator MASS: the upper arm's and the forearm's mass errors,
the payload at the end-effector, the turret's) are fused from the joint observer's torque discrepancy while
the arm is driven, d_tau = H_mm a_d = S_m(q_m) theta, S the gravity regressor of those parameters
(controller.vehicle_model.mass_shapes): the torque the model's G misses on the joints, at every pose with
the same theta. So the law can hold the arm with what it has learnt:

    G_comp(v, q_m) = G(v, q_m) - S_m(q_m) theta                                      (eq. 8, learnt)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def learnt_torque(S: Array, theta: Array) -> Array:
    """S_m theta: the joint rows of the learnt mass parameters' weights (controller.vehicle_model.mass_shapes),
    the generalized force the model's G misses on the joints (its negation is G_true - G)."""
    return np.asarray(S[6:9] @ theta)


def compensated_gravity(G_m: Array, learnt: Array) -> Array:
    """G(v, q_m) - S_m theta: the arm rows of eq. 8's gravity term with the learnt masses."""
    return np.asarray(G_m - learnt)


def payload_mass(theta: Array) -> float:
    """The learnt payload at the end-effector, kg: for the operator."""
    return float(theta[2])
