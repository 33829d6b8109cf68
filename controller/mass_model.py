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

What the law takes of theta is bounded (`mass_bounds`: within 3 sigma of the prior, a link never below zero
mass) and held while the command limiter clamps (controller.core._learnt): a torque discrepancy the valves
cannot close (the limiter's shortfall, an arm on its end stop) is no mass error, and a learnt lighter arm
must never pull the command back under a limit and so hide the saturation CMD_SATURATED is there to report.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def mass_bounds(mass_uncertainty: float, payload_uncertainty: float) -> tuple[Array, Array]:
    """(lower, upper) bounds of the mass parameters the law uses: 3 sigma of their priors (upper arm, forearm,
    payload, turret: controller.estimator MASS), a link's relative error never below -1 (no negative mass)."""
    hi = 3.0 * np.array([mass_uncertainty, mass_uncertainty, payload_uncertainty, mass_uncertainty])
    lo = -hi
    for i in (0, 1, 3):
        lo[i] = max(lo[i], -1.0)
    return lo, hi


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
