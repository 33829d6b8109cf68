"""The controller's linear model of the vehicle on its suspension, driven by the arm (estimator, quasi-static).

Coordinates: delta = [x, y, z, roll, pitch, yaw] of the vehicle frame O about the reference pose (level at
the origin), i.e. Pinocchio's free-flyer tangent; for the small motions of a suspension these equal the
world-frame position and roll-pitch-yaw. With the arm's joint state (q_m, qd_m, qdd_m) as input:

    M(q_m) delta_ddot + C delta_dot + K delta = u(q_m, qd_m, qdd_m) + E d

M is the vehicle block of H (eq. 5) with the arm at q_m; K and C linearise the controller's own copy of the
suspension force law with gravity (hil.model.suspension.vehicle_linearisation: elastic, gravity and
preload geometric stiffness); u is the generalized force
the arm's weight and motion exert on the vehicle, relative to the reference load that the preloads carry
; d are unmodelled static loads on z, roll and pitch.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller.model_cache import CachedModel
from hil.config.plant import SuspensionConfig
from hil.model.model import MobileManipulator, skew
from hil.model.suspension import Suspension, vehicle_linearisation

Array = NDArray[np.float64]
DISTURBED = (2, 3, 4)  # z, roll, pitch rows carry the disturbance states
# the mass parameters the estimator learns (controller.estimator MASS), in this order: the upper arm's and the
# forearm's mass scale errors (relative), the payload at the end-effector (kg), the turret's scale error
UPPER_ARM, FOREARM, TURRET = (
    3,
    4,
    2,
)  # their bodies (joint indices; the fixed payload is merged into the forearm)
NMASS = 4
_inv = np.linalg._umath_linalg.inv
_solve1 = np.linalg._umath_linalg.solve1


def inv_spd(a: Array) -> Array:
    """The inverse of a small, well-conditioned matrix (an inertia): numpy.linalg.inv's own gufunc, i.e. the
    same LAPACK solve bit for bit, without inv's per-call checks and errstate context (5 of its 7 us here).
    Inertias are positive definite; a singular one would give inf/nan with a warning, not LinAlgError."""
    return np.asarray(_inv(a, signature="d->d"))


def solve_small(a: Array, b: Array) -> Array:
    """x of a x = b for a small, well-conditioned a and a vector b: numpy.linalg.solve's own gufunc, bit for
    bit its result, without its per-call checks (same caveat as `inv_spd`)."""
    return np.asarray(_solve1(a, b, signature="dd->d"))


def mass_shape_models(model: pin.Model) -> list[pin.Model]:
    """Copies of the model with one mass each, in the order of the mass parameters: the upper arm's, the
    forearm's (their own inertias), 1 kg at the end-effector (the payload), the turret's. Their generalized
    gravity is `VehicleModel.mass_shapes` (the compiled core gets them serialized: controller.engine)."""

    def one(body: int, point: Array | None) -> pin.Model:
        m = pin.Model(model)
        for i in range(1, m.njoints):
            if i != body or point is not None:
                m.inertias[i] = pin.Inertia.Zero()
        if point is not None:
            m.inertias[body] = pin.Inertia(1.0, point, np.zeros((3, 3)))
        return m

    ee = model.frames[model.getFrameId("ee")]
    return [one(UPPER_ARM, None), one(FOREARM, None), one(ee.parentJoint, np.array(ee.placement.translation)),
            one(TURRET, None)]  # fmt: skip


class VehicleModel:
    def __init__(self, mm: MobileManipulator, susp: SuspensionConfig, q_ref: Array) -> None:
        self.mm = mm
        self.model, self.data = mm.model, mm.data
        self.q_ref = np.array(q_ref, dtype=float)
        _, K_ref, self.C, self.G_ref = vehicle_linearisation(mm, Suspension(susp), self.q_ref)
        self._g = np.array(mm.model.gravity.linear)
        self._K_g_lin = -mm.total_mass * skew(self._g)  # the force rows of the gravity stiffness: pose-free
        self._K_key = b""
        self._K_g_template = np.zeros((6, 6))
        self._K_g_template[0:3, 3:6] = self._K_g_lin
        self._q = mm.q_full(np.zeros(3), np.zeros(3), self.q_ref)
        self.K_rest = K_ref - self.gravity_stiffness(self.q_ref)  # elastic + preload geometry: pose-free
        self.K = K_ref
        self.E = np.zeros((6, 3))
        for i, row in enumerate(DISTURBED):
            self.E[row, i] = 1.0
        self._v = np.zeros(mm.nv)
        body = pin.Model(mm.model)  # the vehicle body alone: its weight does not move with the arm
        for i in range(2, body.njoints):
            body.inertias[i] = pin.Inertia.Zero()
        self.G_body = np.array(pin.computeGeneralizedGravity(body, body.createData(), self._q))[0:6]
        low = np.tril_indices(9, -1)  # crba fills the upper triangle: flat indices to mirror it, precomputed
        self._lower = np.ravel_multi_index(low, (9, 9))
        self._upper = np.ravel_multi_index((low[1], low[0]), (9, 9))
        self._kin = mm.kin if isinstance(mm, CachedModel) else (lambda q: (mm.r_e_V(q), mm.J_fb(q)))
        self._W_key = b""
        self._g_key = b""
        self._g_arm = np.zeros(6)
        self.H_mm_inv = np.eye(3)  # of the last `arm_dynamics`: shared by the joint observer and `reaction`
        self._W = np.zeros((6, 3))
        self._W[0:3, 0:3] = np.eye(3)
        self._W_rigid = self._W
        self._rhs = np.zeros((3, 6 + 1 + NMASS))
        self._X = np.zeros((3, 6 + 1 + NMASS))
        self._shape_models = [(m, m.createData()) for m in mass_shape_models(mm.model)]
        self._S = np.zeros((9, NMASS))
        self._S_key = b""

    def mass_shapes(self, q_m: Array) -> Array:
        """S (9 x 4): the generalized force of each learnt mass parameter's weight on the vehicle (rows 0-5)
        and the joints (rows 6-8) with the arm at q_m: the upper arm's and the forearm's weight (per unit scale
        error), 1 kg at the end-effector (the payload), the turret's weight. The gravity regressor of the
        errors the model can have: a wrong link mass or an unknown payload moves the vehicle's static load
        and the joint torques by S theta at every pose, with the same theta (an end-effector force equivalent
        to a link's error at one pose is not at the next: it had to be relearnt after every move)."""
        key = np.asarray(q_m, dtype=float).tobytes()
        if key != self._S_key:
            self._q[7:10] = q_m
            for k, (m, d) in enumerate(self._shape_models):
                self._S[:, k] = -np.array(pin.computeGeneralizedGravity(m, d, self._q))
            self._S_key = key
        return self._S

    def gravity_stiffness(self, q_m: Array) -> Array:
        """-d(gravity wrench)/d(delta) for the whole system with the arm at q_m.

        For a small rotation dtheta, R^T g = g - dtheta x g, so the gravity force -m R^T g and moment
        -m c x R^T g (c: centre of mass in the vehicle frame) change by -m [g]x dtheta and -m [c]x [g]x
        dtheta; translations do not change gravity. Closed form: cheap enough for every cycle, and it
        matches the numerical linearisation (tests/controller/test_vehicle_model.py).
        """
        self._q[7:10] = q_m
        c = pin.centerOfMass(self.model, self.data, self._q)
        K = self._K_g_template.copy()  # the pose-free force rows already in place
        K[3:6, 3:6] = skew(c) @ self._K_g_lin
        return K

    def stiffness(self, q_m: Array) -> Array:
        """K of the vehicle coordinates with the arm at q_m (the suspension's plus the pose's gravity)."""
        key = q_m.tobytes()
        if key != self._K_key:
            self.K = self.K_rest + self.gravity_stiffness(q_m)
            self._K_key = key
        return self.K

    def arm_dynamics(self, q_m: Array, qd_m: Array, inverse: bool = True) -> tuple[Array, Array]:
        """H (9x9) and the nonlinear effects C + G (9) with the vehicle at the reference and at rest:
        one crba and one nonLinearEffects per cycle serve the joint observer and the estimator; so does
        H_mm^-1 (`H_mm_inv`), inverted once here instead of solved for twice (skipped with `inverse`
        False: an arm held by its valves needs neither the observer's model nor the driven reaction)."""
        self._q[7:10] = q_m
        self._v[6:9] = qd_m
        H = np.array(pin.crba(self.model, self.data, self._q))
        flat = H.reshape(81)
        flat[self._lower] = flat[self._upper]  # crba fills the upper triangle
        nle = np.array(pin.nonLinearEffects(self.model, self.data, self._q, self._v))
        if inverse:
            self.H_mm_inv = inv_spd(H[6:9, 6:9])
        return H, nle

    def reaction(self, H: Array, nle: Array, q_m: Array, tau_net: Array | None) -> tuple[Array, Array, Array]:
        """Effective vehicle inertia, the arm's generalized force on the vehicle (relative to the reference
        load) and the map W of the mass parameters theta (`mass_shapes`: S_v on the vehicle, S_m on the joints)
        onto the vehicle, for an arm driven by the net joint torques `tau_net` (actuators minus friction), or
        held rigid by its valves when `tau_net` is None.

        Eliminating q_ddot from eq. 5 with the weights' generalized force S theta:
          M_eff = H_vv - H_vm H_mm^-1 H_mv,  u = G_ref - (C+G)_v - H_vm H_mm^-1 (tau_net - (C+G)_m),
          W = S_v - H_vm H_mm^-1 S_m;   held: M_eff = H_vv, u = G_ref - (C+G)_v, W = S_v.
        """
        H_vv, H_vm = H[0:6, 0:6], H[0:6, 6:9]
        r, _ = self._kin(q_m)
        key = r.tobytes()
        if key != self._W_key:  # [I; [r_e]x] changes only with the pose: built once per encoder change
            W_rigid = self._W.copy()
            W_rigid[3:6] = skew(r)
            W_rigid.flags.writeable = False
            self._W_rigid, self._W_key = W_rigid, key
        S = self.mass_shapes(q_m)
        if tau_net is None:
            return H_vv, self.G_ref - nle[0:6], S[0:6].copy()
        rhs = self._rhs  # [H_mv, tau_net - (C+G)_m, S_m], solved with the H_mm^-1 of `arm_dynamics`
        rhs[:, 0:6] = H_vm.T
        rhs[:, 6] = tau_net - nle[6:9]
        rhs[:, 7:] = S[6:9]
        X = np.matmul(self.H_mm_inv, rhs, out=self._X)
        return H_vv - H_vm @ X[:, 0:6], self.G_ref - nle[0:6] - H_vm @ X[:, 6], S[0:6] - H_vm @ X[:, 7:]

    def reaction_sigma(
        self, H: Array, nle: Array, q_m: Array, qdd: Array, rel: float, payload: float
    ) -> Array:
        """How uncertain the arm's reaction u on the vehicle is, per coordinate (1 sigma): its inertial part
        C_v + H_vm qdd scaled by the relative mass uncertainty `rel`, and the inertial force of an unknown
        payload of up to `payload` kg at the end-effector, [I; [r_e]x] payload a_e (the weights are states).
        (qdd: the joint observer's acceleration, which follows the encoders.)"""
        inertial = nle[0:6] - self.G_body + self.arm_weight(q_m) + H[0:6, 6:9] @ qdd
        a_e = self._kin(q_m)[1][0:3] @ qdd
        return np.asarray(np.abs(inertial) * rel + np.abs(self._W_rigid @ a_e) * payload)

    @staticmethod
    def inertial_torque_sigma(H_mm: Array, J: Array, qdd: Array, rel: float, payload: float) -> Array:
        """How uncertain the arm's own inertial torque is, per joint (1 sigma): H_mm qdd scaled by the relative
        mass uncertainty `rel`, and an unknown payload's J^T payload a_e. The joint observer's torque
        discrepancy d_tau is the weights' S_m theta only to within this while the arm accelerates (the
        counterpart on the joints of `reaction_sigma`): fused as if static, the move's inertial torques
        were learnt as weights and the vehicle's loads followed them, to be relearnt after the move."""
        return np.asarray(np.abs(H_mm @ qdd) * rel + np.abs(J.T @ (J @ qdd)) * payload)

    def u_static(self, q_m: Array) -> Array:
        """The arm's gravity load on the vehicle at rest relative to the reference load (pose only)."""
        self._q[7:10] = q_m
        return np.asarray(
            self.G_ref - np.array(pin.computeGeneralizedGravity(self.model, self.data, self._q))[0:6]
        )

    def arm_weight(self, q_m: Array) -> Array:
        """The arm's (and modelled payload's) weight as a generalized force on the vehicle coordinates at
        q_m: what a relative error eps of the arm's masses scales (u_true = u + eps arm_weight)."""
        key = np.asarray(q_m, dtype=float).tobytes()
        if key != self._g_key:  # a held arm repeats its encoder counts: so does its weight
            self._q[7:10] = q_m
            G = np.array(pin.computeGeneralizedGravity(self.model, self.data, self._q))[0:6]
            self._g_arm = self.G_body - G
            self._g_arm.flags.writeable = False
            self._g_key = key
        return self._g_arm

    def static_deflection(self, q_m: Array) -> Array:
        """delta at rest with the arm held at q_m: K(q_m) delta = u_static(q_m) (the quasi-static pose)."""
        return np.asarray(np.linalg.solve(self.stiffness(q_m), self.u_static(q_m)))
