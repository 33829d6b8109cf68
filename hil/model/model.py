"""The mobile manipulator in Pinocchio, and the paper's quantities computed from it (eq. 1-5).

Coordinates. Pinocchio's free-flyer gives q = [r_v (world), quaternion, q_m] (10) and the velocity
[v_v, w_v in the vehicle frame, qd_m] (9). The paper's vehicle velocity x_v_dot = [r_v_dot, theta_v_dot] is
the world-frame linear and angular velocity of the vehicle frame O; `J_v` below maps that twist.
Vehicle orientation `v` is roll-pitch-yaw (R_v = Rz(yaw) Ry(pitch) Rx(roll)).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Annotated

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from pydantic import Field, model_validator

from hil.config.base import ConfigModel
from hil.model.params import RobotParams
from hil.model.urdf import render_urdf

Array = NDArray[np.float64]
ARM_JOINTS = ("j1", "j2", "j3")
EE_FRAME = "ee"
ROOT_LINK = "vehicle"
RENDERED_LINKS = ("vehicle", "turret", "upper_arm", "forearm", "payload")  # hil.model.urdf.render_urdf
IK_MAX_STEP = 0.5  # rad: the largest Gauss-Newton step of `ik` (a trust region)
_DAMPING = 1e-9 * np.eye(3)  # of the inverse kinematics' Gauss-Newton step
_solve1 = np.linalg._umath_linalg.solve1


class ModelConfig(ConfigModel):
    """Where the robot comes from and how this program's model may deliberately differ from it."""

    urdf: Path | None = None  # a URDF of your own (same joint and frame names); None renders `robot`
    robot: RobotParams = RobotParams()
    mass_scale: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0  # every body's mass and inertia
    # per URDF link, on top of mass_scale: e.g. {upper_arm = 0.85} (a model error of one link's mass)
    link_mass_scale: dict[str, Annotated[float, Field(gt=0.0, le=10.0)]] = Field(default_factory=dict)
    payload_mass: Annotated[float, Field(ge=0.0, le=1e4)] | None = None  # overrides the payload, kg
    gravity: Annotated[float, Field(ge=0.0, le=30.0)] = 9.81  # m/s^2

    @model_validator(mode="after")
    def _known_links(self) -> ModelConfig:
        """The rendered robot's links are known here; a URDF of one's own is checked when it is built."""
        unknown = sorted(set(self.link_mass_scale) - set(RENDERED_LINKS)) if self.urdf is None else []
        if unknown:
            raise ValueError(f"link_mass_scale: no link {unknown[0]!r} (links: {', '.join(RENDERED_LINKS)})")
        return self


