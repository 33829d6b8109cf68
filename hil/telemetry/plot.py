"""`hil telemetry plot`: a live plot of the end-effector error |x_des - x_e| from controller/state.

The subscriber callback only appends to a bounded deque; the matplotlib animation (GUI thread) redraws
from it, so a slow display never holds a Zenoh thread. It follows the key with zenoh.ext (history: the
plot starts with the daemon's last seconds). Imported only by that command: nothing else needs
matplotlib's interactive backends.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from typing import Any

import zenoh

from hil.telemetry.keys import Keys
from hil.telemetry.reliable import Follower


class ErrorSeries:
    """The last `n` (t, error mm) points, fed from a Zenoh callback."""

    def __init__(self, n: int = 2000) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=n)
        self.lock = threading.Lock()
        self.state = ""

    def on_sample(self, sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.points.append((float(doc["t"]), 1e3 * float(doc["ee_error"])))
            self.state = f"{doc['state']} {doc['law']}/{doc['sensing']} move {doc['move_id']}"

    def snapshot(self) -> tuple[list[float], list[float], str]:
        with self.lock:
            return [p[0] for p in self.points], [p[1] for p in self.points], self.state


def run_plot(session: zenoh.Session, keys: Keys, window: float = 10.0) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation

    series = ErrorSeries()
    follower = Follower(session, (keys.state,), lambda _, s: series.on_sample(s))
    fig, ax = plt.subplots(figsize=(8, 4))
    (line,) = ax.plot([], [], lw=1.2)
    ax.set_xlabel("controller time (s)")
    ax.set_ylabel("end-effector error (mm)")
    ax.grid(True, alpha=0.3)

    def update(_: int) -> list[Any]:
        t, e, state = series.snapshot()
        line.set_data(t, e)
        if t:
            ax.set_xlim(max(t[0], t[-1] - window), max(t[-1], t[0] + 1e-3))
            ax.set_ylim(0.0, max(1.0, 1.1 * max(e)))
        ax.set_title(f"{keys.state}: {state}")
        return [line]

    anim = FuncAnimation(fig, update, interval=100, cache_frame_data=False)
    try:
        plt.show()
    finally:
        del anim
        follower.close()
