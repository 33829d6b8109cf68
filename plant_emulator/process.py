"""hil-plant: the plant emulator as a process on the CAN bus, in lockstep or in real time.

    hil-plant run --config plant.toml [--bus socketcan:vcan0] [--clock lockstep|realtime] [--truth out.npz]
    hil-plant modes [--config plant.toml] [--tune]

Lockstep: the emulator is the time master. It waits for the controller's first CTRL_STATUS, then at each
step sends the frames due (BENCH_SYNC last), waits for one valid VALVE_CMD (timeout -> the step goes on
without it and PLANT_STATUS.LOCKSTEP_TIMEOUT is set) and integrates. Same scenario, same result.
Real time: 1 kHz on the monotonic clock; commands apply as they arrive; overruns are counted.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil import realtime
from hil.bus import BusSpecError, edge_name, open_bus
from hil.busguard import BusGuard
from hil.config.base import exit_on_config_error, load_toml
from hil.config.plant import PlantConfig
from hil.contract import default_contract
from plant_emulator.engine import (
    CONSUMES,
    CTRL_STATUS_BIT,
    PLANT_NODES,
    VALVE_CMD_BIT,
    PlantEngine,
    make_engine,
)

log = logging.getLogger("hil-plant")
__all__ = ["CONSUMES", "PLANT_NODES", "Runner", "main"]
EXIT_NO_CONTROLLER = 3
VALVE_CMD_ID = default_contract().info["VALVE_CMD"].frame_id  # the frame a lockstep step waits for
MAX_CATCHUP_S = 0.050  # s of lag the real-time runner makes up by stepping back to back


class Runner:
    """Owns the bus and the clock around a plant engine (plant_emulator.engine: compiled or the reference)."""

    def __init__(self, cfg: PlantConfig, bus: can.BusABC, engine: PlantEngine) -> None:
        self.cfg = cfg
        self.engine = engine
        self.bus = BusGuard(bus, "hil-plant")  # a failing send or an error frame is counted, never raised
        self.running = True
        self.sent = 0
        self.truth_pub: Any = None  # hil.telemetry.truth.TruthPublisher when [truth] zenoh = true (bench)

    def stop(self, *_: object) -> None:
        self.running = False

    def _send(self) -> None:
        self.sent += self.bus.send_records(self.engine.sample(self.cfg.clock.mode == "lockstep"))

    def _handle(self, rec: bytes) -> int:
        """The bits (plant_emulator.engine) of the messages this frame (a hil.frames record) delivered, valid:
        0 or one bit."""
        return self.engine.receive(rec)

    def _done(self) -> bool:
        d = self.cfg.clock.duration
        return not self.running or (d is not None and self.engine.t >= d - 1e-9)

    def _truth_connected(self) -> None:
        """The truth publisher's session reaches the daemon's before the first step (hil.telemetry.truth)."""
        if self.truth_pub is not None and not self.truth_pub.wait_connected():
            log.warning("plant/truth: no Zenoh peer or router reached; its samples may reach no one")

    def wait_for_controller(self) -> bool:
        deadline = time.monotonic() + self.cfg.clock.start_timeout
        while self.running and (remaining := deadline - time.monotonic()) > 0:
            rec = self.bus.recv_record(min(remaining, 0.1))
            if rec is not None and self._handle(rec) & CTRL_STATUS_BIT:
                return True
        return False

    def run_lockstep(self) -> int:
        if not self.wait_for_controller():
            log.error(
                "no controller on %s within %.0f s (no CTRL_STATUS seen)",
                self.cfg.bus,
                self.cfg.clock.start_timeout,
            )
            return EXIT_NO_CONTROLLER
        self._truth_connected()
        clock, eng, recv = self.cfg.clock, self.engine, self.bus.recv_records
        timeout = clock.lockstep_timeout
        while not self._done():
            self._send()
            deadline = time.monotonic() + timeout
            while True:
                # what has arrived up to the VALVE_CMD, in one call (hil.busguard.BusGuard.recv_records): a batch
                # never runs past one, so the step takes the frames a frame-by-frame receive would
                remaining = deadline - time.monotonic()
                rec = recv(remaining, VALVE_CMD_ID) if remaining > 0 else None
                if rec is None:
                    eng.lockstep_timeout()
                    timeout = clock.lockstep_absent_timeout
                    break
                if self._handle(rec) & VALVE_CMD_BIT:
                    timeout = clock.lockstep_timeout
                    break
            eng.advance()
            if self.truth_pub is not None:
                self.truth_pub.offer(eng.truth, eng.t)
        return 0

    def run_realtime(self) -> int:
        # the plant's clock starts at first contact, as in lockstep: a controller still importing Pinocchio
        # would otherwise miss the scripted operator's enable edge and the run would measure nothing
        if not self.wait_for_controller():
            log.error("no controller on %s within %.0f s (no CTRL_STATUS seen)", self.cfg.bus,
                      self.cfg.clock.start_timeout)  # fmt: skip
            return EXIT_NO_CONTROLLER
        self._truth_connected()
        rt = realtime.apply(self.cfg.clock.realtime, log)
        log.info("real-time settings: %s, mlockall %s", rt["sched"]["policy"], rt["mlockall"]["applied"])
        gc = realtime.LoopGC()  # the runner's own garbage collected between steps, never inside one
        gc.start()
        dt = self.engine.dt
        t_next = time.monotonic()
        while not self._done():
            self._send()
            deadline = t_next + dt
            while (remaining := deadline - time.monotonic()) > 0:
                rec = self.bus.recv_record(remaining)
                if rec is not None:
                    self._handle(rec)
            # a late step still takes what has arrived, so commands are never left queued behind
            while (rec := self.bus.recv_record(0.0)) is not None:
                self._handle(rec)
            self.engine.advance()
            if self.truth_pub is not None:
                self.truth_pub.offer(self.engine.truth, self.engine.t)
            t_next = deadline
            gc.after_cycle(t_next, False)
            lag = time.monotonic() - t_next
            if lag > dt:
                # a whole period late: count it, then catch up (the next steps run back to back) so plant
                # time keeps to the wall clock and the valve watchdog's 20 ms stay 20 ms of real time;
                # only a stall longer than MAX_CATCHUP_S re-anchors the clock (time is lost, and counted)
                self.engine.overruns += 1
                if lag > MAX_CATCHUP_S:
                    t_next = time.monotonic()
        gc.stop()
        return 0


def cmd_run(args: argparse.Namespace) -> int:
    cfg = load_toml(PlantConfig, args.config) if args.config else PlantConfig()
    updates: dict[str, object] = {}
    if args.bus:
        updates["bus"] = args.bus
    if args.clock or args.duration is not None:
        clock = cfg.clock.model_copy(
            update={k: v for k, v in (("mode", args.clock), ("duration", args.duration)) if v is not None}
        )
        updates["clock"] = clock
    if args.truth:
        updates["truth"] = cfg.truth.model_copy(update={"path": Path(args.truth)})
    cfg = PlantConfig.model_validate({**cfg.model_dump(), **updates})
    engine = make_engine(cfg)
    try:
        bus = open_bus(cfg.bus, receive=CONSUMES, edge=cfg.bus_edge)
    except BusSpecError as exc:
        print(f"hil-plant: {exc}", file=sys.stderr)
        return 2
    runner = Runner(cfg, bus, engine)
    if cfg.truth.zenoh:
        from hil.telemetry.truth import TruthPublisher

        runner.truth_pub = TruthPublisher(cfg.telemetry)
    signal.signal(signal.SIGTERM, runner.stop)
    signal.signal(signal.SIGINT, runner.stop)
    log.info("plant on %s via %s, %s clock, %s engine, start pose q_m0=%s", cfg.bus, edge_name(bus),
             cfg.clock.mode, engine.kind, np.round(engine.q_m0, 4))  # fmt: skip
    try:
        rc = runner.run_lockstep() if cfg.clock.mode == "lockstep" else runner.run_realtime()
    finally:
        bus.shutdown()
        if runner.truth_pub is not None:
            runner.truth_pub.close()
        if cfg.truth.path is not None:
            meta = engine.meta() | {
                "engine": engine.kind,
                "codec_rejected": engine.rejected_by_reason(),
                "frames_sent": runner.sent,
            }
            engine.truth.save(cfg.truth.path, meta)
    log.info(
        "plant stopped at t=%.3f s after %d steps (%d lockstep timeouts)",
        engine.t,
        engine.step_index,
        engine.lockstep_timeouts,
    )
    stats = engine.codec_stats()
    if stats:  # what the valve unit and the sensors' codec refused, by message and reason
        log.info("frames rejected: %s", dict(sorted(stats.items())))
    if engine.auth_state():
        log.info("SecOC receivers: %s", engine.auth_state())
    if runner.bus.counts:
        log.warning("bus faults: %s", dict(runner.bus.counts))
    return rc


def cmd_modes(args: argparse.Namespace) -> int:
    from plant_emulator.core import initial_joints
    from plant_emulator.dynamics import PlantDynamics
    from plant_emulator.modes import format_modes, modes, tune_suspension

    cfg = load_toml(PlantConfig, args.config) if args.config else PlantConfig()
    dyn = PlantDynamics(cfg)
    q_m = initial_joints(cfg, dyn)
    if args.tune:
        susp = tune_suspension(
            dyn,
            q_m,
            {"vertical": args.vertical, "forward": args.forward, "sideward": args.sideward},
            args.zeta,
        )
        print("[suspension]")
        print(f"stiffness = {list(susp.stiffness)}  # N/m per corner: forward, sideward, vertical")
        print(f"damping = {list(susp.damping)}  # N s/m per corner")
        dyn = PlantDynamics(cfg.model_copy(update={"suspension": susp}))
    print(f"arm-locked vehicle modes at q_m = {np.round(q_m, 4).tolist()} rad:")
    print(format_modes(modes(dyn, q_m)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil-plant", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the emulator on a bus")
    r.add_argument("--config", help="plant TOML (default: the reference system)")
    r.add_argument("--bus", help="bus spec, e.g. socketcan:vcan0 (overrides the config)")
    r.add_argument("--clock", choices=("lockstep", "realtime"))
    r.add_argument("--duration", type=float, help="seconds of plant time")
    r.add_argument("--truth", help="write the ground truth to this .npz at exit")
    r.add_argument("-v", "--verbose", action="store_true")
    r.set_defaults(fn=cmd_run)
    m = sub.add_parser(
        "modes", help="linearise with the arm locked; print frequencies, damping, dominant DOF"
    )
    m.add_argument("--config")
    m.add_argument("--tune", action="store_true", help="solve per-corner stiffness/damping for the targets")
    m.add_argument("--vertical", type=float, default=1.0, help="Hz")
    m.add_argument("--forward", type=float, default=2.5, help="Hz")
    m.add_argument("--sideward", type=float, default=10.0, help="Hz")
    m.add_argument("--zeta", type=float, default=0.55)
    m.add_argument("-v", "--verbose", action="store_true")
    m.set_defaults(fn=cmd_modes)
    return p


@exit_on_config_error
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(name)s %(levelname)s %(message)s"
    )
    rc: int = args.fn(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
