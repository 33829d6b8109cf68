"""Configuration of the controller daemon (hil-controller): model, estimator, laws, limits, safety, moves.

The controller's model (masses, payload, suspension) is configured separately from the plant's, so model
errors are a matter of configuration (e.g. `[model] mass_scale = 0.9, payload_mass = 0`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from hil.config.base import ConfigModel
from hil.config.common import DEFAULT_BUS, BusEdge, RealtimeConfig, SecurityConfig, TelemetryConfig
from hil.config.plant import SuspensionConfig
from hil.config.types import NonNeg, Pos, Vec3, Vec3NonNeg, Vec3Pos
from hil.model.model import ModelConfig

Law = Literal["JOINT_PD", "JT"]
Sensing = Literal["IDEAL", "LIMITED", "LIMITED_TRUTH", "FIXED_BASE", "QUASI_STATIC"]


class CycleConfig(ConfigModel):
    """What starts a control cycle and how stale an input may get."""

    clock: Literal["realtime", "lockstep"] = "realtime"  # lockstep: one cycle per BENCH_SYNC, t = STEP * dt
    dt: Annotated[float, Field(gt=0.0, le=0.01)] = 0.001  # s, nominal cycle (the encoder frame period)
    timeout_factor: Annotated[float, Field(ge=1.5, le=100.0)] = 3.0  # input timeout = factor x DBC cycle time
    hello_period: Pos = 0.1  # s (wall), lockstep: CTRL_STATUS until the first BENCH_SYNC arrives
    max_rejected_per_s: Annotated[float, Field(gt=0.0)] = 50.0  # rejected frames per second -> BAD_FRAMES


class EstimatorConfig(ConfigModel):
    """Kalman filter of the vehicle motion (controller.estimator): its model and its noise."""

    suspension: SuspensionConfig = SuspensionConfig()  # the controller's belief about the suspension
    inclinometer_position: Vec3 = (0.0, 0.0, 0.0)  # m, vehicle frame
    inclinometer_cutoff_hz: Pos = 20.0  # the sensor's internal first-order filter (datasheet)
    ultrasonic_position: Vec3 = (0.0, 0.0, 0.0)  # m, vehicle frame
    ground_clearance: Annotated[float, Field(gt=0.05, lt=5.0)] = 0.5  # m, ultrasonic range at the reference
    ultrasonic_latency: NonNeg = 0.020  # s, compensated by evaluating the innovation against past estimates
    sigma_inclinometer: Pos = 3.0e-4  # rad, measurement noise (sensor noise + unmodelled filter lag)
    # m: not the sensor's 1 mm but the heave estimate's bandwidth: the ultrasonic is the only heave sensor, and
    # what the filter passes of its noise the arm follows (issue 15: 3 mm; docs/controller.md, the sweep)
    sigma_ultrasonic: Pos = 3.0e-3
    sigma_accel: tuple[Pos, Pos, Pos, Pos, Pos, Pos] = (0.01, 0.01, 0.01, 0.01, 0.01, 0.01)  # m/s2, rad/s2
    sigma_disturbance: Pos = 2.0  # N (or N m) per sqrt(s): random walk of the unmodelled static loads
    mass_uncertainty: Annotated[float, Field(ge=0.0, le=2.0)] = (
        0.3  # relative, 1 sigma: prior of each link's mass-scale error (controller.estimator MASS)
    )
    sigma_ee_force: Pos = 1.0  # N per sqrt(s): random walk of the payload's weight (a payload may change)
    # the arm's reaction on the vehicle is known to within reaction_uncertainty x its inertial part (relative)
    # plus payload_uncertainty (kg) x the end-effector's acceleration: process noise correlated over
    # reaction_correlation s (controller.estimator, VehicleModel.reaction_sigma); payload_uncertainty is also
    # the prior (1 sigma, kg) of the payload state
    reaction_uncertainty: NonNeg = 0.3
    payload_uncertainty: NonNeg = 25.0
    reaction_correlation: NonNeg = 0.003  # s (0.01 cost 1.4 mm on test_preflight.py's 0.6 s move)
    # N m: the observer's torque discrepancy at rest (measured 3-18 N m on the reference system); while the arm
    # accelerates its inertial torque's uncertainty is added (VehicleModel.inertial_torque_sigma). 10 with the
    # 3 mm ultrasonic: the model-error sweep's 99.75 % (20: 95.75 %), at a cost to case 7c's steady-state margin
    sigma_joint_torque: Pos = 10.0
    arm_force_period: Pos = 0.01  # s between fusions of the torque discrepancy
    enable_after: Pos = 0.3  # s of both sensors fused without a gap before the filter may carry an enable
    gate_probability: Annotated[float, Field(gt=0.5, lt=1.0)] = 0.9999  # Mahalanobis gate (chi-square)
    gate_reset_after: Annotated[int, Field(ge=1, le=1000)] = 5  # gated frames in a row -> widen and accept
    degraded_after: Pos = 0.2  # s without an expected measurement -> degraded
    fault_after: Pos = 1.0  # s without an expected measurement -> fault
    # consistency monitor (controller.consistency): the inclinometer's NIS summed over a window of frames
    # against chi2.ppf(probability, 2 x window); beyond it for `consistency_persist` s, or a tilt sigma beyond
    # `max_tilt_sigma`, the filter has diverged: LIMITED sensing degrades to `degrade_to`, the arm holds
    # (a burst of inflated innovations shorter than persist - window, 0.4 s, never trips it: the fault table's
    # 0.3 s sensor faults, which the gate rides out within the spec, do not stop the move)
    consistency_window: Annotated[int, Field(ge=5, le=1000)] = 20  # inclinometer frames (0.2 s at 100 Hz)
    consistency_probability: Annotated[float, Field(gt=0.5, lt=1.0)] = 0.999999
    consistency_persist: Pos = 0.6  # s beyond the bound
    max_tilt_sigma: Pos = 0.02  # rad
    # FIXED_BASE: the arm held relative to the vehicle, nothing estimated; QUASI_STATIC (the paper's second
    # alternative) differentiates a solve of cond(K) ~1e5 for its rates: the two engines agree to 1e-8 % there
    degrade_to: Literal["QUASI_STATIC", "FIXED_BASE"] = "FIXED_BASE"


class JointPDConfig(ConfigModel):
    """The paper's baseline: joint PD on the fixed-base inverse kinematics of the line."""

    bandwidth_hz: Annotated[float, Field(ge=0.5, le=30.0)] = 10.0  # natural frequency of the dominant poles
    zeta: Annotated[float, Field(ge=0.3, le=3.0)] = 1.0
    gravity_compensation: bool = False  # fixed-base gravity torques added when true
    valve_lag_in_design: bool = False  # place the poles with the valve lag in the joint model (softer gains)


