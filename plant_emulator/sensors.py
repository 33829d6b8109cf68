"""Sensor models: what each sensor node would put on the bus, sampled from the true state.

Every model is fed the true quantity every plant step (`push`), which runs its latency line (and the
inclinometer's internal filter) at the plant rate; when its frame is due, `sample` reads the delayed value
and applies bias, noise and injected faults, or returns None when the sensor sends nothing. Each model owns
a seeded generator. Quantisation to the frame's resolution happens when the codec encodes the frame.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from hil.config.plant import EncoderConfig, FaultTarget, InclinometerConfig, UltrasonicConfig
from plant_emulator.faults import FaultSchedule

Array = NDArray[np.float64]
Values = dict[str, float]
INCL_LIMIT = 0.7854  # rad, the DBC range of PITCH and ROLL


class _Sensor:
    """Schedule, latency line and faults (bias step, noise burst, stuck, dropout) common to all sensors."""

    target: FaultTarget

    def __init__(
        self,
        rate_hz: float,
        dt: float,
        latency_steps: int,
        noise: float,
        bias: Array,
        rng: np.random.Generator,
        faults: FaultSchedule,
    ) -> None:
        self.period = max(1, round(1.0 / (rate_hz * dt)))
        self.noise = noise
        self.bias = bias
        self.rng = rng
        self.faults = faults
        self.line: deque[Array] = deque(maxlen=latency_steps + 1)
        self._stuck: Array | None = None
        self._last: Array | None = None

    def due(self, step: int) -> bool:
        return step % self.period == 0

    def push(self, true_value: Array) -> None:
        self.line.append(true_value)

    def read(self, t: float) -> Array | None:
        """The delayed reading with bias, noise and faults; None when the frame is dropped."""
        out = self.line[0] + self.bias
        f = self.faults.active(self.target, "bias_step", t)
        if f is not None:
            out = out + f.magnitude
        burst = self.faults.active(self.target, "noise_burst", t)
        sigma = self.noise * (burst.magnitude if burst is not None else 1.0)
        if sigma > 0.0:
            out = out + self.rng.normal(0.0, sigma, size=out.shape)
        if self.faults.active(self.target, "stuck", t) is not None:
            if self._stuck is None:
                self._stuck = self._last if self._last is not None else out
            out = self._stuck
        else:
            self._stuck = None
        self._last = out
        return None if self.faults.dropped(self.target, t) else out


class Encoders(_Sensor):
    target: FaultTarget = "encoders"

    def __init__(
        self, cfg: EncoderConfig, dt: float, rng: np.random.Generator, faults: FaultSchedule
    ) -> None:
        super().__init__(cfg.rate_hz, dt, cfg.latency_steps, cfg.noise, np.array(cfg.bias), rng, faults)

    def sample(self, t: float) -> Values | None:
        out = self.read(t)
        if out is None:
            return None
        hi = math.pi - 5e-5
        q1, q2, q3 = (min(max(x, -math.pi), hi) for x in out.tolist())  # np.clip costs ~5 us on three numbers
        return {"Q1": q1, "Q2": q2, "Q3": q3}


class Inclinometer(_Sensor):
    """Tilt of the low-pass filtered specific force at the mounting point, in the chassis frame.

    The filter runs every plant step (the sensor's internal filter); frames go out at the sensor's rate.
    Vehicle accelerations therefore leak into the reading, as in a real inclinometer.
    """

    target: FaultTarget = "inclinometer"

    def __init__(
        self, cfg: InclinometerConfig, dt: float, g: float, rng: np.random.Generator, faults: FaultSchedule
    ) -> None:
        super().__init__(cfg.rate_hz, dt, cfg.latency_steps, cfg.noise, np.array(cfg.bias), rng, faults)
        self.p = np.array(cfg.position)
        self.g = g
        self.dt = dt
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.cutoff_hz * dt)
        self.f_filt = np.array([0.0, 0.0, g])
        self._v_prev: Array | None = None
        self._p = self.p.tolist()
        self._g = np.array([0.0, 0.0, g])
        self._zero = np.zeros(3)

    def reset(self, R: Array) -> None:
        """Start settled at rest in orientation R."""
        self.f_filt = R.T @ np.array([0.0, 0.0, self.g])
        self._v_prev = None

    def update(self, R: Array, v_l: Array, w_l: Array) -> None:
        """Advance the internal filter by one plant step from the vehicle's body-frame twist.

        The cross product is written out: np.cross costs ~15 us on three numbers, the same arithmetic ~1 us.
        """
        (wx, wy, wz), (px, py, pz) = w_l.tolist(), self._p
        v_world = R @ (v_l + np.array([wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px]))
        a_world = self._zero if self._v_prev is None else (v_world - self._v_prev) / self.dt
        self._v_prev = v_world
        f_sensor = R.T @ (a_world + self._g)
        self.f_filt += self.alpha * (f_sensor - self.f_filt)
        fx, fy, fz = self.f_filt.tolist()
        self.push(np.array([math.atan2(-fx, math.hypot(fy, fz)), math.atan2(fy, fz)]))

    def sample(self, t: float) -> Values | None:
        out = self.read(t)
        if out is None:
            return None
        pitch, roll = np.clip(out, -INCL_LIMIT, INCL_LIMIT)
        return {"PITCH": float(pitch), "ROLL": float(roll), "SENSOR_OK": 1.0}


class Ultrasonic(_Sensor):
    """Vertical distance from the mounting point to a flat ground."""

    target: FaultTarget = "ultrasonic"

    def __init__(
        self, cfg: UltrasonicConfig, dt: float, rng: np.random.Generator, faults: FaultSchedule
    ) -> None:
        super().__init__(cfg.rate_hz, dt, cfg.latency_steps, cfg.noise, np.array([cfg.bias]), rng, faults)
        self.p = np.array(cfg.position)
        self.ground_z = self.p[2] - cfg.ground_clearance  # the reference pose is level at the origin

    def update(self, r: Array, R: Array) -> None:
        self.push(np.array([float((r + R @ self.p)[2] - self.ground_z)]))

    def sample(self, t: float) -> Values | None:
        out = self.read(t)
        if out is None:
            return None
        return {"RANGE": float(np.clip(out[0], 0.05, 5.0)), "ECHO_OK": 1.0}
