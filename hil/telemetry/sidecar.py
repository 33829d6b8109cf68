"""The telemetry sidecar: a process of its own, started and owned by the controller daemon
(hil.telemetry.link), that publishes what the loop leaves in the shared ring (hil.telemetry.ring).

    python -m hil.telemetry.sidecar CONTROL_FD RING_FD      (the daemon starts it; not for people)

Why a process: in the daemon's process, the publisher (zenoh.ext publishers, JSON, queryables, the operator
server) competed with the loop for the one GIL. With the compiled engine, whose cycle holds the GIL only
briefly, that contention was most of telemetry's cost: +41-47 % of the loop's p99 with a live subscriber.
Here the loop's share is a copy into shared memory; everything else runs in this interpreter.

What it owns: the Zenoh session, the advanced publishers, the JSON decimation, the status and config
queryables, the liveliness token and the goal queryable (hil.telemetry.publisher, hil.telemetry.operator).
It polls the ring every `[telemetry.sidecar] poll_ms` (5 ms; IDLE_POLL_S while the loop does not cycle): a
poll costs the loop nothing, where a wake-up per batch would be a system call in the loop. 5 ms rather than 1:
each poll publishes a batch (five samples at 1 kHz), so the sidecar, Zenoh's transmit thread and a local
subscriber's receive thread wake a fifth as often. A sample waits at most poll_ms in the ring.

Before its session opens it puts itself, and so every thread Zenoh starts later, below the loop
(hil.realtime.background: SCHED_BATCH, nice +10, and off the loop's CPUs when the loop has its own,
hil.telemetry.link.off_the_loop): on a small machine its work then waits for the loop instead of
preempting it or sharing its core's caches (docs/telemetry.md, "Never blocks control").

The control connection (a socketpair, pickled tuples; the daemon is this process's parent, the only peer):
* daemon -> sidecar: ("init", {...}) first, then ("runtime", {...}), ("verdict", id, Verdict), ("close",);
* sidecar -> daemon: ("ready",) or ("error", why) once, then ("goal", id, Goal, deadline) and ("runtime?",),
  each followed by a bump of the ring header's REQUESTS word, which the loop compares once per cycle
  (it reads the connection only when that word moved: no system call in a cycle without mail).
Goals go to the daemon's GoalInbox through the loop, between cycles, as before; a request the loop did not
take by its deadline (LOOP_TIMEOUT - REQUEST_MARGIN after it was sent) is rejected there, so a request the
operator thread has given up on is never applied.
The daemon gone (the connection's EOF: killed, crashed): the sidecar exits at once, and its session's links
close with it, so the liveliness token disappears as it did with the daemon's own session. SIGINT and SIGTERM
are ignored: the daemon gets them too and closes the sidecar itself, after its last cycle, so that the final
health sample is sent.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

from controller.goals import Goal, Ticket, Verdict
from hil import realtime
from hil.config.base import ConfigError
from hil.config.common import TelemetryConfig
from hil.telemetry.keys import Keys
from hil.telemetry.operator import LOOP_TIMEOUT
from hil.telemetry.publisher import Publisher
from hil.telemetry.ring import REQUESTS, Ring
from hil.telemetry.session import open_session

log = logging.getLogger("hil-controller.telemetry")
IDLE_POLL_S = 0.01  # s between looks while it does not
REQUEST_MARGIN = 0.1  # s: the loop stops taking a request this long before the operator thread gives up


class Channel:
    """This end of the control connection: sends under a lock, and tells the loop when there is mail."""

    def __init__(self, conn: Connection, ring: Ring) -> None:
        self.conn, self.ring = conn, ring
        self._lock = threading.Lock()
        self._runtime_asked = False

    def post(self, msg: tuple[Any, ...]) -> None:
        with self._lock:
            self.conn.send(msg)
            self.ring.q[REQUESTS] += 1  # after the message: the loop reads only what is there

    def ask_runtime(self) -> None:
        """After a status query: have the loop send a fresh runtime report (one request at a time)."""
        if not self._runtime_asked:
            self._runtime_asked = True
            self.post(("runtime?",))

    def got_runtime(self) -> None:
        self._runtime_asked = False


class RemoteInbox:
    """The operator server's GoalInbox: tickets whose requests go to the daemon's loop and back."""

    def __init__(self, channel: Channel) -> None:
        self._ch = channel
        self._lock = threading.Lock()
        self._tickets: dict[int, Ticket] = {}
        self._next = 0

    def submit(self, goal: Goal) -> Ticket:
        t = Ticket(goal)
        with self._lock:
            n, self._next = self._next, self._next + 1
            self._tickets[n] = t
        self._ch.post(("goal", n, goal, time.monotonic() + LOOP_TIMEOUT - REQUEST_MARGIN))
        return t

    def resolve(self, n: int, verdict: Verdict) -> None:
        with self._lock:
            t = self._tickets.pop(n, None)
        if t is not None:
            t.resolve(verdict)


def _read(conn: Connection, pub: Publisher, channel: Channel, inbox: RemoteInbox | None,
          stop: threading.Event) -> None:  # fmt: skip
    """The control connection's reader thread."""
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "verdict" and inbox is not None:
                inbox.resolve(msg[1], msg[2])
            elif msg[0] == "runtime":
                pub.runtime = msg[1]
                channel.got_runtime()
            elif msg[0] == "close":
                stop.set()
                return
    except (EOFError, OSError):
        log.warning("telemetry sidecar: the daemon is gone, exiting")
        os._exit(3)  # at once: the session's links close with the process, the token goes with them


