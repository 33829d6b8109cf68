"""Fault injection: which configured faults act on a target at a given plant time.

Faults are data (`FaultConfig` in the plant configuration); the sensor models and the runner ask this
schedule what to do, so one place decides when a fault is on.
"""

from __future__ import annotations

from hil.config.plant import FaultConfig, FaultKind, FaultTarget


class FaultSchedule:
    def __init__(self, faults: tuple[FaultConfig, ...]) -> None:
        self.faults = faults
        self._by_target: dict[str, list[FaultConfig]] = {}
        for f in faults:
            self._by_target.setdefault(f.target, []).append(f)

    def active(self, target: FaultTarget, kind: FaultKind, t: float) -> FaultConfig | None:
        """The first fault of `kind` acting on `target` at time t (start <= t < start + duration)."""
        if not self.faults:  # the common case, asked ~25 times per step
            return None
        for f in self._by_target.get(target, ()):
            if f.kind == kind and f.start <= t < f.start + f.duration:
                return f
        return None

    def dropped(self, target: FaultTarget, t: float) -> bool:
        """No frame from `target` at t: its own dropout, or the whole bus silent."""
        if not self.faults:
            return False
        return self.active(target, "dropout", t) is not None or self.active("bus", "silence", t) is not None

    def corrupt_probability(self, target: FaultTarget, t: float) -> float:
        if not self.faults:
            return 0.0
        p = 0.0
        for tgt in (target, "bus"):
            f = self.active(tgt, "corrupt", t)
            if f is not None:
                p = max(p, f.magnitude)
        return p
