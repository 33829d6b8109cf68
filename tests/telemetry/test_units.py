"""The pieces without a bench: the binary layout, the JSON forms, request parsing, the goal inbox, and
the publisher's promise that a stalled subscriber never holds the loop."""

from __future__ import annotations

import json
import linecache
import sys
import threading
import time
from types import FrameType

import numpy as np
import pytest
import zenoh

from controller.goals import Goal, GoalInbox, Verdict
from controller.record import CycleRecord
from hil.config.common import TelemetryConfig, ZenohConfig
from hil.telemetry.keys import Keys
from hil.telemetry.operator import parse_request
from hil.telemetry.publisher import Telemetry
from hil.telemetry.schema import RAW_SIZE, SCHEMAS, estimate_json, pack_raw, state_json, unpack_raw
from hil.telemetry.session import open_session, release
from tests.telemetry.conftest import Collector


def record(seed: int) -> CycleRecord:
    rng = np.random.default_rng(seed)
    return CycleRecord(t=0.123, state=2, law=1, sensing=0, move_id=4, move_active=True, faults=1 << 9,
                       estimator=0, active=True, q=rng.normal(size=3), qd=rng.normal(size=3),
                       x_des=rng.normal(size=3), x_e=rng.normal(size=3), torque=rng.normal(size=3),
                       cmd=rng.normal(size=3), est_delta=rng.normal(size=6), est_sigma=rng.random(6),
                       nis_incl=0.5, nis_usnd=1.5, rejected=3, refused="")  # fmt: skip


def test_binary_round_trip_is_exact() -> None:
    r = record(1)
    data = pack_raw(7, r)
    assert len(data) == RAW_SIZE == 288
    c = unpack_raw(data)
    assert c["seq"] == 7 and c["t"] == r.t and c["state"] == 2 and c["move_active"] is True
    for k in ("q", "qd", "x_des", "x_e", "torque", "cmd", "est_delta", "est_sigma"):
        assert np.array_equal(c[k], getattr(r, k))
    with pytest.raises(ValueError, match="schema"):
        unpack_raw(data[:-8])


def test_json_forms_name_the_enums_and_keep_the_values() -> None:
    c = unpack_raw(pack_raw(1, record(2)))
    s = json.loads(json.dumps(state_json(c)))
    assert s["state"] == "ENABLED" and s["law"] == "JT" and s["sensing"] == "IDEAL"
    assert s["q"] == c["q"] and s["ee_error"] == pytest.approx(
        np.linalg.norm(np.subtract(c["x_des"], c["x_e"]))
    )
    assert set(s) <= set(SCHEMAS["state"]["properties"])
    assert set(estimate_json(c)) <= set(SCHEMAS["estimate"]["properties"])


@pytest.mark.parametrize(
    ("body", "expect"),
    [
        (b'{"target": [1, 0, 0.3], "duration": 1.5}', Goal("target", target=(1.0, 0.0, 0.3), duration=1.5)),
        (b'{"move": "paper"}', Goal("move", move="paper")),
        (b'{"move": 2}', Goal("move", move=2)),
        (b'{"enable": false}', Goal("disable")),
        (b'{"target": [1, 0, 0.3], "move": 1}', "exactly one"),
        (b'{"target": [1, 0, 0.3], "duration": 0}', "duration"),
        (b'{"frobnicate": 1}', "frobnicate"),
        (b"not json", "request"),
    ],
)
def test_requests_parse_or_say_why_not(body: bytes, expect: Goal | str) -> None:
    got = parse_request(body)
    if isinstance(expect, Goal):
        assert got == expect
    else:
        assert isinstance(got, str) and expect in got


def test_inbox_is_bounded_and_a_late_verdict_is_discarded() -> None:
    inbox = GoalInbox(size=2)
    a, b, c = (inbox.submit(Goal("move", move=i)) for i in range(3))
    assert c.wait(0) == Verdict(False, "busy: too many requests waiting for the next cycle")
    assert a.wait(0.0) is None  # the submitter gave up: the loop must not apply it any more
    assert a.cancelled and not a.resolve(Verdict(True))
    assert b.resolve(Verdict(True, "ok")) and b.wait(0) == Verdict(True, "ok")


