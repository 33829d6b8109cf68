"""Bus faults the kernel can produce: vcan0 taken down and brought up again under a sending controller.

The daemon's loop sends through hil.busguard: with the interface down every send fails (ENETDOWN), never
raises into the loop, is counted by reason and makes the bus fault that the controller's safety layer takes
as BUS_FAULT; with the interface up again the sends succeed and the fault clears HOLD_S later (the reset
path: tests/controller/test_safety.py). Needs root for `ip link` (the guest runs as root).
"""

from __future__ import annotations

import shutil
import subprocess

import can
import pytest

from hil.busguard import HOLD_S, BusGuard

pytestmark = pytest.mark.socketcan

CHANNEL = "vcan0"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _link(state: str) -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, state], check=True, timeout=30)


@pytest.mark.timeout(600)
def test_interface_down_and_up_is_a_bus_fault_that_clears() -> None:
    if shutil.which("ip") is None:
        pytest.skip("no ip(8) here")
    from controller.engine import make_engine
    from hil.config.controller import ControllerConfig
    from hil.frames import unpack

    engine = make_engine(ControllerConfig())
    frame = unpack(engine.neutral())[0]
    clock = Clock()
    bus = can.Bus(interface="socketcan", channel=CHANNEL)
    guard = BusGuard(bus, "test", clock=clock)
    try:
        assert guard.send(frame) and not guard.fault
        _link("down")
        try:
            results = [guard.send(frame) for _ in range(10)]
            assert results == [False] * 10  # refused, never raised
            assert guard.fault and guard.counts["interface_down"] == 10, guard.counts
            engine.bus_fault = guard.fault  # what the daemon does before each cycle
            assert engine.bus_fault
        finally:
            _link("up")
        assert guard.send(frame)
        assert guard.fault  # one good send is not the bus back
        clock.t += HOLD_S
        assert guard.send(frame) and not guard.fault
    finally:
        bus.shutdown()
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=False, timeout=30)
