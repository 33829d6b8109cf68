"""hil-controller: the controller daemon. It owns the bus, the clock, signals, real-time settings and
telemetry around the pure `ControllerCore`.

    hil-controller --config controller.toml [--bus socketcan:can0] [--clock lockstep] [--record out.npz]

Real time: one cycle per JOINT_ENCODERS frame; if encoders stop, a cycle still runs every 2 dt so the
safety layer sees the timeout and keeps commanding neutral valves. Lockstep (bench): one cycle per
BENCH_SYNC, at time STEP * dt; until the first one arrives a CTRL_STATUS goes out every `hello_period`.
The daemon starts READY (never ENABLED); SIGTERM or SIGINT -> a neutral VALVE_CMD, then a clean exit.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import ClassVar, Protocol

import can

from controller import realtime
from controller.core import ControllerCore, CycleOutput, CycleRecord
from controller.goals import GoalInbox
from controller.record import CycleLog
from controller.safety import Fault, State
from hil.bus import BusSpecError, open_bus
from hil.codec import Codec, Frame, Rejection, codec_from_security
from hil.config.base import exit_on_config_error, load_toml
from hil.config.controller import ControllerConfig

log = logging.getLogger("hil-controller")
NEUTRAL = {"ACTIVE": 0.0, "VALVE_J1": 0.0, "VALVE_J2": 0.0, "VALVE_J3": 0.0}


class JournalFormatter(logging.Formatter):
    """Under systemd (JOURNAL_STREAM set) prefix the syslog priority and leave timestamps to the journal."""

    PRIO: ClassVar[dict[int, int]] = {
        logging.DEBUG: 7,
        logging.INFO: 6,
        logging.WARNING: 4,
        logging.ERROR: 3,
        logging.CRITICAL: 2,
    }

    def format(self, record: logging.LogRecord) -> str:
        return f"<{self.PRIO.get(record.levelno, 6)}>{record.name}: {record.getMessage()}"


def setup_logging(level: str) -> None:
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(JournalFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    logging.basicConfig(level=level, handlers=[handler], force=True)


def make_codec(cfg: ControllerConfig) -> Codec:
    if cfg.security.mode != "secoc":
        log.warning(
            "SECURITY OFF: valve and operator commands are not authenticated ([security] mode = 'off')"
        )
    return codec_from_security(cfg.security, "CTRL", "controller_freshness.json")


class TelemetrySink(Protocol):
    """What the loop needs of telemetry (hil.telemetry.publisher.Telemetry): a hand-off that never blocks."""

    def begin_cycle(self) -> None: ...
    def offer(self, record: CycleRecord) -> None: ...
    def close(self) -> None: ...


class Daemon:
    def __init__(
        self,
        cfg: ControllerConfig,
        bus: can.BusABC,
        codec: Codec,
        telemetry: TelemetrySink | None = None,
        goals: GoalInbox | None = None,
    ) -> None:
        self.cfg = cfg
        self.core = ControllerCore(cfg)
        self.bus = bus
        self.codec = codec
        self.telemetry = telemetry
        self.goals = goals  # operator requests from Zenoh, applied here between cycles, never from its thread
        self.running = True
        self.frames: list[Frame] = []
        self.rejections: list[Rejection] = []
        self.log = CycleLog() if cfg.daemon.record is not None else None
        self.cycles = 0
        self._state = -1  # the last state and refusal logged: the journal shows every transition and why
        self._refused = ""

    def stop(self, *_: object) -> None:
        self.running = False

    def _take(self, msg: can.Message) -> Frame | None:
        item = self.codec.decode(msg)
        if isinstance(item, Frame):
            self.frames.append(item)
            return item
        self.rejections.append(item)
        return None

    def cycle(self, now: float) -> CycleOutput:
        t0 = time.perf_counter()
        if self.telemetry is not None:
            self.telemetry.begin_cycle()  # the publisher waits until offer: no GIL contention meanwhile
        if self.goals is not None:
            self.goals.apply(self.core, now)
        out = self.core.step(self.frames, now, self.rejections)
        if self.goals is not None:
            self.goals.settle(out.record)
        self.frames, self.rejections = [], []
        self.bus.send(self.codec.encode("VALVE_CMD", out.valve))
        if out.status is not None:
            self.bus.send(self.codec.encode("CTRL_STATUS", out.status))
        if self.telemetry is not None:
            self.telemetry.offer(out.record)  # inside the timed cycle: its cost is the loop's cost
        dt = time.perf_counter() - t0
        if self.cfg.cycle.clock == "realtime" and dt > self.cfg.cycle.dt:
            self.core.overruns += 1
        if self.log is not None:
            self.log.append(out.record, dt * 1e6)
        self.cycles += 1
        rec = out.record
        if rec.state != self._state or rec.refused != self._refused:
            self._journal(rec, now)
        return out

    def _journal(self, rec: CycleRecord, now: float) -> None:
        """One line per state change and per new refusal reason (rare: never in a steady cycle)."""
        if rec.state != self._state:
            faults = f", faults {Fault(rec.faults)!r}" if rec.faults else ""
            ps = self.core.latest.get("PLANT_STATUS")
            if rec.faults & Fault.PLANT_FAULT and ps is not None:  # which of the valve unit's flags
                flags = [k for k in ("WATCHDOG_TRIPPED", "ESTOP_LATCHED", "AUTH_FAULT") if ps.get(k)]
                faults += f" (valve unit: {', '.join(flags) or 'no flag now'})"
            log.info("state %s at t=%.3f s%s", State(rec.state).name, now, faults)
        if (
            rec.refused and rec.refused != self._refused
        ):  # "enable refused: ..." or "move N (...) refused: ..."
            log.warning("%s", rec.refused)
        self._state, self._refused = rec.state, rec.refused

    def run_realtime(self) -> None:
        fallback = 2.0 * self.cfg.cycle.dt
        last = time.monotonic()
        while self.running:
            msg = self.bus.recv(timeout=max(0.0, last + fallback - time.monotonic()))
            now = time.monotonic()
            f = self._take(msg) if msg is not None else None
            if (f is not None and f.name == "JOINT_ENCODERS") or now - last >= fallback:
                self.cycle(now)
                last = now

    def run_lockstep(self) -> None:
        synced = False
        hello = self.cfg.cycle.hello_period
        while self.running:
            msg = self.bus.recv(timeout=hello if not synced else 0.5)
            if msg is None:
                if not synced:
                    self.bus.send(self.codec.encode("CTRL_STATUS", self.core.status()))
                continue
            f = self._take(msg)
            if f is not None and f.name == "BENCH_SYNC":
                synced = True
                self.cycle(f.values["STEP"] * self.cfg.cycle.dt)

    def shutdown(self) -> None:
        """Leave the valves neutral and the bus closed."""
        try:
            self.bus.send(self.codec.encode("VALVE_CMD", NEUTRAL))
        except can.CanError as exc:
            log.error("could not send the neutral valve command at exit: %s", exc)
        self.bus.shutdown()


def apply_overrides(cfg: ControllerConfig, args: argparse.Namespace) -> ControllerConfig:
    data = cfg.model_dump()
    if args.bus:
        data["daemon"]["bus"] = args.bus
    if args.clock:
        data["cycle"]["clock"] = args.clock
    if args.record:
        data["daemon"]["record"] = args.record
    return ControllerConfig.model_validate(data)


@exit_on_config_error
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="hil-controller", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--config", help="controller TOML (default: the reference system, security off)")
    p.add_argument("--bus", help="bus spec, e.g. socketcan:can0 (overrides [daemon] bus)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), help="overrides [cycle] clock")
    p.add_argument("--record", help="write every cycle to this .npz at exit")
    p.add_argument("--check", action="store_true", help="validate the configuration and the keys, then exit")
    args = p.parse_args(argv)
    cfg = apply_overrides(
        load_toml(ControllerConfig, args.config) if args.config else ControllerConfig(), args
    )
    setup_logging(cfg.daemon.log_level)
    codec = make_codec(cfg)
    if args.check:
        from hil.preflight import check_controller  # targets within reach, moves feasible (exit 2)

        check_controller(cfg, args.config or "(defaults)")
        print(f"{args.config or '(defaults)'}: valid; bus {cfg.daemon.bus}; security {cfg.security.mode}; "
              f"{len(cfg.moves)} moves feasible")  # fmt: skip
        return 0
    telemetry: TelemetrySink | None = None
    goals: GoalInbox | None = None
    # Telemetry first: threads inherit SCHED_FIFO and the CPU affinity of the thread that creates them, and
    # only the loop should have them (not the publisher thread, not Zenoh's runtime).
    if cfg.telemetry.enabled:
        from hil.telemetry.publisher import start_publisher

        goals = GoalInbox()
        telemetry = start_publisher(cfg, cfg.telemetry, goals=goals)
    realtime.apply(cfg.daemon.realtime)
    try:
        bus = open_bus(cfg.daemon.bus, receive=codec.consumed)
    except BusSpecError as exc:
        print(f"hil-controller: {exc}", file=sys.stderr)
        if telemetry is not None:
            telemetry.close()
        return 2
    d = Daemon(cfg, bus, codec, telemetry, goals)
    signal.signal(signal.SIGTERM, d.stop)
    signal.signal(signal.SIGINT, d.stop)
    log.info(
        "controller READY on %s (%s clock), law/sensing from the operator's enable",
        cfg.daemon.bus,
        cfg.cycle.clock,
    )
    try:
        d.run_lockstep() if cfg.cycle.clock == "lockstep" else d.run_realtime()
    finally:
        d.shutdown()
        if telemetry is not None:
            telemetry.close()
        if d.log is not None and cfg.daemon.record is not None:
            d.log.save(cfg.daemon.record)
    log.info(
        "controller stopped after %d cycles (%d overruns, %d frames rejected)",
        d.cycles,
        d.core.overruns,
        d.core.rejected_total,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