class JTConfig(ConfigModel):
    """Extended Jacobian-transpose law, eq. 8-9 (translational task: three joints, three coordinates)."""

    kp: Vec3Pos = (1.0e5, 1.0e5, 1.0e5)  # N/m, K_p of eq. 9 (inertial axes)
    kd: Vec3NonNeg = (3.0e3, 3.0e3, 3.0e3)  # N s/m, K_d of eq. 9
    gravity_compensation: bool = True  # the G(v, q_m) term of eq. 8
    # G with the estimator's learnt mass error and end-effector force (controller.mass_model); false: the
    # paper's law, the model's G
    mass_compensation: bool = True


class ActuatorModelConfig(ConfigModel):
    """The controller's model of the valves: torque -> percent through the inverse static gain."""

    rated_torque: Vec3Pos = (1000.0, 3000.0, 1500.0)  # N m at 100 %
    lag: Vec3Pos = (0.005, 0.005, 0.005)  # s, used by the PD gain design
    viscous_friction: Vec3NonNeg = (30.0, 60.0, 40.0)  # N m s/rad, V of eq. 5 (PD gain design)
    # joint observer: how fast the encoder corrects the torque model; its reaction to one encoder count through
    # K_d must stay below K_p's own (docs/controller.md, "Joint observer bandwidth"): 40 Hz made the hold chatter
    observer_bandwidth_hz: Pos = 10.0


