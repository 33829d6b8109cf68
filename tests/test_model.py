"""The robot model against independent calculations: hand kinematics and statics, finite differences.

The hand formulas use the reference system's geometry (REFERENCE_SYSTEM.md) read from the parameter
defaults: mount (0.6, 0, 0.6), turret 0.30 m, links 1.0 m and 0.9 m, masses 500/35/50/40 kg, payload 25 kg.
Positive pitch joint angles raise the arm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from hil.model.model import MobileManipulator, ModelConfig, R_v
from hil.model.params import RobotParams
from hil.model.urdf import render_urdf

Array = NDArray[np.float64]
P = RobotParams()
A = P.arm
G0 = 9.81
M2, L2 = A.upper_arm.mass, A.upper_arm.length
M3, L3 = A.forearm.mass, A.forearm.length
MP = A.payload_mass
H1 = A.turret.length
MOUNT = np.array(A.mount)

RNG_SEED = 20240611


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


def random_q(r: np.random.Generator, mm: MobileManipulator) -> Array:
    """A joint configuration strictly inside the limits."""
    lo, hi = mm.lower, mm.upper
    return np.asarray(lo + (hi - lo) * r.uniform(0.05, 0.95, 3), dtype=float)


# -- hand kinematics -------------------------------------------------------------------------------------
def fk_hand(q: Array) -> tuple[Array, Array, Array, Array]:
    """Shoulder, elbow and tip in the vehicle frame, and the arm plane's outward unit vector."""
    q1, q2, q3 = q
    out = np.array([np.cos(q1), np.sin(q1), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    shoulder = MOUNT + H1 * up
    elbow = shoulder + L2 * (np.cos(q2) * out + np.sin(q2) * up)
    tip = elbow + L3 * (np.cos(q2 + q3) * out + np.sin(q2 + q3) * up)
    return shoulder, elbow, tip, out


def test_total_mass_is_650_kg(mm: MobileManipulator) -> None:
    assert mm.total_mass == pytest.approx(650.0, abs=1e-9)
    assert P.vehicle.mass + A.turret.mass + M2 + M3 + MP == 650.0


def test_reach_is_1_9_m(mm: MobileManipulator) -> None:
    assert mm.reach() == pytest.approx(1.9, abs=1e-12)
    assert mm.shoulder_V() == pytest.approx(MOUNT + np.array([0.0, 0.0, H1]), abs=1e-12)


def test_forward_kinematics_by_hand(mm: MobileManipulator) -> None:
    assert mm.r_e_V(np.zeros(3)) == pytest.approx([0.6 + 1.9, 0.0, 0.9], abs=1e-12)
    assert mm.r_e_V(np.array([0.0, np.pi / 2, 0.0])) == pytest.approx([0.6, 0.0, 0.9 + 1.9], abs=1e-12)
    r = rng()
    for _ in range(20):
        q = random_q(r, mm)
        assert mm.r_e_V(q) == pytest.approx(fk_hand(q)[2], abs=1e-12)


def test_ee_world(mm: MobileManipulator) -> None:
    r = rng()
    for _ in range(5):
        r_v, rpy, q = r.normal(size=3), r.uniform(-0.3, 0.3, 3), random_q(r, mm)
        R = pin.rpy.rpyToMatrix(*rpy)
        assert mm.ee_world(r_v, rpy, q) == pytest.approx(r_v + R @ fk_hand(q)[2], abs=1e-12)


def test_R_v_is_roll_pitch_yaw() -> None:
    roll, pitch, yaw = 0.1, -0.2, 0.3

    def rx(a: float) -> Array:
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a: float) -> Array:
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a: float) -> Array:
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    assert R_v(np.array([roll, pitch, yaw])) == pytest.approx(rz(yaw) @ ry(pitch) @ rx(roll), abs=1e-15)


# -- J_fb: finite differences ------------------------------------------------------------------------------
def ee_rotation(mm: MobileManipulator, q_m: Array) -> Array:
    """The end-effector orientation in the vehicle frame, from the model's frame placement."""
    data = mm.model.createData()
    pin.framesForwardKinematics(mm.model, data, mm.fixed_base_q(q_m))
    return np.array(data.oMf[mm.ee_id].rotation)


