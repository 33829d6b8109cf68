"""The compiled udp_multicast edge (hil.udp_edge, native/hil/udp_edge.cpp) against python-can's own bus.

Held equal two ways: datagram for datagram (hypothesis: what the edge sends is byte for byte what
python-can's `pack_message` sends for the same frame, and every datagram, valid or not, decodes to what
python-can's `unpack_message(check=True)` makes of it, or is refused where python-can refuses it), and on
live sockets (frames cross between the two kinds of bus in both directions, filters deliver the same ids,
junk, FD frames and error frames are handled as python-can's bus and hil.busguard handle them).
"""

from __future__ import annotations

import errno
import os
import signal
import socket
import time
from collections.abc import Iterator
from typing import Any

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil import _native, frames
from hil.bus import open_bus, parse_spec
from hil.busguard import BusGuard
from hil.contract import Contract
from hil.udp_edge import UdpEdgeBus

KEYS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
        "data", "is_fd", "bitrate_switch", "error_state_indicator")  # fmt: skip


def reference(datagram: bytes) -> bytes | str | None:
    """What python-can's udp_multicast bus (fd=False) and a runner's hil.frames.pack make of a datagram:
    its record (timestamp 0), "fd" when the bus drops it, None when either refuses it."""
    try:
        m = unpack_message(datagram, replace={"timestamp": 0.0}, check=True)
        rec = frames.pack((m,))
    except Exception:
        return None
    return "fd" if m.is_fd else rec


# -- datagram for datagram -----------------------------------------------------------------------------------
records = st.builds(
    lambda ext, fid, dlc, data, remote, error, t: frames.RECORD.pack(
        fid if ext else fid & 0x7FF, dlc, (frames.EXTENDED if ext else 0) | (frames.REMOTE if remote else 0)
        | (frames.ERROR if error else 0), 0, data, t),
    st.booleans(), st.integers(0, 0x1FFFFFFF), st.integers(0, 8), st.binary(min_size=8, max_size=8),
    st.booleans(), st.booleans(), st.floats(0, 2e9, allow_nan=False),
)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(records)
def test_a_frame_goes_out_as_the_datagram_python_can_sends(rec: bytes) -> None:
    assert _native.encode_datagram(rec) == pack_message(frames.unpack(rec)[0])


def test_every_message_of_the_dbc_crosses_as_python_can_sends_it(contract: Contract) -> None:
    for name, info in contract.info.items():
        m = can.Message(arbitration_id=info.frame_id, data=bytes(range(info.length)), is_extended_id=False)
        rec = frames.pack((m,))
        datagram = _native.encode_datagram(rec)
        assert datagram == pack_message(m), name
        assert _native.decode_datagram(datagram) == rec, name  # timestamps 0 both


def _wild() -> st.SearchStrategy[Any]:
    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.integers(-2, 12),
        st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4), st.binary(max_size=12),
    )  # fmt: skip
    return st.recursive(
        scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=2),
        max_leaves=4,
    )  # fmt: skip


_REALISTIC = {
    "arbitration_id": st.one_of(st.integers(0, 0x800), st.integers(0x1FFFFFFE, 0x20000000)),
    "dlc": st.one_of(st.integers(0, 9), st.none(), st.floats(0, 9)),
    "data": st.one_of(st.binary(max_size=10), st.lists(st.integers(0, 256), max_size=9), st.none()),
    "is_extended_id": st.booleans(),
    "is_remote_frame": st.booleans(),
    "is_error_frame": st.booleans(),
    "is_fd": st.booleans(),
    "bitrate_switch": st.booleans(),
    "error_state_indicator": st.booleans(),
    "timestamp": st.floats(0, 2e9),
    "channel": st.one_of(st.none(), st.text(max_size=6), st.integers(0, 3)),
}


@st.composite
def message_dicts(draw: st.DrawFn) -> dict[str, Any]:
    """python-can's map, key by key: mostly plausible values, some wild ones, keys left out or unexpected."""
    d: dict[str, Any] = {}
    for k in KEYS:
        choice = draw(st.integers(0, 9))
        if choice == 0:
            continue  # left out: python-can's default
        d[k] = draw(_wild()) if choice == 1 else draw(_REALISTIC[k])
    if draw(st.integers(0, 15)) == 0:
        d[draw(st.sampled_from(["is_rx", "check", "bogus"]))] = draw(st.booleans())
    return d


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message_dicts())
def test_a_datagram_decodes_as_python_can_decodes_it(d: dict[str, Any]) -> None:
    datagram = msgpack.packb(d, use_bin_type=True)
    assert _native.decode_datagram(datagram) == reference(datagram), d


