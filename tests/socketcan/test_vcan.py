"""The contract over a real kernel SocketCAN interface (vcan0).

Skipped with the reason where there is no vcan0 (tests/conftest.py; HIL_REQUIRE_SOCKETCAN=1 makes that a
failure, as in the CI guest lane). No test waits by sleeping: processes hand over through a stdout line
and a CAN 'ready' frame, candump through a probe frame it must echo, receivers through counts.
vcan0 must be this suite's alone while it runs (the throw-away CI guest guarantees that).
"""

from __future__ import annotations

import json
import os
import select
import socket
import struct
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import can
import pytest

from hil.bus import open_bus
from hil.codec import Codec, Frame
from hil.contract import Contract
from hil.secoc import generate_keys, load_keys

pytestmark = pytest.mark.socketcan

SPEC = "socketcan:vcan0"
HERE = Path(__file__).resolve().parent
CHILD = HERE / "socketcan_child.py"
STARTUP_TIMEOUT = 240.0  # s: a child's imports take ~10 s in the emulated guest; this only bounds a hang
RECV_TIMEOUT = 20.0
READY_STEP = 4242
PROBE_ID, SENTINEL_ID = 0x7FF, 0x7FE  # not in the DBC; excluded from the decoded log

ValuesFor = Callable[[str, int], dict[str, float]]
HalfStep = Callable[[str], Mapping[str, float]]


@pytest.fixture
def key_file(tmp_path: Path, contract: Contract) -> Path:
    return generate_keys(tmp_path / "keys.toml", [n for n, i in contract.info.items() if i.secured])


@pytest.fixture
def plan(contract: Contract, values_for: ValuesFor) -> list[tuple[str, dict[str, float]]]:
    """Every DBC message twice (two different value sets), in id order."""
    names = sorted(contract.info, key=lambda n: contract.info[n].frame_id)
    return [(n, values_for(n, seed)) for seed in range(2) for n in names]


@pytest.fixture
def vcan() -> Iterator[can.BusABC]:
    with open_bus(SPEC) as bus:
        yield bus


def _recv(bus: can.BusABC) -> can.Message:
    m = bus.recv(timeout=RECV_TIMEOUT)
    assert m is not None, "frame missing"
    return m