def test_a_stalled_subscriber_never_holds_the_loop(endpoint: str, vehicle: str) -> None:
    """Every offer returns while the only subscriber is stuck in its callback (the loop runs to the end);
    what the publisher cannot get rid of is dropped at the bounded hand-off or by Zenoh, and counted."""
    keys = Keys("mobman", vehicle)
    sub_session = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    release_cb, entered = threading.Event(), threading.Event()

    def stuck(_: zenoh.Sample) -> None:
        entered.set()
        release_cb.wait(60)

    sub = sub_session.declare_subscriber(keys.raw, stuck)
    tcfg = TelemetryConfig(vehicle=vehicle, queue=64, zenoh=ZenohConfig(connect=(endpoint,)))
    tel = Telemetry(open_session(tcfg.zenoh), keys, tcfg, "{}", None)
    rec = record(3)
    try:
        for i in range(200):
            rec.t = i * 1e-3
            tel.offer(rec)
        assert entered.wait(30), "the subscriber never got a sample"
        for i in range(200, 20200):  # with the subscriber stuck in its callback
            rec.t = i * 1e-3
            tel.offer(rec)
        assert tel.offered == 20200 and not release_cb.is_set()
    finally:
        release_cb.set()
        tel.close()
        release(sub, sub_session)
    c = tel.counters()
    assert c["offered"] == c["dropped"] + c["published_raw"] + c["errors"]


def test_echo_lines_are_readable_and_the_commands_are_registered() -> None:
    from hil.cli import build_parser
    from hil.telemetry.cli import _line
    from hil.telemetry.schema import health_json

    c = unpack_raw(pack_raw(5, record(4)))
    keys = Keys("mobman", "v0")
    assert "ENABLED JT/IDEAL move 4 (moving)" in _line(keys.state, state_json(c))
    assert "estimate OK" in _line(keys.estimate, estimate_json(c))
    assert "faults TRACKING_ERROR" in _line(keys.health, health_json(c, "", {"dropped": 0}, final=True))
    args = build_parser().parse_args(["telemetry", "goal", "--move", "paper", "--vehicle", "v7"])
    assert args.move == "paper" and args.vehicle == "v7" and args.fn.__name__ == "cmd_goal"
    args = build_parser().parse_args(["telemetry", "goal", "--disable"])
    assert args.enable is False


def test_the_publisher_parks_while_a_cycle_computes(endpoint: str, vehicle: str) -> None:
    """Between begin_cycle and offer the publisher thread waits at the gate with a sample queued (it holds
    no GIL the loop needs); the offer that ends the cycle lets that sample and the cycle's own go out."""
    keys = Keys("mobman", vehicle)
    sub_session = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    got = Collector()
    sub = sub_session.declare_subscriber(keys.raw, lambda s: got.add(unpack_raw(s.payload.to_bytes())["seq"]))
    tcfg = TelemetryConfig(vehicle=vehicle, zenoh=ZenohConfig(connect=(endpoint,)))
    tel = Telemetry(open_session(tcfg.zenoh), keys, tcfg, "{}", None)
    rec = record(5)
    try:
        tel.offer(rec)  # seq 0: the link is up once it arrives
        got.wait_for(lambda s: s == 0, 10)
        tel.begin_cycle()
        tel._dq.append((1, pack_raw(1, rec), ""))  # a sample still queued when the cycle began
        tel._wake.set()
        thread = tel._thread
        deadline = time.monotonic() + 10
        while True:  # the thread's own frame says where it is: parked at a gate
            frame = sys._current_frames().get(thread.ident or -1)
            if frame is not None and "with self._gate" in _line(frame):
                break
            assert time.monotonic() < deadline, "the publisher never reached the gate"
            time.sleep(1e-3)
        assert tel.published_raw == 1 and tel.backlog == 1  # parked with the sample, nothing published
        tel.offered = 2
        tel.offer(rec)  # seq 2 ends the cycle
        got.wait_for(lambda s: s == 2, 10)
        assert got.items == [0, 1, 2]
    finally:
        tel.close()
        release(sub, sub_session)


def _line(frame: FrameType) -> str:
    return linecache.getline(frame.f_code.co_filename, frame.f_lineno)
