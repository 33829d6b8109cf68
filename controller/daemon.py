"""hil-controller: the controller daemon. It owns the bus, the clock, signals, real-time settings and
telemetry around the pure `ControllerCore`.

    hil-controller --config controller.toml [--bus socketcan:can0] [--clock lockstep] [--record out.npz]

Real time: one cycle per JOINT_ENCODERS frame; if encoders stop, a cycle still runs every 2 dt so the
safety layer sees the timeout and keeps commanding neutral valves. Lockstep (bench): one cycle per
BENCH_SYNC, at time STEP * dt; until the first one arrives a CTRL_STATUS goes out every `hello_period`.
The daemon starts READY (never ENABLED); SIGTERM or SIGINT -> a neutral VALVE_CMD, then a clean exit.
The cycle runs on the engine `[engine]` names (controller.engine: compiled by default, or the Python reference).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any, ClassVar, Protocol

import can

from controller.engine import RING_MAIL, RX_ENCODER, RX_SYNC, ControllerEngine, engine_from_security
from controller.goals import GoalInbox
from controller.record import CycleLog
from controller.safety import Fault, State
from hil import realtime
from hil.bus import BusSpecError, edge_name, open_bus
from hil.busguard import BusGuard
from hil.config.base import exit_on_config_error, load_toml
from hil.config.controller import ControllerConfig
from hil.contract import default_contract

log = logging.getLogger("hil-controller")
_ENABLED = State.ENABLED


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


def make_engine(cfg: ControllerConfig) -> ControllerEngine:
    if cfg.security.mode != "secoc":
        log.warning(
            "SECURITY OFF: valve and operator commands are not authenticated ([security] mode = 'off')"
        )
    return engine_from_security(cfg)


class TelemetrySink(Protocol):
    """What the loop needs of telemetry (hil.telemetry.link.TelemetryLink: the ring to the telemetry sidecar
    process, which the engine writes each cycle's record into, `offer_ring`; it never blocks)."""

    runtime: dict[str, Any]

    @property
    def pending(self) -> bool: ...
    def attach(self, engine: ControllerEngine) -> None: ...
    def service(self) -> None: ...
    def make_room(self) -> None: ...
    def close(self) -> None: ...


class Daemon:
    """The loop around one engine (controller.engine). A cycle: the command is computed and sent first, then
    the rest of the cycle runs (the measurement updates of the frames that came with it, the record, the
    status frame), then the telemetry hand-off and the bookkeeping."""

    def __init__(
        self,
        cfg: ControllerConfig,
        bus: can.BusABC,
        engine: ControllerEngine,
        telemetry: TelemetrySink | None = None,
        goals: GoalInbox | None = None,
    ) -> None:
        self.cfg = cfg
        self.engine = engine
        self.bus = bus
        self.telemetry = telemetry
        if telemetry is not None:
            telemetry.attach(engine)
        self.goals = goals  # operator requests from Zenoh, applied here between cycles, never from its thread
        self.running = True
        self.log = CycleLog() if cfg.daemon.record is not None else None
        self.cycles = 0
        self.gc = realtime.LoopGC()
        self._state = -1  # the last state and refusal logged: the journal shows every transition and why
        self._refused = ""
        self._channel = getattr(bus, "channel_info", None)
        self._realtime, self._dt = cfg.cycle.clock == "realtime", cfg.cycle.dt  # read every cycle
        self.guard = BusGuard(bus, "hil-controller")  # error frames, bus-off, failing sends -> BUS_FAULT
        self._sync_id = default_contract().info["BENCH_SYNC"].frame_id  # where a lockstep step's frames end
        # lockstep (virtual time): a full telemetry ring waits, bounded, for the sidecar; real time drops at once
        self._make_room = telemetry.make_room if telemetry is not None and not self._realtime else None

    def stop(self, *_: object) -> None:
        self.running = False

    def _send(self, frames: bytes) -> None:
        self.guard.send_records(
            frames
        )  # a refused frame is counted and logged there, and faults the next cycle

    def cycle(self, now: float) -> None:
        t0 = time.perf_counter()
        eng = self.engine
        goals = self.goals
        if goals is not None:
            goals.apply(eng, now)
        guard = self.guard
        guard.poll_state()
        eng.bus_fault = guard.fault
        send = guard.send_records  # a refused frame is counted and logged there, and faults the next cycle
        send(eng.command(now))  # the valve command goes out first ...
        status = eng.finish()  # ... then the rest of the cycle
        if goals is not None:
            goals.settle(eng)
        if status:
            send(status)
        dt = time.perf_counter() - t0
        state, refused = eng.state, eng.refused
        tel = self.telemetry
        if self._make_room is not None:
            self._make_room()
        if tel is not None and (eng.offer_ring() & RING_MAIL or tel.pending):  # the record into the ring
            tel.service()  # operator requests came, or verdicts go back
        if self._realtime and dt > self._dt:
            eng.overruns += 1
        if self.log is not None:
            self.log.append_raw(eng.record_raw(self.cycles & 0xFFFFFFFF), dt * 1e6, refused)
        self.cycles += 1
        if state != self._state or refused != self._refused:
            self._journal(state, refused, now)
        self.gc.after_cycle(now, state == _ENABLED)

    def _journal(self, state: State, refused: str, now: float) -> None:
        """One line per state change and per new refusal reason (rare: never in a steady cycle)."""
        if state != self._state:
            latched = self.engine.latched
            faults = f", faults {latched!r}" if latched else ""
            ps = self.engine.latest("PLANT_STATUS")
            if latched & Fault.PLANT_FAULT and ps is not None:  # which of the valve unit's flags
                flags = [k for k in ("WATCHDOG_TRIPPED", "ESTOP_LATCHED", "AUTH_FAULT") if ps.get(k)]
                faults += f" (valve unit: {', '.join(flags) or 'no flag now'})"
            log.info("state %s at t=%.3f s%s", State(state).name, now, faults)
        if refused and refused != self._refused:  # "enable refused: ..." or "move N (...) refused: ..."
            log.warning("%s", refused)
        self._state, self._refused = state, refused

    def run_realtime(self) -> None:
        """One cycle per accepted JOINT_ENCODERS frame, at once; a cycle every 2 dt if the encoders stop."""
        fallback = 2.0 * self.cfg.cycle.dt
        last = time.monotonic()
        receive = self.engine.receive
        while self.running:
            rec = self.guard.recv_record(max(0.0, last + fallback - time.monotonic()))
            now = time.monotonic()
            flags = receive(rec) if rec is not None else 0
            if flags & RX_ENCODER or now - last >= fallback:
                self.cycle(now)
                last = now

    def run_lockstep(self) -> None:
        """One cycle per accepted BENCH_SYNC, at time STEP * dt. A step's frames come in one call (the bus edge
        takes what has arrived up to BENCH_SYNC, hil.busguard.BusGuard.recv_records) and go to the engine in
        one call: the engine queues them until its cycle either way, and a batch never runs past a BENCH_SYNC."""
        synced = False
        hello = self.cfg.cycle.hello_period
        dt = self.cfg.cycle.dt
        next_hello = time.monotonic()
        recv, receive, sync_id = self.guard.recv_records, self.engine.receive, self._sync_id
        while self.running:
            # the hello goes out on its own clock until the first BENCH_SYNC: other nodes' frames (an
            # operator console's cyclic OPERATOR_CMD) must not keep it back by waking the receive
            if not synced and time.monotonic() >= next_hello:
                self._send(self.engine.hello())
                next_hello = time.monotonic() + hello
            # synced: a short wait, so that a SIGTERM (select resumes after the handler, PEP 475) ends the run
            # within 50 ms of the plant's last step rather than 0.5 s (a bench suite stops seven of them)
            wait = max(0.0, next_hello - time.monotonic()) if not synced else 0.05
            rec = recv(wait, sync_id)
            if rec is None:
                continue
            if receive(rec) & RX_SYNC:
                synced = True
                self.cycle(self.engine.sync_step * dt)

    def shutdown(self) -> None:
        """Leave the valves neutral and the bus closed."""
        if not self.guard.send_records(self.engine.neutral()):
            log.error("could not send the neutral valve command at exit (%s)", self.guard.reason())
        if self.guard.counts:
            log.warning("bus faults: %s", dict(self.guard.counts))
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
    engine = make_engine(cfg)
    from hil.preflight import check_controller, controller_warnings

    warnings = controller_warnings(cfg)  # allowed, but unwise: said at every start, and by --check
    if args.check:
        check_controller(cfg, args.config or "(defaults)")  # targets within reach, moves feasible (exit 2)
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
        print(f"{args.config or '(defaults)'}: valid; bus {cfg.daemon.bus}; security {cfg.security.mode}; "
              f"{len(cfg.moves)} moves feasible; engine {engine.name}")  # fmt: skip
        return 0
    for w in warnings:
        log.warning("%s", w)
    telemetry: Any = None
    goals: GoalInbox | None = None
    # Telemetry first: children inherit SCHED_FIFO and the CPU affinity of the thread that starts them, and
    # only the loop should have them (not the telemetry sidecar process, hil.telemetry.sidecar).
    if cfg.telemetry.enabled:
        from hil.telemetry.link import start_publisher

        goals = GoalInbox()
        telemetry = start_publisher(cfg, cfg.telemetry, goals=goals)
    rt = realtime.apply(cfg.daemon.realtime, log)
    try:
        bus = open_bus(cfg.daemon.bus, receive=engine.consumed, edge=cfg.daemon.bus_edge)
    except BusSpecError as exc:
        print(f"hil-controller: {exc}", file=sys.stderr)
        if telemetry is not None:
            telemetry.close()
        return 2
    d = Daemon(cfg, bus, engine, telemetry, goals)
    signal.signal(signal.SIGTERM, d.stop)
    signal.signal(signal.SIGINT, d.stop)
    d.gc.start()  # after every start-up allocation: frozen, and no automatic collection in the loop
    if telemetry is not None:
        telemetry.runtime = {"engine": engine.name, **rt, "gc": d.gc.report}
    log.info(
        "controller READY on %s via %s (%s clock, %s engine; %s, priority %d, CPUs %s, mlockall %s), law/sensing "
        "from the operator's enable", cfg.daemon.bus, edge_name(bus), cfg.cycle.clock, engine.name, rt["sched"]["policy"],
        rt["sched"]["priority"], rt["cpu_affinity"]["cpus"], "on" if rt["mlockall"]["applied"] else "off",
    )  # fmt: skip
    try:
        d.run_lockstep() if cfg.cycle.clock == "lockstep" else d.run_realtime()
    finally:
        d.gc.stop()
        d.shutdown()
        if telemetry is not None:
            telemetry.close()
        if d.log is not None and cfg.daemon.record is not None:
            d.log.save(cfg.daemon.record)
    log.info(
        "controller stopped after %d cycles (%d overruns, %d frames rejected)",
        d.cycles,
        engine.overruns,
        engine.rejected_total,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
