"""The daemon's telemetry publisher, run in the telemetry sidecar process (hil.telemetry.sidecar): it takes
the cycle records the loop left in the ring (hil.telemetry.ring) and owns everything Zenoh does.

* the publishers are zenoh.ext advanced publishers (hil.telemetry.reliable): sequence numbers, a cache of
  the last `history_s` seconds and heartbeats let a subscriber fetch what it missed or joined late for,
  and count what it could not get; the cache is filled in `put`;
* publications use congestion control DROP at their own priority (DATA_LOW, below anything else on the
  link), so a subscriber that stalls or vanishes costs dropped samples, never a blocked put;
* JSON is made here, decimated to `json_rate_hz` of controller time;
* the status and config queryables, the liveliness token and the operator server (hil.telemetry.operator)
  live here too; status counts come from the ring's header (what the loop offered and dropped).
One priority for every telemetry sample also keeps them in order on a link: the final health sample
(`final: true`, sent at close) arrives after every sample before it and carries how many of each key were
published, so a recorder knows what it must have; the caches stay up LINGER_S after it for the last gaps.
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Callable
from typing import Any

import zenoh

from controller.record import CycleRecord
from hil.config.common import TelemetryConfig
from hil.telemetry import ring as rg
from hil.telemetry.keys import Keys
from hil.telemetry.operator import OperatorServer, Submits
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
from hil.telemetry.session import release

log = logging.getLogger("hil-controller.telemetry")
JSON_NAMES = ("state", "estimate", "health")
_WORD = {"state": rg.PUB_STATE, "estimate": rg.PUB_ESTIMATE, "health": rg.PUB_HEALTH}
_T = struct.Struct("<d")  # t at offset 8 of the binary record: decimation without a full decode
CYCLING_WITHIN = 0.5  # s (wall): a loop that offered nothing for this long is not cycling


class Publisher:
    """Publishes what `pump` takes from the ring; owns the session, the token and the queryables."""

    def __init__(self, session: zenoh.Session, keys: Keys, tcfg: TelemetryConfig, config_json: str,
                 ring: rg.Ring, goals: Submits | None = None, loop_hz: float = 1000.0, pid: int = 0,
                 started: float = 0.0, on_status: Callable[[], None] | None = None) -> None:  # fmt: skip
        self.session, self.keys, self.tcfg, self.ring = session, keys, tcfg, ring
        self._config_json = config_json
        self.pid, self._started = pid, started or time.time()
        self._on_status_hook = on_status
        self.last_take = -1e9  # time.monotonic() when the ring last had samples
        self.published_raw = self.errors = 0
        self.published = dict.fromkeys(JSON_NAMES, 0)
        self._period = 1.0 / tcfg.json_rate_hz
        self._next_json = -1e300
        self._latest: dict[str, Any] = unpack_raw(pack_raw(0, CycleRecord()))
        self._latest_refused = ""
        # what the daemon's process runs with (engine, SCHED_FIFO, affinity, mlockall, the loop's GC): sent by
        # the daemon after start-up (hil.realtime) and refreshed on status queries, shown by the status
        self.runtime: dict[str, Any] = {}
        self.sidecar: dict[str, Any] = {}  # the sidecar's own scheduling (hil.realtime.background), if one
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
        # last: a reader that sees the token can rely on every declaration above (they travel in order)
        self._token = session.liveliness().declare_token(keys.alive)

    def cycling(self) -> bool:
        return time.monotonic() - self.last_take < CYCLING_WITHIN

    def pump(self, limit: int = 64) -> int:
        """Publish what the loop left in the ring (at most `limit` samples); how many there were."""
        batch = self.ring.take(limit)
        if batch:
            self.last_take = time.monotonic()
        for raw, refused in batch:
            self._publish(raw, refused)
        return len(batch)

    def _put(self, pub: Any, payload: bytes | str) -> bool:
        try:
            pub.put(payload)
            return True
        except zenoh.ZError as exc:  # a closing session; never let it end the sidecar
            self.errors += 1
            self.ring.q[rg.ERRORS] = self.errors
            if self.errors == 1:
                log.warning("telemetry put failed: %s", exc)
            return False

    def _count(self, name: str) -> None:
        self.published[name] += 1
        self.ring.q[_WORD[name]] = self.published[name]

    def _publish(self, raw: bytes, refused: str) -> None:
        if self._raw is not None and self._put(self._raw, raw):
            self.published_raw += 1
            self.ring.q[rg.PUB_RAW] = self.published_raw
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
        for name, make in docs:
            if self._put(self._json[name], json.dumps(make())):
                self._count(name)

    def counters(self) -> dict[str, int]:
        """Published counts per key (a subscriber's expected totals: a key's samples are numbered from 0)."""
        return counters_of(self.ring)

    # -- queryables (Zenoh's threads: read snapshots only) ---------------------------------------------
    def status(self) -> dict[str, Any]:
        c = self._latest
        return {
            "v": SCHEMA_VERSION, "vehicle": self.keys.vehicle, "prefix": self.keys.prefix,
            "zid": str(self.session.zid()), "pid": self.pid, "started": self._started,
            "uptime_s": time.time() - self._started, "cycling": self.cycling(),
            "last": {"seq": c["seq"], "t": c["t"], "state": state_json(c)["state"],
                     "faults": health_json(c, "", {}, False)["fault_names"], "refused": self._latest_refused},
            "telemetry": self.counters(), "json_rate_hz": self.tcfg.json_rate_hz, "binary": self.tcfg.binary,
            "history_s": self.tcfg.history_s, "runtime": self.runtime, "sidecar": self.sidecar,
            "keys": {"state": self.keys.state, "estimate": self.keys.estimate, "health": self.keys.health,
                     "raw": self.keys.raw, "goal": self.keys.goal},
        }  # fmt: skip

    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(self.keys.status, json.dumps(self.status()), encoding=JSON_ENCODINGS["status"])
        if self._on_status_hook is not None:
            self._on_status_hook()  # the next status shows a fresh runtime (the loop's GC counts)

    def _on_config(self, query: zenoh.Query) -> None:
        query.reply(self.keys.config, self._config_json, encoding=JSON_ENCODINGS["config"])

    # -- shutdown --------------------------------------------------------------------------------------
    def close(self) -> None:
        """Publish what the loop left in the ring, send the final health sample, leave the network."""
        while self.pump(1024):
            pass
        final = health_json(self._latest, self._latest_refused, self.counters(), final=True)
        if self._put(self._json["health"], json.dumps(final)):
            self._count("health")
            if self.tcfg.history_s > 0:  # a subscriber still recovering its last gaps needs the caches
                time.sleep(LINGER_S)
        if self._operator is not None:
            self._operator.close()
        release(self._status_q, self._config_q, self._token, *self._json.values(), self._raw, self.session)
        log.info("telemetry publisher closed: %s", self.counters())


def counters_of(ring: rg.Ring) -> dict[str, int]:
    """The counts of the docs' `telemetry` object, from the ring's header (either side may read them)."""
    q = ring.q
    pub = {k: int(q[w]) for k, w in _WORD.items()}
    return {"offered": int(q[rg.W] + q[rg.DROPPED]), "dropped": int(q[rg.DROPPED]),
            "published_raw": int(q[rg.PUB_RAW]), "published_json": sum(pub.values()),
            **{f"published_{k}": n for k, n in pub.items()}, "errors": int(q[rg.ERRORS])}  # fmt: skip
