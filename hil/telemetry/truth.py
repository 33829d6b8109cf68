"""Bench only: the plant's ground truth on `<prefix>/<vehicle>/plant/truth`, JSON, decimated to the plant's
[telemetry] json_rate_hz of plant time, when the plant's `[truth] zenoh = true`.

Published straight from the plant's loop: at 50 Hz one put (congestion control DROP, priority DATA_LOW)
costs the plant a few tens of microseconds per sample and never blocks, so no hand-off thread is needed.
Like the controller's keys it is a zenoh.ext advanced publisher (hil.telemetry.reliable: numbered samples,
`history_s` of cache, heartbeats), so `hil telemetry record` gets it whole too.
The values are the rows of the plant's own truth record (truth.npz) at those steps.
"""

from __future__ import annotations

import json
from typing import Any

import zenoh

from hil.config.common import TelemetryConfig
from hil.telemetry.keys import Keys
from hil.telemetry.reliable import declare_publisher
from hil.telemetry.schema import JSON_ENCODINGS, SCHEMA_VERSION
from hil.telemetry.session import open_session, release

FIELDS = ("ee", "ee_vel", "rpy", "veh_vel", "veh_rate", "cmd", "valves_active", "ctrl_state")


class TruthPublisher:
    def __init__(self, tcfg: TelemetryConfig) -> None:
        self.keys = Keys(tcfg.prefix, tcfg.vehicle)
        self.session = open_session(tcfg.zenoh, "tool")
        self._pub = declare_publisher(self.session, self.keys.truth, JSON_ENCODINGS["truth"], tcfg.json_rate_hz,
                                      tcfg.history_s)  # fmt: skip
        self._period = 1.0 / tcfg.json_rate_hz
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

    def close(self) -> None:
        release(self._pub, self.session)
