"""benchmarks/plant.py's timing helpers and the bus's floor: a frame to another process and back on
udp_multicast, the CPU a frame costs on either edge, and the two-process lockstep factor those costs alone
allow (no compute, no wake-ups)."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.config.common import BusEdge

REPO = Path(__file__).resolve().parents[1]


def _stats(ns: list[int] | np.ndarray) -> dict[str, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
            "mean": float(np.mean(us)), "max": float(np.max(us)), "n": len(us)}  # fmt: skip


def _timed(fn: Callable[[int], object], n: int, start: int = 0, cpu: list[int] | None = None) -> list[int]:
    """Wall time per call (ns); with `cpu`, also this thread's CPU time per call (a shared machine's
    preemption shows in the first, not in the second)."""
    clock, tclock = time.perf_counter_ns, time.thread_time_ns
    out = []
    for k in range(start, start + n):
        c = tclock() if cpu is not None else 0
        a = clock()
        fn(k)
        out.append(clock() - a)
        if cpu is not None:
            cpu.append(tclock() - c)
    return out


ECHO = """
import sys
from hil.bus import open_bus
grp_in, grp_out, port, edge = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
with open_bus(f"udp_multicast:{grp_in}:{port}", edge=edge) as rx, \\
        open_bus(f"udp_multicast:{grp_out}:{port + 1}", edge=edge) as tx:
    print("ready", flush=True)
    while (m := rx.recv(10.0)) is not None and m.arbitration_id != 0x7FF:
        tx.send(m)
"""


def bench_bus_roundtrip(n: int, port: int, edge: BusEdge) -> dict[str, Any]:
    """The bus's floor: a frame to an echoing process and back on udp_multicast, both ends on `edge` (a group
    and a port each way: Linux hands a socket every joined group's datagrams on its port, so neither side
    may share one)."""

    from hil.bus import open_bus

    a, b = "239.74.163.252", "239.74.163.253"
    child = subprocess.Popen([sys.executable, "-c", ECHO, a, b, str(port), edge], stdout=subprocess.PIPE,
                             text=True, cwd=REPO)  # fmt: skip
    assert child.stdout is not None
    try:
        child.stdout.readline()
        with open_bus(f"udp_multicast:{a}:{port}", edge=edge) as tx, \
                open_bus(f"udp_multicast:{b}:{port + 1}", edge=edge) as rx:  # fmt: skip
            msg = can.Message(arbitration_id=0x30, data=bytes(8), is_extended_id=False)
            for _ in range(50):  # until the echo's groups are joined: probes, no sleep
                tx.send(msg)
                if rx.recv(0.2) is not None:
                    break
            while rx.recv(0.05) is not None:
                pass

            def trip(_: int) -> None:
                tx.send(msg)
                if rx.recv(1.0) is None:
                    raise RuntimeError("the echo process stopped answering")

            ns = _timed(trip, n)
            tx.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        try:
            child.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            child.kill()
    return _stats(ns) | {"bus": f"udp_multicast ({edge} edge), loopback, process to process and back"}


def bench_frame_costs(n: int, port: int, edge: BusEdge) -> dict[str, float]:
    """udp_multicast's CPU per frame on `edge`, as a bench's nodes pay it: a send with three sockets on the
    group (plant, controller, logger: the kernel hands each a copy in the send), one frame a call, and a
    receive of a frame already queued (no wake-up in it). The compiled edge also sends a step's frames in one
    call: `send_batch_us` is its cost per frame in batches of 5. Medians of 5 rounds of `n`, thread CPU."""
    from hil import frames
    from hil.bus import RX_BUFFER_BYTES, open_bus

    spec = f"udp_multicast:239.74.163.251:{port}"
    buses = [open_bus(spec, edge=edge) for _ in range(3)]
    try:
        if edge == "python":
            for b in buses:
                with (
                    contextlib.suppress(OSError),
                    socket.fromfd(b.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sk,
                ):
                    sk.setsockopt(
                        socket.SOL_SOCKET, socket.SO_RCVBUF, RX_BUFFER_BYTES
                    )  # (a dup of the bus's)
        tx, rx = buses[0], buses[1]
        msg = can.Message(arbitration_id=0x30, data=bytes(8), is_extended_id=False)
        batch = frames.pack([msg] * 5)
        send, recv, send_batch = [], [], []
        for _ in range(5):
            t0 = time.thread_time_ns()
            for _ in range(n):
                tx.send(msg)
            t1 = time.thread_time_ns()
            k = 0
            if edge == "compiled":
                while rx.recv_record(0.0) is not None:  # type: ignore[attr-defined]
                    k += 1
            else:
                while rx.recv(0.0) is not None:
                    k += 1
            t2 = time.thread_time_ns()
            for b in (buses[0], buses[2]):
                while b.recv(0.0) is not None:
                    pass
            send.append((t1 - t0) / n / 1e3)
            recv.append((t2 - t1) / max(k, 1) / 1e3)
            if edge == "compiled":
                t0 = time.thread_time_ns()
                for _ in range(n // 5):
                    tx.send_records(batch)  # type: ignore[attr-defined]
                send_batch.append((time.thread_time_ns() - t0) / (n // 5 * 5) / 1e3)
                for b in buses:
                    while b.recv(0.0) is not None:
                        pass
    finally:
        for b in buses:
            b.shutdown()
    out = {"send_us": float(np.median(send)), "recv_us": float(np.median(recv))}
    if send_batch:
        out["send_batch_us"] = float(np.median(send_batch))
    return out


def two_process_bound(frames_per_step: float, cost: dict[str, float]) -> float:
    """The lockstep's real-time factor with no compute and no wake-up latency: a step is the plant sending
    its S frames, then receiving them back (a multicast socket receives its own frames on loopback), then the
    command; the controller's receives, cycle and send overlap the plant's. 1 ms / (S (send + recv) + recv)."""
    s = frames_per_step
    return 1e3 / (s * (cost["send_us"] + cost["recv_us"]) + cost["recv_us"])
