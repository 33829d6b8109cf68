"""The estimator's closed-form gravity stiffness against a numerical linearisation of Pinocchio's gravity."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from rig import Q_START

from controller.vehicle_model import VehicleModel
from hil.config.controller import ControllerConfig
from hil.model.model import MobileManipulator


@pytest.mark.parametrize("q_m", [Q_START, (0.4, 1.3, -2.1), (-0.3, 0.5, -0.9)])
def test_gravity_stiffness_is_the_derivative_of_the_gravity_load(q_m: tuple[float, float, float]) -> None:
    cfg = ControllerConfig()
    mm = MobileManipulator(cfg.model)
    vm = VehicleModel(mm, cfg.estimator.suspension, np.array(Q_START))
    model, data = mm.model, mm.data
    q0 = pin.neutral(model)
    q0[7:10] = q_m
    h = 1e-6
    K = np.zeros((6, 6))
    for j in range(6):  # d G_v / d delta in the free-flyer tangent: the gravity part of the stiffness
        dq = np.zeros(model.nv)
        dq[j] = h
        up = pin.computeGeneralizedGravity(model, data, pin.integrate(model, q0, dq))[0:6]
        down = pin.computeGeneralizedGravity(model, data, pin.integrate(model, q0, -dq))[0:6]
        K[:, j] = (up - down) / (2 * h)
    np.testing.assert_allclose(vm.gravity_stiffness(np.array(q_m)), K, atol=1e-3 * np.abs(K).max())
