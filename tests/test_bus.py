"""Bus specs and the buses that need no kernel CAN interface (udp_multicast on loopback, virtual).

Every test has a channel of its own (see conftest: udp port from the test id, virtual channel name), and
receivers stop on a count or a sentinel frame, never after a sleep.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Mapping

import can
import pytest

from hil.bus import (
    DEFAULT_UDP_PORT,
    BusSpec,
    BusSpecError,
    filters_for,
    open_bus,
    opened,
    parse_spec,
    socketcan_available,
)
from hil.codec import Codec, Frame
from hil.contract import Contract, default_contract

CONTRACT = default_contract()
NAMES = sorted(CONTRACT.info, key=lambda n: CONTRACT.info[n].frame_id)
RECV_TIMEOUT = 5.0  # s: only reached when a frame is really missing
ValuesFor = Callable[[str, int], dict[str, float]]
HalfStep = Callable[[str], Mapping[str, float]]


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("socketcan:vcan0", BusSpec("socketcan", "vcan0")),
        ("socketcan:can0", BusSpec("socketcan", "can0")),
        ("udp_multicast:239.74.163.2", BusSpec("udp_multicast", "239.74.163.2", DEFAULT_UDP_PORT)),
        ("udp_multicast:239.74.163.2:43210", BusSpec("udp_multicast", "239.74.163.2", 43210)),
        ("udp_multicast:[ff15::1]:43210", BusSpec("udp_multicast", "ff15::1", 43210)),
        ("udp_multicast:ff15::1", BusSpec("udp_multicast", "ff15::1", DEFAULT_UDP_PORT)),
        ("virtual:x", BusSpec("virtual", "x")),
    ],
)
def test_parse_spec_accepts(spec: str, expected: BusSpec) -> None:
    assert parse_spec(spec) == expected


def test_spec_str_round_trips() -> None:
    for spec in ("socketcan:vcan0", "udp_multicast:239.74.163.2:43210", "virtual:x"):
        assert str(parse_spec(spec)) == spec
        assert parse_spec(str(parse_spec(spec))) == parse_spec(spec)


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("vcan0", "expected kind:channel"),
        ("socketcan:", "expected kind:channel"),
        ("", "expected kind:channel"),
        ("can:vcan0", "unknown kind 'can'"),
        ("nosuchadapter:0", "unknown kind 'nosuchadapter'"),
        ("pcan:PCAN_USBBUS1,bitrate", "'bitrate' is not an option key=value"),
        ("socketcand:host", "expected socketcand:host:port:channel"),
        ("socketcand:host:x:can0", "port 'x' is not a number"),
        ("udp_multicast:10.0.0.1", "10.0.0.1 is not a multicast address"),
        ("udp_multicast:192.0.2.1:43210", "192.0.2.1 is not a multicast address"),
        ("udp_multicast:not.an.address", "'not.an.address' is not an IP address"),
        ("udp_multicast:239.74.163.2:0", "port 0 out of range"),
        ("udp_multicast:239.74.163.2:65536", "port 65536 out of range"),
        ("udp_multicast:239.74.163.2:http", "port 'http' is not a number"),
        ("udp_multicast:239.74.163.2:", "port '' is not a number"),
        ("udp_multicast:[ff15::1]:x", "port 'x' is not a number"),
        ("udp_multicast:[fe80::1]", "fe80::1 is not a multicast address"),
        ("socketcan:vcan0:1", "'vcan0:1' is not a network interface name"),
        ("socketcan:a_very_long_ifname", "is not a network interface name"),
        ("socketcan:vcan 0", "is not a network interface name"),
    ],
)
def test_parse_spec_rejects_with_a_clear_message(spec: str, problem: str) -> None:
    with pytest.raises(BusSpecError) as exc:
        parse_spec(spec)
    msg = str(exc.value)
    assert problem in msg and repr(spec) in msg and "\n" not in msg


def test_filters_are_exact_standard_id_matches() -> None:
    f = filters_for(["JOINT_ENCODERS", "ESTOP"])
    assert f == [
        {"can_id": 0x010, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x030, "can_mask": 0x7FF, "extended": False},
    ]


def test_open_socketcan_failure_is_a_bus_spec_error() -> None:
    """A missing interface is a one-line BusSpecError (on this host and inside the SocketCAN guest)."""
    with pytest.raises(BusSpecError, match="cannot open SocketCAN interface 'nosuchcan7'"):
        open_bus("socketcan:nosuchcan7")
    assert socketcan_available("nosuchcan7") is False


def test_udp_multicast_never_leaves_the_host(udp_spec: str) -> None:
    with opened(udp_spec) as bus:
        sock: socket.socket = bus._multicast._socket  # type: ignore[attr-defined]
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP) == 1


def _frames(
    keys: dict[str, bytes], contract: Contract, values_for: ValuesFor
) -> list[tuple[str, can.Message]]:
    """One frame of every DBC message, each from a codec of its sending node (MACs filled)."""
    codecs: dict[str, Codec] = {}
    out = []
    for seed in range(2):
        for name in NAMES:
            node = contract.info[name].senders[0]
            codec = codecs.setdefault(node, Codec(node, keys=keys))
            out.append((name, codec.encode(name, values_for(name, seed))))
    return out


def _recv(bus: can.BusABC) -> can.Message:
    m = bus.recv(timeout=RECV_TIMEOUT)
    assert m is not None, "frame missing"
    return m


def test_pair_round_trips_every_message(
    bus_spec: str, keys: dict[str, bytes], contract: Contract, values_for: ValuesFor, half_step: HalfStep
) -> None:
    sent = _frames(keys, contract, values_for)
    rx_codec = Codec(None, keys=keys)
    with opened(bus_spec) as rx, opened(bus_spec) as tx:
        for _, m in sent:
            tx.send(m)
        got = [_recv(rx) for _ in sent]
    assert [m.arbitration_id for m in got] == [m.arbitration_id for _, m in sent]
    for k, ((name, m), r) in enumerate(zip(sent, got, strict=True)):
        assert bytes(r.data) == bytes(m.data) and not r.is_extended_id and r.dlc == len(m.data)
        f = rx_codec.decode(r)
        assert isinstance(f, Frame), f
        assert f.name == name
        # the values that went in (not the encoder's idea of them), to half a count
        tol = half_step(name)
        for sig, v in values_for(name, k // len(NAMES)).items():
            assert abs(f.values[sig] - v) <= tol[sig] * (1 + 1e-9) + 1e-12, (name, sig)
    assert rx_codec.rejected_total == 0 and sum(rx_codec.accepted.values()) == len(sent)


def test_receive_filter_delivers_only_requested_ids(
    bus_spec: str, keys: dict[str, bytes], contract: Contract, values_for: ValuesFor
) -> None:
    """receive=['JOINT_ENCODERS']: every other message is dropped; the last encoder frame is the sentinel."""
    enc = Codec("ENC")
    others = [(n, m) for n, m in _frames(keys, contract, values_for) if n != "JOINT_ENCODERS"]
    wanted = [enc.encode("JOINT_ENCODERS", values_for("JOINT_ENCODERS", s)) for s in range(3)]
    with opened(bus_spec, receive=["JOINT_ENCODERS"]) as rx, opened(bus_spec) as tx:
        tx.send(wanted[0])
        for _, m in others[: len(others) // 2]:
            tx.send(m)
        tx.send(wanted[1])
        for _, m in others[len(others) // 2 :]:
            tx.send(m)
        tx.send(wanted[2])  # the sentinel: nothing was sent after it
        got = []
        while True:
            m = _recv(rx)
            got.append(m)
            if bytes(m.data) == bytes(wanted[2].data):
                break
    assert [m.arbitration_id for m in got] == [0x030, 0x030, 0x030]
    assert [bytes(m.data) for m in got] == [bytes(w.data) for w in wanted]


def test_receive_filter_several_ids(
    bus_spec: str, keys: dict[str, bytes], contract: Contract, values_for: ValuesFor
) -> None:
    consumed = contract.receives("VALVE")
    assert set(consumed) == {"ESTOP", "VALVE_CMD"}
    sent = _frames(keys, contract, values_for)
    sentinel = [m for n, m in sent if n == "VALVE_CMD"][-1]
    with opened(bus_spec, receive=consumed) as rx, opened(bus_spec) as tx:
        for _, m in sent:
            tx.send(m)
            if m is sentinel:
                break
        got = [_recv(rx)]
        while bytes(got[-1].data) != bytes(sentinel.data):
            got.append(_recv(rx))
    expected = []
    for n, m in sent:
        if n in consumed:
            expected.append(m)
        if m is sentinel:
            break
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in expected
    ]


def test_shutdown_is_clean_and_idempotent(bus_spec: str) -> None:
    bus = open_bus(bus_spec)
    bus.shutdown()
    bus.shutdown()  # a second shutdown (e.g. from a signal handler and a finally) must not raise


def test_open_bus_accepts_a_parsed_spec(udp_spec: str) -> None:
    spec = parse_spec(udp_spec)
    probe = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)
    with open_bus(spec) as rx, open_bus(spec) as tx:
        tx.send(probe)
        m = _recv(rx)
    assert (m.arbitration_id, bytes(m.data)) == (0x123, b"\x01\x02")


# -- any python-can interface ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("pcan:PCAN_USBBUS1", BusSpec("pcan", "PCAN_USBBUS1")),
        ("kvaser:0", BusSpec("kvaser", "0")),
        ("slcan:/dev/ttyACM0@1000000", BusSpec("slcan", "/dev/ttyACM0@1000000")),
        ("socketcand:192.0.2.7:29536:can0", BusSpec("socketcand", "can0", 29536, "192.0.2.7")),
        (
            "pcan:PCAN_USBBUS1,bitrate=500000",
            BusSpec("pcan", "PCAN_USBBUS1", options=(("bitrate", "500000"),)),
        ),
    ],
)
def test_any_python_can_interface_is_a_spec(spec: str, expected: BusSpec) -> None:
    """The kinds are python-can's own list (can.interfaces.VALID_INTERFACES), the channel as it takes it."""
    assert parse_spec(spec) == expected and str(parse_spec(spec)) == spec
    assert expected.kind in can.interfaces.VALID_INTERFACES
    if expected.options:
        assert expected.kwargs() == {"bitrate": 500000}


@pytest.mark.parametrize("spec", ["pcan:PCAN_USBBUS1", "kvaser:0", "slcan:/dev/nosuchtty7@115200"])
def test_a_missing_adapter_is_one_line(spec: str) -> None:
    """No vendor library here (PCAN-Basic, Kvaser canlib) and no such serial device: each a one-line
    BusSpecError naming the spec, never a traceback (the daemons print it and exit 2)."""
    with pytest.raises(BusSpecError) as exc:
        open_bus(spec)
    msg = str(exc.value)
    assert msg.startswith(f"bus spec {spec}: ") and "\n" not in msg


def test_a_backend_that_cannot_be_imported_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(**_: object) -> can.BusABC:
        raise ImportError("No module named 'serial'")

    monkeypatch.setattr(can, "Bus", missing)
    with pytest.raises(
        BusSpecError, match=r"the slcan backend cannot be loaded \(No module named 'serial'\)"
    ):
        open_bus("slcan:/dev/ttyACM0@1000000")


def test_slcan_backend_is_installed() -> None:
    """pyserial is a dependency: python-can's slcan backend loads (the device is what may be missing)."""
    import serial  # noqa: F401
    from can.interfaces.slcan import slcanBus  # noqa: F401
