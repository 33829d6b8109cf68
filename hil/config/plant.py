"""Configuration of the plant emulator (hil-plant): physics, sensors, faults, clock, scripted operator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, get_args

from pydantic import Field, model_validator

from hil.config.base import ConfigModel
from hil.config.common import DEFAULT_BUS, BusEdge, RealtimeConfig, SecurityConfig, TelemetryConfig
from hil.config.types import NonNeg, Pos, RateHz, Seconds, Vec2, Vec3, Vec3NonNeg, Vec3Pos
from hil.model.model import ModelConfig

BenchFrame = Literal[
    "BENCH_EE_POS", "BENCH_EE_VEL", "BENCH_VEH_POS", "BENCH_VEH_ATT", "BENCH_VEH_VEL", "BENCH_VEH_RATE"
]
BENCH_FRAMES: tuple[str, ...] = get_args(BenchFrame)  # the truth frames, in the DBC's order


class SuspensionConfig(ConfigModel):
    """Per-corner stiffness and damping (all four corners identical, as in the paper)."""

    # mount points in the vehicle frame, m: front-left, front-right, rear-left, rear-right
    corners: tuple[Vec3, ...] = ((1.1, 0.75, 0.0), (1.1, -0.75, 0.0), (-1.1, 0.75, 0.0), (-1.1, -0.75, 0.0))
    # From `hil-plant modes --tune`: 1 Hz vertical, 2.5 Hz forward, 10 Hz sideward, zeta 0.55 at the start pose.
    stiffness: Vec3NonNeg = (31568.4, 374882.0, 7730.57)  # N/m per corner: forward, sideward, vertical
    damping: Vec3NonNeg = (1667.62, 6220.37, 1324.73)  # N s/m per corner


class HydraulicsConfig(ConfigModel):
    rated_torque: Vec3Pos = (1000.0, 3000.0, 1500.0)  # N m at +100 % (yaw, shoulder, elbow)
    lag: tuple[Annotated[float, Field(gt=0.0, le=1.0)], ...] = (0.005, 0.005, 0.005)  # s, time constants
    deadband: Annotated[float, Field(ge=0.0, le=20.0)] = 0.3  # percent of full command (spool overlap)
    friction: Vec3NonNeg = (30.0, 60.0, 40.0)  # N m s/rad, V of eq. 5
    lock_stiffness: Vec3Pos = (3.0e6, 6.0e6, 1.5e6)  # N m/rad, trapped-oil stiffness (~30 Hz arm mode)
    lock_damping: Vec3NonNeg = (6000.0, 12000.0, 3000.0)  # N m s/rad


class InitialPose(ConfigModel):
    """The arm's pose at t = 0: a point relative to the shoulder (solved by IK) or joint angles."""

    ee_from_shoulder: Vec3 | None = (0.8, 0.0, 0.4)  # m, vehicle frame
    q_m: Vec3 | None = None  # rad; used instead of ee_from_shoulder when given
    ik_seed: Vec3 = (0.0, 1.4, -2.2)  # rad, picks the branch (elbow up)

    @model_validator(mode="after")
    def _one(self) -> InitialPose:
        if self.ee_from_shoulder is None and self.q_m is None:
            raise ValueError("give ee_from_shoulder or q_m")
        return self


class EncoderConfig(ConfigModel):
    rate_hz: RateHz = 1000.0
    noise: NonNeg = 0.0  # rad, 1 sigma (quantisation to 17 bits happens in the frame itself)
    bias: Vec3 = (0.0, 0.0, 0.0)  # rad
    latency_steps: Annotated[int, Field(ge=0, le=1000)] = 0


class InclinometerConfig(ConfigModel):
    rate_hz: RateHz = 100.0
    noise: NonNeg = 1.745e-4  # rad, 1 sigma (0.01 deg)
    bias: Vec2 = (0.0, 0.0)  # rad (pitch, roll)
    cutoff_hz: Pos = 20.0  # internal first-order low-pass of the specific force
    position: Vec3 = (0.0, 0.0, 0.0)  # m, mounting point in the vehicle frame
    latency_steps: Annotated[int, Field(ge=0, le=1000)] = 0


class UltrasonicConfig(ConfigModel):
    rate_hz: RateHz = 50.0
    noise: NonNeg = 0.001  # m, 1 sigma
    bias: float = 0.0  # m
    position: Vec3 = (0.0, 0.0, 0.0)  # m, mounting point in the vehicle frame
    ground_clearance: Annotated[float, Field(gt=0.05, lt=5.0)] = 0.5  # m, sensor height at the reference
    latency_steps: Annotated[int, Field(ge=0, le=1000)] = 20  # one 50 Hz sample


