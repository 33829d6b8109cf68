"""The controller daemon's telemetry: a bounded hand-off from the loop to a publisher thread, and the
daemon's presence and queryables on Zenoh.

Why it never blocks control:
* the loop only packs the cycle record (about 2 us; it must copy, the core reuses its record) and appends
  it to a deque; a full deque drops the sample and counts it, it never waits;
* everything Zenoh does happens on the publisher thread or in Zenoh's own threads; publications use
  congestion control DROP at their own priority (DATA_LOW, below anything else on the link), so a
  subscriber that stalls or vanishes costs dropped samples, never a blocked put;
* the publishers are zenoh.ext advanced publishers (hil.telemetry.reliable): sequence numbers, a cache of
  the last `history_s` seconds and heartbeats let a subscriber fetch what it missed or joined late for,
  and count what it could not get; the cache is filled in `put`, on the publisher thread;
* JSON is made on the publisher thread and decimated to `json_rate_hz` of controller time;
* the publisher works only between cycles: the loop holds a gate from `begin_cycle` to `offer`, and the
  publisher passes the gate before each sample, so while a cycle computes the thread is parked on a lock
  (GIL released) instead of competing for the GIL and forcing the loop to drop it every switch interval.
One priority for every telemetry sample also keeps them in order on a link: the final health sample
(`final: true`, sent at close) arrives after every sample before it and carries how many of each key were
published, so a recorder knows what it must have; the caches stay up LINGER_S after it for the last gaps.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from controller.goals import GoalInbox
from controller.record import CycleRecord
from hil.config.common import TelemetryConfig
from hil.config.controller import ControllerConfig
from hil.telemetry.keys import Keys
from hil.telemetry.operator import OperatorServer
from hil.telemetry.reliable import LINGER_S, declare_publisher
from hil.telemetry.schema import (
    JSON_ENCODINGS,
    RAW_ENCODING,
    SCHEMA_VERSION,
    estimate_json,
    health_json,
    pack_raw,
    state_json,
    unpack_raw,
)
from hil.telemetry.session import open_session, release

log = logging.getLogger("hil-controller.telemetry")
JSON_NAMES = ("state", "estimate", "health")
_T = struct.Struct("<d")  # t at offset 8 of the binary record: decimation without a full decode
# The publisher thread wakes once per WAKE_BATCH samples (or FLUSH_PERIOD). Before the gate it had to batch
# 16: a thread woken per sample fought the loop's next cycle for the GIL and doubled its p99. With the gate
# small batches go out in the idle time between cycles (benchmarks/telemetry.py, interleaved, live
# subscriber, loop p99 against telemetry off: ungated 16 +30 %; gated 16 +8 %, 4 +2 %, 1 +2.5 %; in the
# two-process lockstep bench, where the cycle's own sends wake two other processes on the same two cores,
# 4 costs less cycle p50 than 1: +60 us against +80 us).
WAKE_BATCH = 4
GIL_SWITCH_INTERVAL = 2e-4  # s
FLUSH_PERIOD = 0.010  # s: the most a sample waits in the hand-off
CYCLING_WITHIN = 0.5  # s (wall): a loop that offered nothing for this long is not cycling


class Telemetry:
    """Publishes what `offer` hands over; owns the session, the token and the queryables."""

    def __init__(self, session: zenoh.Session, keys: Keys, tcfg: TelemetryConfig, config_json: str,
                 goals: GoalInbox | None = None, loop_hz: float = 1000.0) -> None:  # fmt: skip
        self.session, self.keys, self.tcfg = session, keys, tcfg
        self._config_json = config_json
        self._dq: deque[tuple[int, bytes, str]] = deque()
        self._maxlen = tcfg.queue
        self._wake = threading.Event()
        self._gate = threading.Lock()  # held by the loop while a cycle computes (begin_cycle .. offer)
        self._held = False  # the loop holds the gate (the loop thread's own flag: the lock has no owner)
        self._stop = False
        self.offered = 0  # written by the loop thread only
        self.dropped = 0  # idem: samples the full hand-off refused
        self.last_offer = -1e9  # time.monotonic() of the last offer
        self.published_raw = self.errors = 0  # publisher thread only
        self.published = dict.fromkeys(JSON_NAMES, 0)  # idem, per JSON key
        self._period = 1.0 / tcfg.json_rate_hz
        self._next_json = -1e300
        self._latest: dict[str, Any] = unpack_raw(pack_raw(0, CycleRecord()))
        self._latest_refused = ""
        self._started = time.time()
        # what the daemon's process runs with (engine, SCHED_FIFO, affinity, mlockall, the loop's GC): set by
        # the daemon after start-up (hil.realtime), shown by the status queryable
        self.runtime: dict[str, Any] = {}
        self._raw = (
            declare_publisher(session, keys.raw, RAW_ENCODING, loop_hz, tcfg.history_s)
            if tcfg.binary
            else None
        )
        self._json = {
            name: declare_publisher(session, key, JSON_ENCODINGS[name], tcfg.json_rate_hz, tcfg.history_s)
            for name, key in zip(JSON_NAMES, keys.json_topics, strict=True)
        }
        self._status_q = session.declare_queryable(keys.status, self._on_status, complete=True)
        self._config_q = session.declare_queryable(keys.config, self._on_config, complete=True)
        self._operator = OperatorServer(session, keys, goals, self.cycling) if goals is not None else None
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        # With this thread about, a frame that wakes the loop waits for the GIL until the thread holding it is
        # asked to drop it: 5 ms by default, five cycles. GIL_SWITCH_INTERVAL bounds that wait to a fifth of
        # a cycle, at the cost of more (cheap) switches here.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL)
        self._thread.start()
        # last: a reader that sees the token can rely on every declaration above (they travel in order)
        self._token = session.liveliness().declare_token(keys.alive)

    # -- the loop's side -------------------------------------------------------------------------------
    def begin_cycle(self) -> None:
        """The loop starts computing: the publisher parks before its next sample until `offer`. Waits at
        most for the few bytecodes in which the publisher itself holds the gate."""
        if not self._held:
            self._gate.acquire()
            self._held = True

    def offer(self, record: CycleRecord) -> None:
        """Hand one cycle over and end the cycle (the publisher may run again); never blocks, drops (and
        counts) when the publisher is behind."""
        self.offer_raw(pack_raw(self.offered, record), record.refused)

    def offer_raw(self, raw: bytes, refused: str) -> None:
        """`offer` for a record already in its binary form (an engine's `record_raw(telemetry.offered)`)."""
        if self._held:
            self._gate.release()
            self._held = False
        seq = self.offered
        self.offered = seq + 1
        self.last_offer = time.monotonic()
        if len(self._dq) >= self._maxlen:
            self.dropped += 1
            return
        self._dq.append((seq, raw, refused))
        if len(self._dq) >= WAKE_BATCH and not self._wake.is_set():
            self._wake.set()

    @property
    def backlog(self) -> int:
        """Samples handed over and not yet published."""
        return len(self._dq)

    def cycling(self) -> bool:
        return time.monotonic() - self.last_offer < CYCLING_WITHIN

    # -- the publisher thread --------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            self._wake.wait(FLUSH_PERIOD)
            self._wake.clear()
            while self._dq:
                with self._gate:  # parked here while a cycle computes
                    pass
                self._publish(*self._dq.popleft())
                time.sleep(0)  # drop the GIL between samples: a waking loop cycle goes first
            if self._stop:
                return

    def _put(self, pub: Any, payload: bytes | str) -> bool:
        try:
            pub.put(payload)
            return True
        except zenoh.ZError as exc:  # a closing session; never let it kill the thread
            self.errors += 1
            if self.errors == 1:
                log.warning("telemetry put failed: %s", exc)
            return False

    def _publish(self, seq: int, raw: bytes, refused: str) -> None:
        if self._raw is not None and self._put(self._raw, raw):
            self.published_raw += 1
        t = _T.unpack_from(raw, 8)[0]
        if t < self._next_json - 1e-6:
            return
        self._next_json = t + self._period
        c = unpack_raw(raw)
        self._latest, self._latest_refused = c, refused
        docs: tuple[tuple[str, Callable[[], dict[str, Any]]], ...] = (
            ("state", lambda: state_json(c)),
            ("estimate", lambda: estimate_json(c)),
            ("health", lambda: health_json(c, refused, self.counters(), final=False)),
        )
        for name, make in docs:  # ~25 us each: through the gate one at a time
            time.sleep(0)
            with self._gate:
                pass
            if self._put(self._json[name], json.dumps(make())):
                self.published[name] += 1

    def counters(self) -> dict[str, int]:
        """Published counts per key (a subscriber's expected totals: a key's samples are numbered from 0)."""
        p = self.published
        return {"offered": self.offered, "dropped": self.dropped, "published_raw": self.published_raw,
                "published_json": sum(p.values()), **{f"published_{k}": n for k, n in p.items()},
                "errors": self.errors}  # fmt: skip

    # -- queryables (Zenoh's threads: read snapshots only) ---------------------------------------------
    def status(self) -> dict[str, Any]:
        c = self._latest
        return {
            "v": SCHEMA_VERSION, "vehicle": self.keys.vehicle, "prefix": self.keys.prefix,
            "zid": str(self.session.zid()), "pid": os.getpid(), "started": self._started,
            "uptime_s": time.time() - self._started, "cycling": self.cycling(),
            "last": {"seq": c["seq"], "t": c["t"], "state": state_json(c)["state"],
                     "faults": health_json(c, "", {}, False)["fault_names"], "refused": self._latest_refused},
            "telemetry": self.counters(), "json_rate_hz": self.tcfg.json_rate_hz, "binary": self.tcfg.binary,
            "history_s": self.tcfg.history_s,
            "runtime": {k: (v() if callable(v) else v) for k, v in self.runtime.items()},
            "keys": {"state": self.keys.state, "estimate": self.keys.estimate, "health": self.keys.health,
                     "raw": self.keys.raw, "goal": self.keys.goal},
        }  # fmt: skip

    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(self.keys.status, json.dumps(self.status()), encoding=JSON_ENCODINGS["status"])

    def _on_config(self, query: zenoh.Query) -> None:
        query.reply(self.keys.config, self._config_json, encoding=JSON_ENCODINGS["config"])

    # -- shutdown --------------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush what the loop handed over, send the final health sample, leave the network."""
        self._stop = True
        if self._held:  # a cycle that never reached offer (the loop raised): let the thread finish
            self._gate.release()
            self._held = False
        self._wake.set()
        self._thread.join(timeout=5.0)
        final = health_json(self._latest, self._latest_refused, self.counters(), final=True)
        if self._put(self._json["health"], json.dumps(final)):
            self.published["health"] += 1
            if self.tcfg.history_s > 0:  # a subscriber still recovering its last gaps needs the caches
                time.sleep(LINGER_S)
        if self._operator is not None:
            self._operator.close()
        release(self._status_q, self._config_q, self._token, *self._json.values(), self._raw, self.session)
        log.info("telemetry closed: %s", self.counters())


def start_publisher(
    cfg: ControllerConfig, tcfg: TelemetryConfig, goals: GoalInbox | None = None
) -> Telemetry:
    """Open the session and start publishing; raises ConfigError (exit 2) if Zenoh cannot start."""
    session = open_session(tcfg.zenoh, "daemon")
    keys = Keys(tcfg.prefix, tcfg.vehicle)
    tel = Telemetry(session, keys, tcfg, cfg.model_dump_json(), goals, loop_hz=1.0 / cfg.cycle.dt)
    log.info("telemetry on %s/%s/** (zid %s), JSON at %g Hz, binary %s", keys.prefix, keys.vehicle,
             session.zid(), tcfg.json_rate_hz, "on" if tcfg.binary else "off")  # fmt: skip
    return tel