def skew(a: Array) -> Array:
    """[a]x of eq. 4: skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def R_v(rpy: Array) -> Array:
    """Rotation from the vehicle frame to the inertial frame (eq. 2-3)."""
    if isinstance(rpy, np.ndarray) and rpy.dtype == np.float64 and rpy.shape == (3,):
        return np.asarray(pin.rpy.rpyToMatrix(rpy))  # the vector overload: same matrix, no float() calls
    return np.asarray(pin.rpy.rpyToMatrix(float(rpy[0]), float(rpy[1]), float(rpy[2])))


def _payload_in_urdf(text: str) -> float:
    root = ET.fromstring(text)
    for link in root.iter("link"):
        if link.get("name") == "payload":
            mass = link.find("inertial/mass")
            if mass is not None:
                return float(mass.get("value", "0"))
    return 0.0


def scale_link_masses(text: str, scales: dict[str, float]) -> str:
    """The URDF with each named link's mass and inertia scaled (before Pinocchio merges the fixed payload
    link into its parent body, so each link keeps its own error). An unknown link name is a ValueError."""
    root = ET.fromstring(text)
    links = {link.get("name"): link for link in root.iter("link")}
    for name, k in scales.items():
        link = links.get(name)
        if link is None:
            known = ", ".join(n for n in links if n)
            raise ValueError(f"link_mass_scale: no link '{name}' in the URDF (links: {known})")
        mass, inertia = link.find("inertial/mass"), link.find("inertial/inertia")
        if mass is not None:
            mass.set("value", repr(float(mass.get("value", "0")) * k))
        if inertia is not None:
            for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                inertia.set(a, repr(float(inertia.get(a, "0")) * k))
    return ET.tostring(root, encoding="unicode")


def build_pinocchio_model(cfg: ModelConfig) -> pin.Model:
    """The free-flyer + 3-joint model described by `cfg`, with its mass scale and payload applied."""
    if cfg.urdf is not None:
        text = Path(cfg.urdf).read_text()
        urdf_payload = _payload_in_urdf(text)
    else:
        robot = cfg.robot
        if cfg.payload_mass is not None:
            robot = robot.model_copy(
                update={"arm": robot.arm.model_copy(update={"payload_mass": cfg.payload_mass})}
            )
        text = render_urdf(robot)
        urdf_payload = robot.arm.payload_mass
    if cfg.link_mass_scale:
        text = scale_link_masses(text, cfg.link_mass_scale)
    model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    for name in (*ARM_JOINTS,):
        if not model.existJointName(name):
            raise ValueError(f"URDF lacks joint '{name}' (required: {', '.join(ARM_JOINTS)})")
    if not model.existFrame(EE_FRAME):
        raise ValueError(f"URDF lacks the end-effector frame '{EE_FRAME}'")
    if cfg.urdf is not None and cfg.payload_mass is not None:
        # add the difference as a point mass at the end-effector frame
        delta = cfg.payload_mass - urdf_payload
        f = model.frames[model.getFrameId(EE_FRAME)]
        point = pin.Inertia(delta, f.placement.translation, np.zeros((3, 3)))
        model.inertias[f.parentJoint] = model.inertias[f.parentJoint] + point
    if cfg.mass_scale != 1.0:
        for i in range(1, model.njoints):
            body = model.inertias[i]
            model.inertias[i] = pin.Inertia(
                body.mass * cfg.mass_scale, body.lever, body.inertia * cfg.mass_scale
            )
    model.gravity.linear = np.array([0.0, 0.0, -cfg.gravity])
    return model


class Indices:
    """Where the arm lives in q and v."""

    q_m = slice(7, 10)
    v_m = slice(6, 9)
    v_v = slice(0, 6)


class MobileManipulator:
    """The model of one program (plant or controller) and the paper's quantities.

    Each method is the single place its equation is computed. Methods are not thread-safe (they share one
    `pin.Data`); each process owns its own instance.
    """

    idx = Indices()

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        self.cfg = cfg or ModelConfig()
        self.model = build_pinocchio_model(self.cfg)
        self.data = self.model.createData()
        self.ee_id = self.model.getFrameId(EE_FRAME)
        self.root_id = self.model.getJointId("root_joint")
        self.j2_id = self.model.getJointId("j2")
        self.arm_joint_ids = [self.model.getJointId(n) for n in ARM_JOINTS]
        self.nq, self.nv = self.model.nq, self.model.nv
        self.total_mass = float(sum(self.model.inertias[i].mass for i in range(1, self.model.njoints)))
        self._q: Array = np.array(pin.neutral(self.model))
        self.lower = np.array(self.model.lowerPositionLimit[self.idx.q_m])
        self.upper = np.array(self.model.upperPositionLimit[self.idx.q_m])

    # -- configuration helpers -------------------------------------------------------------------------
    def q_full(self, r_v: Array, rpy: Array, q_m: Array) -> Array:
        """Pinocchio configuration from the vehicle pose (position, roll-pitch-yaw) and the joints."""
        q = self._q.copy()
        q[0:3] = r_v
        quat = pin.Quaternion(R_v(rpy))
        q[3:7] = quat.coeffs()
        q[self.idx.q_m] = q_m
        return q

    def fixed_base_q(self, q_m: Array) -> Array:
        q = self._q.copy()
        q[self.idx.q_m] = q_m
        return q

    # -- kinematics (eq. 1-4) --------------------------------------------------------------------------
    def r_e_V(self, q_m: Array) -> Array:
        """r_e^V(q_m) of eq. 2: the end-effector position in the vehicle frame."""
        pin.framesForwardKinematics(self.model, self.data, self.fixed_base_q(q_m))
        return np.array(self.data.oMf[self.ee_id].translation)

    def J_fb(self, q_m: Array) -> Array:
        """J_fb(q_m) of eq. 3 and 6: the 6x3 fixed-base Jacobian of the end-effector, vehicle axes."""
        q = self.fixed_base_q(q_m)
        J = pin.computeFrameJacobian(self.model, self.data, q, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J[:, self.idx.v_m])

    def shoulder_V(self) -> Array:
        """The shoulder joint (j2) position in the vehicle frame: the origin of the task's coordinates."""
        pin.forwardKinematics(self.model, self.data, self._q)
        return np.array(self.data.oMi[self.j2_id].translation)

    def reach(self) -> float:
        """Distance from the shoulder axis to the end-effector with the arm stretched out (q_m = 0)."""
        return float(np.linalg.norm(self.r_e_V(np.zeros(3)) - self.shoulder_V()))

    def J_v(self, rpy: Array, q_m: Array) -> Array:
        """J_v(v, q_m) of eq. 2: maps the world-frame vehicle twist [r_v_dot, w_v] to x_e_dot.

        The end-effector moves with the vehicle as r_e_dot = r_v_dot + w_v x (R_v r_e^V), i.e. the upper
        right block is -[R_v r_e^V]x = -R_v [r_e^V]x R_v^T (the paper prints it with its own sign
        convention for [.]x); the finite-difference test in tests/test_model.py pins the sign down.
        """
        R = R_v(rpy)
        J = np.eye(6)
        J[0:3, 3:6] = -R @ skew(self.r_e_V(q_m)) @ R.T
        return J

    def J_m(self, rpy: Array, q_m: Array) -> Array:
        """J_m(v, q_m) = diag(R_v, R_v) J_fb(q_m), eq. 3."""
        R = R_v(rpy)
        Jfb = self.J_fb(q_m)
        return np.vstack((R @ Jfb[0:3], R @ Jfb[3:6]))

    def mmj(self, rpy: Array, q_m: Array) -> Array:
        """The mobile manipulator Jacobian J = [J_v | J_m] (6 x 9), eq. 1."""
        return np.hstack((self.J_v(rpy, q_m), self.J_m(rpy, q_m)))

    def ee_world(self, r_v: Array, rpy: Array, q_m: Array) -> Array:
        """x_e = r_v + R_v r_e^V(q_m): the end-effector in the inertial frame."""
        return np.asarray(r_v) + R_v(rpy) @ self.r_e_V(q_m)

    # -- dynamics (eq. 5) ------------------------------------------------------------------------------
    def G(self, rpy: Array, q_m: Array) -> Array:
        """G(v, q_m) of eq. 5: generalized gravity (9), vehicle rows in Pinocchio's body coordinates."""
        q = self.q_full(np.zeros(3), rpy, q_m)
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def G_m(self, rpy: Array, q_m: Array) -> Array:
        """The arm rows of G(v, q_m): the gravity torques that eq. 8 compensates."""
        return self.G(rpy, q_m)[self.idx.v_m]

    def H(self, rpy: Array, q_m: Array) -> Array:
        """H(v, q_m) of eq. 5: the 9x9 inertia matrix (Pinocchio's velocity coordinates)."""
        q = self.q_full(np.zeros(3), rpy, q_m)
        M = pin.crba(self.model, self.data, q)
        return np.array(np.triu(M) + np.triu(M, 1).T)

    # -- inverse kinematics ----------------------------------------------------------------------------
    def ik(self, target_V: Array, q_seed: Array, tol: float = 1e-10, max_iter: int = 50) -> Array:
        """Joint angles putting the end-effector at `target_V` (vehicle frame), by damped Gauss-Newton.

        The seed chooses the branch (elbow up or down); raises ValueError if the target is unreachable.
        Steps are limited to IK_MAX_STEP rad and angles kept in (-pi, pi] (the joints are revolute, their
        limits inside that range): from a seed far from the target (a quarter turn of the base) the plain
        Gauss-Newton step overshoots by turns and lands on an equivalent angle such as -36.1 rad, which a
        joint-limit check then refuses.
        """
        q = np.array(q_seed, dtype=float)
        for _ in range(max_iter):
            err = np.asarray(target_V) - self.r_e_V(q)
            if float(err @ err) < tol * tol:
                return q
            J = self.J_fb(q)[0:3]
            # numpy.linalg.solve's own gufunc (bit for bit its result, without its per-call checks: the
            # controller's joint PD runs this every cycle); J^T J + 1e-9 I is positive definite
            step = _solve1(J.T @ J + _DAMPING, J.T @ err, signature="dd->d")
            n2 = float(step @ step)
            if n2 > IK_MAX_STEP * IK_MAX_STEP:  # (the tracking IK's steps are tiny: untouched, bit for bit)
                step = step * (IK_MAX_STEP / np.sqrt(n2))
            q = q + step
            if max(map(abs, q.tolist())) > np.pi:  # scalars: this runs every cycle of the joint PD law
                q = np.mod(q + np.pi, 2.0 * np.pi) - np.pi
        raise ValueError(f"inverse kinematics did not converge for target {np.round(target_V, 4).tolist()}")