def test_J_fb_equals_finite_differences(mm: MobileManipulator) -> None:
    h = 1e-6
    r = rng()
    for _ in range(10):
        q = random_q(r, mm)
        J = mm.J_fb(q)
        assert J.shape == (6, 3)
        for i in range(3):
            dq = np.zeros(3)
            dq[i] = h
            lin = (mm.r_e_V(q + dq) - mm.r_e_V(q - dq)) / (2 * h)
            # angular velocity in vehicle axes: R(q+) = exp(w 2h) R(q-)
            ang = pin.log3(ee_rotation(mm, q + dq) @ ee_rotation(mm, q - dq).T) / (2 * h)
            assert J[0:3, i] == pytest.approx(lin, abs=1e-6)
            assert J[3:6, i] == pytest.approx(ang, abs=1e-6)


def test_J_fb_angular_part_by_hand(mm: MobileManipulator) -> None:
    """Joint 1 turns about z, joints 2 and 3 about the arm plane's -normal (positive raises)."""
    q = np.array([0.4, 0.3, -0.5])
    J = mm.J_fb(q)
    _, _, _, out = fk_hand(q)
    normal = np.cross(np.array([0.0, 0.0, 1.0]), out)  # +y rotated by q1
    assert J[3:6, 0] == pytest.approx([0, 0, 1], abs=1e-12)
    assert J[3:6, 1] == pytest.approx(-normal, abs=1e-12)
    assert J[3:6, 2] == pytest.approx(-normal, abs=1e-12)


# -- gravity -------------------------------------------------------------------------------------------------
def test_G_m_arm_horizontal_by_hand(mm: MobileManipulator) -> None:
    shoulder = G0 * (M2 * L2 / 2 + M3 * (L2 + L3 / 2) + MP * (L2 + L3))
    elbow = G0 * (M3 * L3 / 2 + MP * L3)
    assert shoulder == pytest.approx(1280.205) and elbow == pytest.approx(397.305)
    assert mm.G_m(np.zeros(3), np.zeros(3)) == pytest.approx([0.0, shoulder, elbow], abs=1e-9)


@pytest.mark.parametrize("pitch", [-0.3, -0.1, 0.05, 0.2])
def test_G_m_arm_horizontal_vehicle_pitched(mm: MobileManipulator, pitch: float) -> None:
    """Pitch (about y, positive nose down) tilts the arm by -pitch: every moment arm scales with cos."""
    shoulder = G0 * np.cos(pitch) * (M2 * L2 / 2 + M3 * (L2 + L3 / 2) + MP * (L2 + L3))
    elbow = G0 * np.cos(pitch) * (M3 * L3 / 2 + MP * L3)
    assert mm.G_m(np.array([0.0, pitch, 0.0]), np.zeros(3)) == pytest.approx([0.0, shoulder, elbow], abs=1e-9)


def statics_hand(rpy: Array, q: Array) -> Array:
    """Joint torques that hold the arm against gravity, by virtual work on the hand-computed masses.

    tau_j = -axis_j . sum_i (p_i - o_j) x (m_i g_V), g_V the gravity vector in vehicle axes.
    """
    g_V = np.asarray(pin.rpy.rpyToMatrix(*rpy)).T @ np.array([0.0, 0.0, -G0])
    shoulder, elbow, tip, out = fk_hand(q)
    normal = np.cross([0.0, 0.0, 1.0], out)
    c2, c3 = (shoulder + elbow) / 2, (elbow + tip) / 2
    turret_c = MOUNT + np.array([0.0, 0.0, H1 / 2])
    masses = {"turret": (A.turret.mass, turret_c), "upper": (M2, c2), "fore": (M3, c3), "payload": (MP, tip)}
    joints = [
        (MOUNT, np.array([0.0, 0.0, 1.0]), ("turret", "upper", "fore", "payload")),
        (shoulder, -normal, ("upper", "fore", "payload")),
        (elbow, -normal, ("fore", "payload")),
    ]
    tau = np.zeros(3)
    for j, (o, axis, bodies) in enumerate(joints):
        for b in bodies:
            m, p = masses[b]
            tau[j] -= axis @ np.cross(p - o, m * g_V)
    return tau


def test_G_m_general_pose_and_attitude_by_hand(mm: MobileManipulator) -> None:
    r = rng()
    for _ in range(20):
        rpy = r.uniform(-0.35, 0.35, 3)
        q = random_q(r, mm)
        assert mm.G_m(rpy, q) == pytest.approx(statics_hand(rpy, q), abs=1e-8)