class SensorsConfig(ConfigModel):
    seed: int = 1  # seeds every noise source: the same seed gives the same run
    encoders: EncoderConfig = EncoderConfig()
    inclinometer: InclinometerConfig = InclinometerConfig()
    ultrasonic: UltrasonicConfig = UltrasonicConfig()
    # the BENCH-ONLY ground-truth frames: True all six, False none, or a list of them. Only IDEAL and
    # LIMITED_TRUTH sensing read any; `hil bench` sends what its scenario's sensing modes read unless the
    # scenario sets this (they are most of a step's frames, and every frame costs each process on the bus).
    bench_frames: bool | tuple[BenchFrame, ...] = True

    def bench_selection(self) -> tuple[str, ...]:
        """The bench frames to send, in the DBC's order."""
        if isinstance(self.bench_frames, bool):
            return BENCH_FRAMES if self.bench_frames else ()
        return tuple(n for n in BENCH_FRAMES if n in self.bench_frames)


FaultKind = Literal["dropout", "stuck", "bias_step", "noise_burst", "corrupt", "silence"]
FaultTarget = Literal["encoders", "inclinometer", "ultrasonic", "bench", "plant_status", "bus"]


class FaultConfig(ConfigModel):
    """One injected fault: `kind` on `target` from `start` for `duration` seconds of plant time."""

    kind: FaultKind
    target: FaultTarget
    start: NonNeg  # s
    duration: Pos  # s
    magnitude: float = 0.0  # bias_step: offset (rad or m); noise_burst: sigma factor; corrupt: probability

    @model_validator(mode="after")
    def _consistent(self) -> FaultConfig:
        if self.kind == "silence" and self.target != "bus":
            raise ValueError("silence applies to target 'bus'")
        if self.target == "bus" and self.kind not in ("silence", "corrupt"):
            raise ValueError(f"kind {self.kind!r} needs a sensor target, not 'bus'")
        if self.kind == "corrupt" and not 0.0 < self.magnitude <= 1.0:
            raise ValueError("corrupt needs magnitude = probability in (0, 1]")
        return self


class OperatorEvent(ConfigModel):
    """A change the scripted operator makes at time `t` (fields left out stay as they were)."""

    t: NonNeg
    enable: bool | None = None
    law: Literal["JOINT_PD", "JT"] | None = None
    sensing: Literal["IDEAL", "LIMITED", "LIMITED_TRUTH", "FIXED_BASE", "QUASI_STATIC"] | None = None
    move_id: Annotated[int, Field(ge=0, le=15)] | None = None
    estop: bool | None = None
    fault_reset: bool | None = None


class OperatorScript(ConfigModel):
    """The operator console emulated by the plant (restbus simulation), so lockstep runs are repeatable."""

    events: tuple[OperatorEvent, ...] = ()
    heartbeat: bool = True  # send OPERATOR_CMD and ESTOP at their DBC rate


class ClockConfig(ConfigModel):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    duration: Seconds | None = None  # s of plant time; None runs until SIGTERM
    start_timeout: Seconds = 120.0  # s of wall time to wait for the controller's first CTRL_STATUS (lockstep)
    lockstep_timeout: Seconds = 2.0  # s of wall time to wait for the controller's command in a step
    lockstep_absent_timeout: Seconds = 0.002  # s, after a timeout: how long later steps wait
    realtime: RealtimeConfig = RealtimeConfig()  # the real-time runner's SCHED_FIFO, affinity, mlockall


class WatchdogConfig(ConfigModel):
    timeout: Annotated[float, Field(gt=0.0, le=1.0)] = 0.020  # s without a valid VALVE_CMD -> neutral
    auth_fail_limit: Annotated[int, Field(ge=1, le=1000)] = 3  # failed MACs within auth_window -> AUTH_FAULT
    auth_window: Seconds = 1.0


class TruthConfig(ConfigModel):
    path: Path | None = None  # .npz of the ground truth, written at exit
    zenoh: bool = False  # also publish it on <prefix>/<vehicle>/plant/truth


class PlantConfig(ConfigModel):
    # the plant's cycle: the C++ extension (plant_emulator.compiled) or the Python reference (plant_emulator.core);
    # the same frames either way (tests/native/test_plant_engines.py)
    engine: Literal["compiled", "python"] = "compiled"
    bus: str = DEFAULT_BUS
    bus_edge: BusEdge = "compiled"  # udp_multicast through hil.udp_edge, or python-can's bus (the reference)
    model: ModelConfig = ModelConfig()
    suspension: SuspensionConfig = SuspensionConfig()
    hydraulics: HydraulicsConfig = HydraulicsConfig()
    dt: Annotated[float, Field(gt=0.0, le=0.01)] = 0.001  # s, integration and frame step
    lock_vehicle: bool = False  # the paper's "vehicle held stationary" case
    initial: InitialPose = InitialPose()
    sensors: SensorsConfig = SensorsConfig()
    faults: tuple[FaultConfig, ...] = ()
    operator: OperatorScript | None = None
    clock: ClockConfig = ClockConfig()
    watchdog: WatchdogConfig = WatchdogConfig()
    truth: TruthConfig = TruthConfig()
    security: SecurityConfig = SecurityConfig(mode="off")
    telemetry: TelemetryConfig = TelemetryConfig(enabled=False)