@settings(max_examples=600, deadline=None)
@given(st.binary(max_size=64))
def test_any_bytes_decode_as_python_can_decodes_them(datagram: bytes) -> None:
    assert _native.decode_datagram(datagram) == reference(datagram)


VALID = pack_message(can.Message(arbitration_id=0x120, data=b"\x01\x02", is_extended_id=False))


@pytest.mark.parametrize(
    "datagram",
    [
        VALID + b"\x00",  # trailing bytes
        VALID[:-3],  # truncated
        b"\x81\xa7channel\xa2\xc3\x28",  # a str that is not UTF-8
        b"\x81\xa7channel\x81\x01\x02",  # a nested map with an int key (strict_map_key)
        b"\x81\xa7channel\xd5\xff\x00\x00",  # a timestamp extension of 2 bytes
        b"\x81\xa7channel\xd6\xff\x00\x00\x00\x00",  # ... and a valid one of 4
        b"\x81\xa4data\xc1",  # a reserved byte
        msgpack.packb({"data": {}}),  # bytearray({}) is empty: accepted
        msgpack.packb({"data": 3, "dlc": 3}),  # bytearray(3): three zeros
        msgpack.packb({"data": b"ab", "dlc": float("nan"), "is_remote_frame": True}),
        msgpack.packb({"arbitration_id": 5.0, "is_fd": True}),  # python-can takes it, a record cannot
        msgpack.packb({"arbitration_id": True, "data": [True, 255]}),
        msgpack.packb([1, 2]),
        b"",
    ],
)
def test_edge_cases_decode_as_python_can_decodes_them(datagram: bytes) -> None:
    assert _native.decode_datagram(datagram) == reference(datagram)


# -- live sockets ----------------------------------------------------------------------------------------------
@pytest.fixture
def pair(udp_spec: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """python-can's bus and the compiled edge on one group, neither filtering."""
    ref, edge = open_bus(udp_spec), open_bus(udp_spec, edge="compiled")
    assert isinstance(edge, UdpEdgeBus) and not isinstance(ref, UdpEdgeBus)
    yield ref, edge
    ref.shutdown()
    edge.shutdown()


def _frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x10, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0x55, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x20, data=bytes(8), is_error_frame=True, is_extended_id=False),
    ]


def _same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=None, check_channel=False)


def _take(bus: can.BusABC, n: int) -> list[can.Message]:
    out = []
    while len(out) < n and (m := bus.recv(2.0)) is not None:
        out.append(m)
    return out


def test_frames_cross_from_the_edge_to_python_can_and_back(pair: tuple[can.BusABC, can.BusABC]) -> None:
    ref, edge = pair
    sent = _frames()
    t0 = time.time()
    assert edge.send_records(frames.pack(sent)) == (len(sent), 0, 0)
    got_ref, got_edge = (
        _take(ref, len(sent)),
        _take(edge, len(sent)),
    )  # the edge hears itself, as python-can does
    for m in sent:
        ref.send(m)
    back, echo = _take(edge, len(sent)), _take(ref, len(sent))
    t1 = time.time()
    for got in (got_ref, got_edge, back, echo):
        assert [_same(a, b) for a, b in zip(got, sent, strict=True)] == [True] * len(sent)
        assert all(t0 <= m.timestamp <= t1 for m in got)  # the kernel's receive time on the wall clock
    assert ref.recv(0.0) is None and edge.recv(0.0) is None


