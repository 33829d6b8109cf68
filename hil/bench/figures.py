"""PNG figures of bench runs (matplotlib, headless): a single run, and the paper's Fig. 3, 4, 6 and 7.

matplotlib is not thread-safe (its text layout and mathtext parser share state), and `hil bench paper`
runs scenarios two at a time in threads: every figure is drawn under one lock. Two runs that finished
together drew at once and one died in a mathtext ParseException (`make demo` on a fresh clone).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from hil.bench.metrics import Reference, error_series

Array = NDArray[np.float64]


F = TypeVar("F", bound=Callable[..., Path])
_DRAWING = threading.Lock()


def _one_at_a_time(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Path:
        with _DRAWING:
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _shade(ax: Any, ref: Reference) -> None:
    ax.axvspan(ref.t_move, ref.t_end, color="0.92", zorder=0, label="commanded motion")


@_one_at_a_time
def run_figure(cols: dict[str, Array], ref: Reference, title: str, path: Path, rec: dict[str, Array]) -> Path:
    """End-effector error, vehicle heave and pitch, valve commands of one run."""
    t, err = error_series(cols, ref)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    _shade(ax[0], ref)
    ax[0].plot(t, err * 1e3, lw=1.2, label="|x_e - x_e,des| (ground truth)")
    ax[0].axhline(20, color="C3", ls="--", lw=0.8, label="spec: 20 mm max")
    ax[0].set_ylabel("end-effector error [mm]")
    ax[0].set_yscale("symlog", linthresh=1.0)
    ax[0].legend(loc="upper right", fontsize=8)
    _shade(ax[1], ref)
    ax[1].plot(t, cols["q"][:, 2] * 1e3, label="heave z [mm]")
    ax[1].plot(t, cols["q"][:, 0] * 1e3, label="forward x [mm]")
    ax[1].plot(t, cols["rpy"][:, 1] * 1e3, label="pitch [mrad]")
    ax[1].set_ylabel("vehicle")
    ax[1].legend(loc="upper right", fontsize=8)
    _shade(ax[2], ref)
    for j, name in enumerate(("yaw", "shoulder", "elbow")):
        ax[2].plot(t, cols["cmd"][:, j], lw=0.8, label=f"valve {name} [%]")
    ax[2].set_ylabel("valve command [%]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    # fixed margins: tight_layout measured every tick label first, a third of the figure's 0.4 s of CPU
    # (one per run: nine in `make demo`)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.94, bottom=0.07, hspace=0.1)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@_one_at_a_time
def compare_figure(
    runs: list[tuple[str, dict[str, Array], Reference]], title: str, path: Path, what: str = "error"
) -> Path:
    """Several runs on one axis: the end-effector error (Fig. 3, 6, 7) or the vehicle's linear motion (Fig. 4)."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if runs:
        ax.axvspan(0.0, runs[0][2].duration, color="0.92", zorder=0, label="commanded motion")
    for label, cols, ref in runs:
        t = cols["t"] - ref.t_move
        if what == "error":
            _, err = error_series(cols, ref)
            ax.plot(t, err * 1e3, lw=1.2, label=label)
        else:
            for k, axis in ((2, "z"), (0, "x")):
                ax.plot(t, cols["q"][:, k] * 1e3, lw=1.2, label=f"{label}: vehicle {axis}")
    if what == "error":
        ax.axhline(20, color="C3", ls="--", lw=0.8, label="spec: 20 mm")
        ax.set_ylabel("end-effector error [mm]")
    else:
        ax.set_ylabel("vehicle displacement [mm]")
    ax.set_xlabel("time from the start of the move [s]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