def test_G_vehicle_rows_by_hand(mm: MobileManipulator) -> None:
    """The free-flyer rows: the total weight held up, and its moment about O, in vehicle axes."""
    r = rng()
    for _ in range(5):
        rpy, q = r.uniform(-0.3, 0.3, 3), random_q(r, mm)
        R = np.asarray(pin.rpy.rpyToMatrix(*rpy))
        shoulder, elbow, tip, _ = fk_hand(q)
        parts = [
            (P.vehicle.mass, np.array(P.vehicle.com)),
            (A.turret.mass, MOUNT + np.array([0.0, 0.0, H1 / 2])),
            (M2, (shoulder + elbow) / 2),
            (M3, (elbow + tip) / 2),
            (MP, tip),
        ]
        m_tot = sum(m for m, _ in parts)
        com = sum(m * c for m, c in parts) / m_tot
        lift = R.T @ np.array([0.0, 0.0, m_tot * G0])
        G = mm.G(rpy, q)
        assert G[0:3] == pytest.approx(lift, abs=1e-8)
        assert G[3:6] == pytest.approx(np.cross(com, lift), abs=1e-8)


# -- velocity: J_v (eq. 2) and the MMJ (eq. 1) against the full model ------------------------------------------
def ee_pose(mm: MobileManipulator, q: Array) -> pin.SE3:
    data = mm.model.createData()
    pin.framesForwardKinematics(mm.model, data, q)
    return data.oMf[mm.ee_id].copy()


def fd_ee_twist(mm: MobileManipulator, q: Array, v: Array, h: float = 1e-6) -> Array:
    """World-frame end-effector [linear; angular] velocity from central differences along pin.integrate."""
    plus = ee_pose(mm, pin.integrate(mm.model, q, v * h))
    minus = ee_pose(mm, pin.integrate(mm.model, q, -v * h))
    lin = (plus.translation - minus.translation) / (2 * h)
    ang = pin.log3(plus.rotation @ minus.rotation.T) / (2 * h)
    return np.concatenate([lin, ang])


def body_velocity(rpy: Array, twist_world: Array, qd: Array) -> Array:
    """Pinocchio's free-flyer velocity (vehicle-frame linear and angular) from the world-frame twist."""
    R = np.asarray(pin.rpy.rpyToMatrix(*rpy))
    return np.concatenate([R.T @ twist_world[0:3], R.T @ twist_world[3:6], qd])


def test_J_v_times_vehicle_twist_equals_full_model(mm: MobileManipulator) -> None:
    r = rng()
    for _ in range(10):
        r_v, rpy, q_m = r.normal(size=3), r.uniform(-0.4, 0.4, 3), random_q(r, mm)
        twist = r.normal(size=6)
        q = mm.q_full(r_v, rpy, q_m)
        fd = fd_ee_twist(mm, q, body_velocity(rpy, twist, np.zeros(3)))
        assert mm.J_v(rpy, q_m) @ twist == pytest.approx(fd, abs=1e-6)


def test_J_v_structure(mm: MobileManipulator) -> None:
    """Eq. 2: identity on the diagonal, w x (R r_e^V) in the upper right block."""
    rpy, q_m = np.array([0.1, -0.2, 0.3]), np.array([0.2, 0.5, -1.0])
    J = mm.J_v(rpy, q_m)
    w = np.array([0.3, -0.7, 0.2])
    arm = R_v(rpy) @ fk_hand(q_m)[2]
    assert J[0:3, 0:3] == pytest.approx(np.eye(3)) and J[3:6, 3:6] == pytest.approx(np.eye(3))
    assert J[3:6, 0:3] == pytest.approx(np.zeros((3, 3)))
    assert J[0:3, 3:6] @ w == pytest.approx(np.cross(w, arm), abs=1e-12)


def test_mmj_equals_full_model_with_joints_moving(mm: MobileManipulator) -> None:
    r = rng()
    for _ in range(10):
        r_v, rpy, q_m = r.normal(size=3), r.uniform(-0.4, 0.4, 3), random_q(r, mm)
        twist, qd = r.normal(size=6), r.normal(size=3)
        q = mm.q_full(r_v, rpy, q_m)
        fd = fd_ee_twist(mm, q, body_velocity(rpy, twist, qd))
        J = mm.mmj(rpy, q_m)
        assert J.shape == (6, 9)
        assert J @ np.concatenate([twist, qd]) == pytest.approx(fd, abs=1e-6)
        assert mm.J_m(rpy, q_m) @ qd == pytest.approx(
            fd_ee_twist(mm, q, body_velocity(rpy, np.zeros(6), qd)), abs=1e-6
        )


