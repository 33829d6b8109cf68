"""benchmarks/telemetry.py's two small measurements: the hand-off's own cost (`TelemetryLink.offer`, the copy
into the sidecar's ring) and the join gap of a tool started before the daemon (what the cache must hold)."""

from __future__ import annotations

import time
from statistics import median
from typing import Any

import numpy as np
from _telemetry_loop import free_port


def offer_cost(n: int) -> dict[str, float]:
    """TelemetryLink.offer alone (pack the record, copy it into the ring), with its sidecar publishing to a
    live subscriber in this process."""
    from controller.record import CycleRecord
    from hil.config.common import TelemetryConfig, ZenohConfig
    from hil.telemetry.keys import Keys
    from hil.telemetry.link import TelemetryLink
    from hil.telemetry.session import open_session, release

    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("mobman", "bench-offer")
    sub_s = open_session(ZenohConfig(listen=(ep,)), "tool")
    got = [0]
    sub = sub_s.declare_subscriber(keys.raw, lambda _: got.__setitem__(0, got[0] + 1))
    tcfg = TelemetryConfig(vehicle="bench-offer", queue=100000, zenoh=ZenohConfig(connect=(ep,)))
    tel = TelemetryLink(tcfg)
    rec = CycleRecord()
    ts = np.empty(n)
    for i in range(n):
        rec.t = i * 1e-3
        t0 = time.perf_counter()
        tel.offer(rec)
        ts[i] = time.perf_counter() - t0
    tel.close()
    release(sub, sub_s)
    return {"n": n, "p50_us": float(np.percentile(ts, 50) * 1e6), "p99_us": float(np.percentile(ts, 99) * 1e6),
            "max_us": float(ts.max() * 1e6), "received": got[0]}  # fmt: skip


def join_gap(trials: int, seed: int = 18) -> dict[str, Any]:
    """A tool that waits for the daemon (the tools' back-off, hil.telemetry.session.TOOL_RETRY) and a daemon
    that appears after a random 0.3-2.5 s and publishes at 1 kHz at once: the first cycle a plain subscriber
    of the tool gets is the number the tool would have lost without history. A Follower in the same session
    gets them from the cache (`before_first` 0 while the gap is within history_s)."""
    import random
    import threading

    from controller.record import CycleRecord
    from hil.config.common import TelemetryConfig, ZenohConfig
    from hil.telemetry.keys import Keys
    from hil.telemetry.link import TelemetryLink
    from hil.telemetry.reliable import Follower
    from hil.telemetry.schema import unpack_raw
    from hil.telemetry.session import release, wait_session

    rng = random.Random(seed)
    out: list[dict[str, Any]] = []
    for i in range(trials):
        ep, keys = f"tcp/127.0.0.1:{free_port()}", Keys("mobman", f"bench-join-{i}")
        first: list[int] = []
        ready = threading.Event()
        holder: dict[str, Any] = {}

        def tool(ep: str = ep, keys: Keys = keys, first: list[int] = first, ready: threading.Event = ready,
                 holder: dict[str, Any] = holder) -> None:  # fmt: skip
            s = wait_session(ZenohConfig(connect=(ep,)), deadline_s=30.0)
            holder["t_connected"] = time.monotonic()

            def on_first(smp: Any, first: list[int] = first) -> None:
                if not first:
                    first.append(unpack_raw(smp.payload.to_bytes())["seq"])

            plain = s.declare_subscriber(keys.raw, on_first)
            holder.update(session=s, plain=plain, follower=Follower(s, (keys.raw,), lambda *_: None))
            ready.set()

        th = threading.Thread(target=tool, daemon=True)
        th.start()
        time.sleep(rng.uniform(0.3, 2.5))  # the daemon starts some time after the tool began waiting
        tcfg = TelemetryConfig(vehicle=keys.vehicle, queue=100000, zenoh=ZenohConfig(listen=(ep,)))
        tel = TelemetryLink(tcfg)
        t_up, rec = time.monotonic(), CycleRecord()
        for k in range(3000):  # 3 s at 1 kHz from the daemon's first instant
            rec.t = k * 1e-3
            tel.offer(rec)
            time.sleep(max(0.0, t_up + (k + 1) * 1e-3 - time.monotonic()))
        ready.wait(30)
        f = holder["follower"]
        raw_key = keys.raw
        f.wait(lambda c: c[raw_key].accounted >= 3000, 10)  # noqa: B023 (used here, in this iteration)
        rep = f.report()[raw_key] | {"late": f.counts[raw_key].late}  # late: a short history fetched again
        out.append({"gap_cycles": first[0] if first else None, "connected_after_s": holder["t_connected"] - t_up,
                    "follower": rep})  # fmt: skip
        tel.close()
        f.close()
        release(holder["plain"], holder["session"])
    gaps = [o["gap_cycles"] for o in out if o["gap_cycles"] is not None]
    return {"trials": out, "max_gap_cycles": max(gaps) if gaps else None,
            "median_gap_cycles": median(gaps) if gaps else None,
            "follower_lost_total": sum(o["follower"]["lost"] for o in out),
            "follower_late_total": sum(o["follower"]["late"] for o in out),
            "trials_history_short": sum(o["follower"]["late"] > 0 for o in out)}  # fmt: skip
