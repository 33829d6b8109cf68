"""Consistency monitor of the vehicle estimator: is the filter still telling the truth about the tilt?

A consistent filter's normalised innovation squared (NIS) of the inclinometer, y^T S^-1 y, is chi-square with
2 degrees of freedom, frame by frame and independent, so its sum over a sliding window of N frames is
chi-square with 2N: a sum beyond chi2.ppf(p, 2N) says the innovations are larger than the filter believes,
i.e. its estimate (or its confidence in it) is wrong. Frame by frame the Mahalanobis gate handles outliers and
the filter's own reset ("lost, not a bad sensor"); the window sees what the gate cannot: innovations that stay
too large, gated or taken, as they do when the estimate runs away (the pitch estimate of the issue 15 case ran
to 0.06-0.2 rad against a true 1.4-15 mrad). Every frame counts, gated or not.

The sum must stay beyond its bound for `consistency_persist` seconds before the filter is declared diverged:
the faults the gate is there for (an inclinometer stuck or noisy for 0.3 s mid-move) inflate the window for
their duration plus the window's length and then end, and the move stays within its spec through them
(docs/reliability.md), so they must not stop it. A covariance that has run away (a tilt sigma beyond
`max_tilt_sigma`) is diverged at once, whatever the innovations say (a huge S makes every NIS small).

On divergence the controller stops commanding from the estimate (controller.core: the sensing mode degrades,
the arm holds where it is, ESTIMATOR_DIVERGED is announced).
"""

from __future__ import annotations

from collections import deque

import scipy.stats

from hil.config.controller import EstimatorConfig


def window_bound(cfg: EstimatorConfig) -> float:
    """chi2.ppf(p, 2N): the bound of the inclinometer's NIS summed over N frames (2 values a frame)."""
    return float(scipy.stats.chi2.ppf(cfg.consistency_probability, 2 * cfg.consistency_window))


class ConsistencyMonitor:
    def __init__(self, cfg: EstimatorConfig) -> None:
        self.window = cfg.consistency_window
        self.bound = window_bound(cfg)
        self.persist = cfg.consistency_persist
        self.max_var = cfg.max_tilt_sigma**2
        self._nis: deque[float] = deque(maxlen=self.window)
        self.nis_sum = 0.0  # over the window (once it is full)
        self._beyond_since: float | None = None

    def reset(self) -> None:
        self._nis.clear()
        self.nis_sum = 0.0
        self._beyond_since = None

    def frame(self, nis: float, now: float) -> None:
        """One inclinometer frame's NIS (gated or taken)."""
        self._nis.append(nis)
        if len(self._nis) < self.window:
            return
        s = 0.0
        for v in self._nis:  # summed afresh in order (no running sum to drift, the same in both engines)
            s += v
        self.nis_sum = s
        if s > self.bound:
            if self._beyond_since is None:
                self._beyond_since = now
        else:
            self._beyond_since = None

    def diverged(self, now: float, var_roll: float, var_pitch: float) -> bool:
        """Whether the window has been beyond its bound for `persist` s, or a tilt variance beyond its limit."""
        if (
            var_roll > self.max_var
            or var_pitch > self.max_var
            or var_roll != var_roll
            or var_pitch != var_pitch
        ):
            return True
        return self._beyond_since is not None and now - self._beyond_since >= self.persist - 1e-9