# -- inertia ---------------------------------------------------------------------------------------------------
@settings(max_examples=30)
@given(
    rpy=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    frac=st.tuples(*[st.floats(0.0, 1.0)] * 3),
)
def test_H_symmetric_positive_definite(
    mm: MobileManipulator, rpy: tuple[float, float, float], frac: tuple[float, float, float]
) -> None:
    q = mm.lower + (mm.upper - mm.lower) * np.array(frac)
    H = mm.H(np.array(rpy), q)
    assert H.shape == (9, 9)
    assert np.array_equal(H, H.T)
    assert np.linalg.eigvalsh(H).min() > 1e-6
    assert H[0:3, 0:3] == pytest.approx(650.0 * np.eye(3), abs=1e-9)
    assert np.trace(H[0:3, 0:3]) == pytest.approx(3 * 650.0)


def test_H_elbow_entry_by_hand(mm: MobileManipulator) -> None:
    """Elbow inertia about its axis: forearm rod about its end (m L^2/3 + m r^2/4) plus the payload."""
    r = A.forearm.radius
    expected = M3 * L3**2 / 3 + M3 * r**2 / 4 + MP * L3**2
    for q in (np.zeros(3), np.array([0.7, 0.4, -1.1])):
        assert mm.H(np.zeros(3), q)[8, 8] == pytest.approx(expected, abs=1e-6)


def test_H_kinetic_energy_of_a_vertical_translation(mm: MobileManipulator) -> None:
    """A pure vertical translation at 1 m/s has kinetic energy M/2, whatever the pose."""
    r = rng()
    for _ in range(5):
        rpy, q = r.uniform(-0.3, 0.3, 3), random_q(r, mm)
        v = body_velocity(rpy, np.array([0, 0, 1.0, 0, 0, 0]), np.zeros(3))
        assert 0.5 * v @ mm.H(rpy, q) @ v == pytest.approx(650.0 / 2, abs=1e-9)


# -- inverse kinematics -------------------------------------------------------------------------------------------
def test_ik_inverts_r_e_V(mm: MobileManipulator) -> None:
    r = rng()
    for _ in range(20):
        q = random_q(r, mm)
        target = mm.r_e_V(q)
        sol = mm.ik(target, q + r.uniform(-0.05, 0.05, 3))
        assert fk_hand(sol)[2] == pytest.approx(target, abs=1e-9)


def test_ik_reference_start_pose(mm: MobileManipulator) -> None:
    """The reference move starts 0.8 m out and 0.4 m up from the shoulder, elbow up."""
    target = mm.shoulder_V() + np.array([0.8, 0.0, 0.4])
    q = mm.ik(target, np.array([0.0, 1.4, -2.2]))
    assert fk_hand(q)[2] == pytest.approx(target, abs=1e-9)
    # elbow up: law of cosines by hand
    d2 = 0.8**2 + 0.4**2
    c3 = (d2 - L2**2 - L3**2) / (2 * L2 * L3)
    assert q[2] == pytest.approx(-np.arccos(c3), abs=1e-9)
    assert q[0] == pytest.approx(0.0, abs=1e-12)


def test_ik_unreachable_raises(mm: MobileManipulator) -> None:
    with pytest.raises(ValueError, match="did not converge"):
        mm.ik(mm.shoulder_V() + np.array([3.0, 0.0, 0.0]), np.array([0.0, 0.3, -0.3]))


# -- configuration: custom URDF, mass scale, payload ----------------------------------------------------------------
@pytest.fixture(scope="module")
def urdf_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("urdf") / "robot.urdf"
    p.write_text(render_urdf(RobotParams()))
    return p


def _same_model(a: MobileManipulator, b: MobileManipulator) -> None:
    r = rng()
    assert a.total_mass == pytest.approx(b.total_mass, abs=1e-5)  # a 0 kg payload renders as 1 mg
    for _ in range(5):
        rpy, q = r.uniform(-0.3, 0.3, 3), random_q(r, a)
        assert a.r_e_V(q) == pytest.approx(b.r_e_V(q), abs=1e-12)
        assert a.H(rpy, q) == pytest.approx(b.H(rpy, q), abs=1e-4)
        assert a.G(rpy, q) == pytest.approx(b.G(rpy, q), abs=1e-4)


