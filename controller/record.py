"""The daemon's own record of every cycle (what it received, estimated and commanded), as column arrays
written to a .npz at exit: the reference the telemetry and replay tests compare against. The refusal text
(why an enable or a move was refused) is kept as it changes, `refused_t` and `refused`, so a bench run's
verdict can give the controller's own reason (hil.bench.verdict)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.core import CycleRecord

SCALARS = ("t", "state", "law", "sensing", "move_id", "move_active", "faults", "estimator", "active",
           "nis_incl", "nis_usnd", "rejected", "compute_us")  # fmt: skip
VECTORS = {"q": 3, "qd": 3, "x_des": 3, "x_e": 3, "torque": 3, "cmd": 3, "est_delta": 6, "est_sigma": 6}
CHUNK = 4096


class CycleLog:
    def __init__(self) -> None:
        self.n = 0
        self._s = {k: np.zeros(CHUNK) for k in SCALARS}
        self._v = {k: np.zeros((CHUNK, n)) for k, n in VECTORS.items()}
        self.refusals: list[tuple[float, str]] = []  # (t, text) at each change of the refusal text
        self._refused = ""

    def append(self, r: CycleRecord, compute_us: float = 0.0) -> None:
        if self.n == len(self._s["t"]):
            self._s = {k: np.concatenate((a, np.zeros(CHUNK))) for k, a in self._s.items()}
            self._v = {k: np.concatenate((a, np.zeros((CHUNK, a.shape[1])))) for k, a in self._v.items()}
        i = self.n
        for k, a in self._s.items():
            a[i] = compute_us if k == "compute_us" else float(getattr(r, k))
        for k, b in self._v.items():
            b[i] = getattr(r, k)
        if r.refused != self._refused:
            self._refused = r.refused
            self.refusals.append((r.t, r.refused))
        self.n += 1

    def columns(self) -> dict[str, NDArray[np.float64]]:
        out: dict[str, NDArray[np.float64]] = {k: a[: self.n] for k, a in self._s.items()}
        out.update({k: b[: self.n] for k, b in self._v.items()})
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
