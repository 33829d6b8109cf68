"""Joint position/velocity/acceleration from 17-bit encoders and the commanded torques.

Differencing 17-bit encoders at 1 kHz gives 0.05 rad/s of quantisation noise per count; through K_d it becomes
15-40 Hz torque noise that shakes the vehicle and leaks into the inclinometer. Instead, an extended-state
observer integrates the arm's own dynamics, q_ddot = H_mm^-1 (tau_hat - V qd - b_m) + a_d, from the torque the
valves are believed to deliver (command -> static gain -> first-order lag) and corrects with the encoder
(triple pole at -w: gains 3 w dt, 3 w^2 dt, w^3 dt). The state a_d absorbs what the model gets wrong (an
unmodelled payload, mass errors), so velocity and acceleration stay unbiased under model errors. While the
valves are closed the joints are held: the model stands still (velocity and acceleration zero). The
acceleration estimate drives the vehicle estimator's model of the arm's reaction. The bandwidth is the
encoder's count through the damping term: above ~17 Hz one count's velocity kick (l2 = 3 w^2 dt) outweighs
K_p's own count and the hold becomes a limit cycle across a count boundary (docs/controller.md, "Joint
observer bandwidth").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.config.controller import ActuatorModelConfig

Array = NDArray[np.float64]


Vec = tuple[float, float, float]
ZERO: Vec = (0.0, 0.0, 0.0)


def _vec(a: Array | Vec) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def bandwidth_limit_hz(kp: Array | Vec, kd: Array | Vec, dt: float) -> float:
    """The highest observer bandwidth at which one encoder count's velocity kick through the damping gain
    (l2 = 3 w^2 dt per count) stays within the stiffness gain's own step, K_d 3 w^2 dt <= K_p, the lowest over
    the axes: w <= sqrt(K_p / (3 K_d dt)) (docs/controller.md, "Joint observer bandwidth"). Above it the hold
    becomes a limit cycle across a count boundary (the valves chatter); an axis without damping sets none."""
    ratios = [float(p) / float(d) for p, d in zip(kp, kd, strict=True) if d > 0.0]
    return float(np.sqrt(min(ratios) / (3.0 * dt)) / (2.0 * np.pi)) if ratios else float("inf")


class JointObserver:
    """Per-joint state in Python floats: every step but the H_mm^-1 product is elementwise, where numpy's
    per-call overhead on 3-vectors is many times the arithmetic; the float operations are the same IEEE
    operations in the same order, so the estimates are bit for bit those of the array form."""

    def __init__(self, act: ActuatorModelConfig, dt: float, bandwidth_hz: float) -> None:
        self.rated = _vec(np.asarray(act.rated_torque, dtype=float))
        self.V = _vec(np.asarray(act.viscous_friction, dtype=float))
        self.lag_alpha = _vec(1.0 - np.exp(-dt / np.asarray(act.lag)))
        w = 2.0 * np.pi * bandwidth_hz
        self.l1 = min(3.0 * w * dt, 1.0)
        self.l2 = 3.0 * w * w * dt
        self.l3 = w**3 * dt
        self.dt = dt
        self._q, self._qd, self._qdd = ZERO, ZERO, ZERO
        self._a_d = ZERO  # acceleration the model misses, rad/s^2
        self._tau = ZERO
        self.started = False

    @property
    def q(self) -> Array:
        """Joint angles, rad."""
        return np.array(self._q)

    @property
    def qd(self) -> Array:
        """Joint rates, rad/s."""
        return np.array(self._qd)

    @property
    def qdd(self) -> Array:
        """Joint accelerations, rad/s^2."""
        return np.array(self._qdd)

    @property
    def a_d(self) -> Array:
        """The acceleration the model misses, rad/s^2."""
        return np.array(self._a_d)

    @property
    def tau_hat(self) -> Array:
        """The torque the valves are believed to deliver, N m."""
        return np.array(self._tau)

    def start(self, q: Array, tau_hold: Array) -> None:
        self._q, self._qd, self._qdd = _vec(q), ZERO, ZERO
        self._tau = _vec(tau_hold)
        self.started = True

    def command(self, cmd_pct: Array, active: bool, tau_hold: Array) -> None:
        """Advance the torque model by one cycle with the command just sent."""
        if active:
            r, a, t = self.rated, self.lag_alpha, self._tau
            d0, d1, d2 = (
                r[0] * float(cmd_pct[0]) / 100.0,
                r[1] * float(cmd_pct[1]) / 100.0,
                r[2] * float(cmd_pct[2]) / 100.0,
            )
            self._tau = (t[0] + a[0] * (d0 - t[0]), t[1] + a[1] * (d1 - t[1]), t[2] + a[2] * (d2 - t[2]))
        else:
            self._tau = _vec(tau_hold)  # the trapped oil carries the load

    def _net(self) -> Vec:
        t, V, qd = self._tau, self.V, self._qd
        return (t[0] - V[0] * qd[0], t[1] - V[1] * qd[1], t[2] - V[2] * qd[2])

    def net_torque(self) -> Array:
        """Actuator torque minus viscous friction: what accelerates the joints besides C + G."""
        return np.array(self._net())

    def update(
        self, q_meas: Array | None, H_mm: Array, b_m: Array | None, held: bool, H_mm_inv: Array | None = None
    ) -> None:
        """One cycle: predict with the arm's dynamics, correct with the encoder frame if one arrived.

        `b_m` is everything but the actuators acting on the joints: C + G and the coupling H_mv a_v to the
        vehicle's acceleration (unused, and may be None, while `held`). `H_mm_inv`, when the caller has it,
        saves solving with H_mm again.
        """
        dt = self.dt
        # held: the trapped oil holds the joints (a stiff spring-damper in the plant), so they stand still;
        # a velocity kept from before the valves closed (a fault mid-move) would carry the estimate away
        # through an encoder gap and ring after it
        q, qd = self._q, (ZERO if held else self._qd)
        if held:
            qdd = ZERO
        else:
            assert b_m is not None
            n = self._net()
            f = np.array((n[0] - float(b_m[0]), n[1] - float(b_m[1]), n[2] - float(b_m[2])))
            m = np.linalg.solve(H_mm, f) if H_mm_inv is None else H_mm_inv @ f
            ad = self._a_d
            qdd = (float(m[0]) + ad[0], float(m[1]) + ad[1], float(m[2]) + ad[2])
        self._qdd = qdd
        h = 0.5 * qdd[0] * dt * dt, 0.5 * qdd[1] * dt * dt, 0.5 * qdd[2] * dt * dt
        p0, p1, p2 = q[0] + qd[0] * dt + h[0], q[1] + qd[1] * dt + h[1], q[2] + qd[2] * dt + h[2]
        v0, v1, v2 = qd[0] + qdd[0] * dt, qd[1] + qdd[1] * dt, qd[2] + qdd[2] * dt
        if q_meas is None:
            self._q, self._qd = (p0, p1, p2), (v0, v1, v2)
            return
        e0, e1, e2 = float(q_meas[0]) - p0, float(q_meas[1]) - p1, float(q_meas[2]) - p2
        l1, l2 = self.l1, self.l2
        self._q = (p0 + l1 * e0, p1 + l1 * e1, p2 + l1 * e2)
        self._qd = ZERO if held else (v0 + l2 * e0, v1 + l2 * e1, v2 + l2 * e2)
        if not held:
            ad, l3 = self._a_d, self.l3
            self._a_d = (ad[0] + l3 * e0, ad[1] + l3 * e1, ad[2] + l3 * e2)