def test_a_burst_arrives_whole_and_in_order(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """More frames than one receive takes (64 a recvmmsg, 4 of them a drain): none lost, none reordered."""
    _, edge = pair
    assert isinstance(edge, UdpEdgeBus)
    burst = [can.Message(arbitration_id=i % 0x800, data=i.to_bytes(2, "little"), is_extended_id=False)
             for i in range(600)]  # fmt: skip
    assert edge.send_records(frames.pack(burst)) == (600, 0, 0)
    got = []
    while len(got) < 600 and (rec := edge.recv_record(1.0)) is not None:
        got.append(bytes(frames.unpack(rec)[0].data))
    assert got == [bytes(m.data) for m in burst]


def test_a_reader_thread_loses_nothing_while_python_is_busy(udp_spec: str) -> None:
    """Ten times what the socket's queue holds, while this thread (the consumer) is busy sending it: the edge's
    own reader thread takes every frame; without it the queue overflows (the test's control).

    Sent as bursts that each fit the socket's queue, the next one once the reader has taken the last from the
    socket (its datagram count, not a sleep): on a loaded 2-core machine a thread may be descheduled for longer
    than an unpaced 6000-frame burst takes to overflow any queue, and that is the scheduler, not the edge."""
    s = parse_spec(udp_spec)
    assert s.port is not None
    burst = frames.pack([can.Message(arbitration_id=0x21, data=bytes(8), is_extended_id=False)] * 100)
    with open_bus(udp_spec, edge="compiled") as tx, \
            UdpEdgeBus(s.channel, s.port, rcvbuf=256 * 1024, reader=True) as threaded, \
            UdpEdgeBus(s.channel, s.port, rcvbuf=256 * 1024) as plain:  # fmt: skip
        assert isinstance(tx, UdpEdgeBus)
        for k in range(1, 61):
            tx.send_records(burst)
            deadline = time.monotonic() + 30.0
            while threaded.edge_stats()["datagrams"] < 100 * k and time.monotonic() < deadline:
                os.sched_yield()
        counts = []
        for bus in (threaded, plain):
            n = 0
            while bus.recv_record(0.2) is not None:
                n += 1
            counts.append(n)
    assert counts[0] == 6000 and counts[1] < 6000, counts


def test_an_ipv6_group_works_as_python_cans(udp_spec: str) -> None:
    port = parse_spec(udp_spec).port
    spec = f"udp_multicast:[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:{port}"  # python-can's default group
    with open_bus(spec) as ref, open_bus(spec, edge="compiled") as edge:
        m = can.Message(arbitration_id=0x12, data=b"ab", is_extended_id=False)
        edge.send(m)
        ref.send(m)
        assert [_same(x, m) for x in _take(ref, 2) + _take(edge, 2)] == [True] * 4


def test_the_filters_deliver_what_python_can_filters_deliver(udp_spec: str) -> None:
    names = ("VALVE_CMD", "BENCH_SYNC")
    with open_bus(udp_spec, receive=names) as ref, open_bus(udp_spec, receive=names, edge="compiled") as edge, \
            open_bus(udp_spec) as tx:  # fmt: skip
        from hil.contract import default_contract

        ids = [default_contract().info[n].frame_id for n in names]
        msgs = [
            can.Message(arbitration_id=i, data=bytes(2), is_extended_id=False) for i in range(0x7F0, 0x800)
        ]
        msgs += [
            can.Message(arbitration_id=i, data=b"\x07", is_extended_id=ext) for i in ids for ext in (0, 1)
        ]
        for m in msgs:
            tx.send(m)
        want = [m for m in msgs if m.arbitration_id in ids and not m.is_extended_id]
        for bus in (ref, edge):
            got = _take(bus, len(want))
            assert [(m.arbitration_id, m.is_extended_id) for m in got] == [
                (m.arbitration_id, False) for m in want
            ]
            assert bus.recv(0.05) is None
        assert isinstance(edge, UdpEdgeBus)
        assert edge.edge_stats()["filtered"] == len(msgs) - len(want)


def test_junk_is_a_receive_error_on_both_and_nothing_after_it_is_lost(pair: tuple[can.BusABC, can.BusABC],
                                                                     udp_spec: str) -> None:  # fmt: skip
    ref, edge = pair
    s = parse_spec(udp_spec)
    good = can.Message(arbitration_id=0x42, data=b"\x09", is_extended_id=False)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        raw.sendto(b"\x93junk", (s.channel, s.port))
        raw.sendto(pack_message(good), (s.channel, s.port))
    for bus in (ref, edge):
        g = BusGuard(bus)
        assert g.recv_record(2.0) is None and g.counts["recv_failed"] == 1 and g.fault
        rec = g.recv_record(2.0)
        assert rec is not None and _same(frames.unpack(rec)[0], good)


def test_fd_frames_are_dropped_on_receive_and_refused_on_send(pair: tuple[can.BusABC, can.BusABC],
                                                              udp_spec: str) -> None:  # fmt: skip
    ref, edge = pair
    with can.Bus(interface="udp_multicast", channel=parse_spec(udp_spec).channel, port=parse_spec(udp_spec).port,
                 hop_limit=0, fd=True) as fd_bus:  # fmt: skip
        fd_bus.send(can.Message(arbitration_id=0x30, data=bytes(12), is_fd=True, is_extended_id=False))
        fd_bus.send(can.Message(arbitration_id=0x31, data=b"\x01", is_extended_id=False))
    for bus in (ref, edge):
        got = _take(bus, 1)
        assert [m.arbitration_id for m in got] == [0x31]
    fd_rec = frames.RECORD.pack(0x32, 8, frames.FD, 0, bytes(8), 0.0)
    ok_rec = frames.pack([can.Message(arbitration_id=0x33, data=b"", is_extended_id=False)])
    g = BusGuard(edge)
    assert g.send_records(fd_rec + ok_rec + fd_rec) == 1  # the refused ones counted, the good one went
    assert g.counts["send_failed"] == 2 and g.fault
    assert [m.arbitration_id for m in _take(ref, 1)] == [0x33]


def test_an_error_frame_through_the_edge_faults_the_guard(pair: tuple[can.BusABC, can.BusABC]) -> None:
    ref, edge = pair
    ref.send(can.Message(arbitration_id=0x40, data=bytes(8), is_error_frame=True, is_extended_id=False))
    g = BusGuard(edge)
    assert g.recv_record(2.0) is None
    assert g.counts["bus_off"] == 1 and g.fault


def _untimed(blob: bytes) -> list[tuple[Any, ...]]:
    return [r[:-1] for r in frames.RECORD.iter_unpack(blob)]


def test_a_batch_ends_at_its_stop_frame_or_an_error_frame_and_loses_nothing(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    """recv_records (a lockstep runner's receive): the frames that have arrived up to and including the first of
    the stop id, in one blob; a frame after it waits for the next call, an error frame ends a batch and is taken
    out (counted) by the guard; concatenated, the batches are the stream a frame-by-frame receive gives."""
    ref, edge = pair
    stop = 0x400
    stream = [can.Message(arbitration_id=i, data=bytes([i & 0xFF]), is_extended_id=False)
              for i in (0x10, 0x11, stop, 0x12, 0x40, 0x13, stop, 0x14)]  # fmt: skip
    stream[4] = can.Message(arbitration_id=0x40, data=bytes(8), is_error_frame=True, is_extended_id=False)
    for m in stream:
        ref.send(m)
    want = frames.pack([m for m in stream if not m.is_error_frame])
    g = BusGuard(edge)
    batches: list[bytes] = []
    for _ in range(len(stream)):
        if sum(len(b) for b in batches) == len(want):
            break
        blob = g.recv_records(2.0, stop)
        if blob is not None:
            batches.append(blob)
    assert _untimed(b"".join(batches)) == _untimed(want)
    for b in batches:
        ids = [r[0] for r in frames.RECORD.iter_unpack(b)]
        assert stop not in ids[:-1], ids  # never past a stop frame
    assert g.counts["bus_off"] == 1 and g.fault
    assert g.recv_records(0.0, stop) is None


def test_a_datagram_that_does_not_decode_ends_a_batch_and_fails_the_next_receive(
    pair: tuple[can.BusABC, can.BusABC], udp_spec: str
) -> None:
    _, edge = pair
    s = parse_spec(udp_spec)
    good = [can.Message(arbitration_id=0x42 + k, data=b"\x09", is_extended_id=False) for k in range(2)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        for d in (pack_message(good[0]), b"\x93junk", pack_message(good[1])):
            raw.sendto(d, (s.channel, s.port))
    g = BusGuard(edge)
    first = g.recv_records(2.0, 0x400)
    assert first is not None and _untimed(first) == _untimed(frames.pack(good[:1]))
    assert g.recv_records(2.0, 0x400) is None and g.counts["recv_failed"] == 1
    last = g.recv_records(2.0, 0x400)
    assert last is not None and _untimed(last) == _untimed(frames.pack(good[1:]))


def test_a_bus_without_batches_gives_one_frame_a_call(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """python-can's own bus (the reference edge): recv_records falls back to recv_record."""
    ref, edge = pair
    sent = _frames()[:3]
    edge.send_records(frames.pack(sent))
    g = BusGuard(ref)
    got = [g.recv_records(2.0, 0x7FF) for _ in sent]
    assert [_untimed(b) for b in got if b is not None] == [_untimed(frames.pack([m])) for m in sent]


def test_a_send_on_a_closed_edge_is_counted_with_its_reason(udp_spec: str) -> None:
    edge = open_bus(udp_spec, edge="compiled")
    assert isinstance(edge, UdpEdgeBus)
    edge.shutdown()
    g = BusGuard(edge)
    assert edge.send_records(frames.pack(_frames()[:2])) == (0, 2, errno.EBADF)
    assert g.send_records(frames.pack(_frames()[:2])) == 0 and g.counts["send_failed"] == 2


def test_a_wait_ends_at_its_timeout_and_a_signal_handler_runs_inside_it(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    _, edge = pair
    assert isinstance(edge, UdpEdgeBus)
    assert edge.recv_record(0.0) is None and edge.recv_record(0.02) is None

    class Woken(Exception):  # noqa: N818 -- a signal, not an error
        pass

    def handler(*_: object) -> None:
        raise Woken

    old = signal.signal(signal.SIGALRM, handler)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        with pytest.raises(Woken):
            edge.recv_record(30.0)  # interrupted: the handler's exception ends the wait, as in select
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_the_compiled_edge_takes_no_python_can_options(udp_spec: str) -> None:
    from hil.bus import BusSpecError

    with pytest.raises(BusSpecError, match="bus_edge = 'python'"):
        open_bus(udp_spec + ",fd=true", edge="compiled")