def setup_logging(level: str) -> None:
    """The daemon's log format on the daemon's stderr (its journal under systemd)."""
    fmt = (
        "<6>%(name)s: %(message)s"
        if os.environ.get("JOURNAL_STREAM")
        else "%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    logging.basicConfig(level=level, format=fmt, stream=sys.stderr, force=True)


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    ap = argparse.ArgumentParser(prog="python -m hil.telemetry.sidecar", description=__doc__.split("\n")[0])
    ap.add_argument("control_fd", type=int)
    ap.add_argument("ring_fd", type=int)
    a = ap.parse_args(argv)
    conn = Connection(a.control_fd)
    kind, init = conn.recv()
    assert kind == "init", kind
    setup_logging(init["log_level"])
    ring = Ring(a.ring_fd, init["slots"])
    os.close(a.ring_fd)
    tcfg = TelemetryConfig.model_validate(init["telemetry"])
    sc = tcfg.sidecar  # below the loop before Zenoh starts a thread: its threads inherit it
    sched = realtime.background(sc.policy, sc.nice, sc.cpu_affinity)
    for w in sched.pop("warnings"):
        log.warning(w)
    log.info("telemetry sidecar pid %d: %s", os.getpid(), sched)
    poll_s = sc.poll_ms * 1e-3
    try:
        session = open_session(tcfg.zenoh, "daemon")
    except ConfigError as exc:
        conn.send(("error", str(exc)))
        return 2
    channel = Channel(conn, ring)
    inbox = RemoteInbox(channel) if init["goals"] else None
    pub = Publisher(session, Keys(tcfg.prefix, tcfg.vehicle), tcfg, init["config_json"], ring, inbox,
                    init["loop_hz"], init["pid"], init["started"], on_status=channel.ask_runtime)  # fmt: skip
    pub.sidecar = {"pid": os.getpid(), **sched}
    stop = threading.Event()
    threading.Thread(
        target=_read, args=(conn, pub, channel, inbox, stop), name="control", daemon=True
    ).start()
    with channel._lock:
        conn.send(("ready",))
    while not stop.is_set():
        n = pub.pump()
        stop.wait(poll_s if n or pub.cycling() else max(poll_s, IDLE_POLL_S))
    pub.close()
    ring.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
