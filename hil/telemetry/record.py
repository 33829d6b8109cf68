"""`hil telemetry record out.mcap`: every telemetry sample of one vehicle into an MCAP file Foxglove opens.

Each key expression (controller state, estimate, health, raw and the bench's plant/truth) is one channel
with message encoding "json" and a JSON-Schema schema (schema.SCHEMAS); the binary cycle record is decoded
to JSON on the way in, so every channel reads without our code. A message's publish time is the sample's
own time `t` (controller time, plant time for plant/truth; lockstep: plant time from 0), its log time the
wall clock at reception, its sequence the publisher's sample number. Samples are written from the
subscriber callbacks under a lock (the Writer is not thread-safe).

The samples come through a Follower (hil.telemetry.reliable): a recorder started before the daemon, or
after it within the daemon's `history_s`, gets every sample from the first, and one that loses samples on
the way gets them again from the daemon's cache or counts them. `--until-final` stops at the daemon's final
health sample once every sample it announces has arrived or is known lost (`settle`), and says which. A
daemon that goes away without a final sample (killed, crashed, powered off: its liveliness token
`controller/alive` is withdrawn) ends the recording too, SETTLE_S later, with `daemon_gone` in the summary:
what it had published then is unknown, so the file cannot be proved complete and the tool exits 1.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.writer import Writer

from hil.telemetry.keys import Keys
from hil.telemetry.reliable import Follower, KeyCounts
from hil.telemetry.schema import SCHEMAS, unpack_raw
from hil.telemetry.session import release

SETTLE_S = 5.0  # s (wall) after the final sample for the last gaps to be recovered or declared lost


class McapRecorder:
    def __init__(self, session: zenoh.Session, keys: Keys, path: str | Path, raw: bool = True,
                 say: Callable[[str], None] | None = None) -> None:  # fmt: skip
        self._say = say or (lambda _: None)  # the daemons coming and going (the CLI's notes on stderr)
        self.path = Path(path)
        self.keys = keys
        self._fh: IO[bytes] = self.path.open("wb")
        self._w = Writer(self._fh)
        self._w.start(profile="", library="mobman-hil")
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.final = threading.Event()
        self.gone = threading.Event()  # every daemon token seen was withdrawn at some point (stays set)
        self.ended = threading.Event()  # the final sample came, or the daemon went away
        self._alive: set[str] = set()
        self.final_doc: dict[str, Any] | None = None
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.topics = [keys.state, keys.estimate, keys.health, *((keys.raw,) if raw else ()), keys.truth]
        self.follower = Follower(session, self.topics, self._on_sample)
        self._presence = session.liveliness().declare_subscriber(keys.alive, self._on_presence, history=True)

    def _on_presence(self, sample: zenoh.Sample) -> None:
        """The daemons' liveliness tokens: the last one withdrawn without a final sample ends `--until-final`."""
        key, up = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            known = key in self._alive
            if up:
                self._alive.add(key)
            elif known:
                self._alive.discard(key)
                if not self._alive:
                    self.gone.set()
                    self.ended.set()
        if up or known:  # said outside the writer's lock
            self._say(f"{key}: the daemon {'is up' if up else 'went away'}")

    def _channel(self, key: str) -> int:
        """The channel of a concrete key (created on its first sample: a wildcard vehicle has many)."""
        if key not in self._channels:
            name = key.rsplit("/", 1)[-1]
            if name not in self._schemas:
                self._schemas[name] = self._w.register_schema(
                    name=SCHEMAS[name]["title"],
                    encoding="jsonschema",
                    data=json.dumps(SCHEMAS[name]).encode(),
                )
            self._channels[key] = self._w.register_channel(
                topic=key, message_encoding="json", schema_id=self._schemas[name]
            )
            self.counts[key] = 0
        return self._channels[key]

    def _on_sample(self, topic: str, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        if key.endswith("/controller/raw"):
            doc = unpack_raw(data)
            data = json.dumps(doc).encode()
        else:
            doc = json.loads(data)
        t = float(doc.get("t", 0.0))
        si = sample.source_info
        with self._lock:
            if self._closed:
                return
            seq = int(si.source_sn) if si is not None else self.counts.get(key, 0)
            self._w.add_message(self._channel(key), log_time=now, data=data, sequence=seq & 0xFFFFFFFF,
                                publish_time=round(t * 1e9) if math.isfinite(t) and t > 0 else 0)  # fmt: skip
            self.counts[key] += 1
        if topic == self.keys.health and doc.get("final"):
            self.final_doc = doc
            self.final.set()
            self.ended.set()

    def expected(self) -> dict[str, int]:
        """What the final health sample says was published per controller key (empty before it)."""
        if self.final_doc is None:
            return {}
        c = self.final_doc["telemetry"]
        exp = {self.keys.state: c["published_state"], self.keys.estimate: c["published_estimate"],
               self.keys.health: c["published_health"] + 1}  # fmt: skip  # + the final one itself
        if self.keys.raw in self.topics:
            exp[self.keys.raw] = c["published_raw"]
        return exp

    def settle(self, timeout: float = SETTLE_S) -> bool:
        """After the final sample: wait until every announced sample has arrived or is known lost."""
        exp = self.expected()

        def done(counts: dict[str, KeyCounts]) -> bool:
            return all(counts[k].accounted >= n for k, n in exp.items())

        return bool(exp) and self.follower.wait(done, timeout)

    def report(self) -> dict[str, dict[str, int]]:
        """Per key: received, missed, before_first (hil.telemetry.reliable) and, once the final sample
        told the totals, `not_seen`: announced samples that neither arrived nor were reported lost (the
        daemon left before a heartbeat revealed them)."""
        out = self.follower.report()
        for k, n in self.expected().items():
            r = out[k]
            r["expected"] = n
            r["not_seen"] = max(0, n - r["received"] - r["missed"] - r["before_first"])
        return out

    def complete(self) -> bool:
        """Every sample the final health sample announced is in the file."""
        rep = self.report()
        exp = self.expected()
        return bool(exp) and all(rep[k]["received"] == n for k, n in exp.items())

    def close(self) -> dict[str, int]:
        release(self._presence)
        self.follower.close()
        with self._lock:
            self._closed = True
            self._w.finish()  # type: ignore[no-untyped-call]
            self._fh.close()
        return dict(self.counts)