def test_custom_urdf_gives_the_same_model(mm: MobileManipulator, urdf_path: Path) -> None:
    _same_model(MobileManipulator(ModelConfig(urdf=urdf_path)), mm)


def test_custom_urdf_missing_joint_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.urdf"
    p.write_text(render_urdf(RobotParams()).replace('name="j3"', 'name="elbow"'))
    with pytest.raises(ValueError, match="URDF lacks joint 'j3'"):
        MobileManipulator(ModelConfig(urdf=p))


@pytest.mark.parametrize("source", ["params", "urdf"])
def test_mass_scale(source: str, urdf_path: Path) -> None:
    cfg = ModelConfig(mass_scale=1.1, urdf=urdf_path if source == "urdf" else None)
    m = MobileManipulator(cfg)
    assert m.total_mass == pytest.approx(715.0, abs=1e-6)
    base = MobileManipulator()
    q = np.array([0.2, 0.4, -0.6])
    assert m.G_m(np.zeros(3), q) == pytest.approx(1.1 * base.G_m(np.zeros(3), q), rel=1e-12)
    assert m.H(np.zeros(3), q) == pytest.approx(1.1 * base.H(np.zeros(3), q), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("source", ["params", "urdf"])
def test_payload_mass_zero(source: str, urdf_path: Path) -> None:
    m = MobileManipulator(ModelConfig(payload_mass=0.0, urdf=urdf_path if source == "urdf" else None))
    assert m.total_mass == pytest.approx(625.0, abs=1e-5)
    shoulder = G0 * (M2 * L2 / 2 + M3 * (L2 + L3 / 2))
    elbow = G0 * M3 * L3 / 2
    assert m.G_m(np.zeros(3), np.zeros(3)) == pytest.approx([0.0, shoulder, elbow], abs=1e-4)


@pytest.mark.parametrize("payload", [0.0, 10.0, 40.0])
def test_payload_override_same_for_params_and_urdf(payload: float, urdf_path: Path) -> None:
    a = MobileManipulator(ModelConfig(payload_mass=payload))
    b = MobileManipulator(ModelConfig(payload_mass=payload, urdf=urdf_path))
    _same_model(a, b)
    assert b.total_mass == pytest.approx(625.0 + payload, abs=1e-5)


def test_gravity_from_config() -> None:
    m = MobileManipulator(ModelConfig(gravity=1.62))
    assert m.G_m(np.zeros(3), np.zeros(3))[1] == pytest.approx(1.62 / G0 * 1280.205, rel=1e-12)


@pytest.mark.parametrize("yaw", [np.pi / 2, -np.pi / 2, 2.5, -2.5])
def test_ik_from_a_far_seed_lands_inside_the_joint_limits(mm: MobileManipulator, yaw: float) -> None:
    """A target a quarter turn (or more) of the base away from the seed: the solution reaches it with the
    angles inside the joint limits, not an equivalent angle turns away (plain Gauss-Newton gave q1 = -36.1
    rad for the quarter turn, which the goal check then refused)."""
    q_true = np.array([yaw, 0.3, -1.2])
    target = mm.r_e_V(q_true)
    q = mm.ik(target, np.array([0.0, 0.3, -1.2]))
    np.testing.assert_allclose(mm.r_e_V(q), target, atol=1e-9)
    assert np.all(q >= mm.lower) and np.all(q <= mm.upper), q
    np.testing.assert_allclose(q, q_true, atol=1e-6)  # the base turned by the yaw; the elbow branch kept


def test_a_link_mass_scale_scales_that_link_alone() -> None:
    """Scaling the upper arm by 0.8 removes 20 % of its mass (RobotParams) from the total, nothing else."""
    from hil.model.model import ModelConfig
    from hil.model.params import RobotParams

    base = MobileManipulator(ModelConfig())
    scaled = MobileManipulator(ModelConfig(link_mass_scale={"upper_arm": 0.8}))
    upper = RobotParams().arm.upper_arm.mass
    assert scaled.total_mass == pytest.approx(base.total_mass - 0.2 * upper, rel=1e-12)


def test_an_unknown_link_in_the_mass_scale_is_a_config_error() -> None:
    from hil.config.base import ConfigError, parse_config
    from hil.model.model import ModelConfig

    with pytest.raises(ConfigError, match="no link 'elbow'"):
        parse_config(ModelConfig, {"link_mass_scale": {"elbow": 0.9}}, "m.toml")