class Lines:
    """Lines of a child's stdout read straight from the pipe with select (no Python-side buffering that a
    select could not see)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        self.fd = proc.stdout.fileno()
        self.buf = b""

    def next(self, timeout: float) -> str | None:
        """The next line, or None if none completes within `timeout` s (or the pipe closes first)."""
        while b"\n" not in self.buf:
            if not select.select([self.fd], [], [], timeout)[0]:
                return None
            chunk = os.read(self.fd, 65536)
            if not chunk:
                return None
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line.decode()


def _check_values(frame: Frame, sent: Mapping[str, float], tol: Mapping[str, float]) -> None:
    for k, v in sent.items():
        assert abs(frame.values[k] - v) <= tol[k] * (1 + 1e-9) + 1e-12, (frame.name, k, v, frame.values[k])


def _encode_all(
    plan: list[tuple[str, dict[str, float]]], contract: Contract, keys: dict[str, bytes]
) -> list[can.Message]:
    codecs: dict[str, Codec] = {}
    out = []
    for name, values in plan:
        node = contract.info[name].senders[0]
        out.append(codecs.setdefault(node, Codec(node, keys=keys)).encode(name, values))
    return out


def test_every_message_round_trips_between_two_processes(
    vcan: can.BusABC,
    key_file: Path,
    plan: list[tuple[str, dict[str, float]]],
    contract: Contract,
    half_step: HalfStep,
) -> None:
    """A child process encodes and sends every message; this process receives and decodes them."""
    child = subprocess.Popen(
        [sys.executable, str(CHILD)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert child.stdin is not None
        request = {"bus": SPEC, "keys": str(key_file), "ready_step": READY_STEP, "frames": plan}
        child.stdin.write(json.dumps(request).encode())
        child.stdin.close()
        out = Lines(child)
        assert out.next(STARTUP_TIMEOUT) == "listening"
        vcan.send(Codec("BENCH").encode("BENCH_SYNC", {"STEP": READY_STEP}))
        got = [_recv(vcan) for _ in plan]
        assert out.next(RECV_TIMEOUT) == f"sent {len(plan)}"
        assert child.wait(timeout=RECV_TIMEOUT) == 0
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
    errors = child.stderr.read().decode() if child.stderr else ""
    assert "Traceback" not in errors, errors

    rx = Codec(None, keys=load_keys(key_file))  # the bench's view: consumes everything, checks every MAC
    for (name, values), m in zip(plan, got, strict=True):
        assert m.channel == "vcan0" and not m.is_extended_id
        frame = rx.decode(m)
        assert isinstance(frame, Frame), frame
        assert frame.name == name
        _check_values(frame, values, half_step(name))
    assert rx.rejected_total == 0 and sum(rx.accepted.values()) == len(plan)


def test_candump_log_decodes_with_the_dbc(
    vcan: can.BusABC,
    key_file: Path,
    plan: list[tuple[str, dict[str, float]]],
    contract: Contract,
    half_step: HalfStep,
    tmp_path: Path,
) -> None:
    """`candump -L vcan0` records what the project sends; every logged frame decodes: zero rejections."""
    keys = load_keys(key_file)
    dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    lines: list[str] = []
    try:
        out = Lines(dump)
        # candump is listening once it echoes a probe; resend the probe until it does (no fixed sleep)
        for _ in range(int(STARTUP_TIMEOUT / 0.25)):
            vcan.send(can.Message(arbitration_id=PROBE_ID, data=b"\x00", is_extended_id=False))
            first = out.next(0.25)
            if first is not None:
                lines.append(first)
                break
        else:
            pytest.fail("candump never echoed the probe frame")
        sent = _encode_all(plan, contract, keys)
        for m in sent:
            vcan.send(m)
        vcan.send(can.Message(arbitration_id=SENTINEL_ID, data=b"", is_extended_id=False))
        while not lines[-1].endswith(f" {SENTINEL_ID:03X}#"):
            line = out.next(RECV_TIMEOUT)
            assert line is not None, f"candump stopped logging after {len(lines)} lines"
            lines.append(line)
    finally:
        dump.terminate()
        dump.wait(timeout=RECV_TIMEOUT)
    log = tmp_path / "vcan0.log"
    log.write_text("".join(line + "\n" for line in lines))

    logged = [
        m for m in can.io.CanutilsLogReader(str(log)) if m.arbitration_id not in (PROBE_ID, SENTINEL_ID)
    ]
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ]
    rx = Codec(None, keys=keys)
    for (name, values), m in zip(plan, logged, strict=True):
        assert m.channel == "vcan0"
        frame = rx.decode(m)
        assert isinstance(frame, Frame), (name, frame)
        assert frame.name == name
        _check_values(frame, values, half_step(name))
    assert rx.stats == {} and rx.rejected_total == 0


CAN_FRAME = struct.Struct("=IB3x8s")
SOL_CAN_RAW = getattr(socket, "SOL_CAN_RAW", 101)
CAN_RAW_FILTER = getattr(socket, "CAN_RAW_FILTER", 1)
CAN_EFF_FLAG = 0x80000000


def test_kernel_receive_filters_deliver_only_requested_ids(
    vcan: can.BusABC, key_file: Path, plan: list[tuple[str, dict[str, float]]], contract: Contract
) -> None:
    """receive=['JOINT_ENCODERS'] installs a kernel filter: the socket itself never sees another id.

    The wanted frames go out after all the others, so had anything leaked it would be read first; an
    unfiltered listener proves the others really were on the bus.
    """
    keys = load_keys(key_file)
    others = [
        m
        for (name, _), m in zip(plan, _encode_all(plan, contract, keys), strict=True)
        if name != "JOINT_ENCODERS"
    ]
    enc = Codec("ENC")
    wanted = [enc.encode("JOINT_ENCODERS", values) for name, values in plan if name == "JOINT_ENCODERS"]
    with open_bus(SPEC, receive=["JOINT_ENCODERS"]) as filtered, open_bus(SPEC) as everything:
        sock: socket.socket = filtered.socket  # type: ignore[attr-defined]
        # exactly one kernel filter: id 0x030, all 11 id bits and the EFF flag compared (standard ids only)
        raw_filter = sock.getsockopt(SOL_CAN_RAW, CAN_RAW_FILTER, 8 * 16)
        assert struct.unpack(f"={len(raw_filter) // 4}I", raw_filter) == (0x030, 0x7FF | CAN_EFF_FLAG)
        for m in [*others, *wanted]:
            vcan.send(m)
        # read the filtered socket directly, below python-can (no user-space filtering can hide a leak)
        got = []
        for _ in wanted:
            assert select.select([sock], [], [], RECV_TIMEOUT)[0], "filtered frame missing"
            can_id, dlc, data = CAN_FRAME.unpack(sock.recv(CAN_FRAME.size))
            got.append((can_id, bytes(data[:dlc])))
        seen = [_recv(everything) for _ in range(len(others) + len(wanted))]
    assert got == [(0x030, bytes(m.data)) for m in wanted]
    assert [(m.arbitration_id, bytes(m.data)) for m in seen] == [
        (m.arbitration_id, bytes(m.data)) for m in [*others, *wanted]
    ]


def test_kernel_filters_for_a_node(
    vcan: can.BusABC, plan: list[tuple[str, dict[str, float]]], contract: Contract
) -> None:
    """The valve unit's filter (what VALVE consumes): through python-can, only ESTOP and VALVE_CMD arrive."""
    consumed = contract.receives("VALVE")
    frames = _encode_all(plan, contract, {})
    with open_bus(SPEC, receive=consumed) as valve:
        for m in frames:
            vcan.send(m)
        expected = [m for (name, _), m in zip(plan, frames, strict=True) if name in consumed]
        got = [_recv(valve) for _ in expected]
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in expected
    ]