class LimitsConfig(ConfigModel):
    cmd_max: tuple[Annotated[float, Field(gt=0.0, le=100.0)], ...] = (100.0, 100.0, 100.0)  # percent
    cmd_rate_max: Pos = 10000.0  # percent per second per valve
    saturation_fault_after: Pos = 0.25  # s of continuous clamping -> CMD_SATURATED
    max_tracking_error: Pos = 0.15  # m between desired and (estimated) end-effector -> TRACKING_ERROR
    joint_margin: NonNeg = 0.02  # rad inside the model's joint limits -> JOINT_LIMIT
    # share of each limit (joint rate, valve torque, tracking error) a move's fixed-base demand must leave
    # free, for what the static bound leaves out: the vehicle's motion, the valve lag, model errors
    feasibility_headroom: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.2


class MoveConfig(ConfigModel):
    """A named straight-line move of the end-effector, rest to rest (trajectory.Move)."""

    id: Annotated[int, Field(ge=1, le=15)]
    name: str
    target: Vec3  # m, relative to the shoulder joint, vehicle frame at its reference pose
    duration: Annotated[float, Field(gt=0.05, le=600.0)] = 2.0  # s
    profile: Literal["one_minus_cos", "half_sine"] = "one_minus_cos"  # velocity profile


class SafetyConfig(ConfigModel):
    operator_heartbeat: bool = True  # an ENABLED controller faults when OPERATOR_CMD stops
    plant_status_required: bool = True  # an ENABLED controller faults when PLANT_STATUS stops


class DaemonConfig(ConfigModel):
    bus: str = DEFAULT_BUS
    # a udp_multicast bus through the compiled edge (hil.udp_edge: python-can's datagrams, a step's frames in
    # one system call) or python-can's own bus (the reference); every other bus kind is python-can's
    bus_edge: BusEdge = "compiled"
    realtime: RealtimeConfig = RealtimeConfig()
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    record: Path | None = None  # .npz of every cycle (inputs, estimate, commands), written at exit


class ControllerConfig(ConfigModel):
    # which implementation runs the cycle (controller.engine): the compiled one (native/controller, the default)
    # or the Python reference (controller.core with filterpy), held equal by tests/native/test_controller_native.py
    engine: Literal["compiled", "python"] = "compiled"
    daemon: DaemonConfig = DaemonConfig()
    model: ModelConfig = ModelConfig()
    cycle: CycleConfig = CycleConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    pd: JointPDConfig = JointPDConfig()
    jt: JTConfig = JTConfig()
    actuators: ActuatorModelConfig = ActuatorModelConfig()
    limits: LimitsConfig = LimitsConfig()
    moves: tuple[MoveConfig, ...] = (
        MoveConfig(id=1, name="paper", target=(1.6, 0.0, -0.2), duration=2.0, profile="one_minus_cos"),
        MoveConfig(id=2, name="paper-return", target=(0.8, 0.0, 0.4), duration=2.0, profile="one_minus_cos"),
        MoveConfig(id=3, name="aggressive", target=(1.7, 0.0, -0.5), duration=2.0, profile="half_sine"),
    )
    safety: SafetyConfig = SafetyConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    security: SecurityConfig = SecurityConfig(mode="off")

    @model_validator(mode="after")
    def _unique_moves(self) -> ControllerConfig:
        ids = [m.id for m in self.moves]
        if len(ids) != len(set(ids)):
            raise ValueError(f"move ids must be unique, got {ids}")
        return self
