"""The loop's hand-off to the telemetry sidecar: a single-producer single-consumer ring of fixed-size slots in
memory shared between the daemon's process and the sidecar's (hil.telemetry.sidecar).

Why shared memory and not a pipe or a queue: the loop's whole share of telemetry is then two stores, the
record's bytes into a slot and the write index after it, with no system call, no lock and no object the
other process has to unpickle. A full ring drops the sample and counts it (`dropped`); the producer never
waits. The consumer copies the slots out and only then publishes its read index, so a slot is never
rewritten while it is read.

Why a memfd and not multiprocessing.shared_memory: the segment has no name, so a daemon killed with SIGKILL
leaks nothing in /dev/shm, and no resource-tracker process is needed; the sidecar gets it as an inherited
file descriptor and maps it.

The daemon's producer is the compiled engine itself (native/hil/telemetry_ring.hpp, the same layout:
the record is packed straight into the slot in one call from the loop); `put` here is the Python engine's
and the tools'. Ordering: each index is one aligned 8-byte store, and the write index is stored after the
slot. The compiled writer uses release/acquire atomics; this one relies on x86-64 keeping stores in order
(TSO), as CPython offers no fence.

Layout: a 128-byte header of u64 words, the producer's words in its own cache line, the consumer's in the
next (no false sharing), then `slots` slots of SLOT bytes: the record, then u16 length + UTF-8 of the cycle's
refusal reason (cut to fit, a character cut in two left out).
"""

from __future__ import annotations

import mmap
import os

from hil.telemetry.schema import RAW_SIZE

SLOT = 512
REFUSED_MAX = SLOT - RAW_SIZE - 2
HEADER = 128
# producer (the loop): written samples, dropped samples
W, DROPPED = 0, 1
# consumer (the sidecar): read index, requests posted to the loop, published counts per key, errors
R, REQUESTS, PUB_RAW, PUB_STATE, PUB_ESTIMATE, PUB_HEALTH, ERRORS = 8, 9, 10, 11, 12, 13, 14


class Ring:
    """One mapping of the ring; the same class on both sides (the loop uses `put`, the sidecar `take`)."""

    def __init__(self, fd: int, slots: int) -> None:
        self.slots = slots
        self.size = HEADER + slots * SLOT
        self._mm = mmap.mmap(fd, self.size)
        self._mv = memoryview(self._mm)
        self.q = self._mv[:HEADER].cast("Q")  # the header's words
        self._h = self._mv.cast("H")  # u16 view: the refusal lengths
        self._w = self.q[W]  # the producer's own copy of its index
        self._r = self.q[R]  # the producer's last look at the consumer's (the consumer's own copy)
        self.dropped = self.q[DROPPED]
        self._seen = self.q[REQUESTS]

    @classmethod
    def create(cls, slots: int) -> tuple[Ring, int]:
        """A new zeroed ring and its file descriptor (to pass to the sidecar; close it once passed)."""
        fd = os.memfd_create("hil-telemetry", os.MFD_CLOEXEC)
        os.ftruncate(fd, HEADER + slots * SLOT)
        return cls(fd, slots), fd

    # -- producer --------------------------------------------------------------------------------------
    def put(self, raw: bytes, refused: str) -> bool:
        """Copy one record (RAW_SIZE bytes) into the next slot; False (and counted) if the ring is full."""
        w = self._w
        if w - self._r >= self.slots:
            self._r = self.q[R]
            if w - self._r >= self.slots:
                self.dropped += 1
                self.q[DROPPED] = self.dropped
                return False
        off = HEADER + (w % self.slots) * SLOT
        self._mv[off : off + RAW_SIZE] = raw
        if refused:
            enc = refused.encode()[:REFUSED_MAX]
            self._h[(off + RAW_SIZE) >> 1] = len(enc)
            self._mv[off + RAW_SIZE + 2 : off + RAW_SIZE + 2 + len(enc)] = enc
        else:
            self._h[(off + RAW_SIZE) >> 1] = 0
        self._w = w = w + 1
        self.q[W] = w  # last: the slot is complete before the consumer can see it
        return True

    @property
    def offered(self) -> int:
        """The producer's count of samples offered (written + dropped): the next sample's number."""
        return self._w + self.dropped

    def mail(self) -> bool:
        """The producer's look at the REQUESTS word: whether the consumer posted mail since the last look."""
        q = self.q[REQUESTS]
        if q == self._seen:
            return False
        self._seen = q
        return True

    @property
    def buffer(self) -> memoryview:
        """The whole mapping (for the compiled engine's writer, controller.compiled.CompiledEngine.attach_ring)."""
        return self._mv

    @property
    def written(self) -> int:
        return int(self.q[W])

    @property
    def backlog(self) -> int:
        """Samples written and not yet taken by the consumer."""
        return int(self.q[W] - self.q[R])

    # -- consumer --------------------------------------------------------------------------------------
    def take(self, limit: int) -> list[tuple[bytes, str]]:
        """Copy out up to `limit` waiting records (and their refusal reasons), then free their slots."""
        w, r = self.q[W], self._r
        out: list[tuple[bytes, str]] = []
        end = min(w, r + limit)
        while r < end:
            off = HEADER + (r % self.slots) * SLOT
            n = self._h[(off + RAW_SIZE) >> 1]
            refused = (
                str(self._mv[off + RAW_SIZE + 2 : off + RAW_SIZE + 2 + n], "utf-8", "ignore") if n else ""
            )
            out.append((bytes(self._mv[off : off + RAW_SIZE]), refused))
            r += 1
        if out:
            self._r = r
            self.q[R] = r  # after the copies: the producer may reuse these slots now
        return out

    def close(self) -> None:
        self.q.release()
        self._h.release()
        self._mv.release()
        self._mm.close()
