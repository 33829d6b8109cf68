"""The bench's batched bus tap (hil.bench.buslog): every frame reaches every listener in order, a failing
listener is reported without losing the log, and a log that lost frames fails the run instead of passing
on a partial record."""

from __future__ import annotations

import functools
import time
from pathlib import Path

import can
import pytest

from hil.bench import buslog
from hil.bench import run as bench_run
from hil.bench.cli import load_scenario
from hil.bench.run import run_scenario


class _Keep(can.Listener):
    def __init__(self, fail_at: int | None = None) -> None:
        self.ids: list[int] = []
        self.fail_at = fail_at
        self.stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        self.ids.append(msg.arbitration_id)
        if len(self.ids) == self.fail_at:
            raise RuntimeError("listener bug")

    def stop(self) -> None:
        self.stopped = True


def test_every_frame_reaches_every_listener_in_order(virtual_spec: str) -> None:
    channel = virtual_spec.split(":", 1)[1]
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        good, bad = _Keep(), _Keep(fail_at=3)
        tap = buslog.BusTap(rx, [bad, good])
        for i in range(500):
            tx.send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
        tap.stop()  # takes what is still queued
    assert good.ids == list(range(500)) and bad.ids == list(range(500))  # the failing one goes on too
    assert tap.frames == 500 and good.stopped and bad.stopped
    assert isinstance(tap.error, RuntimeError)


class _KeepAll(_Keep):
    def __init__(self) -> None:
        super().__init__()
        self.msgs: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.msgs.append(msg)


def test_the_tap_on_the_compiled_edge_gets_the_messages_python_cans_bus_gives(udp_spec: str) -> None:
    """The tap reads the compiled edge (its reader thread) in batches of all that is queued: the listeners get
    the Messages python-can's own bus gives them a frame a call, error, remote and extended frames among them."""
    from hil.bus import open_bus

    sent = [
        can.Message(arbitration_id=i % 0x800, data=bytes([i % 256]), is_extended_id=False) for i in range(300)
    ]
    sent[7] = can.Message(arbitration_id=0x40, data=bytes(8), is_error_frame=True, is_extended_id=False)
    sent[8] = can.Message(arbitration_id=0x123ABC, data=b"x", is_extended_id=True)
    sent[9] = can.Message(arbitration_id=0x55, is_remote_frame=True, dlc=3, is_extended_id=False)
    with open_bus(udp_spec) as tx, open_bus(udp_spec, edge="compiled", reader=True) as edge, \
            open_bus(udp_spec) as ref:  # fmt: skip
        keep = [_KeepAll(), _KeepAll()]
        taps = [buslog.BusTap(edge, [keep[0]]), buslog.BusTap(ref, [keep[1]])]
        for m in sent:
            tx.send(m)
        deadline = time.monotonic() + 30.0
        while min(t.frames for t in taps) < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)  # polling the taps' counts, not synchronising anything
        for t in taps:
            t.stop()
    a, b = keep[0].msgs, keep[1].msgs
    assert len(a) == len(b) == len(sent)
    assert all(x.equals(y, timestamp_delta=None, check_channel=False) for x, y in zip(a, b, strict=True))
    assert all(x.equals(m, timestamp_delta=None, check_channel=False) for x, m in zip(a, sent, strict=True))


def test_a_receipt_time_is_on_the_monotonic_clock() -> None:
    msg = can.Message(timestamp=time.time() - 0.25)
    assert buslog.receipt(msg) == pytest.approx(time.monotonic() - 0.25, abs=0.01)


@pytest.mark.slow
def test_a_log_that_lost_frames_is_an_error_not_a_pass(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, udp_spec: str
) -> None:
    """A tap that reads only every 3 s, without the edge's reader thread, lets the socket's queue overflow: the
    run is ERROR, named."""
    monkeypatch.setattr(bench_run, "BusTap", functools.partial(buslog.BusTap, period=3.0))
    real_open = bench_run.open_bus
    monkeypatch.setattr(bench_run, "open_bus", lambda spec, **kw: real_open(spec, **(kw | {"reader": False})))
    res = run_scenario(
        load_scenario("ci-vcan-short.toml"), tmp_path, bus=udp_spec, progress=False, plots=False
    )
    assert res.rc == bench_run.EXIT_INFRA and not res.passed
    assert any("the bench's CAN log lost frames" in f for f in res.failures), res.failures
