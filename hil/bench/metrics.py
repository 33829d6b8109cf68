"""Metrics of a run, from the plant's ground truth only (never from the controller's estimate).

The reference is the nominal move: a straight line in the inertial frame from the commanded start to the
target (both relative to the shoulder at the vehicle's reference pose), timed by the operator's move
command. Against it: the maximum end-effector error during the move, the steady-state error (mean over the
last `ss_window` of the run), the settling time (the last moment after the end of the commanded motion at
which the end-effector is outside `band` of its steady state), the vehicle's peak heave and pitch, and each
valve's chatter during the hold after the move (hil.bench.chatter; reported, not judged).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.bench.chatter import HOLD_AFTER, valve_chatter
from hil.trajectory import Line, Profile

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Reference:
    start: Array  # m, inertial frame
    target: Array  # m, inertial frame
    t_move: float  # s, plant time at which the move starts
    duration: float  # s
    profile: Profile = "one_minus_cos"

    def line(self) -> Line:
        return Line(self.start, self.target, self.t_move, self.duration, self.profile)

    @property
    def t_end(self) -> float:
        return self.t_move + self.duration


@dataclass(frozen=True)
class Metrics:
    max_error_mm: float
    steady_state_mm: float
    settling_s: float
    error_at_start_mm: float
    peak_heave_mm: float
    peak_pitch_mrad: float
    peak_roll_mrad: float
    settled: bool  # False when the end-effector never stayed inside the band before the run ended
    # per valve (yaw, shoulder, elbow) from HOLD_AFTER after the move; None when the hold is too short
    valve_chatter_hz: tuple[float, float, float] | None = None  # reversal cycles per second
    valve_hf_rms_pct: tuple[float, float, float] | None = None  # % RMS above 20 Hz

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def error_series(cols: dict[str, Array], ref: Reference) -> tuple[Array, Array]:
    """(t, |x_e - x_des| in m) for every plant step."""
    t = cols["t"]
    line = ref.line()
    des = np.array([line.at(float(x))[0] for x in t])
    return t, np.linalg.norm(cols["ee"] - des, axis=1)


def compute(cols: dict[str, Array], ref: Reference, band: float = 5e-4, ss_window: float = 0.3) -> Metrics:
    t, err = error_series(cols, ref)
    moving = (t >= ref.t_move) & (t <= ref.t_end)
    if not np.any(moving):
        raise ValueError(f"the run ends at {t[-1]:.3f} s, before the move at {ref.t_move:.3f} s")
    if t[-1] < ref.t_end + ss_window:
        raise ValueError(
            f"the run ends at {t[-1]:.3f} s: too soon after the move ({ref.t_end:.3f} s) to settle"
        )
    ee = cols["ee"]
    ss = ee[t >= t[-1] - ss_window].mean(axis=0)
    after = t >= ref.t_end
    outside = after & (np.linalg.norm(ee - ss, axis=1) > band)
    idx = np.flatnonzero(outside)
    settling = float(t[idx[-1]] + (t[1] - t[0]) - ref.t_end) if len(idx) else 0.0
    settled = not (len(idx) and t[idx[-1]] >= t[-1] - ss_window)
    i0 = int(np.searchsorted(t, ref.t_move))
    chatter = valve_chatter(cols, ref.t_end + HOLD_AFTER) if "cmd" in cols else None
    return Metrics(
        max_error_mm=float(err[moving].max() * 1e3),
        steady_state_mm=float(np.linalg.norm(ss - ref.target) * 1e3),
        settling_s=settling,
        error_at_start_mm=float(err[min(i0, len(err) - 1)] * 1e3),
        peak_heave_mm=float(np.abs(cols["q"][:, 2]).max() * 1e3),
        peak_pitch_mrad=float(np.abs(cols["rpy"][:, 1]).max() * 1e3),
        peak_roll_mrad=float(np.abs(cols["rpy"][:, 0]).max() * 1e3),
        settled=settled,
        valve_chatter_hz=chatter.hz if chatter else None,
        valve_hf_rms_pct=chatter.hf_rms_pct if chatter else None,
    )
