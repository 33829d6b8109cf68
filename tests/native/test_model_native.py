"""The compiled model (native/hil/model) against Pinocchio's Python bindings: the same library underneath, so
the same numbers bit for bit, on random configurations of the reference robot with model errors applied."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hil._native import PinModel
from hil.model.model import EE_FRAME, MobileManipulator, ModelConfig


@pytest.fixture(scope="module")
def pair() -> tuple[MobileManipulator, PinModel]:
    mm = MobileManipulator(
        ModelConfig(mass_scale=0.9, link_mass_scale={"upper_arm": 1.15}, payload_mass=12.0)
    )
    return mm, PinModel(mm.model.saveToString())


def _samples(mm: MobileManipulator, n: int = 25) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(7)
    lo, hi = -np.ones(mm.nq), np.ones(mm.nq)
    return [(pin.randomConfiguration(mm.model, lo, hi), rng.normal(size=mm.nv), rng.normal(size=mm.nv) * 100)
            for _ in range(n)]  # fmt: skip


def test_dynamics_equal_the_python_bindings(pair: tuple[MobileManipulator, PinModel]) -> None:
    mm, pm = pair
    d = mm.model.createData()
    fext = pin.StdVec_Force()
    for _ in range(mm.model.njoints):
        fext.append(pin.Force.Zero())
    for q, v, tau in _samples(mm):
        assert np.array_equal(pm.aba(q, v, tau), pin.aba(mm.model, d, q, v, tau))
        f = np.array([100.0, -50.0, 2000.0, 30.0, -40.0, 5.0])
        fext[1] = pin.Force(f)
        assert np.array_equal(pm.aba_fext(q, v, tau, 1, f), pin.aba(mm.model, d, q, v, tau, fext))
        M = pin.crba(mm.model, d, q)
        assert np.array_equal(pm.crba(q), np.triu(M) + np.triu(M, 1).T)
        assert np.array_equal(pm.nle(q, v), pin.nonLinearEffects(mm.model, d, q, v))
        assert np.array_equal(pm.gravity_torques(q), pin.computeGeneralizedGravity(mm.model, d, q))
        assert np.array_equal(pm.com(q), pin.centerOfMass(mm.model, d, q))
        assert np.array_equal(pm.integrate(q, v), pin.integrate(mm.model, q, v))


def test_kinematics_equal_the_python_bindings(pair: tuple[MobileManipulator, PinModel]) -> None:
    mm, pm = pair
    d = mm.model.createData()
    ee = pm.frame_id(EE_FRAME)
    assert ee == mm.ee_id
    for q, _, _ in _samples(mm):
        pin.framesForwardKinematics(mm.model, d, q)
        assert np.array_equal(pm.frame_translation(q, ee), d.oMf[ee].translation)
        J = pin.computeFrameJacobian(mm.model, d, q, ee, pin.LOCAL_WORLD_ALIGNED)
        assert np.array_equal(pm.frame_jacobian(q, ee), J)


def test_a_string_that_is_not_a_model_is_refused() -> None:
    with pytest.raises(ValueError, match="not a serialized Pinocchio model"):
        PinModel("22 serialization::archive 20 garbage")
