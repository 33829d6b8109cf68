"""python-can's udp_multicast bus with a compiled edge: the same group, port, socket options and datagrams
(python-can's msgpack map per frame), so every python-can node on the group sees no difference.

Why: in two-process lockstep the plant and the controller exchange ~3-7 frames a step, and python-can's
udp_multicast spends ~15 us of interpreter on a send and ~10 us on a receive (msgpack through a dict into a
`Message`, a `select` per frame); that, more than the bus, held the bench under 5x real time. Here
(native/hil/udp_edge.cpp) a step's frames leave in one sendmmsg and arrive through recvmmsg, decoded by
msgpack-c and filtered in C++, and cross to Python as the 24-byte records (hil.frames) the engines speak.

`UdpEdgeBus` is a `can.BusABC`: `recv`/`send` work as on any python-can bus (a `Message` each), and the
runners' `hil.busguard.BusGuard` uses `recv_record`/`send_records` when the bus has them (and `recv_records`:
a lockstep runner takes a step's frames up to the one it waits for in one call). python-can's own
`UdpMulticastBus` stays the reference edge (`bus_edge = "python"` in either node's configuration); the tests
hold the two equal datagram for datagram (tests/native/test_udp_edge.py) and run for run.

Differences from python-can, all deliberate:
* a receive with a timeout of 0 returns the next frame that passes the filters among all that have arrived
  (python-can gives up at the first filtered-out one);
* a send that the socket refuses is reported with its errno (python-can wraps it in a CanOperationError
  without one).
"""

from __future__ import annotations

from typing import Any

import can

from hil import _native
from hil.frames import pack, unpack


def exact_ids(filters: can.typechecking.CanFilters | None) -> list[int] | None:
    """The standard ids of python-can exact-match filters (hil.bus.filters_for), None for no filters."""
    if filters is None:
        return None
    ids = []
    for f in filters:
        if f.get("can_mask") != 0x7FF or f.get("extended", False) or not 0 <= f["can_id"] < 0x800:
            raise ValueError(f"the compiled udp_multicast edge takes exact standard-id filters, not {f}")
        ids.append(int(f["can_id"]))
    return ids


class UdpEdgeBus(can.BusABC):
    """A python-can bus on a udp_multicast group through hil._native.UdpEdge (see the module docstring)."""

    def __init__(
        self,
        channel: str,
        port: int,
        hop_limit: int = 0,
        can_filters: can.typechecking.CanFilters | None = None,
        rcvbuf: int = 0,
        reader: bool = False,
        **kwargs: Any,
    ) -> None:
        """`reader`: a thread of the edge's own (C++, no GIL) takes every datagram as it arrives (at most once a
        millisecond: not woken by each burst of a lockstep step), for a consumer on a Python thread that may wait
        behind the GIL for longer than the socket's queue lasts (the bench's tap: at 6x real time ~40 000 frames
        a second, while the run beside it draws its figures)."""
        ids = exact_ids(can_filters)
        super().__init__(channel, can_filters=None, **kwargs)  # filtered in C++, before Python sees a frame
        self._edge = _native.UdpEdge(channel, port, hop_limit, rcvbuf, ids)
        if reader:
            self._edge.start_reader()
        self.channel_info = f"udp_multicast (compiled edge) {channel}:{port}"
        self.send_records = self._edge.send  # type: ignore[method-assign]  # the hot path: no frame of ours

    # -- the runners' fast paths (hil.busguard) ----------------------------------------------------------------
    def recv_record(self, timeout: float | None) -> bytes | None:
        """The next accepted frame as one hil.frames record, None at the timeout.

        Raises can.CanOperationError for a datagram python-can could not unpack (as its recv does), OSError
        when the socket fails."""
        try:
            return self._edge.recv(timeout)  # type: ignore[no-any-return]
        except _native.DatagramError as exc:
            raise can.CanOperationError("could not unpack received message") from exc

    def recv_records(self, timeout: float | None, stop_id: int) -> bytes | None:
        """`recv_record`, then every frame already arrived up to and including the first of id `stop_id` (the
        frame a runner's cycle waits for) or an error frame, in one blob of records: a step's frames in one call
        (None at the timeout). A frame after the stop stays queued, so the batches split the stream where a
        frame-by-frame runner would start its cycle (a stop_id of -1: everything queued, the bench's tap)."""
        try:
            return self._edge.recv_batch(timeout, stop_id)  # type: ignore[no-any-return]
        except _native.DatagramError as exc:
            raise can.CanOperationError("could not unpack received message") from exc

    def send_records(self, records: bytes) -> tuple[int, int, int]:
        """Send hil.frames records: (sent, refused, errno of the first refusal or 0; -1 for an FD frame, refused
        before the socket as python-can refuses it on a bus opened with fd=False)."""
        return self._edge.send(records)  # type: ignore[no-any-return]

    def edge_stats(self) -> dict[str, int]:
        """Datagrams received, accepted, filtered out, dropped as FD, malformed."""
        return self._edge.stats()  # type: ignore[no-any-return]

    # -- python-can's bus API ----------------------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rec = self.recv_record(timeout)
        if rec is None:
            return None, True
        return unpack(rec)[0], True  # channel None: python-can's takes the sender's, and ours send None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        sent, _, err = self.send_records(pack((msg,)))
        if not sent:
            raise can.CanOperationError(f"failed to send via socket (errno {err})", err)

    def fileno(self) -> int:
        return self._edge.fileno()  # type: ignore[no-any-return]

    def shutdown(self) -> None:
        super().shutdown()
        self._edge.close()
