"""The bench's bus tap: every frame of a run into the CAN log and the bench's listeners, read in batches.

python-can's Notifier blocks in a receive per frame, so each of the plant's frames woke the bench's
thread: on the two-core bench machine that is a third process scheduled six times a plant step, between
the two processes whose lockstep is the run (every wake-up of a sleeping core is an inter-processor
interrupt, tens of microseconds on a virtual machine). The tap sleeps PERIOD instead and then takes
everything queued, without blocking: the frames wait in the socket's queue (they carry their receive
timestamps, so nothing downstream learns a later time), and the lockstep's own wake-ups are left alone. On the
compiled edge (hil.udp_edge) a reader thread of the edge's own drains the socket at most once a millisecond and
a batch is everything it has queued, taken in one call and unpacked here.
Measured (`hil bench run 3-jt-ideal.toml` at SCHED_FIFO 40 on the shared VM, two-process lockstep on
udp_multicast): 2.0-2.3x real time with
the Notifier, 2.6-3.1x with the batched tap.

A listener that raises stops nothing: the first error is kept (`error`) and the run reports it; a queue
that overflowed between two batches shows as frames missing from the log, which the bench checks against
the plant's step count (hil.bench.run).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import can

from hil import frames

PERIOD = 0.002  # s: at 5x real time about 30 plant frames, far inside a socket's default receive queue
ALL = -1  # recv_records' stop id that no frame has: a batch is everything queued (up to an error frame)


class BusTap:
    """Reads `bus` on a thread of its own until `stop`, handing each frame to every listener in turn."""

    def __init__(self, bus: can.BusABC, listeners: Sequence[can.Listener], period: float = PERIOD) -> None:
        self.bus, self.listeners, self.period = bus, list(listeners), period
        self.error: BaseException | None = None
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-tap", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        batch = getattr(self.bus, "recv_records", None)  # the compiled edge: all that is queued in one call
        if batch is None:
            recv = self.bus.recv
            while (msg := recv(0.0)) is not None:
                self._deliver(msg)
            return
        while (blob := batch(0.0, ALL)) is not None:
            for msg in frames.unpack(blob):  # the Messages its recv makes, without its per-frame calls
                self._deliver(msg)

    def _deliver(self, msg: can.Message) -> None:
        self.frames += 1
        for listener in self.listeners:
            try:
                listener.on_message_received(msg)
            except Exception as exc:  # a listener's bug: kept for the run's report, the log goes on
                if self.error is None:
                    self.error = exc

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self._drain()

    def stop(self) -> None:
        """Take what is still queued, then stop the listeners (the CAN log is closed here)."""
        self._stop.set()
        self._thread.join()
        self._drain()
        for listener in self.listeners:
            listener.stop()


def receipt(msg: can.Message) -> float:
    """The frame's receive time on `time.monotonic()`'s clock (python-can stamps frames with the wall
    clock), so that times taken from batched frames compare with the bench's own monotonic readings."""
    return msg.timestamp - (time.time() - time.monotonic())
