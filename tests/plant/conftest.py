"""Fixtures of the plant tests: the reference configuration and its solved start pose."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from hil.config.plant import PlantConfig
from plant_emulator.core import initial_joints
from plant_emulator.dynamics import PlantDynamics

Array = NDArray[np.float64]


@pytest.fixture(scope="module")
def cfg() -> PlantConfig:
    return PlantConfig()


@pytest.fixture(scope="module")
def q_m0(cfg: PlantConfig) -> Array:
    """The default start pose: the end-effector 0.8 m out and 0.4 m up from the shoulder (REFERENCE_SYSTEM)."""
    return initial_joints(cfg, PlantDynamics(cfg))


@pytest.fixture
def dyn(cfg: PlantConfig) -> PlantDynamics:
    """A fresh plant (its flags are per test)."""
    return PlantDynamics(cfg)
