"""Configuration sections both programs have: security (SecOC keys) and Zenoh telemetry."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from hil.config.base import ConfigModel
from hil.config.types import RateHz

DEFAULT_BUS = "udp_multicast:239.74.163.2"
# how a udp_multicast bus is opened (hil.bus.open_bus): the compiled edge (hil.udp_edge) or python-can's own
BusEdge = Literal["compiled", "python"]


class RealtimeConfig(ConfigModel):
    """A loop process's real-time settings (hil.realtime.apply); each needs a privilege (CAP_SYS_NICE,
    LimitMEMLOCK=) and is reported, not fatal, when the system refuses it."""

    sched_fifo_priority: Annotated[int, Field(ge=1, le=99)] | None = None
    cpu_affinity: tuple[Annotated[int, Field(ge=0)], ...] | None = None
    mlockall: bool = False


class SecurityConfig(ConfigModel):
    """SecOC authentication of VALVE_CMD and OPERATOR_CMD (see hil.secoc)."""

    mode: Literal["secoc", "off"] = "secoc"  # "off" only for bench experiments; the daemon warns loudly
    key_file: Path | None = None  # TOML [keys]; must not be accessible by group or others
    state_dir: Path | None = None  # where freshness trip counters persist; None keeps them in memory

    @model_validator(mode="after")
    def _needs_keys(self) -> SecurityConfig:
        if self.mode == "secoc" and self.key_file is None:
            raise ValueError("mode 'secoc' needs key_file (generate one with 'hil keys generate FILE')")
        return self


class ZenohConfig(ConfigModel):
    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ()  # e.g. ("tcp/192.0.2.10:7447",) for a zenohd router
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False  # off by default: loopback peers find each other by `listen`/`connect`
    config_file: Path | None = None  # a full zenoh JSON5 config (access control etc.); overrides the above


class SidecarConfig(ConfigModel):
    """How the controller daemon runs its telemetry sidecar (hil.telemetry.sidecar, hil.realtime.background):
    below the loop, so that on a shared core it takes only the time the loop leaves (docs/telemetry.md)."""

    # SCHED_BATCH: a woken sidecar (or Zenoh) thread never preempts the running loop; SCHED_IDLE: it runs only
    # on a CPU nothing else wants; "other": as the daemon's process
    policy: Literal["other", "batch", "idle"] = "batch"
    nice: Annotated[int, Field(ge=0, le=19)] = 10  # added to the daemon's niceness (other and batch)
    cpu_affinity: tuple[Annotated[int, Field(ge=0)], ...] | None = None  # None: the daemon's CPUs
    poll_ms: Annotated[float, Field(ge=0.5, le=100.0)] = 5.0  # ms between looks at the ring while cycling


class TelemetryConfig(ConfigModel):
    enabled: bool = True
    prefix: str = "mobman"
    vehicle: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")] = "v0"
    json_rate_hz: RateHz = 50.0  # decimated, human-readable samples
    binary: bool = True  # compact samples at the full loop rate
    queue: Annotated[int, Field(ge=1, le=100000)] = 256  # bounded hand-off from the loop; full -> dropped
    # lockstep only (virtual time, no deadline): how long a cycle may wait for the sidecar to free a slot of a
    # full ring, so that a bench recording holds every cycle; 0: drop at once, as in real time. Below the
    # plant's [clock] lockstep_timeout (2 s), so a waiting controller is never taken for a lost one.
    lockstep_wait_s: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    # s of samples each publisher keeps (per key, at its rate) for late joiners and lost-sample recovery
    # (zenoh.ext cache; hil.telemetry.reliable); 0: no cache, misses are still detected and counted
    history_s: Annotated[float, Field(ge=0.0, le=60.0)] = 2.0
    zenoh: ZenohConfig = ZenohConfig()
    # the controller daemon's sidecar (the plant publishes its truth in-process)
    sidecar: SidecarConfig = SidecarConfig()
