"""Open a python-can bus from a spec string, with receive filters for the ids a node consumes.

Specs: ``socketcan:can0``, ``socketcan:vcan0``, ``udp_multicast:239.74.163.2`` (optionally ``:port``),
``virtual:<channel>``. SocketCAN applies the filters in the kernel; the other interfaces filter in python-can.
udp_multicast is opened with hop limit 0, so frames never leave this host (loopback delivery only).
"""

from __future__ import annotations

import contextlib
import ipaddress
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import can

from hil.contract import Contract, default_contract

DEFAULT_UDP_PORT = 43113
DEFAULT_UDP_GROUP = "239.74.163.2"
KINDS = ("socketcan", "udp_multicast", "virtual")
RX_BUFFER_BYTES = 4 * 1024 * 1024
_IFNAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")  # Linux: IFNAMSIZ - 1 characters, no '/', ':' or blanks


class BusSpecError(ValueError):
    """A bus spec string that cannot be opened; the message says which part is wrong."""


@dataclass(frozen=True)
class BusSpec:
    kind: str
    channel: str
    port: int | None = None

    def __str__(self) -> str:
        return f"{self.kind}:{self.channel}" + (f":{self.port}" if self.port is not None else "")


def parse_spec(spec: str) -> BusSpec:
    """Parse ``kind:channel[:port]`` (IPv6 groups: ``udp_multicast:[ff15::1]:43113``)."""
    kind, sep, rest = spec.partition(":")
    if not sep or not rest:
        raise BusSpecError(
            f"bus spec {spec!r}: expected kind:channel, e.g. socketcan:vcan0 or udp_multicast:{DEFAULT_UDP_GROUP}"
        )
    if kind not in KINDS:
        raise BusSpecError(f"bus spec {spec!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    if kind == "socketcan" and not _IFNAME.fullmatch(rest):
        raise BusSpecError(
            f"bus spec {spec!r}: {rest!r} is not a network interface name (1-15 of A-Z a-z 0-9 _ . -)"
        )
    if kind != "udp_multicast":
        return BusSpec(kind, rest)
    port: int | None = DEFAULT_UDP_PORT
    group = rest
    if rest.startswith("["):
        group, _, tail = rest[1:].partition("]")
        if tail.startswith(":"):
            port = _port(spec, tail[1:])
    elif rest.count(":") == 1:
        group, p = rest.split(":")
        port = _port(spec, p)
    try:
        addr = ipaddress.ip_address(group)
    except ValueError:
        raise BusSpecError(f"bus spec {spec!r}: {group!r} is not an IP address") from None
    if not addr.is_multicast:
        raise BusSpecError(f"bus spec {spec!r}: {group} is not a multicast address")
    return BusSpec(kind, group, port)


def _port(spec: str, text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise BusSpecError(f"bus spec {spec!r}: port {text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise BusSpecError(f"bus spec {spec!r}: port {port} out of range")
    return port


def filters_for(names: Iterable[str], contract: Contract | None = None) -> list[can.typechecking.CanFilter]:
    """Exact-match standard-id filters for the messages `names`."""
    c = contract or default_contract()
    return [{"can_id": c.info[n].frame_id, "can_mask": 0x7FF, "extended": False} for n in sorted(names)]


def open_bus(
    spec: str | BusSpec, receive: Iterable[str] | None = None, contract: Contract | None = None
) -> can.BusABC:
    """A python-can bus for `spec` that delivers only the messages `receive` (all when None).

    The returned bus is a context manager; `shutdown()` (or leaving the `with`) closes it cleanly.
    """
    s = parse_spec(spec) if isinstance(spec, str) else spec
    filters = filters_for(receive, contract) if receive is not None else None
    if s.kind == "socketcan":
        try:
            return can.Bus(interface="socketcan", channel=s.channel, can_filters=filters, fd=False)
        except (OSError, can.CanError) as exc:
            raise BusSpecError(
                f"bus spec {s}: cannot open SocketCAN interface {s.channel!r}: {exc}"
            ) from None
    if s.kind == "udp_multicast":
        bus = can.Bus(
            interface="udp_multicast",
            channel=s.channel,
            port=s.port,
            hop_limit=0,
            fd=False,
            can_filters=filters,
        )
        with contextlib.suppress(AttributeError, OSError):  # a larger receive queue for bursts in lockstep
            import socket

            sock = getattr(bus, "_multicast")._socket  # noqa: B009 -- python-can has no public knob for SO_RCVBUF
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RX_BUFFER_BYTES)
        return bus
    return can.Bus(interface="virtual", channel=s.channel, can_filters=filters, receive_own_messages=False)


def socketcan_available(channel: str = "vcan0") -> bool:
    """True when a SocketCAN interface `channel` exists and can be opened here."""
    try:
        bus = can.Bus(interface="socketcan", channel=channel)
    except (OSError, can.CanError, ImportError):
        return False
    bus.shutdown()
    return True


@contextlib.contextmanager
def opened(spec: str, receive: Iterable[str] | None = None) -> Iterator[can.BusABC]:
    bus = open_bus(spec, receive)
    try:
        yield bus
    finally:
        bus.shutdown()
