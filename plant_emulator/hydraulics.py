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
        self.rated = np.array(cfg.rated_torque)
        self.inv_lag = 1.0 / np.array(cfg.lag)
        self.db = cfg.deadband
        self.V = np.array(cfg.friction)
        self.k_lock = np.array(cfg.lock_stiffness)
        self.c_lock = np.array(cfg.lock_damping)

    def demand(self, cmd_pct: Array) -> Array:
        """Static valve characteristic: percent command to torque demand (deadband, saturation)."""
        u = np.clip(np.asarray(cmd_pct, dtype=float), -100.0, 100.0)
        mag = np.maximum(np.abs(u) - self.db, 0.0) * (100.0 / (100.0 - self.db))
        return np.sign(u) * mag * self.rated / 100.0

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
