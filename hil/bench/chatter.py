"""Valve chatter of a run: how busy each valve's command is while the arm holds its setpoint.

A pressure-control valve whose command keeps reversing around its mean wears its spool and wastes flow, even
when the end-effector error it causes is a few micrometres (a 17-bit encoder toggling between two counts
through the damping term: docs/controller.md, "Joint observer"). Two figures per valve, from the plant's
ground truth (the last valid command it received, every step), over the hold after the move:

  valve_chatter_hz     reversal cycles per second: direction reversals of the command by at least
                       `hysteresis` percent (the frame's 0.1 % resolution and slow drift do not count), halved
  valve_hf_rms_pct     RMS of the command's content above `cutoff` Hz (zero-phase Butterworth high-pass), %

Neither is judged: they are reported in metrics.json and the paper's summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

HOLD_AFTER = 0.5  # s after the end of the commanded motion: past the paper's 0.4 s settling
CUTOFF_HZ = 20.0  # above the arm's closed-loop modes (5-8 Hz), below the quantisation limit cycle (30-60 Hz)
HYSTERESIS_PCT = 0.5  # five steps of VALVE_CMD's 0.1 % resolution
MIN_WINDOW = 0.2  # s: a shorter hold says nothing about a 20 Hz band


def reversal_hz(x: Array, dt: float, hysteresis: float) -> float:
    """Cycles per second of `x` reversing direction by at least `hysteresis` (a swing smaller than that from
    the last extreme is not a reversal): reversals / 2 / duration."""
    if len(x) < 2:
        return 0.0
    reversals = 0
    direction = 0  # +1 rising, -1 falling, 0 not yet moved by the hysteresis either way
    hi = lo = extreme = float(x[0])
    for v in x.tolist():
        if direction == 0:
            hi, lo = max(hi, v), min(lo, v)
            if v - lo >= hysteresis:
                direction, extreme = 1, v
            elif hi - v >= hysteresis:
                direction, extreme = -1, v
        elif direction > 0:
            if v > extreme:
                extreme = v
            elif extreme - v >= hysteresis:
                reversals, direction, extreme = reversals + 1, -1, v
        elif v < extreme:
            extreme = v
        elif v - extreme >= hysteresis:
            reversals, direction, extreme = reversals + 1, 1, v
    return reversals / 2.0 / (dt * (len(x) - 1))


def hf_rms(x: Array, dt: float, cutoff: float) -> float:
    """RMS of `x` above `cutoff` Hz: a fourth-order Butterworth high-pass run forward and back (no phase)."""
    from scipy.signal import butter, sosfiltfilt  # (scipy.signal only where a run is judged)

    sos = butter(4, cutoff, btype="highpass", fs=1.0 / dt, output="sos")
    return float(np.sqrt(np.mean(sosfiltfilt(sos, np.asarray(x, dtype=float)) ** 2)))


@dataclass(frozen=True)
class ValveChatter:
    hz: tuple[float, float, float]  # reversal cycles per second, per valve (yaw, shoulder, elbow)
    hf_rms_pct: tuple[float, float, float]  # %, above CUTOFF_HZ


def valve_chatter(cols: dict[str, Array], t_from: float) -> ValveChatter | None:
    """The chatter of the truth's valve commands from `t_from` to the end of the run, over the steps with the
    valves active; None when that hold is shorter than MIN_WINDOW."""
    t = cols["t"].ravel()
    hold = (t >= t_from) & (cols["valves_active"].ravel() > 0.5)
    if np.count_nonzero(hold) < 2:
        return None
    th = t[hold]
    if th[-1] - th[0] < MIN_WINDOW:
        return None
    dt = float(np.median(np.diff(th)))
    cmd = cols["cmd"][hold]
    hz = tuple(reversal_hz(cmd[:, j], dt, HYSTERESIS_PCT) for j in range(3))
    rms = tuple(hf_rms(cmd[:, j], dt, CUTOFF_HZ) for j in range(3))
    return ValveChatter(hz=(hz[0], hz[1], hz[2]), hf_rms_pct=(rms[0], rms[1], rms[2]))
