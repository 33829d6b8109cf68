"""Sensing modes of the JT law: where the vehicle and the end-effector are, from which frames.

  IDEAL          bench-only end-effector position/velocity and vehicle attitude (the paper's ideal case)
  LIMITED_TRUTH  exact z, roll, pitch (and rates) from the bench-only vehicle frames; x, y, yaw taken as 0
  LIMITED        z, roll, pitch from the Kalman filter of the real sensors; x, y, yaw taken as 0
  FIXED_BASE     the vehicle taken as level and still
  QUASI_STATIC   the vehicle's static deflection under the arm's weight, from the controller's model
In every mode but IDEAL, x_e follows from the joints and the vehicle view by forward kinematics (eq. 1).
"""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from controller.laws import VehicleView

if TYPE_CHECKING:
    from controller.estimator import Estimate

Array = NDArray[np.float64]


class Sensing(IntEnum):
    IDEAL = 0
    LIMITED = 1
    LIMITED_TRUTH = 2
    FIXED_BASE = 3
    QUASI_STATIC = 4


class Health(IntEnum):
    """The estimator's health (controller.estimator; here so that the telemetry schema and the compiled
    engine's runners name it without importing filterpy)."""

    OK = 0
    PREDICT_ONLY = 1
    DEGRADED = 2
    FAULT = 3


class Law(IntEnum):
    JOINT_PD = 0
    JT = 1


REQUIRED_INPUTS: dict[Sensing, tuple[str, ...]] = {
    Sensing.IDEAL: ("BENCH_EE_POS", "BENCH_EE_VEL", "BENCH_VEH_ATT"),
    Sensing.LIMITED_TRUTH: ("BENCH_VEH_POS", "BENCH_VEH_ATT", "BENCH_VEH_VEL", "BENCH_VEH_RATE"),
    Sensing.LIMITED: ("INCLINOMETER", "ULTRASONIC"),
    Sensing.FIXED_BASE: (),
    Sensing.QUASI_STATIC: (),
}


def view_limited(est: Estimate) -> VehicleView:
    """z, roll, pitch and their rates from the estimate; the unsensed x, y, yaw as zero."""
    _, _, z, roll, pitch, _ = est.delta.tolist()
    _, _, vz, wx, wy, _ = est.delta_dot.tolist()
    return VehicleView(
        r_v=np.array((0.0, 0.0, z)),
        rpy=np.array((roll, pitch, 0.0)),
        v=np.array((0.0, 0.0, vz)),
        w=np.array((wx, wy, 0.0)),
    )


def view_limited_truth(latest: dict[str, dict[str, float]]) -> VehicleView:
    pos, att = latest["BENCH_VEH_POS"], latest["BENCH_VEH_ATT"]
    vel, rate = latest["BENCH_VEH_VEL"], latest["BENCH_VEH_RATE"]
    return VehicleView(
        r_v=np.array([0.0, 0.0, pos["Z"]]),
        rpy=np.array([att["ROLL"], att["PITCH"], 0.0]),
        v=np.array([0.0, 0.0, vel["VZ"]]),
        w=np.array([rate["WX"], rate["WY"], 0.0]),
    )


def view_ideal_attitude(latest: dict[str, dict[str, float]]) -> VehicleView:
    att = latest["BENCH_VEH_ATT"]
    return VehicleView(rpy=np.array([att["ROLL"], att["PITCH"], att["YAW"]]))


def ideal_endpoint(latest: dict[str, dict[str, float]]) -> tuple[Array, Array]:
    p, v = latest["BENCH_EE_POS"], latest["BENCH_EE_VEL"]
    return np.array([p["X"], p["Y"], p["Z"]]), np.array([v["VX"], v["VY"], v["VZ"]])


def view_quasi_static(delta: Array, delta_dot: Array) -> VehicleView:
    return VehicleView(
        r_v=np.array([0.0, 0.0, delta[2]]),
        rpy=np.array([delta[3], delta[4], 0.0]),
        v=np.array([0.0, 0.0, delta_dot[2]]),
        w=np.array([delta_dot[3], delta_dot[4], 0.0]),
    )
