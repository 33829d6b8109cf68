"""Real-time settings of a loop's process: SCHED_FIFO, CPU affinity, mlockall — each optional, each reported
with a clear warning (not an error) when the system does not permit it — and the garbage collector kept out
of the loop. Shared by the controller daemon (its enabled loop) and the plant emulator's real-time runner
(the emulated hardware must keep its own 1 kHz too, or the bench measures the emulator). `apply` returns what
took effect; the daemon publishes it in its status queryable (hil.telemetry.publisher, `runtime`) and both
log it at start."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
from typing import Any

from hil.config.common import RealtimeConfig

MCL_CURRENT, MCL_FUTURE = 1, 2
POLICIES = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}


def apply(cfg: RealtimeConfig, log: logging.Logger | None = None) -> dict[str, Any]:
    """Apply what is configured; returns the report (`warnings` among it, each also logged to `log`)."""
    warnings: list[str] = []
    report: dict[str, Any] = {}
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
        except (OSError, ValueError) as exc:
            warnings.append(f"CPU affinity {list(cfg.cpu_affinity)} not applied: {exc}")
    cpus = sorted(os.sched_getaffinity(0))
    wanted = sorted(set(cfg.cpu_affinity)) if cfg.cpu_affinity else None
    report["cpu_affinity"] = {
        "requested": wanted,
        "cpus": cpus,
        "applied": wanted is not None and cpus == wanted,
    }
    if cfg.sched_fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.sched_fifo_priority))
        except (PermissionError, OSError) as exc:
            warnings.append(
                f"SCHED_FIFO priority {cfg.sched_fifo_priority} not permitted ({exc}); running with the "
                "default scheduler. Grant CAP_SYS_NICE or LimitRTPRIO= in the systemd unit."
            )
    policy = os.sched_getscheduler(0)
    report["sched"] = {"requested_fifo_priority": cfg.sched_fifo_priority, "policy": POLICIES.get(policy, str(policy)),
                       "priority": os.sched_getparam(0).sched_priority,
                       "applied": cfg.sched_fifo_priority is not None and policy == os.SCHED_FIFO}  # fmt: skip
    locked = False
    if cfg.mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            warnings.append(
                f"mlockall failed ({os.strerror(err)}); memory may page. Raise LimitMEMLOCK= in the systemd unit."
            )
        else:
            locked = True
    report["mlockall"] = {"requested": cfg.mlockall, "applied": locked}
    for w in warnings:
        (log or logging.getLogger("hil")).warning(w)
    report["warnings"] = warnings
    return report


class LoopGC:
    """No garbage collection inside the enabled loop: everything made at start-up is frozen (gc.freeze: never
    traversed again), automatic collection is off, and the loop collects the youngest generation itself only
    while it is not ENABLED, after a cycle's command has gone out, at most once per `period` seconds. The
    cycles create no cyclic garbage (tests/controller/test_daemon_loop.py holds both engines to that), so
    nothing accumulates while enabled."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._next = 0.0
        self.idle_collections = 0

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()

    def after_cycle(self, now: float, enabled: bool) -> None:
        if not enabled and now >= self._next:
            self._next = now + self.period
            gc.collect(0)
            self.idle_collections += 1

    def report(self) -> dict[str, Any]:
        return {"automatic": gc.isenabled(), "frozen_objects": gc.get_freeze_count(),
                "idle_collections": self.idle_collections, "period_s": self.period}  # fmt: skip

    def stop(self) -> None:
        gc.enable()


BACKGROUND = {"other": os.SCHED_OTHER, "batch": os.SCHED_BATCH, "idle": os.SCHED_IDLE}


def background(policy: str, nice: int, cpus: tuple[int, ...] | None = None) -> dict[str, Any]:
    """Put this whole process below a loop (the telemetry sidecar, SidecarConfig): the scheduling `policy`
    ("other", "batch", "idle"), `nice` added to the niceness and optionally a CPU set, on every thread it has
    now; threads started later (Zenoh's runtimes) inherit them from the thread that starts them. Why per
    thread: on Linux each of these is a thread's attribute, and an import may already have started one.

    SCHED_BATCH keeps CFS from preempting the running loop when a sidecar thread wakes (it waits for the
    loop's slice to end); nice 10 weighs it a tenth of the loop's. None needs a privilege (lowering one's own
    priority never does). Returns what took effect (the sidecar logs it; the daemon's status shows it)."""
    warnings: list[str] = []
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    for tid in tids:
        try:
            if nice and policy != "idle":
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
            os.sched_setscheduler(tid, BACKGROUND[policy], os.sched_param(0))
            if cpus:
                os.sched_setaffinity(tid, set(cpus))
        except ProcessLookupError:  # a thread that ended meanwhile
            continue
        except OSError as exc:
            warnings.append(f"sidecar scheduling not applied to thread {tid}: {exc}")
    pol = os.sched_getscheduler(0)
    names = {v: k for k, v in BACKGROUND.items()}
    return {"policy": names.get(pol, str(pol)), "nice": os.getpriority(os.PRIO_PROCESS, 0),
            "cpus": sorted(os.sched_getaffinity(0)), "threads": len(tids), "warnings": warnings}  # fmt: skip
