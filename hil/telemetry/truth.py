"""Bench only: the plant's ground truth on `<prefix>/<vehicle>/plant/truth`, JSON, decimated to the plant's
[telemetry] json_rate_hz of plant time, when the plant's `[truth] zenoh = true`.

Published straight from the plant's loop: at 50 Hz one put (congestion control DROP, priority DATA_LOW)
costs the plant a few tens of microseconds per sample and never blocks, so no hand-off thread is needed.
Like the controller's keys it is a zenoh.ext advanced publisher (hil.telemetry.reliable: numbered samples,
`history_s` of cache, heartbeats), so `hil telemetry record` gets it whole too.
The values are the rows of the plant's own truth record (truth.npz) at those steps.

A lockstep plant may step 5-10x faster than real time: a 2 s scenario is over in a fraction of a second,
sooner than Zenoh's reconnect back-off brings the plant's session to the daemon's. So the plant waits (the
time master loses nothing by it) until its session reaches another before its first step (`wait_connected`),
and its publisher outlives the last sample by its history (`history_s`, at most MAX_LINGER_S), so that a
subscriber that joins within the history after the last sample still gets the cache, as one that joins
within it during the run does. A recorder reaches the plant's samples only over a link of its own to the
plant (peers do not route for each other), which Zenoh's gossip opens after both have joined the daemon;
on a loaded host that took longer than the whole stepping of a short lockstep run and the 0.5 s this
lingered before (the recorder then got no truth at all).
"""

from __future__ import annotations

import json
import time
from typing import Any

import zenoh

from hil.config.common import TelemetryConfig
from hil.telemetry.keys import Keys
from hil.telemetry.reliable import declare_publisher
from hil.telemetry.schema import JSON_ENCODINGS, SCHEMA_VERSION
from hil.telemetry.session import open_session, release

CONNECT_S = 10.0  # s (wall) the plant waits for its Zenoh session to reach another before it steps
MAX_LINGER_S = 2.0  # s (wall): the longest the publisher and its cache outlive the last sample
FIELDS = ("ee", "ee_vel", "rpy", "veh_vel", "veh_rate", "cmd", "valves_active", "ctrl_state")


class TruthPublisher:
    def __init__(self, tcfg: TelemetryConfig) -> None:
        self.keys = Keys(tcfg.prefix, tcfg.vehicle)
        self.session = open_session(tcfg.zenoh, "tool")
        self._pub = declare_publisher(self.session, self.keys.truth, JSON_ENCODINGS["truth"], tcfg.json_rate_hz,
                                      tcfg.history_s)  # fmt: skip
        self._period = 1.0 / tcfg.json_rate_hz
        self._linger = min(tcfg.history_s, MAX_LINGER_S)  # what a late joiner could get, at the end as well
        self._next = -1e300
        self.published = 0

    def offer(self, truth: Any, now: float) -> None:
        """After a step (plant time `now`): publish the newest row of `truth` (a TruthRecorder) when due."""
        if truth.n == 0 or now < self._next - 1e-6:
            return
        self._next = now + self._period
        cols = truth.columns()
        t = float(cols["t"][-1])
        doc: dict[str, Any] = {
            "v": SCHEMA_VERSION,
            "step": truth.n - 1,
            "t": t,
            "q_m": cols["q"][-1][7:10].tolist(),
        }
        for k in FIELDS:
            v = cols[k][-1]
            doc[k] = v.tolist() if hasattr(v, "tolist") else float(v)
        try:
            self._pub.put(json.dumps(doc))
            self.published += 1
        except zenoh.ZError:
            pass  # a closing session: the record on disk is the reference, this is a view of it

    def wait_connected(self, timeout: float = CONNECT_S) -> bool:
        """True once this session has a peer or a router (Zenoh reports no event a caller could block on
        that says so, hence the 10 ms polls); False after `timeout` (the plant runs anyway)."""
        deadline = time.monotonic() + timeout
        while not (self.session.info.peers_zid() or self.session.info.routers_zid()):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def close(self) -> None:
        if self.published:
            time.sleep(self._linger)  # a late joiner's history query still finds the cache (module docstring)
        release(self._pub, self.session)
