"""A python-can bus that replays recorded hil.frames records to a lockstep runner, for the tests that hold a
runner's batched receive equal to its frame-by-frame one (the daemon's and the plant runner's).

It delivers one record a call (`recv_record`, as python-can's bus through hil.busguard) or, where `batched`, as
the compiled udp edge batches them (`recv_records`: what has arrived, up to and including the first frame of
`stop_id`; here a random part of that, at most `max_extra` more records, as a step's datagrams trickle in). It
keeps what the runner sends, and calls `on_end` once the records run out."""

from __future__ import annotations

import random
from collections.abc import Callable

import can

from hil import frames


class ReplayBus(can.BusABC):
    def __init__(
        self, blob: bytes, batched: bool, seed: int, max_extra: int, who: str = "the runner"
    ) -> None:
        super().__init__(channel="replay")
        self.records = [blob[k : k + frames.SIZE] for k in range(0, len(blob), frames.SIZE)]
        self.i, self.sent = 0, bytearray()
        self.batched, self.rng, self.max_extra, self.who = batched, random.Random(seed), max_extra, who
        self.on_end: Callable[[], None] | None = None

    def __getattr__(self, name: str) -> object:  # no recv_records unless batched: the guard falls back
        if name == "recv_records" and self.batched:
            return self._recv_records
        raise AttributeError(name)

    def recv_record(self, timeout: float | None) -> bytes | None:
        if self.i == len(self.records):
            if self.on_end is not None:
                self.on_end()
            return None
        self.i += 1
        return self.records[self.i - 1]

    def _recv_records(self, timeout: float | None, stop_id: int) -> bytes | None:
        out = self.recv_record(timeout)
        if out is None:
            return None
        arrived = self.rng.randint(0, self.max_extra)
        while (
            frames.RECORD.unpack(out[-frames.SIZE :])[0] != stop_id and arrived and self.i < len(self.records)
        ):
            out += self.recv_record(timeout) or b""
            arrived -= 1
        return out

    def send_records(self, records: bytes) -> tuple[int, int, int]:
        self.sent += records
        return len(records) // frames.SIZE, 0, 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise AssertionError(f"{self.who} sends records")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise AssertionError(f"{self.who} receives records")
