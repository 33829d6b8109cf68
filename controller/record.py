"""The daemon's own record of every cycle (what it received, estimated and commanded), as column arrays
written to a .npz at exit: the reference the telemetry and replay tests compare against. The refusal text
(why an enable or a move was refused) is kept as it changes, `refused_t` and `refused`, so a bench run's
verdict can give the controller's own reason (hil.bench.verdict).

Each cycle is appended as its binary telemetry record (hil.telemetry.schema, the 288 bytes both engines give
as `record_raw`, the same bytes the publisher sends) plus the cycle's compute time: one copy per cycle in the
loop, the columns are made from the records at exit.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(slots=True)
class CycleRecord:
    """Everything one cycle decided, for telemetry, the daemon's record and log replay (here, not in
    controller.core, so that the compiled engine's runners never import the reference core and filterpy)."""

    t: float = 0.0
    state: int = 0
    law: int = 0
    sensing: int = 0
    move_id: int = 0
    move_active: bool = False
    faults: int = 0
    estimator: int = 0
    active: bool = False
    q: Array = field(default_factory=lambda: np.zeros(3))
    qd: Array = field(default_factory=lambda: np.zeros(3))
    x_des: Array = field(default_factory=lambda: np.zeros(3))
    x_e: Array = field(default_factory=lambda: np.zeros(3))
    torque: Array = field(default_factory=lambda: np.zeros(3))
    cmd: Array = field(default_factory=lambda: np.zeros(3))
    est_delta: Array = field(default_factory=lambda: np.zeros(6))
    est_sigma: Array = field(default_factory=lambda: np.zeros(6))
    nis_incl: float = 0.0
    nis_usnd: float = 0.0
    rejected: int = 0
    refused: str = ""


SCALARS = ("t", "state", "law", "sensing", "move_id", "move_active", "faults", "estimator", "active",
           "nis_incl", "nis_usnd", "rejected", "compute_us")  # fmt: skip
VECTORS = {"q": 3, "qd": 3, "x_des": 3, "x_e": 3, "torque": 3, "cmd": 3, "est_delta": 6, "est_sigma": 6}
CHUNK = 4096
_T = struct.Struct("<d")  # t at offset 8 of the binary record
# the binary record's layout (hil.telemetry.schema._HEADER, then the vectors), as a numpy dtype
RAW = np.dtype([("version", "<u2"), ("size", "<u2"), ("seq", "<u4"), ("t", "<f8"), ("state", "u1"),
                ("law", "u1"), ("sensing", "u1"), ("move_id", "u1"), ("move_active", "u1"), ("active", "u1"),
                ("estimator", "u1"), ("pad", "u1"), ("faults", "<u4"), ("rejected", "<u4"),
                ("nis_incl", "<f8"), ("nis_usnd", "<f8")] + [(k, "<f8", (n,)) for k, n in VECTORS.items()])  # fmt: skip


class CycleLog:
    """Every cycle's binary record, in chunks of CHUNK cycles that are never copied while the loop runs: a
    buffer grown by concatenation copies everything so far at each growth (17 MB after a minute at 1 kHz, a
    few ms: missed cycles in real time). A new chunk is one allocation of 1.2 MB, every 4 s at 1 kHz."""

    def __init__(self) -> None:
        self.n = 0
        self._raw: list[bytearray] = []
        self._compute: list[NDArray[np.float64]] = []
        self.refusals: list[tuple[float, str]] = []  # (t, text) at each change of the refusal text
        self._refused = ""

    def _chunk(self, i: int) -> tuple[bytearray, NDArray[np.float64], int]:
        """The chunk that holds cycle `i` (a new one when `i` starts it) and `i`'s index in it."""
        c, j = divmod(i, CHUNK)
        if c == len(self._raw):
            self._raw.append(bytearray(CHUNK * RAW.itemsize))
            self._compute.append(np.zeros(CHUNK))
        return self._raw[c], self._compute[c], j

    def _refusal(self, t: float, text: str) -> None:
        if text != self._refused:
            self._refused = text
            self.refusals.append((t, text))

    def append_raw(self, raw: bytes, compute_us: float = 0.0, refused: str = "") -> None:
        """One cycle's binary record (`engine.record_raw()`), its compute time and its refusal text."""
        buf, compute, j = self._chunk(self.n)
        size = RAW.itemsize
        buf[j * size : (j + 1) * size] = raw
        compute[j] = compute_us
        if refused != self._refused:
            self._refusal(_T.unpack_from(raw, 8)[0], refused)
        self.n += 1

    def extend_raw(self, records: bytes, refusals: list[tuple[float, str]]) -> None:
        """Many cycles at once, as an engine's `take_log()` gives them (no compute times: a lockstep bench)."""
        size = RAW.itemsize
        k = len(records) // size
        if k * size != len(records):
            raise ValueError(f"records: whole {size}-byte records, got {len(records)} bytes")
        done = 0
        while done < k:
            buf, _, j = self._chunk(self.n)
            m = min(k - done, CHUNK - j)
            buf[j * size : (j + m) * size] = records[done * size : (done + m) * size]
            done += m
            self.n += m
        for t, text in refusals:
            self._refusal(t, text)

    def append(self, r: CycleRecord, compute_us: float = 0.0) -> None:
        from hil.telemetry.schema import pack_raw

        self.append_raw(pack_raw(0, r), compute_us, r.refused)

    def columns(self) -> dict[str, NDArray[np.float64]]:
        rec = np.frombuffer(b"".join(self._raw)[: self.n * RAW.itemsize], dtype=RAW)
        out: dict[str, NDArray[np.float64]] = {k: rec[k].astype(float) for k in SCALARS if k != "compute_us"}
        out["compute_us"] = np.concatenate([np.zeros(0), *self._compute])[: self.n]
        out.update({k: rec[k].astype(float) for k in VECTORS})
        return out

    def save(self, path: str | Path, **meta: Any) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        savez: Any = np.savez_compressed  # numpy's stub types **kwds as its own keyword arguments
        texts = (
            np.array([x for _, x in self.refusals], dtype=str) if self.refusals else np.zeros(0, dtype="<U1")
        )
        savez(
            p, **self.columns(), refused_t=np.array([t for t, _ in self.refusals], dtype=float), refused=texts
        )
        return p
