"""A bench scenario (TOML): what to run, on which bus and clock, what goes wrong, and how it is judged.

    name = "jt-ideal"
    duration = 6.0                      # s of plant time
    clock = "lockstep"                  # or "realtime"
    bus = "udp_multicast:239.74.163.2"  # or "socketcan:vcan0"
    [enable]   at = 0.5, law = "JT", sensing = "IDEAL"
    [move]     id = 1, at = 1.5         # a move of the controller's [[moves]] table
    [plant]    ...                      # any hil-plant setting (hil.config.plant.PlantConfig)
    [controller] ...                    # any hil-controller setting (hil.config.controller.ControllerConfig)
    [[faults]] kind = "dropout", target = "inclinometer", start = 2.0, duration = 0.5
    [[events]] kind = "kill_controller", t = 2.0   # or restart_controller, kill_plant (hil.bench.events)
    [expect]   max_error_mm = 20, steady_state_mm = 10, settling_s = 0.4

The plant and controller sections are validated with their programs' own schemas, so a wrong key in either is
reported with its full path.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from hil.config.base import ConfigModel
from hil.config.common import DEFAULT_BUS
from hil.config.controller import ControllerConfig, Law, Sensing
from hil.config.plant import FaultConfig, PlantConfig
from hil.config.types import NonNeg, Pos


class EnableConfig(ConfigModel):
    at: NonNeg = 0.5  # s: the operator enables (after the estimator has had time to converge)
    law: Law = "JT"
    sensing: Sensing = "IDEAL"


class MoveCommand(ConfigModel):
    id: Annotated[int, Field(ge=1, le=15)] = 1
    at: NonNeg = 1.5  # s


Limit = Pos | Literal[False]


class ExpectConfig(ConfigModel):
    """Spec limits the run is judged by (the seed paper's by default); `false` leaves a metric unjudged.

    `max_error_mm_min` states that the error must be at least that large (the PD baseline must fail)."""

    max_error_mm: Limit = 20.0
    steady_state_mm: Limit = 10.0
    settling_s: Limit = 0.4
    max_error_mm_min: Limit = False
    final_state: Literal["READY", "ENABLED", "FAULT", "ESTOP"] | None = "ENABLED"
    max_rejected: Annotated[int, Field(ge=0)] | Literal[False] = 0  # frames the controller rejected
    band_mm: Pos = 0.5  # settling band around the steady state
    # fault scenarios (judged by hil.bench.events.judge_outcome): time of the fault (default: the earliest
    # [[faults]] start or [[events]] t), how soon the plant's valves must be neutral after it and whether
    # they must stay so, controller fault flags (controller.safety.Fault names) that must have latched, and
    # states a restarted controller must never report
    fault_at: NonNeg | None = None
    valves_neutral_within_ms: Pos | None = None
    valves_stay_neutral: bool = True
    faults_latched: tuple[str, ...] = ()
    restarted_never: tuple[Literal["READY", "ENABLED", "FAULT", "ESTOP"], ...] = ()

    @field_validator("final_state", mode="before")
    @classmethod
    def _no_final_state(cls, v: object) -> object:
        """`final_state = false` leaves it unjudged (a killed controller has no final state)."""
        return None if v is False else v


class EventConfig(ConfigModel):
    """A process event of the bench at plant time `t`: SIGKILL the controller, SIGKILL it and start a new
    one (after `down` s of wall time), or SIGKILL the emulator."""

    kind: Literal["kill_controller", "restart_controller", "kill_plant"]
    t: NonNeg
    down: NonNeg = 0.0


class ScenarioConfig(ConfigModel):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    duration: Annotated[float, Field(gt=0.0, le=3600.0)] = 6.0
    clock: Literal["lockstep", "realtime"] = "lockstep"
    bus: str = DEFAULT_BUS
    enable: EnableConfig = EnableConfig()
    move: MoveCommand | None = MoveCommand()
    plant: PlantConfig = PlantConfig()
    controller: ControllerConfig = ControllerConfig()
    faults: tuple[FaultConfig, ...] = ()
    events: tuple[EventConfig, ...] = ()
    expect: ExpectConfig = ExpectConfig()
    security: bool = True  # SecOC with a fresh key file for this run
    telemetry: bool = False  # the controller publishes on Zenoh during the run
    paper: dict[str, float] = Field(
        default_factory=dict
    )  # the paper's figures for this case, for the report (mm, s)

    @model_validator(mode="after")
    def _consistent(self) -> ScenarioConfig:
        if self.move is not None and self.move.id not in {m.id for m in self.controller.moves}:
            raise ValueError(f"[move] id {self.move.id} is not in the controller's moves")
        if self.move is not None and self.move.at < self.enable.at:
            raise ValueError(f"[move] at = {self.move.at} s is before [enable] at = {self.enable.at} s")
        wait, late = self.controller.telemetry.lockstep_wait_s, self.plant.clock.lockstep_timeout
        if self.clock == "lockstep" and self.telemetry and wait >= late:
            raise ValueError(f"[controller.telemetry] lockstep_wait_s = {wait} s must stay below the plant's "
                             f"[plant.clock] lockstep_timeout = {late} s: a controller waiting for its telemetry "
                             "would be taken for a lost one")  # fmt: skip
        return self

    def move_duration(self) -> float:
        assert self.move is not None
        return next(m.duration for m in self.controller.moves if m.id == self.move.id)

    def as_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")
