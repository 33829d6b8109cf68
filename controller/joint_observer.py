"""Joint position/velocity/acceleration from 17-bit encoders and the commanded torques.

Differencing 17-bit encoders at 1 kHz gives 0.05 rad/s of quantisation noise per count; through K_d it becomes
15-40 Hz torque noise that shakes the vehicle and leaks into the inclinometer. Instead, an extended-state
observer integrates the arm's own dynamics, q_ddot = H_mm^-1 (tau_hat - V qd - b_m) + a_d, from the torque
the valves are believed to deliver (command -> static gain -> first-order lag) and corrects with the
encoder (triple pole at -w: gains 3 w dt, 3 w^2 dt, w^3 dt). The state a_d absorbs what the model gets
wrong (an unmodelled payload, mass errors), so velocity and acceleration stay unbiased under model errors.
While the valves are closed the joints are held and the model acceleration is zero. The acceleration
estimate drives the vehicle estimator's model of the arm's reaction.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.config.controller import ActuatorModelConfig

Array = NDArray[np.float64]


class JointObserver:
    def __init__(self, act: ActuatorModelConfig, dt: float, bandwidth_hz: float) -> None:
        self.rated = np.asarray(act.rated_torque)
        self.V = np.asarray(act.viscous_friction)
        self.lag_alpha = 1.0 - np.exp(-dt / np.asarray(act.lag))
        w = 2.0 * np.pi * bandwidth_hz
        self.l1 = min(3.0 * w * dt, 1.0)
        self.l2 = 3.0 * w * w * dt
        self.l3 = w**3 * dt
        self.dt = dt
        self.q = np.zeros(3)
        self.qd = np.zeros(3)
        self.qdd = np.zeros(3)
        self.a_d = np.zeros(3)  # acceleration the model misses, rad/s^2
        self.tau_hat = np.zeros(3)
        self.started = False

    def start(self, q: Array, tau_hold: Array) -> None:
        self.q, self.qd, self.qdd = np.array(q, dtype=float), np.zeros(3), np.zeros(3)
        self.tau_hat = np.array(tau_hold, dtype=float)
        self.started = True

    def command(self, cmd_pct: Array, active: bool, tau_hold: Array) -> None:
        """Advance the torque model by one cycle with the command just sent."""
        if active:
            demand = self.rated * np.asarray(cmd_pct) / 100.0
            self.tau_hat = self.tau_hat + self.lag_alpha * (demand - self.tau_hat)
        else:
            self.tau_hat = np.array(tau_hold, dtype=float)  # the trapped oil carries the load

    def net_torque(self) -> Array:
        """Actuator torque minus viscous friction: what accelerates the joints besides C + G."""
        return np.asarray(self.tau_hat - self.V * self.qd)

    def update(
        self, q_meas: Array | None, H_mm: Array, b_m: Array, held: bool, H_mm_inv: Array | None = None
    ) -> None:
        """One cycle: predict with the arm's dynamics, correct with the encoder frame if one arrived.

        `b_m` is everything but the actuators acting on the joints: C + G and the coupling H_mv a_v to the
        vehicle's acceleration. `H_mm_inv`, when the caller has it, saves solving with H_mm again.
        """
        dt = self.dt
        if held:
            self.qdd = np.zeros(3)
        else:
            f = self.net_torque() - b_m
            self.qdd = (np.linalg.solve(H_mm, f) if H_mm_inv is None else H_mm_inv @ f) + self.a_d
        q_pred = self.q + self.qd * dt + 0.5 * self.qdd * dt * dt
        qd_pred = self.qd + self.qdd * dt
        if q_meas is None:
            self.q, self.qd = q_pred, qd_pred
            return
        e = np.asarray(q_meas) - q_pred
        self.q = q_pred + self.l1 * e
        self.qd = qd_pred + self.l2 * e
        if not held:
            self.a_d = self.a_d + self.l3 * e
