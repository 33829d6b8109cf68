"""The controller's model with a one-entry cache per quantity: one cycle asks for r_e^V, J_fb and G at the
same joint angles from several places (the estimator's reaction model, the sensing mode, eq. 8, the joint
observer's hold torque); each is computed once per cycle instead of two or three times.

Values are returned as copies, so a caller may modify what it gets; the cache is keyed on the exact
arguments, so results are bit-for-bit those of `MobileManipulator`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.model.model import MobileManipulator

Array = NDArray[np.float64]
Key = tuple[float, ...]


class CachedModel(MobileManipulator):
    _r_key: Key | None = None
    _J_key: Key | None = None
    _G_key: Key | None = None

    def r_e_V(self, q_m: Array) -> Array:
        """r_e^V(q_m) of eq. 2 (cached)."""
        key = (float(q_m[0]), float(q_m[1]), float(q_m[2]))
        if key != self._r_key:
            self._r = super().r_e_V(q_m)
            self._r_key = key
        return self._r.copy()

    def J_fb(self, q_m: Array) -> Array:
        """J_fb(q_m) of eq. 3 and 6 (cached)."""
        key = (float(q_m[0]), float(q_m[1]), float(q_m[2]))
        if key != self._J_key:
            self._J = super().J_fb(q_m)
            self._J_key = key
        return self._J.copy()

    def G(self, rpy: Array, q_m: Array) -> Array:
        """G(v, q_m) of eq. 5 (cached)."""
        key = (float(rpy[0]), float(rpy[1]), float(rpy[2]), float(q_m[0]), float(q_m[1]), float(q_m[2]))
        if key != self._G_key:
            self._G = super().G(rpy, q_m)
            self._G_key = key
        return self._G.copy()
