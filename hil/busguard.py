"""The bus edge's watch: error frames, error-passive / bus-off and failing sends, caught, counted, logged.

A runner receives and sends through a `BusGuard` instead of the python-can bus itself. Nothing here raises
into a control loop: a failed send (python-can's CanError, or an OSError: ENOBUFS when the controller's
transmit queue is full because the bus is off or unplugged, ENETDOWN when the interface is down, ENODEV
when it vanished) and a failing receive are counted by reason, logged once per episode with the reason,
and reported through `fault`, which the controller feeds to its safety layer as BUS_FAULT (FAULT with
neutral valves; FAULT_RESET returns to READY once `fault` is clear again, i.e. the bus is back).

`fault` is set while the bus reports error-passive or bus-off (python-can's `BusState`, or an error frame
saying so) and for `HOLD_S` after the last error frame or failed send: one good send does not prove the bus
is back, a tenth of a second (100 controller cycles) of clean traffic does.
"""

from __future__ import annotations

import errno
import logging
import os
import time
from collections import Counter
from collections.abc import Callable

import can

from hil.frames import ERROR, SIZE, pack, unpack

log = logging.getLogger("hil.busguard")

HOLD_S = 0.100  # the fault stays this long after the last error (clean traffic before it clears)
_NEVER = -float("inf")  # `_t_error` before the first error
# SocketCAN error-frame classes (linux/can/error.h): the bits of an error frame's id
CAN_ERR_TX_TIMEOUT, CAN_ERR_LOSTARB, CAN_ERR_CRTL, CAN_ERR_PROT = 0x1, 0x2, 0x4, 0x8
CAN_ERR_TRX, CAN_ERR_ACK, CAN_ERR_BUSOFF, CAN_ERR_BUSERROR, CAN_ERR_RESTARTED = 0x10, 0x20, 0x40, 0x80, 0x100
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # data[1]: RX / TX error-passive
_ERRNO_REASON = {
    errno.ENOBUFS: "tx_queue_full",  # bus off, no ACK (unplugged): the kernel's queue filled up
    errno.ENETDOWN: "interface_down",
    errno.ENODEV: "interface_gone",
    errno.ENXIO: "interface_gone",
}


def error_frame_reason(m: can.Message) -> str:
    """The reason an error frame gives, most severe first (bus-off, error-passive, then the rest)."""
    cls = int(m.arbitration_id)
    data = bytes(m.data)
    if cls & CAN_ERR_BUSOFF:
        return "bus_off"
    if cls & CAN_ERR_CRTL and len(data) > 1 and data[1] & CAN_ERR_CRTL_PASSIVE:
        return "error_passive"
    if cls & CAN_ERR_RESTARTED:
        return "restarted"
    for bit, name in ((CAN_ERR_TX_TIMEOUT, "tx_timeout"), (CAN_ERR_ACK, "no_ack"), (CAN_ERR_PROT, "protocol"),
                      (CAN_ERR_TRX, "transceiver"), (CAN_ERR_BUSERROR, "bus_error"),
                      (CAN_ERR_CRTL, "controller"), (CAN_ERR_LOSTARB, "lost_arbitration")):  # fmt: skip
        if cls & bit:
            return name
    return "error_frame"


def send_failure_reason(exc: BaseException) -> str:
    code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
    if isinstance(code, int) and code in _ERRNO_REASON:
        return _ERRNO_REASON[code]
    if "buffer" in str(exc).lower():
        return "tx_queue_full"
    return "send_failed"


