"""plant_emulator/valve_unit.py rule by rule on the ValveUnit itself (no plant, no bus): the command
watchdog's 20 ms edge, the e-stop latch, the authentication-failure report within its sliding window (a
report that closes no valve and clears by itself), the neutral acknowledgement that clears a trip, and the
status the unit reports.

The expected values come from the module's rules and the WatchdogConfig defaults (20 ms, 3 failures in
1 s); targeted tests of plant_emulator/valve_unit.py for `make coverage` and `make mutate`.
"""

from __future__ import annotations

import numpy as np
import pytest

from hil.codec import Reason
from hil.config.plant import WatchdogConfig
from hil.contract import ESTOP_RELEASE_S, default_contract
from plant_emulator.valve_unit import ValveUnit


def cmd(active: float = 1.0, j: tuple[float, float, float] = (10.0, -20.0, 30.0)) -> dict[str, float]:
    return {"ACTIVE": active, "VALVE_J1": j[0], "VALVE_J2": j[1], "VALVE_J3": j[2]}


def unit(**cfg: float) -> ValveUnit:
    return ValveUnit(WatchdogConfig(**cfg))


def test_defaults_are_the_documented_watchdog() -> None:
    cfg = WatchdogConfig()
    assert (cfg.timeout, cfg.auth_fail_limit, cfg.auth_window) == (0.020, 3, 1.0)


def test_starts_closed_and_unarmed() -> None:
    v = unit()
    assert not v.update(0.0) and not v.update(100.0)  # no command yet: closed, but no watchdog trip
    assert not v.tripped and not v.estop and not v.auth_fault and v.t_last is None
    np.testing.assert_array_equal(v.cmd, [0.0, 0.0, 0.0])


