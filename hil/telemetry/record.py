"""`hil telemetry record out.mcap`: every telemetry sample of one vehicle into an MCAP file Foxglove opens.

Each key expression is one channel with message encoding "json" and a JSON-Schema schema (schema.SCHEMAS);
the binary cycle record is decoded to JSON on the way in, so every channel reads without our code. Samples
are written from the subscriber callbacks under a lock (the Writer is not thread-safe); `--until-final`
stops at the daemon's final health sample, after which nothing of that session is in flight.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.writer import Writer

from hil.telemetry.keys import Keys
from hil.telemetry.schema import SCHEMAS, unpack_raw
from hil.telemetry.session import release


class McapRecorder:
    def __init__(self, session: zenoh.Session, keys: Keys, path: str | Path, raw: bool = True) -> None:
        self.path = Path(path)
        self._fh: IO[bytes] = self.path.open("wb")
        self._w = Writer(self._fh)
        self._w.start(profile="", library="mobman-hil")
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.final = threading.Event()
        self._closed = False
        topics = {"state": keys.state, "estimate": keys.estimate, "health": keys.health}
        if raw:
            topics["raw"] = keys.raw
        self._channels: dict[str, int] = {}
        for name, key in topics.items():
            sid = self._w.register_schema(name=SCHEMAS[name]["title"], encoding="jsonschema",
                                          data=json.dumps(SCHEMAS[name]).encode())  # fmt: skip
            self._channels[key] = self._w.register_channel(topic=key, message_encoding="json", schema_id=sid)
            self.counts[key] = 0
        self._subs = [session.declare_subscriber(key, self._on_sample) for key in topics.values()]
        self._raw_key = keys.raw
        self._health_key = keys.health

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        doc: dict[str, Any] | None = None
        if key == self._raw_key:
            data = json.dumps(unpack_raw(data)).encode()
        elif key == self._health_key:
            doc = json.loads(data)
        now = time.time_ns()
        with self._lock:
            if self._closed or key not in self._channels:
                return
            self._w.add_message(self._channels[key], log_time=now, data=data, publish_time=now,
                                sequence=self.counts[key])  # fmt: skip
            self.counts[key] += 1
        if doc is not None and doc.get("final"):
            self.final.set()

    def close(self) -> dict[str, int]:
        release(*self._subs)
        with self._lock:
            self._closed = True
            self._w.finish()  # type: ignore[no-untyped-call]
            self._fh.close()
        return dict(self.counts)