class BusGuard:
    """Receive and send through `bus`, catching what the bus does wrong (see the module docstring)."""

    def __init__(
        self, bus: can.BusABC, name: str = "bus", clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.bus = bus
        self.name = name
        self.clock = clock
        self.counts: Counter[str] = Counter()  # reason -> count
        self._t_error = _NEVER
        self._state_bad = False  # error-passive / bus-off, from an error frame or python-can's BusState
        self._episode = False  # a fault logged and not yet logged as over
        self.sent = 0
        # the bus's record paths where it has them (hil.udp_edge), looked up once: they run for every frame
        self._recv_record = getattr(bus, "recv_record", None)
        self._recv_records = getattr(bus, "recv_records", None)
        self._send_records = getattr(bus, "send_records", None)
        # python-can's default `state` (a backend without one of its own: socketcan, udp_multicast, virtual, the
        # compiled edge) is always ACTIVE whatever the controller did: it says nothing, so it clears nothing
        self._state_fixed = getattr(type(bus), "state", None) is can.BusABC.state

    # -- what went wrong -------------------------------------------------------------------------------------
    def _error(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        self._t_error = self.clock()
        if not self._episode:
            self._episode = True
            log.error("%s: bus fault: %s (%s)", self.name, reason, detail)

    @property
    def fault(self) -> bool:
        """The bus is faulted now (error-passive / bus-off, or an error within the last HOLD_S)."""
        if not self._state_bad and self._t_error == _NEVER:  # nothing ever went wrong: no clock read
            return False
        bad = self._state_bad or self.clock() - self._t_error < HOLD_S
        if not bad and self._episode:
            self._episode = False
            log.warning("%s: bus back after %s", self.name, dict(self.counts))
        return bad

    def reason(self) -> str:
        """The most frequent reason so far ("" when nothing went wrong)."""
        return self.counts.most_common(1)[0][0] if self.counts else ""

    def poll_state(self) -> None:
        """python-can's view of the controller's state, where the backend has one (pcan, kvaser, ...). Where it
        has none (python-can's default, always ACTIVE: SocketCAN among them) the error frames alone set and clear
        the state: a bus-off lasts until the controller reports CAN_ERR_RESTARTED, not until the next cycle's
        poll (which, read as ACTIVE, used to end every bus-off HOLD_S after its error frame)."""
        if self._state_fixed:
            return
        try:
            state = self.bus.state
        except (NotImplementedError, AttributeError, can.CanError, OSError):
            return
        bad = state in (can.BusState.PASSIVE, can.BusState.ERROR)
        if bad and not self._state_bad:
            self._error(
                "bus_off" if state == can.BusState.ERROR else "error_passive", f"bus state {state.name}"
            )
        self._state_bad = bad

    # -- the bus -------------------------------------------------------------------------------------------------
    def recv(self, timeout: float | None) -> can.Message | None:
        """The next data frame, or None; error frames are counted (and make the fault), never returned."""
        try:
            m = self.bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self._error(
                send_failure_reason(exc).replace("send_failed", "recv_failed"), " ".join(str(exc).split())
            )
            return None
        if m is not None and m.is_error_frame:
            self._error_frame(m)
            return None
        return m

    def _error_frame(self, m: can.Message) -> None:
        reason = error_frame_reason(m)
        if reason in ("bus_off", "error_passive"):
            self._state_bad = True
        elif reason == "restarted":
            self._state_bad = False
        self._error(reason, f"error frame id 0x{int(m.arbitration_id):X} data {bytes(m.data).hex()}")

    def recv_record(self, timeout: float | None) -> bytes | None:
        """`recv` as one hil.frames record (what the engines take): through the bus's own `recv_record` where
        it has one (hil.udp_edge), else a python-can Message packed."""
        fast = self._recv_record
        if fast is None:
            m = self.recv(timeout)
            return pack((m,)) if m is not None else None
        try:
            rec: bytes | None = fast(timeout)
        except (can.CanError, OSError) as exc:
            self._error(
                send_failure_reason(exc).replace("send_failed", "recv_failed"), " ".join(str(exc).split())
            )
            return None
        if rec is not None and rec[5] & ERROR:  # the record's flags byte (hil.frames.RECORD)
            self._error_frame(unpack(rec)[0])
            return None
        return rec

    def recv_records(self, timeout: float | None, stop_id: int) -> bytes | None:
        """`recv_record`, and with it every frame already arrived up to and including the first of id `stop_id`,
        in one blob (hil.udp_edge.UdpEdgeBus.recv_records; one record a call on a bus without it): a lockstep
        runner hands a step's frames to its engine in one call. Error frames are taken out as `recv_record`
        takes them (the edge ends a batch at one, so only the last can be); None when nothing came, or only that."""
        fast = self._recv_records
        if fast is None:
            return self.recv_record(timeout)
        try:
            blob: bytes | None = fast(timeout, stop_id)
        except (can.CanError, OSError) as exc:
            self._error(
                send_failure_reason(exc).replace("send_failed", "recv_failed"), " ".join(str(exc).split())
            )
            return None
        if blob is not None and blob[5 - SIZE] & ERROR:  # the last record's flags byte (hil.frames.RECORD)
            self._error_frame(unpack(blob[-SIZE:])[0])
            return blob[:-SIZE] or None
        return blob

    def send_records(self, records: bytes) -> int:
        """`send` of every hil.frames record (a step's frames at once where the bus can, hil.udp_edge); the
        number sent. A refused frame is counted and logged as in `send`, and the rest still go."""
        fast = self._send_records
        if fast is None:
            return sum(self.send(m) for m in unpack(records))
        sent, refused, err = fast(records)
        self.sent += sent
        detail = os.strerror(err) if err > 0 else "cannot send FD message over bus with CAN FD disabled"
        for _ in range(refused):  # counted per frame, as `send` counts them
            self._error(_ERRNO_REASON.get(err, "send_failed"), detail)
        return int(sent)

    def send(self, m: can.Message) -> bool:
        """Send `m`; False (counted, logged) when the bus refuses it."""
        try:
            self.bus.send(m)
        except (can.CanError, OSError) as exc:
            self._error(send_failure_reason(exc), " ".join(str(exc).split()))
            return False
        self.sent += 1
        return True

    def shutdown(self) -> None:
        self.bus.shutdown()