def test_follows_an_active_command_and_holds_on_an_inactive_one() -> None:
    v = unit()
    v.on_command(cmd(), 0.0)
    assert v.update(0.0) and v.cmd_active
    np.testing.assert_array_equal(v.cmd, [10.0, -20.0, 30.0])
    v.on_command(cmd(active=0.0, j=(1.0, 2.0, 3.0)), 0.001)
    assert not v.update(0.001)
    np.testing.assert_array_equal(v.cmd, [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    ("since", "open_"),
    [(0.0, True), (0.019, True), (0.020 - 2e-9, True), (0.020 - 1e-9, False), (0.020, False), (0.5, False)],
)
def test_the_watchdog_closes_the_valves_when_the_timeout_has_passed(since: float, open_: bool) -> None:
    """The step starting `timeout` after the last command already runs closed (1 ns float tolerance)."""
    v = unit()
    v.on_command(cmd(), 0.0)
    assert v.update(since) is open_
    assert v.tripped is not open_


def test_a_watchdog_trip_latches_until_a_valid_neutral_command() -> None:
    v = unit()
    v.on_command(cmd(), 1.0)
    assert not v.update(1.03) and v.tripped
    v.on_command(cmd(), 1.031)  # an active command does not clear the trip
    assert not v.update(1.031) and v.tripped
    v.on_command(cmd(active=0.0), 1.032)  # neutral acknowledged: cleared
    assert not v.tripped and not v.update(1.032)
    v.on_command(cmd(), 1.033)
    assert v.update(1.033)


def test_estop_closes_at_once_and_releases_after_the_contract_time() -> None:
    v = unit()
    v.on_command(cmd(), 0.0)
    v.on_estop(True, 0.001)
    assert v.estop and not v.update(0.001)
    v.on_command(cmd(), 0.002)
    v.on_estop(False, 0.021)
    assert v.estop and not v.update(0.021)  # a release frame only half the release time later
    v.on_command(cmd(), 0.040)
    v.on_estop(False, 0.001 + ESTOP_RELEASE_S)
    assert not v.estop and v.update(0.001 + ESTOP_RELEASE_S)  # no latch of its own: follows at once


def rejections(v: ValveUnit, reason: Reason, times: list[float]) -> None:
    for t in times:
        v.on_rejection(reason, t)


AUTH_FAILURES = (Reason.BAD_MAC, Reason.NO_KEY, Reason.FRESHNESS_REUSED)  # frames without the key


@pytest.mark.parametrize("reason", AUTH_FAILURES)
def test_auth_fault_after_the_limit_of_failures_within_the_window_closes_no_valve(reason: Reason) -> None:
    v = unit()
    v.on_command(cmd(), 0.0)
    rejections(v, reason, [0.001, 0.002])
    assert not v.auth_fault and v.update(0.003)
    rejections(v, reason, [0.003])
    assert v.auth_fault and v.update(0.004)  # reported; the valves still follow the genuine command
    assert v.status(True, False, 0)["AUTH_FAULT"] == 1.0


def test_failures_older_than_the_window_do_not_count() -> None:
    v = unit(auth_fail_limit=3, auth_window=1.0)
    rejections(v, Reason.BAD_MAC, [0.0, 0.5])
    rejections(v, Reason.BAD_MAC, [1.0 + 1e-6])  # the one at 0.0 is more than 1 s old
    assert not v.auth_fault
    rejections(v, Reason.BAD_MAC, [1.5])  # 0.5, 1.000001, 1.5: three within 1 s
    assert v.auth_fault


def test_a_failure_exactly_one_window_old_still_counts() -> None:
    v = unit(auth_fail_limit=3, auth_window=1.0)
    rejections(v, Reason.BAD_MAC, [0.0, 0.5, 1.0])
    assert v.auth_fault


def test_other_rejections_are_counted_but_are_not_authentication_failures() -> None:
    v = unit(auth_fail_limit=1)
    for r in Reason:
        if r not in AUTH_FAILURES:
            v.on_rejection(r, 0.0)
    assert not v.auth_fault and v.rejected == len(Reason) - 3
    v.on_rejection(Reason.NO_KEY, 0.0)
    assert v.auth_fault and v.rejected == len(Reason) - 2


def test_an_auth_fault_slides_and_clears_by_itself_once_the_failures_are_a_window_old() -> None:
    v = unit(auth_fail_limit=3, auth_window=1.0)
    rejections(v, Reason.BAD_MAC, [0.001, 0.002, 0.003])
    v.on_command(cmd(), 1.0)
    assert v.update(1.0) and v.auth_fault  # 0.001 is within 1 s of 1.0: still reported, valves active
    v.on_command(cmd(), 1.5)
    assert v.update(1.5) and not v.auth_fault  # no acknowledgement needed: cleared with time alone
    assert v.status(True, False, 0)["AUTH_FAULT"] == 0.0
    rejections(v, Reason.BAD_MAC, [1.5])  # with 0.002 and 0.003 (over 1 s old): not three within 1 s
    assert not v.auth_fault


def test_status_reports_each_latch_and_saturates_the_counters() -> None:
    status = default_contract().by_name["PLANT_STATUS"]
    assert status.get_signal_by_name("REJECTED").maximum == 255  # the counters saturate at their DBC maxima
    assert status.get_signal_by_name("OVERRUNS").maximum == 127
    v = unit()
    assert v.status(False, False, 0) == {
        "VALVES_ACTIVE": 0.0, "WATCHDOG_TRIPPED": 0.0, "ESTOP_LATCHED": 0.0, "AUTH_FAULT": 0.0,
        "LOCKSTEP_TIMEOUT": 0.0, "REJECTED": 0.0, "OVERRUNS": 0.0,
    }  # fmt: skip
    v.on_command(cmd(), 0.0)
    v.update(0.05)
    v.on_estop(True, 0.05)
    rejections(v, Reason.BAD_CRC, [0.05] * 300)
    s = v.status(True, True, 500)
    assert s == {
        "VALVES_ACTIVE": 1.0, "WATCHDOG_TRIPPED": 1.0, "ESTOP_LATCHED": 1.0, "AUTH_FAULT": 0.0,
        "LOCKSTEP_TIMEOUT": 1.0, "REJECTED": 255.0, "OVERRUNS": 127.0,
    }  # fmt: skip
    assert (
        v.status(False, False, 127)["OVERRUNS"] == 127.0 and v.status(False, False, 126)["OVERRUNS"] == 126.0
    )
    v2 = unit()
    rejections(v2, Reason.BAD_CRC, [0.0] * 254)
    assert v2.status(False, False, 0)["REJECTED"] == 254.0
    rejections(v2, Reason.BAD_CRC, [0.0])
    assert v2.status(False, False, 0)["REJECTED"] == 255.0
