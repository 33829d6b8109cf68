"""Real-time settings of the daemon's process: SCHED_FIFO, CPU affinity, mlockall — each optional, each
reported with a clear warning (not an error) when the system does not permit it."""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

from hil.config.controller import RealtimeConfig

log = logging.getLogger("hil-controller")
MCL_CURRENT, MCL_FUTURE = 1, 2


def apply(cfg: RealtimeConfig) -> list[str]:
    """Apply what is configured; returns the warnings (also logged)."""
    warnings: list[str] = []
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
        except (OSError, ValueError) as exc:
            warnings.append(f"CPU affinity {list(cfg.cpu_affinity)} not applied: {exc}")
    if cfg.sched_fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.sched_fifo_priority))
        except (PermissionError, OSError) as exc:
            warnings.append(
                f"SCHED_FIFO priority {cfg.sched_fifo_priority} not permitted ({exc}); running with the "
                "default scheduler. Grant CAP_SYS_NICE or LimitRTPRIO= in the systemd unit."
            )
    if cfg.mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            warnings.append(
                f"mlockall failed ({os.strerror(err)}); memory may page. Raise LimitMEMLOCK= in the systemd unit."
            )
    for w in warnings:
        log.warning(w)
    return warnings
