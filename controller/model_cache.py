"""The controller's model with a one-entry cache per quantity: one cycle asks for r_e^V, J_fb, R_v and G at
the same joint angles and attitude from several places (the estimator's reaction model, the sensing mode,
eq. 8, the joint observer's hold torque); each is computed once per cycle instead of two or three times.

r_e^V and J_fb come from one Pinocchio pass: `computeFrameJacobian` places the end-effector frame on the
way (data.oMf), bit for bit what `framesForwardKinematics` gives. The public methods return copies, so a
caller may modify what it gets; the controller's hot path uses `kin`, `R` and `G_arm`, which return the
cached arrays themselves, read-only. Keys are the exact argument bytes, so results are bit-for-bit those
of `MobileManipulator`.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hil.model.model import MobileManipulator, R_v

Array = NDArray[np.float64]


def _key(a: Array) -> bytes:
    return (
        a.tobytes() if isinstance(a, np.ndarray) and a.dtype == np.float64 else np.asarray(a, float).tobytes()
    )


def _quaternion(R: Array) -> Array | tuple[float, float, float, float]:
    """Eigen's rotation-matrix-to-quaternion (x, y, z, w), written out for its positive-trace branch (every
    attitude a suspension reaches): the same operations in Eigen's order, so bit for bit pin.Quaternion(R)'s
    coefficients (checked on 250 000 random attitudes), at half its cost through the bindings."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    t = m00 + (m11 + m22)
    if not t > 0.0:
        return np.asarray(pin.Quaternion(R).coeffs())
    t = math.sqrt(t + 1.0)
    w = 0.5 * t
    t = 0.5 / t
    return ((m21 - m12) * t, (m02 - m20) * t, (m10 - m01) * t, w)


def _frozen(a: Array) -> Array:
    a.flags.writeable = False
    return a


class CachedModel(MobileManipulator):
    _R_key: bytes | None = None
    _G_key: bytes | None = None
    _kin_cache: dict[bytes, tuple[Array, Array]] | None = None
    _q_G: Array | None = None

    def kin(self, q_m: Array) -> tuple[Array, Array]:
        """(r_e^V, J_fb) at q_m, cached and read-only: one computeFrameJacobian for both. Two entries: the
        joint PD law alternates between the measured joints and its inverse-kinematics setpoint."""
        cache = self._kin_cache
        if cache is None:
            cache = self._kin_cache = {}
        key = _key(q_m)
        hit = cache.get(key)
        if hit is None:
            q = self.fixed_base_q(q_m)
            J = pin.computeFrameJacobian(self.model, self.data, q, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
            oMf = pin.updateFramePlacement(self.model, self.data, self.ee_id)  # as computeFrameJacobian did
            hit = (
                _frozen(np.array(oMf.translation)),
                _frozen(np.array(J[:, self.idx.v_m])),
            )
            if len(cache) >= 2:
                del cache[next(iter(cache))]  # the oldest entry
            cache[key] = hit
        return hit

    def r_e_V(self, q_m: Array) -> Array:
        """r_e^V(q_m) of eq. 2 (cached)."""
        return self.kin(q_m)[0].copy()

    def J_fb(self, q_m: Array) -> Array:
        """J_fb(q_m) of eq. 3 and 6 (cached)."""
        return self.kin(q_m)[1].copy()

    def R(self, rpy: Array) -> Array:
        """R_v(rpy) of eq. 2-3, cached and read-only (the view, eq. 8 and G share one attitude per cycle)."""
        key = _key(rpy)
        if key != self._R_key:
            self._Rv = _frozen(R_v(rpy))
            self._R_key = key
        return self._Rv

    def q_full(self, r_v: Array, rpy: Array, q_m: Array) -> Array:
        q = self._q.copy()
        q[0:3] = r_v
        q[3:7] = pin.Quaternion(self.R(rpy)).coeffs()
        q[self.idx.q_m] = q_m
        return q

    def G_full(self, rpy: Array, q_m: Array) -> Array:
        """G(v, q_m) of eq. 5, cached and read-only."""
        key = _key(rpy) + _key(q_m)
        if key != self._G_key:
            q = self._q_G
            if q is None:
                q = self._q_G = self._q.copy()  # q_full's configuration, in a buffer of its own
            q[3:7] = _quaternion(self.R(rpy))
            q[7:10] = q_m
            self._G = _frozen(np.array(pin.computeGeneralizedGravity(self.model, self.data, q)))
            self._G_key = key
        return self._G

    def G(self, rpy: Array, q_m: Array) -> Array:
        """G(v, q_m) of eq. 5 (cached)."""
        return self.G_full(rpy, q_m).copy()

    def G_arm(self, rpy: Array, q_m: Array) -> Array:
        """The arm rows of G(v, q_m), cached and read-only (a view of `G_full`)."""
        return self.G_full(rpy, q_m)[self.idx.v_m]
