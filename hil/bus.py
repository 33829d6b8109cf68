"""Open a python-can bus from a spec string, with receive filters for the ids a node consumes.

Specs ``kind:channel`` name any python-can interface (`can.interfaces.VALID_INTERFACES`), the channel as
python-can takes it:

* ``socketcan:can0``, ``socketcan:vcan0`` (Linux; the filters are applied in the kernel);
* ``udp_multicast:239.74.163.2`` (optionally ``:port``; IPv6 ``[ff15::1]:43113``), opened with hop limit 0,
  so frames never leave this host (loopback delivery only);
* ``virtual:<channel>`` (in-process);
* an adapter on a vehicle computer: ``pcan:PCAN_USBBUS1``, ``kvaser:0``, ``slcan:/dev/ttyACM0@1000000``
  (python-can's ``port@serial-baud``), ``socketcand:host:port:can0`` (a socketcand server), ...; options
  python-can passes to the backend follow after commas: ``pcan:PCAN_USBBUS1,bitrate=500000``.
The other interfaces filter in python-can. A kind python-can does not know, a backend whose library is not
installed and a device that is missing are each one BusSpecError line (the daemons exit 2 on it).
"""

from __future__ import annotations

import contextlib
import ipaddress
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import can.interfaces

from hil.config.common import BusEdge
from hil.contract import Contract, default_contract

DEFAULT_UDP_PORT = 43113
DEFAULT_UDP_GROUP = "239.74.163.2"
KINDS = tuple(sorted(can.interfaces.VALID_INTERFACES))  # python-can's own list (plugins included)
RX_BUFFER_BYTES = 4 * 1024 * 1024
_IFNAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")  # Linux: IFNAMSIZ - 1 characters, no '/', ':' or blanks
_OPTION = re.compile(r"[a-z_][a-z0-9_]*=[^,=]*")


class BusSpecError(ValueError):
    """A bus spec string that cannot be opened; the message says which part is wrong."""


@dataclass(frozen=True)
class BusSpec:
    kind: str
    channel: str
    port: int | None = None
    host: str | None = None  # socketcand
    options: tuple[tuple[str, str], ...] = field(default=())  # backend keyword arguments, as written

    def __str__(self) -> str:
        if self.kind == "socketcand":
            text = f"{self.kind}:{self.host}:{self.port}:{self.channel}"
        else:
            text = f"{self.kind}:{self.channel}" + (f":{self.port}" if self.port is not None else "")
        return text + "".join(f",{k}={v}" for k, v in self.options)

    def kwargs(self) -> dict[str, Any]:
        """The options as python-can keyword arguments (numbers as numbers)."""
        out: dict[str, Any] = {}
        for k, v in self.options:
            try:
                out[k] = int(v, 0)
            except ValueError:
                out[k] = {"true": True, "false": False}.get(v.lower(), v)
        return out


