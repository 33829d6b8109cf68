"""Four passive corner suspensions: linear spring-dampers from each mount to a ground anchor.

Each corner pulls its mount point (vehicle frame) back to where it was at the reference pose with the
world-axis stiffness K = diag(k_x, k_y, k_z) and damping C, plus a constant vertical preload. The potential
is sum 1/2 d^T K d - P d_z, so the suspension is conservative when C = 0 (the energy test uses that).
The preloads are solved from the static balance of the loaded vehicle (`solve_preloads`), not guessed.
The plant integrates this force law; the controller linearises its own copy (`vehicle_linearisation`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hil.config.plant import SuspensionConfig
from hil.model.model import MobileManipulator

Array = NDArray[np.float64]


class Suspension:
    """Forces of the four corners on the vehicle, as a wrench at O in the vehicle frame (Pinocchio fext)."""

    def __init__(self, cfg: SuspensionConfig) -> None:
        self.P = np.array(cfg.corners, dtype=float)  # (n, 3) mount points, vehicle frame
        self.K = np.array(cfg.stiffness, dtype=float)
        self.C = np.array(cfg.damping, dtype=float)
        self._preload_arr = np.zeros(len(self.P))
        self._preload: tuple[float, ...] = tuple(self._preload_arr.tolist())
        self._Pt = np.ascontiguousarray(self.P.T)
        self._anchor_t = self._Pt.copy()
        self._Kc = self.K[:, None]
        self._corners = [tuple(p) for p in self.P.tolist()]
        self._k = tuple(self.K.tolist())
        self._c = tuple(self.C.tolist())

    @property
    def preload(self) -> Array:
        """N, vertical, per corner; set by `solve_preloads` (or assigned)."""
        return self._preload_arr

    @preload.setter
    def preload(self, value: Array) -> None:
        self._preload_arr = np.array(value, dtype=float)
        self._preload = tuple(self._preload_arr.tolist())

    def corner_state(self, r: Array, R: Array, v_l: Array, w_l: Array) -> tuple[Array, Array, Array]:
        """Levers R p_i, world positions and world velocities of the mounts, as 3 x n columns.

        (v_l, w_l) is the body-frame twist of O, as in Pinocchio's free-flyer velocity.
        """
        A = R @ self._Pt
        X = A + r[:, None]
        w = R @ w_l
        W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        V = (W @ A) + (R @ v_l)[:, None]
        return A, X, V

    def wrench_local(self, r: Array, R: Array, v_l: Array, w_l: Array, damped: bool = True) -> Array:
        """[f; tau] at O in the vehicle frame, the 6-vector Pinocchio takes as external force on the root.

        Per corner i with lever a_i = R p_i: F_i = -K (r + a_i - p_i) - C (v + w x a_i) + P_i e_z (world),
        tau = sum a_i x F_i; both rotated into the vehicle frame. (v_l, w_l) is the body-frame twist of O.
        """
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
        return np.array(
            self._wrench(
                r.tolist(), (r00, r01, r02, r10, r11, r12, r20, r21, r22), v_l.tolist(), w_l.tolist(), damped
            )
        )

    def wrench_free_flyer(self, q: Array, v: Array, damped: bool = True) -> tuple[float, ...]:
        """`wrench_local` straight from Pinocchio's free-flyer configuration and velocity (the plant's path):
        the rotation is built from the quaternion in scalars (Eigen's formula, bit for bit), which saves
        the construction of a quaternion and a matrix object four times per integration step."""
        rx, ry, rz, x, y, z, w = q[0:7].tolist()
        tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
        twx, twy, twz = tx * w, ty * w, tz * w
        txx, txy, txz = tx * x, ty * x, tz * x
        tyy, tyz, tzz = ty * y, tz * y, tz * z
        R = (
            1.0 - (tyy + tzz), txy - twz, txz + twy,
            txy + twz, 1.0 - (txx + tzz), tyz - twx,
            txz - twy, tyz + twx, 1.0 - (txx + tyy),
        )  # fmt: skip
        vv = v[0:6].tolist()
        return self._wrench((rx, ry, rz), R, vv[0:3], vv[3:6], damped)

    def _wrench(
        self,
        r: Sequence[float],
        R: Sequence[float],
        v_l: Sequence[float],
        w_l: Sequence[float],
        damped: bool,
    ) -> tuple[float, float, float, float, float, float]:
        """The corner force law in scalars (R row-major): numpy's per-call overhead on 3 x 4 arrays made the
        vectorised form 5x slower, and this runs four times per integration step."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        rx, ry, rz = r
        vx0, vy0, vz0 = v_l
        wx0, wy0, wz0 = w_l
        vx, vy, vz = (
            r00 * vx0 + r01 * vy0 + r02 * vz0,
            r10 * vx0 + r11 * vy0 + r12 * vz0,
            r20 * vx0 + r21 * vy0 + r22 * vz0,
        )
        wx, wy, wz = (
            r00 * wx0 + r01 * wy0 + r02 * wz0,
            r10 * wx0 + r11 * wy0 + r12 * wz0,
            r20 * wx0 + r21 * wy0 + r22 * wz0,
        )
        kx, ky, kz = self._k
        cx, cy, cz = self._c if damped else (0.0, 0.0, 0.0)
        fx = fy = fz = tx = ty = tz = 0.0
        for (px, py, pz), p0 in zip(self._corners, self._preload, strict=True):
            ax = r00 * px + r01 * py + r02 * pz
            ay = r10 * px + r11 * py + r12 * pz
            az = r20 * px + r21 * py + r22 * pz
            Fx = -kx * (ax + rx - px) - cx * (vx + wy * az - wz * ay)
            Fy = -ky * (ay + ry - py) - cy * (vy + wz * ax - wx * az)
            Fz = -kz * (az + rz - pz) - cz * (vz + wx * ay - wy * ax) + p0
            fx += Fx
            fy += Fy
            fz += Fz
            tx += ay * Fz - az * Fy
            ty += az * Fx - ax * Fz
            tz += ax * Fy - ay * Fx
        return (
            r00 * fx + r10 * fy + r20 * fz,
            r01 * fx + r11 * fy + r21 * fz,
            r02 * fx + r12 * fy + r22 * fz,
            r00 * tx + r10 * ty + r20 * tz,
            r01 * tx + r11 * ty + r21 * tz,
            r02 * tx + r12 * ty + r22 * tz,
        )

    def potential(self, r: Array, R: Array) -> float:
        _, X, _ = self.corner_state(r, R, np.zeros(3), np.zeros(3))
        d = X - self._anchor_t
        return float(0.5 * np.sum(self._Kc * d * d) - np.sum(self.preload * d[2]))

    def solve_preloads(self, gravity_wrench_local: Array) -> Array:
        """Vertical preloads that balance `gravity_wrench_local` (the vehicle rows of G) at the reference.

        Static balance gives three equations (vertical force, roll and pitch moments) in four corner loads;
        of the solutions we take the one of least norm, which for a symmetric layout means no warp across the
        diagonals. Raises if the balance cannot be met (e.g. a net horizontal load).
        """
        # wrench of unit vertical loads at each corner: [0, 0, 1, y_i, -x_i, 0]
        A = np.zeros((6, len(self.P)))
        A[2] = 1.0
        A[3] = self.P[:, 1]
        A[4] = -self.P[:, 0]
        sol, *_ = np.linalg.lstsq(A, gravity_wrench_local, rcond=None)
        residual = A @ sol - gravity_wrench_local
        if float(np.max(np.abs(residual))) > 1e-6 * max(1.0, float(np.max(np.abs(gravity_wrench_local)))):
            raise ValueError(f"suspension preloads cannot balance the static load (residual {residual})")
        if np.any(sol <= 0.0):
            raise ValueError(f"a corner would need a negative (tensile) preload: {np.round(sol, 1)} N")
        self.preload = np.asarray(sol, dtype=np.float64)
        return self.preload


def vehicle_linearisation(
    mm: MobileManipulator, susp: Suspension, q_m: Array, eps: float = 1e-6
) -> tuple[Array, Array, Array, Array]:
    """M, K, C of the six vehicle coordinates at the equilibrium with the arm locked at q_m, and the
    reference gravity load G_v the preloads carry.

    The vehicle is level at the origin; `susp.preload` is solved here for that load. K and C are central
    differences of (suspension wrench - gravity) in Pinocchio's free-flyer tangent, so they contain the
    elastic stiffness, the gravity stiffness and the geometric stiffness of the tilted preloads alike —
    exactly the force law the plant integrates.
    """
    model, data = mm.model, mm.data
    q0 = mm.q_full(np.zeros(3), np.zeros(3), q_m)
    G_ref = np.array(pin.computeGeneralizedGravity(model, data, q0))[0:6]
    susp.solve_preloads(G_ref)
    Mf = np.array(pin.crba(model, data, q0))
    M = (np.triu(Mf) + np.triu(Mf, 1).T)[0:6, 0:6]

    def gen_force(q: Array, v6: Array) -> Array:
        R = pin.Quaternion(q[3:7]).matrix()
        w = susp.wrench_local(q[0:3], R, v6[0:3], v6[3:6])
        f: Array = w - np.array(pin.computeGeneralizedGravity(model, data, q))[0:6]
        return f

    K = np.zeros((6, 6))
    C = np.zeros((6, 6))
    for j in range(6):
        dq = np.zeros(mm.nv)
        dq[j] = eps
        K[:, j] = -(
            gen_force(pin.integrate(model, q0, dq), np.zeros(6))
            - gen_force(pin.integrate(model, q0, -dq), np.zeros(6))
        ) / (2 * eps)
        dv = np.zeros(6)
        dv[j] = eps
        C[:, j] = -(gen_force(q0, dv) - gen_force(q0, -dv)) / (2 * eps)
    return M, K, C, G_ref
