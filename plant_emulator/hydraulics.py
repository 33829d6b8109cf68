"""Per-joint servo-valve / actuator model (the joint torques m of eq. 5).

A VALVE_CMD value u (percent of rated, see the DBC) becomes a torque demand through the valve's static gain
with a spool overlap (deadband), saturates at the rated torque, and the realised torque follows the demand
with a first-order lag (the pressure build-up). The joints carry viscous friction V (eq. 5).

When the valve unit is not active (no valid command, watchdog, e-stop or not enabled) the load-holding
valves close: the trapped oil holds each joint like a stiff spring-damper around the pose at which it
closed, with the torque it carried at that moment (so closing and opening are bumpless).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.config.plant import HydraulicsConfig

Array = NDArray[np.float64]


class Hydraulics:
    """Valve demand and lock torque; the lag state itself is integrated with the rigid-body state."""

    def __init__(self, cfg: HydraulicsConfig) -> None:
        self.cfg = cfg
        self.rated: Array = np.array(cfg.rated_torque, dtype=np.float64)
        self._rated = self.rated.tolist()
        self.inv_lag: Array = 1.0 / np.array(cfg.lag, dtype=np.float64)
        self.db = cfg.deadband
        self.V: Array = np.array(cfg.friction, dtype=np.float64)
        self.k_lock: Array = np.array(cfg.lock_stiffness, dtype=np.float64)
        self.c_lock: Array = np.array(cfg.lock_damping, dtype=np.float64)

    def demand(self, cmd_pct: Array) -> Array:
        """Static valve characteristic: percent command to torque demand (deadband, saturation).

        Written on Python floats (once per step; numpy's clip and sign cost ~10 us on three numbers), with
        numpy's operations and rounding: clip to +-100 %, |u| - deadband rescaled to 0..100 %, sign."""
        db, scale = self.db, 100.0 / (100.0 - self.db)
        out = []
        for x, rated in zip(np.asarray(cmd_pct, dtype=float).tolist(), self._rated, strict=True):
            u = min(max(x, -100.0), 100.0)
            mag = max(abs(u) - db, 0.0) * scale
            sign = 1.0 if u > 0.0 else -1.0 if u < 0.0 else 0.0
            out.append(sign * mag * rated / 100.0)
        return np.array(out, dtype=np.float64)

    def lag_rate(self, tau: Array, demand: Array) -> Array:
        return (demand - tau) * self.inv_lag

    def lock_torque(self, q_ref: Array, q_m: Array, qd_m: Array) -> Array:
        return self.k_lock * (q_ref - q_m) - self.c_lock * qd_m

    def lock_reference(self, q_m: Array, tau_now: Array) -> Array:
        """Where the trapped oil holds the joint so that it carries `tau_now` at the moment of closing."""
        return q_m + tau_now / self.k_lock

    def lock_potential(self, q_ref: Array, q_m: Array) -> float:
        d = q_ref - q_m
        return float(0.5 * np.sum(self.k_lock * d * d))
