"""The loop's side of telemetry: the daemon starts the telemetry sidecar (hil.telemetry.sidecar), a process
of its own, and hands it each cycle's binary record through a shared-memory ring (hil.telemetry.ring).

Why it never blocks control, and costs the loop little:
* a cycle's telemetry work is the engine's `offer_ring` (`attach`): the record packed into the next slot
  (288 bytes) and one store of the write index, in one call into C++ for the compiled engine; a full ring
  (`queue` slots) drops the sample and counts it (`dropped`), it never waits. No lock, no system call, no
  Python object shared with another thread. (`offer_raw` / `offer` do the same from Python: the reference
  engine's way, the tools' and the tests');
* everything else (Zenoh, the JSON, the queryables, the operator server) runs in the sidecar's interpreter,
  so it never takes the loop's GIL;
* the same call compares one word of the ring's header: only when the sidecar has posted mail (operator
  goals, a request for the runtime report) does the loop call `service`, which reads the control connection
  and hands the goals to the daemon's GoalInbox, whose `apply` at the start of the next cycle takes them, as
  it took the operator thread's before; `service` also sends the verdicts the cycle settled.
If the sidecar dies, the loop goes on: the ring fills and every further sample is counted as dropped, goals
no longer arrive (control never depends on telemetry); `close` reports its exit.

In lockstep alone (virtual time: the plant waits for the controller, no deadline is missed) the daemon calls
`make_room` before each hand-off: a full ring waits, bounded, for the sidecar, so that a bench run at several
times real time records every cycle instead of dropping when the sidecar is kept off the CPU for a while.
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from typing import Any

from controller.goals import GoalInbox, Ticket, rejected
from controller.record import CycleRecord
from hil.config.base import ConfigError
from hil.config.common import TelemetryConfig
from hil.config.controller import ControllerConfig
from hil.telemetry.keys import Keys
from hil.telemetry.publisher import counters_of
from hil.telemetry.ring import REQUESTS, R, Ring, W
from hil.telemetry.schema import pack_raw

log = logging.getLogger("hil-controller.telemetry")
START_TIMEOUT = 120.0  # s for the sidecar to import, open its session and declare everything
CLOSE_TIMEOUT = 10.0  # s for it to publish the rest, send the final sample and linger
WAIT_POLL_S = 0.0005  # s between looks at a full ring while a lockstep cycle waits (sidecar: every 5 ms)


class TelemetryLink:
    """Starts and owns the sidecar; `offer_raw` is the loop's, the rest start-up's and exit's.

    Raises ConfigError (exit 2) when the sidecar cannot open its Zenoh session."""

    def __init__(self, tcfg: TelemetryConfig, config_json: str = "{}", goals: GoalInbox | None = None,
                 loop_hz: float = 1000.0, log_level: str = "INFO") -> None:  # fmt: skip
        self.tcfg, self.keys, self.goals = tcfg, Keys(tcfg.prefix, tcfg.vehicle), goals
        self.offered = 0  # the loop's count (the next sample's seq)
        self._req_seen = 0
        self._tickets: list[tuple[int, Ticket]] = []  # requests in the inbox, verdict not yet sent
        self._runtime: dict[str, Any] = {}
        self._final: dict[str, int] | None = None
        self._engine: Any = None  # the engine writing into the ring (attach)
        self.ring, fd = Ring.create(tcfg.queue)
        self._put, self._requests = self.ring.put, self.ring.q  # the loop's path: no attribute chains
        self._slots, self._wait_s = self.ring.slots, tcfg.lockstep_wait_s
        self._armed = self._wait_s > 0.0  # make_room waits (until a wait runs out; again once half is free)
        self.waits = 0  # lockstep cycles that found the ring full and waited for the sidecar
        self.wait_timeouts = 0  # ... of which the bound ran out (the sample then dropped, counted)
        ours, theirs = socket.socketpair()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "hil.telemetry.sidecar", str(theirs.fileno()), str(fd)],
                pass_fds=(theirs.fileno(), fd), stdin=subprocess.DEVNULL,
            )  # fmt: skip
        finally:
            theirs.close()
            os.close(fd)
        self._conn = Connection(ours.detach())
        self._alive = True
        init = {"slots": tcfg.queue, "telemetry": tcfg.model_dump(mode="json"), "config_json": config_json,
                "goals": goals is not None, "loop_hz": loop_hz, "pid": os.getpid(), "started": time.time(),
                "log_level": log_level}  # fmt: skip
        self._send(("init", init))
        reply: tuple[Any, ...] = ("runtime?",)
        t_end = time.monotonic() + START_TIMEOUT
        try:  # a status query may come in before "ready" (its request for the runtime: sent below anyway)
            while reply[0] == "runtime?":
                left = t_end - time.monotonic()
                reply = self._conn.recv() if left > 0 and self._conn.poll(left) else ("error", "no answer")
        except (EOFError, OSError):
            reply = ("error", f"exited with {self._proc.wait()} before it was ready")
        if reply[0] != "ready":
            self._proc.kill()
            self._proc.wait()
            self.ring.close()
            self._conn.close()
            raise ConfigError(f"telemetry sidecar: {reply[1]}")
        self.pid = self._proc.pid

    # -- the loop's side -------------------------------------------------------------------------------
    def attach(self, engine: Any) -> None:
        """The daemon's path: the engine writes each cycle's record into the ring itself (`offer_ring`, one
        call into C++ for the compiled engine); then, when it says the sidecar posted mail or verdicts are
        pending, the loop calls `service`. Detached again at close, before the ring is unmapped."""
        engine.attach_ring(self.ring)
        self._engine = engine

    @property
    def pending(self) -> bool:
        """Requests taken into the GoalInbox whose verdicts have not been sent back yet."""
        return bool(self._tickets)

    def service(self) -> None:
        """After a cycle whose `offer_ring` reported mail, or while verdicts are pending."""
        if self._tickets:
            self._send_verdicts()
        self._drain()

    def offer(self, record: CycleRecord) -> None:
        """`offer_raw` of a CycleRecord (packed here)."""
        self.offer_raw(pack_raw(self.offered, record), record.refused)

    def offer_raw(self, raw: bytes, refused: str) -> None:
        """At the end of a cycle: hand its record over (an engine's `record_raw(link.offered)`), never
        blocking (a full ring drops it and counts it); send the verdicts the cycle settled; and take the
        sidecar's mail if it posted any, so that the next cycle's GoalInbox.apply sees its goals."""
        self.offered += 1
        self._put(raw, refused)
        if self._tickets:
            self._send_verdicts()
        if self._requests[REQUESTS] != self._req_seen:
            self._mail()

    def make_room(self) -> None:
        """Lockstep's rule, before a cycle's hand-off: a full ring waits up to `lockstep_wait_s` for the sidecar
        to take samples, so that nothing is dropped because the sidecar (SCHED_BATCH, nice +10) was kept off the
        CPU for longer than the ring lasts at the bench's pace. A wait that runs out, or a sidecar that has
        exited, drops as real time does, and the waiting stops until the sidecar has emptied half the ring: a
        stuck sidecar costs a run one bound, not one a cycle. The fast path is two loads of the ring's header;
        real time never calls this (a full ring drops at once there, the loop never waits)."""
        q = self._requests
        backlog = q[W] - q[R]
        if backlog < self._slots:
            if not self._armed and backlog <= self._slots // 2 and self._wait_s > 0.0:
                self._armed = True
            return
        if not self._armed:
            return
        self.waits += 1
        t_end = time.monotonic() + self._wait_s
        while q[W] - q[R] >= self._slots:
            if self._proc.poll() is not None or time.monotonic() >= t_end:
                self._armed = False
                self.wait_timeouts += 1
                log.warning("telemetry: the sidecar took no sample for %g s (lockstep): dropping until it "
                            "has taken half the ring", self._wait_s)  # fmt: skip
                return
            time.sleep(WAIT_POLL_S)

    @property
    def dropped(self) -> int:
        return self.counters()["dropped"]  # the header's (either writer: this module's or the engine's)

    @property
    def backlog(self) -> int:
        """Samples handed over and not yet taken by the sidecar."""
        return self.ring.backlog

    def _mail(self) -> None:
        self._req_seen = self.ring.q[REQUESTS]  # first: a later post is seen next cycle
        self._drain()

    def _drain(self) -> None:
        try:
            while self._conn.poll(0):
                msg = self._conn.recv()
                if msg[0] == "goal":
                    _, n, goal, deadline = msg
                    if self.goals is None or time.monotonic() > deadline:
                        self._send(("verdict", n, rejected("the request reached the loop too late")))
                    else:
                        self._tickets.append((n, self.goals.submit(goal)))
                elif msg[0] == "runtime?":
                    self._send_runtime()
        except (EOFError, OSError):
            self._alive = False

    def _send_verdicts(self) -> None:
        waiting = []
        for n, t in self._tickets:
            if t.verdict is not None:
                self._send(("verdict", n, t.verdict))
            else:
                waiting.append((n, t))
        self._tickets = waiting

    # -- start-up and exit -----------------------------------------------------------------------------
    @property
    def runtime(self) -> dict[str, Any]:
        """What the daemon's process runs with (the status queryable's `runtime`); callables are evaluated
        when it is sent: now, and again after status queries."""
        return self._runtime

    @runtime.setter
    def runtime(self, value: dict[str, Any]) -> None:
        self._runtime = value
        self._send_runtime()

    def _send_runtime(self) -> None:
        self._send(("runtime", {k: (v() if callable(v) else v) for k, v in self._runtime.items()}))

    def _send(self, msg: tuple[Any, ...]) -> None:
        if not self._alive:
            return
        try:
            self._conn.send(msg)
        except OSError:  # the sidecar is gone: the loop goes on without it
            self._alive = False

    def counters(self) -> dict[str, int]:
        """The docs' `telemetry` counts (after close: the final ones)."""
        return self._final if self._final is not None else counters_of(self.ring)

    def _stop_process(self) -> int:
        try:
            return self._proc.wait(CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            log.warning("telemetry sidecar did not exit within %g s: killed", CLOSE_TIMEOUT)
            self._proc.kill()
            return self._proc.wait()

    def close(self) -> None:
        """Have the sidecar publish the rest and the final health sample, and wait for it to exit."""
        if self._final is not None:
            return
        if self._engine is not None:  # before the ring's mapping goes
            self._engine.attach_ring(None)
            self._engine = None
        self._send(("close",))
        rc = self._stop_process()
        if rc != 0:
            log.warning("telemetry sidecar exited with %d: samples since then were dropped", rc)
        self._final = counters_of(self.ring)
        self.ring.close()
        self._conn.close()
        waited = f", lockstep cycles that waited for a free slot {self.waits} ({self.wait_timeouts} ran out)"
        log.info("telemetry closed: %s%s", self._final, waited if self.waits else "")


def off_the_loop(tcfg: TelemetryConfig, loop_cpus: tuple[int, ...] | None) -> TelemetryConfig:
    """The sidecar's configuration with its CPUs settled: unless `[telemetry.sidecar] cpu_affinity` names
    some, every CPU this process may use except the loop's (`[daemon.realtime] cpu_affinity`), so that the
    sidecar, Zenoh's threads and their caches keep off the loop's core; all of them if the loop has none
    (or would leave none)."""
    if tcfg.sidecar.cpu_affinity is not None or not loop_cpus:
        return tcfg
    rest = tuple(sorted(os.sched_getaffinity(0) - set(loop_cpus)))
    if not rest:
        return tcfg
    return tcfg.model_copy(update={"sidecar": tcfg.sidecar.model_copy(update={"cpu_affinity": rest})})


def start_publisher(
    cfg: ControllerConfig, tcfg: TelemetryConfig, goals: GoalInbox | None = None
) -> TelemetryLink:
    """Start the sidecar and its publishing, off the loop's CPUs and below its priority
    ([telemetry.sidecar]); raises ConfigError (exit 2) if Zenoh cannot start."""
    tcfg = off_the_loop(tcfg, cfg.daemon.realtime.cpu_affinity)
    link = TelemetryLink(tcfg, cfg.model_dump_json(), goals, 1.0 / cfg.cycle.dt, cfg.daemon.log_level)
    sc = tcfg.sidecar
    log.info("telemetry on %s/%s/** (sidecar pid %d: %s, nice +%d, CPUs %s), JSON at %g Hz, binary %s",
             tcfg.prefix, tcfg.vehicle, link.pid, sc.policy, sc.nice, list(sc.cpu_affinity or ["any"]),
             tcfg.json_rate_hz, "on" if tcfg.binary else "off")  # fmt: skip
    return link
