"""A synthetic bench for the controller core: every input frame at its DBC rate, no bus, no plant.

The arm stands still at a pose, the vehicle level at its reference; the end-effector frames the ideal sensing
reads are computed here from Pinocchio's forward kinematics directly (not through the controller's model
helpers). Inputs can be silenced one by one and operator requests changed between cycles, so each safety
rule can be driven to its edge and the state and valve output asserted.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller.core import ControllerCore, CycleOutput
from hil.codec import Frame, Rejection
from hil.config.controller import ControllerConfig
from hil.model.model import build_pinocchio_model

Array = NDArray[np.float64]
LAWS = {"JOINT_PD": 0, "JT": 1}
SENSING = {"IDEAL": 0, "LIMITED": 1, "LIMITED_TRUTH": 2, "FIXED_BASE": 3, "QUASI_STATIC": 4}
# the DBC cycle times, in controller cycles of 1 ms
PERIOD = {"OPERATOR_CMD": 20, "ESTOP": 20, "INCLINOMETER": 10, "ULTRASONIC": 20, "PLANT_STATUS": 10}
BENCH = ("BENCH_EE_POS", "BENCH_EE_VEL", "BENCH_VEH_POS", "BENCH_VEH_ATT", "BENCH_VEH_VEL", "BENCH_VEH_RATE")
Q_START = (0.0, 0.9, -1.6)  # rad: the arm well inside its joint limits, elbow up


def ee_position(cfg: ControllerConfig, q_m: Sequence[float]) -> Array:
    """End-effector position with the vehicle level at the origin, straight from Pinocchio."""
    model = build_pinocchio_model(cfg.model)
    data = model.createData()
    q = pin.neutral(model)
    q[7:10] = q_m
    pin.framesForwardKinematics(model, data, q)
    return np.array(data.oMf[model.getFrameId("ee")].translation)


class Rig:
    def __init__(self, cfg: ControllerConfig | None = None, law: str = "JT", sensing: str = "IDEAL") -> None:
        self.cfg = cfg or ControllerConfig()
        self.core = ControllerCore(self.cfg)
        self.dt = self.cfg.cycle.dt
        self.k = 0
        self.q = np.array(Q_START)
        self.ee = ee_position(self.cfg, self.q)
        self.ee_offset = np.zeros(3)  # added to the bench end-effector frame (a measured error)
        self.op = {"ENABLE": 0.0, "FAULT_RESET": 0.0, "LAW": float(LAWS[law]), "SENSING": float(SENSING[sensing]),
                   "MOVE_ID": 0.0}  # fmt: skip
        self.estop = False
        self._op_changed = True
        self.silent: set[str] = set()
        self.last: CycleOutput | None = None

    @property
    def now(self) -> float:
        return self.k * self.dt

    def operator(self, **values: float | bool) -> None:
        for key, v in values.items():
            self.op[key] = float(v)
        self._op_changed = True

    def set_pose(self, q_m: Sequence[float]) -> None:
        self.q = np.array(q_m, dtype=float)
        self.ee = ee_position(self.cfg, self.q)

    def frames(self) -> list[Frame]:
        k, t = self.k, self.now
        out: list[tuple[str, dict[str, float]]] = []
        due = self._op_changed or k % PERIOD["OPERATOR_CMD"] == 0
        if due:
            out.append(("ESTOP", {"ESTOP_ACTIVE": float(self.estop)}))
            out.append(("OPERATOR_CMD", dict(self.op)))
            self._op_changed = False
        if k % PERIOD["INCLINOMETER"] == 0:
            out.append(("INCLINOMETER", {"PITCH": 0.0, "ROLL": 0.0, "SENSOR_OK": 1.0}))
        if k % PERIOD["ULTRASONIC"] == 0:
            out.append(("ULTRASONIC", {"RANGE": self.cfg.estimator.ground_clearance, "ECHO_OK": 1.0}))
        if k % PERIOD["PLANT_STATUS"] == 0:
            active = 0.0 if self.last is None else self.last.valve["ACTIVE"]
            out.append(("PLANT_STATUS", {"VALVES_ACTIVE": active, "WATCHDOG_TRIPPED": 0.0, "ESTOP_LATCHED": 0.0,
                                         "AUTH_FAULT": 0.0, "LOCKSTEP_TIMEOUT": 0.0, "REJECTED": 0.0,
                                         "OVERRUNS": 0.0}))  # fmt: skip
        p = self.ee + self.ee_offset
        zero = {"X": 0.0, "Y": 0.0, "Z": 0.0}
        out += [
            ("BENCH_EE_POS", {"X": p[0], "Y": p[1], "Z": p[2]}),
            ("BENCH_EE_VEL", {"VX": 0.0, "VY": 0.0, "VZ": 0.0}),
            ("BENCH_VEH_POS", zero),
            ("BENCH_VEH_ATT", {"ROLL": 0.0, "PITCH": 0.0, "YAW": 0.0}),
            ("BENCH_VEH_VEL", {"VX": 0.0, "VY": 0.0, "VZ": 0.0}),
            ("BENCH_VEH_RATE", {"WX": 0.0, "WY": 0.0, "WZ": 0.0}),
            ("JOINT_ENCODERS", {"Q1": self.q[0], "Q2": self.q[1], "Q3": self.q[2]}),
        ]
        silent = set(self.silent)
        if "BENCH" in silent:
            silent |= set(BENCH)
        return [Frame(n, {a: float(b) for a, b in v.items()}, t) for n, v in out if n not in silent]

    def step(self, rejections: Iterable[Rejection] = (), drop: Iterable[str] = ()) -> CycleOutput:
        frames = [f for f in self.frames() if f.name not in set(drop)]
        self.last = self.core.step(frames, self.now, list(rejections))
        self.k += 1
        return self.last

    def run(self, seconds: float) -> CycleOutput:
        out = self.last
        for _ in range(max(1, round(seconds / self.dt))):
            out = self.step()
        assert out is not None
        return out

    def enable(self, settle: float = 0.05) -> CycleOutput:
        """Operator: ENABLE low, then high (a rising edge), then `settle` seconds."""
        self.operator(ENABLE=0)
        self.run(0.03)
        self.operator(ENABLE=1)
        return self.run(settle)


def neutral(out: CycleOutput) -> bool:
    v = out.valve
    return v["ACTIVE"] == 0.0 and v["VALVE_J1"] == 0.0 and v["VALVE_J2"] == 0.0 and v["VALVE_J3"] == 0.0
