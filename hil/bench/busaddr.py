"""A bus address of its own for each two-process bench run on the host (udp_multicast).

Why: python-can's udp_multicast socket binds the port on every address, not the group, and Linux delivers
a multicast datagram to every socket bound to its port whose host joined the group. Two runs on the same
port therefore see each other's frames even with different groups (of two benches run side by side, one
run's frames faulted the other's). So each run takes a port no UDP socket on the host holds, chosen by the
kernel (bind to port 0), and a random group of the administratively scoped 239.0.0.0/8 besides.

A scenario's explicit `bus = ...` (or `--bus`) is used as given.
"""

from __future__ import annotations

import secrets
import socket

GROUP_PREFIX = "239.74"  # the project's 239.74.x.y; x in 164-253, away from the fixed 239.74.163.x specs


def free_udp_port() -> int:
    """A UDP port no socket on this host is bound to now (the kernel's choice among its free ports)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port: int = s.getsockname()[1]
        return port


def random_group() -> str:
    return f"{GROUP_PREFIX}.{164 + secrets.randbelow(90)}.{1 + secrets.randbelow(254)}"


def own_udp_bus() -> str:
    """`udp_multicast:<group>:<port>` for one run: a free port and a random group."""
    return f"udp_multicast:{random_group()}:{free_udp_port()}"
