"""The safety conditions the controller cycle collects (controller/conditions.py), on a bare
ControllerCore (no frames stepped): the input timeouts taken from the DBC cycle times, which inputs each
sensing mode requires, the input faults (timeouts, estimator, joint limits) and the valve unit's reported
faults.

Expected values come from the DBC text, docs/controller.md's fault table and the model's joint limits
in its configuration; targeted tests of these safety helpers for `make coverage` and `make mutate`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from controller.conditions import input_faults, outside_limits, plant_faults, required
from controller.core import ControllerCore
from controller.safety import Fault
from controller.sensing import Health, Sensing
from hil.config.controller import ControllerConfig, CycleConfig, LimitsConfig, SafetyConfig

DBC = (Path(__file__).resolve().parents[2] / "dbc" / "mobile_manipulator.dbc").read_text()
LOWER, UPPER, MARGIN = (-3.0, -1.2, -2.9), (3.0, 1.9, 0.2), 0.02  # hil.model.params.ArmParams, joint_margin


@pytest.fixture(scope="module")
def core() -> ControllerCore:
    return ControllerCore(ControllerConfig())


def dbc_cycle_s() -> dict[str, float]:
    ids = {int(i): n for i, n in re.findall(r"^BO_ (\d+) (\w+):", DBC, re.M)}
    cycles = {int(i): int(v) for i, v in re.findall(r'^BA_ "GenMsgCycleTime" BO_ (\d+) (\d+);', DBC, re.M)}
    return {n: cycles.get(i, 0) / 1000.0 for i, n in ids.items()}


def test_each_input_times_out_after_three_of_its_cycles(core: ControllerCore) -> None:
    expected = {n: 3 * max(c, 0.001) for n, c in dbc_cycle_s().items()}
    assert core.clock.timeouts == pytest.approx(expected)
    # docs/controller.md: encoders 3 x 1 ms, inclinometer 3 x 10 ms, ultrasonic and operator 3 x 20 ms
    assert core.clock.timeouts["JOINT_ENCODERS"] == pytest.approx(0.003)
    assert core.clock.timeouts["INCLINOMETER"] == pytest.approx(0.030)
    assert core.clock.timeouts["OPERATOR_CMD"] == pytest.approx(0.060)


def test_the_timeout_factor_scales_and_the_cycle_time_floors_it() -> None:
    core = ControllerCore(ControllerConfig(cycle=CycleConfig(timeout_factor=5.0, dt=0.002)))
    assert core.clock.timeouts["INCLINOMETER"] == pytest.approx(0.050)
    assert core.clock.timeouts["JOINT_ENCODERS"] == pytest.approx(0.010)  # 1 ms frames, 2 ms cycles


@pytest.mark.parametrize(
    ("sensing", "inputs"),
    [
        (Sensing.IDEAL, ("BENCH_EE_POS", "BENCH_EE_VEL", "BENCH_VEH_ATT")),
        (Sensing.LIMITED, ("INCLINOMETER", "ULTRASONIC")),
        (Sensing.LIMITED_TRUTH, ("BENCH_VEH_POS", "BENCH_VEH_ATT", "BENCH_VEH_VEL", "BENCH_VEH_RATE")),
        (Sensing.FIXED_BASE, ()),
        (Sensing.QUASI_STATIC, ()),
    ],
)
@pytest.mark.parametrize(("heartbeat", "plant"), [(True, True), (False, True), (True, False), (False, False)])
def test_required_inputs(sensing: Sensing, inputs: tuple[str, ...], heartbeat: bool, plant: bool) -> None:
    cfg = ControllerConfig(safety=SafetyConfig(operator_heartbeat=heartbeat, plant_status_required=plant))
    core = ControllerCore(cfg)
    expected = (
        ("JOINT_ENCODERS", *inputs)
        + (("OPERATOR_CMD",) if heartbeat else ())
        + (("PLANT_STATUS",) if plant else ())
    )
    assert required(core, sensing) == expected
    assert required(core, sensing) == expected  # the second call (cached) says the same


def see(core: ControllerCore, names: tuple[str, ...], t: float) -> None:
    for n in names:
        core.clock.seen(n, t)


def test_input_faults_are_the_stale_inputs_of_the_mode(core: ControllerCore) -> None:
    core.clock.t_last.clear()
    assert (
        input_faults(core, Sensing.FIXED_BASE, 1.0)
        == Fault.ENC_TIMEOUT | Fault.OPER_TIMEOUT | Fault.PLANT_TIMEOUT
    )
    see(core, required(core, Sensing.IDEAL), 1.0)
    assert input_faults(core, Sensing.IDEAL, 1.0) == 0
    assert input_faults(core, Sensing.IDEAL, 1.0035) == Fault.ENC_TIMEOUT | Fault.BENCH_TIMEOUT
    assert input_faults(core, Sensing.LIMITED, 1.0) == Fault.INCL_TIMEOUT | Fault.USND_TIMEOUT


class FakeEstimator:
    def __init__(self, health: Health) -> None:
        self.h = health

    def health(self, now: float) -> Health:
        return self.h


@pytest.mark.parametrize("health", list(Health))
def test_the_estimator_faults_only_in_limited_sensing_and_only_when_it_says_fault(health: Health) -> None:
    core = ControllerCore(ControllerConfig())
    names = required(core, Sensing.LIMITED) + required(core, Sensing.IDEAL)
    see(core, names, 0.0)
    assert input_faults(core, Sensing.LIMITED, 0.0) == 0  # no estimator yet (no encoder frame)
    core.est = FakeEstimator(health)  # type: ignore[assignment]
    expected = Fault.ESTIMATOR_FAULT if health == Health.FAULT else 0
    assert input_faults(core, Sensing.LIMITED, 0.0) == expected
    assert input_faults(core, Sensing.IDEAL, 0.0) == 0


def inside(k: int, side: str, by: float) -> np.ndarray:
    q = np.array([(lo + hi) / 2 for lo, hi in zip(LOWER, UPPER, strict=True)])
    q[k] = LOWER[k] + MARGIN + by if side == "lower" else UPPER[k] - MARGIN - by
    return q


@pytest.mark.parametrize("k", [0, 1, 2])
@pytest.mark.parametrize("side", ["lower", "upper"])
def test_joint_limit_is_the_model_limit_less_the_margin(core: ControllerCore, k: int, side: str) -> None:
    assert not outside_limits(core, inside(k, side, 1e-6))
    assert not outside_limits(core, inside(k, side, 0.0))  # exactly at the margin: still inside
    assert outside_limits(core, inside(k, side, -1e-6))
    assert outside_limits(core, inside(k, side, -0.5))


def test_the_joint_margin_is_configurable() -> None:
    core = ControllerCore(ControllerConfig(limits=LimitsConfig(joint_margin=0.1)))
    q = inside(1, "upper", 0.0)
    assert outside_limits(core, q)  # 0.02 from the limit: inside the default margin, outside 0.1
    q[1] = UPPER[1] - 0.1
    assert not outside_limits(core, q)


def test_beyond_the_joint_limits_is_an_input_fault() -> None:
    core = ControllerCore(ControllerConfig())
    see(core, required(core, Sensing.FIXED_BASE), 0.0)
    core._beyond_limits = outside_limits(core, inside(2, "lower", -0.01))
    assert input_faults(core, Sensing.FIXED_BASE, 0.0) == Fault.JOINT_LIMIT


PLANT_OK = {"WATCHDOG_TRIPPED": 0.0, "ESTOP_LATCHED": 0.0, "AUTH_FAULT": 0.0, "LOCKSTEP_TIMEOUT": 0.0}


@pytest.mark.parametrize(
    ("flags", "fault"),
    [
        ({}, Fault(0)),
        ({"WATCHDOG_TRIPPED": 1.0}, Fault.PLANT_FAULT),
        ({"ESTOP_LATCHED": 1.0}, Fault.PLANT_FAULT),
        ({"AUTH_FAULT": 1.0}, Fault(0)),  # a report (logged), not a fault: docs/controller.md
        ({"LOCKSTEP_TIMEOUT": 1.0}, Fault.LOCKSTEP),
        ({"WATCHDOG_TRIPPED": 1.0, "ESTOP_LATCHED": 1.0, "AUTH_FAULT": 1.0}, Fault.PLANT_FAULT),
        ({"AUTH_FAULT": 1.0, "LOCKSTEP_TIMEOUT": 1.0}, Fault.LOCKSTEP),
        ({"ESTOP_LATCHED": 1.0, "LOCKSTEP_TIMEOUT": 1.0}, Fault.PLANT_FAULT | Fault.LOCKSTEP),  # both at once
    ],
)
def test_the_valve_units_reported_faults(flags: dict[str, float], fault: Fault) -> None:
    core = ControllerCore(ControllerConfig())
    assert plant_faults(core) == 0  # no status yet: nothing reported
    core.latest["PLANT_STATUS"] = {**PLANT_OK, **flags}
    assert plant_faults(core) == fault


def test_the_input_faults_add_up() -> None:
    """Stale inputs, a faulted estimator and a joint beyond its limit all reported at once."""
    core = ControllerCore(ControllerConfig())
    core.est = FakeEstimator(Health.FAULT)  # type: ignore[assignment]
    core._beyond_limits = True
    assert input_faults(core, Sensing.LIMITED, 1.0) == (
        Fault.ENC_TIMEOUT | Fault.INCL_TIMEOUT | Fault.USND_TIMEOUT | Fault.OPER_TIMEOUT | Fault.PLANT_TIMEOUT
        | Fault.ESTIMATOR_FAULT | Fault.JOINT_LIMIT
    )  # fmt: skip


def test_a_joint_vector_of_the_wrong_length_is_an_error(core: ControllerCore) -> None:
    with pytest.raises(ValueError):
        outside_limits(core, np.zeros(2))
    with pytest.raises(ValueError):
        outside_limits(core, np.zeros(4))
