"""Rest-to-rest straight-line moves with sinusoidal velocity profiles (the paper's Fig. 2 task).

With s(t) in [0, 1] the path parameter, x(t) = p0 + (p1 - p0) s(t):
  one_minus_cos: s_dot ~ 1 - cos(2 pi t / T)  (zero velocity and acceleration at both ends)
  half_sine:     s_dot ~ sin(pi t / T)        (zero velocity at both ends, acceleration jumps)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
    # p0 and d = p1 - p0 as floats, once per move: `at` runs every control cycle, and three-element numpy
    # arithmetic costs more in call overhead than the arithmetic itself (the float products are the same
    # IEEE operations, so the points are bit for bit those of p0 + d * s)
    _p0: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _d: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = np.asarray(self.p1) - np.asarray(self.p0)
        p0 = np.asarray(self.p0, dtype=float)
        object.__setattr__(self, "_p0", (float(p0[0]), float(p0[1]), float(p0[2])))
        object.__setattr__(self, "_d", (float(d[0]), float(d[1]), float(d[2])))

    def at(self, t: float) -> tuple[Array, Array, Array]:
        """(x, x_dot, x_ddot) at time t."""
        s, sd, sdd = profile(self.kind, t - self.t0, self.duration)
        a0, a1, a2 = self._p0
        d0, d1, d2 = self._d
        return (
            np.array((a0 + d0 * s, a1 + d1 * s, a2 + d2 * s)),
            np.array((d0 * sd, d1 * sd, d2 * sd)),
            np.array((d0 * sdd, d1 * sdd, d2 * sdd)),
        )

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration


def hold(p: Array, t: float) -> Line:
    """Stay at p (a zero-length line)."""
    return Line(np.array(p, dtype=float), np.array(p, dtype=float), t, 1e-9)
