"""Shared fixtures: the contract, fixed SecOC test keys, per-test bus channels, the SocketCAN gate.

Kept light on purpose: nothing here imports numpy or Pinocchio, so the SocketCAN lane in the emulated
guest (15-25x slower) starts quickly.
"""

from __future__ import annotations

import hashlib
import os
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from hil.contract import Contract, default_contract

REPO = Path(__file__).resolve().parents[1]

# Deadlines only measure the machine (the guest and a loaded CI host are many times slower); the data
# generation of the codec strategies is legitimately heavier than hypothesis expects.
settings.register_profile(
    "hil", deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "hil"))

UDP_PORTS = range(43200, 44000)
UDP_GROUP_PREFIX = "239.74.163."
SOCKETCAN_CHANNEL = "vcan0"
NO_SOCKETCAN = f"no SocketCAN interface {SOCKETCAN_CHANNEL} here"
REQUIRE_SOCKETCAN = "HIL_REQUIRE_SOCKETCAN"

_socketcan: dict[str, bool] = {}


def socketcan_here() -> bool:
    if SOCKETCAN_CHANNEL not in _socketcan:
        from hil.bus import socketcan_available

        _socketcan[SOCKETCAN_CHANNEL] = socketcan_available(SOCKETCAN_CHANNEL)
    return _socketcan[SOCKETCAN_CHANNEL]


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked `socketcan` are skipped with the reason where vcan0 is missing.

    With HIL_REQUIRE_SOCKETCAN=1 (the guest lane of CI) a missing interface is a failure instead, so the
    lane can never pass by skipping everything.
    """
    if item.get_closest_marker("socketcan") is None or socketcan_here():
        return
    if os.environ.get(REQUIRE_SOCKETCAN) == "1":
        pytest.fail(f"{REQUIRE_SOCKETCAN}=1 but {NO_SOCKETCAN}", pytrace=False)
    pytest.skip(NO_SOCKETCAN)


_skipped: list[str] = []


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped:
        _skipped.append(report.nodeid)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Under HIL_REQUIRE_SOCKETCAN=1 a skipped test of any kind fails the run: the lane exists to run them."""
    if os.environ.get(REQUIRE_SOCKETCAN) == "1" and _skipped and exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if os.environ.get(REQUIRE_SOCKETCAN) == "1" and _skipped:
        terminalreporter.write_line(
            f"{REQUIRE_SOCKETCAN}=1: {len(_skipped)} test(s) skipped, which fails this run: {', '.join(_skipped)}",
            red=True,
        )


def _test_hash(nodeid: str) -> int:
    # the pid keeps two concurrent runs of the suite (two checkouts, two engineers) apart
    return zlib.crc32(f"{os.getpid()}:{nodeid}".encode())


@pytest.fixture
def udp_spec(request: pytest.FixtureRequest) -> str:
    """A udp_multicast spec of this test alone: port in 43200-43999 and group 239.74.163.x from its id.

    python-can binds the port on any address, so the port is what separates tests; the group varies too.
    """
    h = _test_hash(request.node.nodeid)
    port = UDP_PORTS[h % len(UDP_PORTS)]
    group = f"{UDP_GROUP_PREFIX}{1 + (h >> 10) % 254}"
    return f"udp_multicast:{group}:{port}"


@pytest.fixture
def virtual_spec(request: pytest.FixtureRequest) -> str:
    return f"virtual:hil-test-{_test_hash(request.node.nodeid):08x}"


@pytest.fixture(params=["udp_multicast", "virtual"])
def bus_spec(request: pytest.FixtureRequest) -> str:
    """Each bus kind that works without a kernel CAN interface, on a channel of this test alone."""
    fixture = "udp_spec" if request.param == "udp_multicast" else "virtual_spec"
    return str(request.getfixturevalue(fixture))


@pytest.fixture(scope="session")
def contract() -> Contract:
    return default_contract()


def fixed_keys(contract: Contract) -> dict[str, bytes]:
    """Deterministic 256-bit keys for every secured message (tests only: derandomised, reproducible)."""
    return {
        name: hashlib.sha256(f"mobman-hil test key {name}".encode()).digest()
        for name, info in contract.info.items()
        if info.secured
    }


@pytest.fixture(scope="session")
def keys(contract: Contract) -> dict[str, bytes]:
    return fixed_keys(contract)


@pytest.fixture
def other_keys(contract: Contract) -> dict[str, bytes]:
    return {n: hashlib.sha256(f"another key {n}".encode()).digest() for n in fixed_keys(contract)}


def sample_values(contract: Contract, name: str, seed: int) -> dict[str, float]:
    """Deterministic in-range values of every application signal of `name` (protocol signals left out).

    Spread over [min, max] including both limits, so seed 0 and 1 give the extremes.
    """
    msg = contract.by_name[name]
    out: dict[str, float] = {}
    for k, s in enumerate(x for x in msg.signals if x.name not in ("CRC", "COUNTER", "MAC")):
        assert s.minimum is not None and s.maximum is not None
        lo, hi = float(s.minimum), float(s.maximum)
        frac = (0.0, 1.0, 0.5, 0.25, 0.8125, 0.1)[(seed + k) % 6]
        v = lo + frac * (hi - lo)
        out[s.name] = float(round(v)) if float(s.scale) == 1.0 and not s.is_float else v
    return out


@pytest.fixture(scope="session")
def values_for(contract: Contract) -> Callable[[str, int], dict[str, float]]:
    return lambda name, seed: sample_values(contract, name, seed)


def resolution(contract: Contract, name: str) -> Mapping[str, float]:
    """Half a count of every signal of `name`: the most an encode/decode round trip may change a value."""
    return {s.name: abs(float(s.scale)) / 2 for s in contract.by_name[name].signals}


@pytest.fixture(scope="session")
def half_step(contract: Contract) -> Callable[[str], Mapping[str, float]]:
    return lambda name: resolution(contract, name)
