"""The hydraulic valve unit's own logic: command watchdog, e-stop latch, authentication-failure report.

It decides each step whether the servo valves follow the last command or the load-holding valves close.
It trusts nothing but valid VALVE_CMD frames (the codec has already checked CRC, counter, MAC and range):
* no valid command for `timeout` (20 ms) -> WATCHDOG_TRIPPED, valves closed, latched (see `update`);
* ESTOP_ACTIVE -> ESTOP_LATCHED, valves closed until the e-stop is released;
* `auth_fail_limit` MAC failures (or replays) within the last `auth_window` -> AUTH_FAULT reported, for as
  long as that holds (sliding, not latched) and without closing the valves: a forged frame is never acted on
  (the codec refuses it), so it must not take the arm out of service either (docs/reliability.md).
A latched trip clears only on a valid ACTIVE=0 command: the controller must acknowledge neutral first.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from hil.codec import Reason
from hil.config.plant import WatchdogConfig
from hil.contract import EstopLatch

Array = NDArray[np.float64]
AUTH_FAILURES = (Reason.BAD_MAC, Reason.NO_KEY, Reason.FRESHNESS_REUSED)  # frames without the key


class ValveUnit:
    def __init__(self, cfg: WatchdogConfig) -> None:
        self.cfg = cfg
        self.cmd = np.zeros(3)  # percent
        self.cmd_active = False
        self.t_last: float | None = None  # time of the last valid command (None: never armed)
        self.tripped = False
        self._estop = EstopLatch()
        self.auth_fault = False  # a report: failures within the last auth_window (it closes no valve)
        self._auth_failures: deque[float] = deque(maxlen=cfg.auth_fail_limit)  # the latest failure times
        self.rejected = 0

    def on_command(self, values: dict[str, float], t: float) -> None:
        active = bool(values["ACTIVE"])
        if self.tripped and not active:
            self.tripped = False
        self.cmd_active = active
        self.cmd = np.array([values["VALVE_J1"], values["VALVE_J2"], values["VALVE_J3"]])
        self.t_last = t

    def on_rejection(self, reason: Reason, t: float) -> None:
        self.rejected += 1
        if reason in AUTH_FAILURES:
            self._auth_failures.append(t)
            self._auth_report(t)

    def _auth_report(self, t: float) -> None:
        """AUTH_FAULT while the `auth_fail_limit`-th latest failure is within `auth_window` of t."""
        d = self._auth_failures
        self.auth_fault = len(d) == d.maxlen and not d[0] < t - self.cfg.auth_window

    def on_estop(self, active: bool, t: float) -> None:
        """Closed at once by an active frame; released by the contract's rule (hil.contract.EstopLatch)."""
        self._estop.frame(active, t)

    @property
    def estop(self) -> bool:
        return self._estop.active

    def update(self, t: float) -> bool:
        """Whether the valves follow the command during the step starting at t.

        The watchdog expires when `timeout` has passed since the last valid command: with 1 ms steps and a
        20 ms timeout, the 20th step without a command (the one starting 20 ms after the last) already runs
        with the valves closed, so a stale command never drives the arm for longer than the timeout.
        """
        if self.t_last is not None and t - self.t_last >= self.cfg.timeout - 1e-9:
            self.tripped = True
        self._auth_report(t)
        return self.cmd_active and not (self.tripped or self.estop)

    def status(self, active: bool, lockstep_timeout: bool, overruns: int) -> dict[str, float]:
        return {
            "VALVES_ACTIVE": float(active),
            "WATCHDOG_TRIPPED": float(self.tripped),
            "ESTOP_LATCHED": float(self.estop),
            "AUTH_FAULT": float(self.auth_fault),
            "LOCKSTEP_TIMEOUT": float(lockstep_timeout),
            "REJECTED": float(min(self.rejected, 255)),
            "OVERRUNS": float(min(overruns, 127)),
        }
