"""The pieces without a bench: the binary layout, the JSON forms, request parsing, the goal inbox, and
the publisher's promise that a stalled subscriber never holds the loop."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from controller.goals import Goal, GoalInbox, Verdict
from controller.record import CycleRecord
from hil.config.common import SidecarConfig, TelemetryConfig, ZenohConfig
from hil.telemetry.keys import Keys
from hil.telemetry.link import TelemetryLink, off_the_loop
from hil.telemetry.operator import parse_request
from hil.telemetry.ring import REFUSED_MAX, Ring, W
from hil.telemetry.schema import RAW_SIZE, SCHEMAS, estimate_json, pack_raw, state_json, unpack_raw
from hil.telemetry.session import open_session, release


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
    tel = TelemetryLink(tcfg)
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


def test_the_ring_keeps_order_and_a_full_ring_drops_and_counts() -> None:
    """The loop's hand-off (hil.telemetry.ring), producer and consumer on two mappings of one memfd as the
    daemon and its sidecar have them: records and refusals come out in order, a full ring refuses at once
    and counts, a freed slot is reused."""
    prod, fd = Ring.create(4)
    cons = Ring(fd, 4)
    os.close(fd)
    recs = [pack_raw(i, record(i)) for i in range(8)]
    long = "enable refused: " + "é" * 300  # longer than a slot holds: cut at a character boundary
    assert [prod.put(r, long if i == 1 else "") for i, r in enumerate(recs[:6])] == [True] * 4 + [False] * 2
    assert prod.dropped == 2 and prod.backlog == 4
    got = cons.take(3)
    assert (
        [raw for raw, _ in got] == recs[:3] and got[0][1] == "" and got[1][1].startswith("enable refused: é")
    )
    assert len(got[1][1].encode()) <= REFUSED_MAX and "\ufffd" not in got[1][1]
    assert [prod.put(r, "x") for r in (recs[6], recs[7], recs[0], recs[1])] == [True] * 3 + [False]
    rest = cons.take(10)
    assert [raw for raw, _ in rest] == [recs[3], recs[6], recs[7], recs[0]] and rest[1][1] == "x"
    assert cons.take(10) == [] and prod.backlog == 0 and cons.q[W] == 7 and prod.dropped == 3
    prod.close()
    cons.close()


def test_the_loop_goes_on_when_the_sidecar_dies(vehicle: str, endpoint: str) -> None:
    """Control never depends on telemetry: with its sidecar killed the loop's offers still return at once,
    every sample the full ring cannot take is counted as dropped, and close reports it."""
    tcfg = TelemetryConfig(vehicle=vehicle, queue=8, zenoh=ZenohConfig(listen=(endpoint,)))
    tel = TelemetryLink(tcfg)
    tel._proc.kill()
    tel._proc.wait(30)
    rec = record(6)
    for _ in range(100):
        tel.offer(rec)
    tel.close()
    c = tel.counters()
    assert c["offered"] == 100 and c["dropped"] == 92 and c["published_raw"] == 0


def test_in_lockstep_a_full_ring_waits_for_the_sidecar_and_nothing_is_dropped(
    vehicle: str, endpoint: str
) -> None:
    """A lockstep cycle may wait (virtual time): 500 cycles offered as fast as the loop can into a ring of 8
    slots, which the sidecar empties every 5 ms, all arrive; without the wait about 490 would be dropped."""
    tcfg = TelemetryConfig(vehicle=vehicle, queue=8, zenoh=ZenohConfig(listen=(endpoint,)))
    tel = TelemetryLink(tcfg)
    rec = record(7)
    for _ in range(500):
        tel.make_room()
        tel.offer(rec)
    tel.close()
    c = tel.counters()
    assert (c["offered"], c["dropped"], c["published_raw"]) == (500, 0, 500), c
    assert tel.waits > 0 and tel.wait_timeouts == 0


def test_a_stuck_sidecar_holds_a_lockstep_loop_for_one_bound_then_it_drops(
    vehicle: str, endpoint: str
) -> None:
    """A sidecar that takes nothing (stopped) costs the loop one wait of `lockstep_wait_s`, not one a cycle:
    the samples the full ring cannot take are dropped and counted; once the sidecar has emptied the ring
    the waiting is armed again and nothing more is lost."""
    tcfg = TelemetryConfig(
        vehicle=vehicle, queue=8, lockstep_wait_s=0.05, zenoh=ZenohConfig(listen=(endpoint,))
    )
    tel = TelemetryLink(tcfg)
    rec = record(8)
    os.kill(tel.pid, signal.SIGSTOP)
    try:
        for _ in range(100):
            tel.make_room()
            tel.offer(rec)
        assert (tel.waits, tel.wait_timeouts, tel.dropped) == (1, 1, 92)
    finally:
        os.kill(tel.pid, signal.SIGCONT)
    t_end = time.monotonic() + 30.0
    while tel.backlog and time.monotonic() < t_end:  # a condition, with a deadline: the sidecar catching up
        time.sleep(0.005)
    assert tel.backlog == 0
    for _ in range(200):
        tel.make_room()
        tel.offer(rec)
    tel.close()
    c = tel.counters()
    assert (c["offered"], c["dropped"], c["published_raw"]) == (300, 92, 208), c
    assert tel.wait_timeouts == 1


def test_the_sidecar_and_all_its_threads_run_below_the_loop(vehicle: str, endpoint: str) -> None:
    """[telemetry.sidecar]: every thread of the sidecar, Zenoh's too (started after the setting, once a
    subscriber's link is up and samples flow), has the policy, the added niceness and the CPUs configured;
    the daemon's rule keeps it off the loop's CPUs."""
    cpu = min(os.sched_getaffinity(0))
    sc = SidecarConfig(policy="batch", nice=5, cpu_affinity=(cpu,))
    keys = Keys("mobman", vehicle)
    sub_s = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    got = threading.Semaphore(0)
    sub = sub_s.declare_subscriber(keys.raw, lambda _: got.release())
    tel = TelemetryLink(TelemetryConfig(vehicle=vehicle, zenoh=ZenohConfig(connect=(endpoint,)), sidecar=sc))
    try:
        tel.offer(record(1))
        assert got.acquire(timeout=30)  # a sample went through the sidecar's Zenoh threads
        pid = tel._proc.pid
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        assert len(tids) > 3  # the interpreter and Zenoh's runtimes
        nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 5)
        for tid in tids:
            assert os.sched_getscheduler(tid) == os.SCHED_BATCH, tid
            assert os.getpriority(os.PRIO_PROCESS, tid) == nice, tid
            assert os.sched_getaffinity(tid) == {cpu}, tid
    finally:
        tel.close()
        release(sub, sub_s)
    mine = os.sched_getaffinity(0)
    assert off_the_loop(TelemetryConfig(), None).sidecar.cpu_affinity is None  # no pinned loop: any CPU
    assert off_the_loop(TelemetryConfig(), tuple(mine)).sidecar.cpu_affinity is None  # none left: any
    if len(mine) > 1:
        loop = (max(mine),)
        assert off_the_loop(TelemetryConfig(), loop).sidecar.cpu_affinity == tuple(sorted(mine - set(loop)))
    assert off_the_loop(TelemetryConfig(sidecar=sc), (cpu,)).sidecar.cpu_affinity == (cpu,)  # as configured
