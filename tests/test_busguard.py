"""The bus edge (hil.busguard): error frames, error-passive / bus-off and failing sends are caught, counted
by reason and turned into a fault that clears when the bus is back; the controller's safety layer takes that
fault as BUS_FAULT (tests/controller/test_safety.py).

Simulated on the host: a virtual bus whose `send` fails the way SocketCAN fails (python-can's
CanOperationError with the errno), error frames as SocketCAN delivers them, a bus whose python-can state
goes error-passive. The real interface taken down and up is tests/socketcan/test_bus_faults_vcan.py.
"""

from __future__ import annotations

import errno

import can
import pytest

from hil.busguard import HOLD_S, BusGuard, error_frame_reason, send_failure_reason


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FailingBus(can.BusABC):
    """A bus whose sends fail with `errno` while `failing`, and that delivers the frames put in `rx`."""

    def __init__(self) -> None:
        self.failing: int | None = None
        self.rx: list[can.Message] = []
        self.bus_state = can.BusState.ACTIVE
        super().__init__(channel="fake")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing is not None:
            raise can.CanOperationError(f"Failed to transmit: [Errno {self.failing}]", self.failing)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.pop(0) if self.rx else None), False

    @property
    def state(self) -> can.BusState:
        return self.bus_state


def _error_frame(cls: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, data=data, is_error_frame=True, is_extended_id=False)


@pytest.mark.parametrize(("code", "reason"), [(errno.ENOBUFS, "tx_queue_full"), (errno.ENETDOWN, "interface_down"),
                                              (errno.ENODEV, "interface_gone"), (errno.EIO, "send_failed")])  # fmt: skip
def test_a_failing_send_is_counted_by_reason_and_faults_until_the_bus_is_back(code: int, reason: str) -> None:
    bus, clock = FailingBus(), Clock()
    g = BusGuard(bus, clock=clock)
    frame = can.Message(arbitration_id=0x20, data=bytes(8), is_extended_id=False)
    assert g.send(frame) and not g.fault
    bus.failing = code
    for _ in range(5):
        assert not g.send(frame)  # never raised into the loop
        clock.t += 0.001
    assert g.fault and g.counts == {reason: 5} and g.reason() == reason
    bus.failing = None
    assert g.send(frame) and g.fault  # one good send is not the bus back
    clock.t += HOLD_S
    assert g.send(frame) and not g.fault
    bus.shutdown()


def test_os_errors_and_python_can_errors_name_the_same_reasons() -> None:
    assert send_failure_reason(OSError(errno.ENOBUFS, "No buffer space available")) == "tx_queue_full"
    assert send_failure_reason(can.CanOperationError("Transmit buffer full")) == "tx_queue_full"
    assert send_failure_reason(can.CanOperationError("x", errno.ENETDOWN)) == "interface_down"


@pytest.mark.parametrize(("cls", "data", "reason", "stays"), [
    (0x40, bytes(8), "bus_off", True),
    (0x04, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]), "error_passive", True),
    (0x20, bytes(8), "no_ack", False),
    (0x08, bytes(8), "protocol", False),
])  # fmt: skip
def test_error_frames_are_counted_never_delivered(cls: int, data: bytes, reason: str, stays: bool) -> None:
    bus, clock = FailingBus(), Clock()
    g = BusGuard(bus, clock=clock)
    ok = can.Message(arbitration_id=0x30, data=bytes(8), is_extended_id=False)
    bus.rx = [_error_frame(cls, data), ok]
    assert g.recv(0.0) is None and g.recv(0.0) is ok
    assert error_frame_reason(_error_frame(cls, data)) == reason and g.counts == {reason: 1}
    clock.t += 10 * HOLD_S
    assert g.fault is stays  # bus-off / error-passive last until the controller says it restarted
    bus.rx = [_error_frame(0x100)]  # CAN_ERR_RESTARTED
    g.recv(0.0)
    clock.t += 10 * HOLD_S
    assert not g.fault
    bus.shutdown()


class StatelessBus(FailingBus):
    """A backend without a state of its own (python-can's default BusABC.state, always ACTIVE: SocketCAN's)."""

    state = can.BusABC.state  # type: ignore[assignment]


@pytest.mark.parametrize(("cls", "data"), [(0x40, bytes(8)), (0x04, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))])
def test_a_bus_off_by_error_frame_outlasts_the_cycles_state_polls(cls: int, data: bytes) -> None:
    """The daemon polls the bus state every cycle; on a backend whose python-can state knows nothing (always
    ACTIVE) that poll must not end a bus-off / error-passive that an error frame reported: it lasts until
    CAN_ERR_RESTARTED, then HOLD_S of clean traffic."""
    bus, clock = StatelessBus(), Clock()
    g = BusGuard(bus, clock=clock)
    bus.rx = [_error_frame(cls, data)]
    assert g.recv(0.0) is None
    for _ in range(200):  # 200 cycles of 1 ms, 2 HOLD_S
        g.poll_state()
        clock.t += 0.001
        assert g.fault
    bus.rx = [_error_frame(0x100)]  # CAN_ERR_RESTARTED
    g.recv(0.0)
    clock.t += HOLD_S
    g.poll_state()
    assert not g.fault
    bus.shutdown()


def test_python_can_bus_state_error_passive_and_bus_off() -> None:
    bus, clock = FailingBus(), Clock()
    g = BusGuard(bus, clock=clock)
    g.poll_state()
    assert not g.fault
    bus.bus_state = can.BusState.ERROR
    g.poll_state()
    clock.t += 10 * HOLD_S
    assert g.fault and g.counts == {"bus_off": 1}
    g.poll_state()
    assert g.counts == {"bus_off": 1}  # one episode, counted once
    bus.bus_state = can.BusState.ACTIVE
    g.poll_state()
    assert not g.fault
    bus.shutdown()
