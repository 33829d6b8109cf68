"""Rest-to-rest straight-line moves with sinusoidal velocity profiles (the paper's Fig. 2 task).

With s(t) in [0, 1] the path parameter, x(t) = p0 + (p1 - p0) s(t):
  one_minus_cos: s_dot ~ 1 - cos(2 pi t / T)  (zero velocity and acceleration at both ends)
  half_sine:     s_dot ~ sin(pi t / T)        (zero velocity at both ends, acceleration jumps)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Profile = Literal["one_minus_cos", "half_sine"]


def profile(kind: Profile, tau: float, T: float) -> tuple[float, float, float]:
    """(s, s_dot, s_ddot) at time tau into a move of duration T; clamped before and after."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= T:
        return 1.0, 0.0, 0.0
    if kind == "one_minus_cos":
        w = 2.0 * math.pi / T
        return (
            tau / T - math.sin(w * tau) / (2.0 * math.pi),
            (1.0 - math.cos(w * tau)) / T,
            w * math.sin(w * tau) / T,
        )
    w = math.pi / T
    return 0.5 * (1.0 - math.cos(w * tau)), 0.5 * w * math.sin(w * tau), 0.5 * w * w * math.cos(w * tau)


@dataclass(frozen=True)
class Line:
    """A straight line from p0 to p1 in `duration` seconds, starting at time t0."""

    p0: Array
    p1: Array
    t0: float
    duration: float
    kind: Profile = "one_minus_cos"

    def at(self, t: float) -> tuple[Array, Array, Array]:
        s, sd, sdd = profile(self.kind, t - self.t0, self.duration)
        d = self.p1 - self.p0
        return self.p0 + d * s, d * sd, d * sdd

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration


def hold(p: Array, t: float) -> Line:
    """Stay at p (a zero-length line)."""
    return Line(np.array(p, dtype=float), np.array(p, dtype=float), t, 1e-9)