def parse_spec(spec: str) -> BusSpec:
    """Parse ``kind:channel[:port][,key=value...]`` (IPv6 groups: ``udp_multicast:[ff15::1]:43113``)."""
    kind, sep, rest = spec.partition(":")
    if not sep or not rest:
        raise BusSpecError(
            f"bus spec {spec!r}: expected kind:channel, e.g. socketcan:vcan0 or udp_multicast:{DEFAULT_UDP_GROUP}"
        )
    if kind not in KINDS:
        raise BusSpecError(
            f"bus spec {spec!r}: unknown kind {kind!r} (python-can interfaces: {', '.join(KINDS)})"
        )
    rest, *opts = rest.split(",")
    bad = next((o for o in opts if not _OPTION.fullmatch(o)), None)
    if bad is not None or not rest:
        raise BusSpecError(f"bus spec {spec!r}: {bad!r} is not an option key=value")
    options = tuple(tuple(o.split("=", 1)) for o in opts)
    if kind == "socketcan" and not _IFNAME.fullmatch(rest):
        raise BusSpecError(
            f"bus spec {spec!r}: {rest!r} is not a network interface name (1-15 of A-Z a-z 0-9 _ . -)"
        )
    if kind == "socketcand":
        host, p, channel = rest.rsplit(":", 2) if rest.count(":") >= 2 else (rest, "", "")
        if not host or not channel:
            raise BusSpecError(f"bus spec {spec!r}: expected socketcand:host:port:channel")
        return BusSpec(kind, channel, _port(spec, p), host, options)  # type: ignore[arg-type]
    if kind != "udp_multicast":
        return BusSpec(kind, rest, options=options)  # type: ignore[arg-type]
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
    return BusSpec(kind, group, port, options=options)  # type: ignore[arg-type]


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
    spec: str | BusSpec,
    receive: Iterable[str] | None = None,
    contract: Contract | None = None,
    edge: BusEdge = "python",
    reader: bool = False,
) -> can.BusABC:
    """A python-can bus for `spec` that delivers only the messages `receive` (all when None).

    `edge="compiled"` opens a udp_multicast spec through the compiled edge (hil.udp_edge: the same datagrams,
    without python-can's per-frame interpreter cost); every other kind is python-can's own either way.
    `reader=True` gives that edge a receive thread of its own (hil.udp_edge.UdpEdgeBus: a logger that must
    lose nothing while its Python thread waits for the GIL).
    The returned bus is a context manager; `shutdown()` (or leaving the `with`) closes it cleanly.
    """
    s = parse_spec(spec) if isinstance(spec, str) else spec
    filters = filters_for(receive, contract) if receive is not None else None
    if s.kind == "udp_multicast" and edge == "compiled":
        return _open_udp_edge(s, filters, reader)
    if s.kind == "socketcan":
        try:
            return can.Bus(interface="socketcan", channel=s.channel, can_filters=filters, fd=False)
        except (OSError, can.CanError) as exc:
            raise BusSpecError(
                f"bus spec {s}: cannot open SocketCAN interface {s.channel!r}: {_one_line(exc)}"
            ) from None
    if s.kind == "udp_multicast":
        bus = can.Bus(
            interface="udp_multicast",
            channel=s.channel,
            port=s.port,
            hop_limit=0,
            fd=False,
            can_filters=filters,
            **s.kwargs(),
        )
        with contextlib.suppress(AttributeError, OSError):  # a larger receive queue for bursts in lockstep
            import socket

            sock = getattr(bus, "_multicast")._socket  # noqa: B009 -- python-can has no public knob for SO_RCVBUF
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RX_BUFFER_BYTES)
        return bus
    if s.kind == "virtual":
        return can.Bus(
            interface="virtual",
            channel=s.channel,
            can_filters=filters,
            receive_own_messages=False,
            **s.kwargs(),
        )
    return _open_adapter(s, filters)


def edge_name(bus: can.BusABC) -> str:
    """Which edge a bus of open_bus is, for the logs: "compiled edge" or "python-can"."""
    return "compiled edge" if hasattr(bus, "send_records") else "python-can"


def _open_udp_edge(s: BusSpec, filters: list[can.typechecking.CanFilter] | None, reader: bool) -> can.BusABC:
    from hil.udp_edge import UdpEdgeBus

    if s.options:
        raise BusSpecError(
            f"bus spec {s}: options are python-can's udp_multicast's; the compiled edge takes none "
            "(set bus_edge = 'python' to pass them)"
        )
    try:
        return UdpEdgeBus(s.channel, s.port or DEFAULT_UDP_PORT, hop_limit=0, can_filters=filters,
                          rcvbuf=RX_BUFFER_BYTES, reader=reader)  # fmt: skip
    except OSError as exc:
        raise BusSpecError(f"bus spec {s}: cannot open the multicast group: {_one_line(exc)}") from None


def _open_adapter(s: BusSpec, filters: list[can.typechecking.CanFilter] | None) -> can.BusABC:
    """Any other python-can interface: python-can imports the backend and opens the device; what fails is
    one line naming the spec, what is missing and python-can's own words."""
    kw = s.kwargs()
    if s.kind == "socketcand":
        kw.update(host=s.host, port=s.port)
    try:
        return can.Bus(interface=s.kind, channel=s.channel, can_filters=filters, **kw)
    except ImportError as exc:  # the backend's own library (pyserial, a vendor's Python module)
        raise BusSpecError(
            f"bus spec {s}: the {s.kind} backend cannot be loaded ({_one_line(exc)}): install its library"
        ) from None
    except can.CanInterfaceNotImplementedError as exc:  # the vendor's driver/DLL, or not on this OS
        raise BusSpecError(f"bus spec {s}: {s.kind} is not available here: {_one_line(exc)}") from None
    except Exception as exc:  # the device is missing or refuses (backends raise what they raise: kvaser's
        # NameError without canlib): one line, never a traceback at start-up
        raise BusSpecError(
            f"bus spec {s}: cannot open {s.kind} channel {s.channel!r}: {_one_line(exc)}"
        ) from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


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
