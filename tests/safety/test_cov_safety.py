"""controller/safety.py rule by rule, on its own classes (no core, no Pinocchio): the fault bits as the
docs define them, the input clock's timeout edge, the command limiter's absolute and rate limits and its
saturation timer, the operator request edges, and every transition of the state machine.

The expected values come from the rules (module docstring of controller.safety, docs/controller.md,
docs/telemetry.md), not from running the code; each test fails when the rule it names changes. These are
also the targeted tests `make mutate` runs against controller/safety.py (tools/mutate.py).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from controller.safety import (
    NO_FAULT,
    TIMEOUT_FAULT,
    Bit,
    CommandLimiter,
    Fault,
    InputClock,
    Requests,
    SafetyMachine,
    State,
)
from hil.config.controller import LimitsConfig
from hil.contract import ESTOP_RELEASE_S

REPO = Path(__file__).resolve().parents[2]

# -- the fault bits: the wire contract of CTRL_STATUS.FAULTS --------------------------------------------


def documented_bits() -> dict[str, int]:
    """`bit N NAME` of docs/telemetry.md's `faults` row: what a consumer of CTRL_STATUS decodes."""
    text = (REPO / "docs" / "telemetry.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `faults` |"))
    return {name: int(n) for n, name in re.findall(r"bit (\d+) ([A-Z_]+)", row)}


def test_every_fault_bit_is_the_documented_one() -> None:
    assert {f.name: f.value for f in Fault} == {n: 1 << b for n, b in documented_bits().items()}


def test_the_states_are_the_dbc_value_table_of_ctrl_status_state() -> None:
    text = (REPO / "dbc" / "mobile_manipulator.dbc").read_text()
    row = re.search(r"^VAL_ 112 STATE (.*);$", text, re.M)
    assert row is not None
    table = {name: int(v) for v, name in re.findall(r'(\d+) "(\w+)"', row.group(1))}
    assert {s.name: s.value for s in State} == table
    assert len(set(table.values())) == len(table)  # no state an alias of another


def test_the_int_bits_are_the_fault_bits() -> None:
    for name in ("AUTH_FAIL", "BAD_FRAMES", "ESTIMATOR_FAULT", "JOINT_LIMIT", "PLANT_FAULT", "LOCKSTEP",
                 "CMD_SATURATED", "TRACKING_ERROR", "BUS_FAULT"):  # fmt: skip
        assert getattr(Bit, name) == 1 << documented_bits()[name], name
    assert NO_FAULT == 0 and not NO_FAULT


def test_each_input_times_out_into_its_own_fault() -> None:
    expected = {"JOINT_ENCODERS": "ENC_TIMEOUT", "INCLINOMETER": "INCL_TIMEOUT", "ULTRASONIC": "USND_TIMEOUT",
                "OPERATOR_CMD": "OPER_TIMEOUT", "PLANT_STATUS": "PLANT_TIMEOUT"}  # fmt: skip
    expected |= {n: "BENCH_TIMEOUT" for n in ("BENCH_EE_POS", "BENCH_EE_VEL", "BENCH_VEH_POS",
                                              "BENCH_VEH_ATT", "BENCH_VEH_VEL", "BENCH_VEH_RATE")}  # fmt: skip
    assert {n: f.name for n, f in TIMEOUT_FAULT.items()} == expected
    clock = InputClock(dict.fromkeys(expected, 0.01))
    for name, fault in expected.items():  # never seen: stale, with exactly its own bit
        assert clock.stale_faults((name,), 1.0) == Fault[fault], name


# -- the input clock -------------------------------------------------------------------------------------
TIMEOUT = 0.03  # 3 x 10 ms
T0 = 0.1  # 0.1 + 0.03 - 0.1 is 0.030000000000000013 in floats: the tolerance keeps that frame fresh


@pytest.mark.parametrize(
    ("age", "fresh"),
    [
        (0.0, True),
        (TIMEOUT / 2, True),
        (TIMEOUT, True),  # exactly the timeout old: still fresh
        (TIMEOUT + 1e-9, True),  # within the 1 ns float tolerance
        (TIMEOUT + 1.5e-9, False),
        (TIMEOUT + 3e-9, False),
        (TIMEOUT + 1e-6, False),
        (2 * TIMEOUT, False),
        (1.0, False),
    ],
)
def test_an_input_is_fresh_for_its_timeout_and_stale_after(age: float, fresh: bool) -> None:
    clock = InputClock({"INCLINOMETER": TIMEOUT, "JOINT_ENCODERS": 1.0})
    clock.seen("INCLINOMETER", T0)
    clock.seen("JOINT_ENCODERS", T0)
    now = T0 + age
    assert clock.fresh("INCLINOMETER", now) is fresh
    assert clock.stale(("INCLINOMETER", "JOINT_ENCODERS"), now) == ([] if fresh else ["INCLINOMETER"])
    assert clock.stale_faults(("INCLINOMETER", "JOINT_ENCODERS"), now) == (0 if fresh else Fault.INCL_TIMEOUT)


def test_the_tolerance_edge_is_inclusive() -> None:
    """Age exactly timeout + 1 ns (the same float on both sides of the comparison) is still fresh."""
    clock = InputClock({"INCLINOMETER": TIMEOUT})
    clock.seen("INCLINOMETER", 0.0)
    now = TIMEOUT + 1e-9
    assert now - 0.0 == TIMEOUT + 1e-9
    assert clock.fresh("INCLINOMETER", now)
    assert clock.stale_faults(("INCLINOMETER",), now) == 0


def test_an_input_never_seen_is_stale_and_the_last_arrival_counts() -> None:
    clock = InputClock({"JOINT_ENCODERS": 0.003, "PLANT_STATUS": 0.03})
    assert not clock.fresh("JOINT_ENCODERS", 0.0)
    assert clock.stale(("JOINT_ENCODERS", "PLANT_STATUS"), 0.0) == ["JOINT_ENCODERS", "PLANT_STATUS"]
    assert (
        clock.stale_faults(("JOINT_ENCODERS", "PLANT_STATUS"), 0.0) == Fault.ENC_TIMEOUT | Fault.PLANT_TIMEOUT
    )
    clock.seen("JOINT_ENCODERS", 0.0)
    clock.seen("JOINT_ENCODERS", 0.010)  # a later frame restarts its timeout
    assert clock.fresh("JOINT_ENCODERS", 0.012)
    assert clock.stale_faults(("JOINT_ENCODERS", "PLANT_STATUS"), 0.012) == Fault.PLANT_TIMEOUT
    assert clock.stale_faults((), 5.0) == 0


def test_an_input_without_its_own_fault_bit_still_faults() -> None:
    """Fail safe: a required input missing from TIMEOUT_FAULT is reported (as an encoder timeout)."""
    clock = InputClock({"SOMETHING_NEW": 0.01})
    assert clock.stale_faults(("SOMETHING_NEW",), 1.0) == Fault.ENC_TIMEOUT
    clock.seen("SOMETHING_NEW", 1.0)
    assert clock.stale_faults(("SOMETHING_NEW",), 1.0) == 0


# -- the command limiter ---------------------------------------------------------------------------------
DT = 0.001


def limiter(
    cmd_max: tuple[float, ...] = (50.0, 60.0, 70.0), rate: float = 10000.0, after: float = 0.25
) -> CommandLimiter:
    return CommandLimiter(LimitsConfig(cmd_max=cmd_max, cmd_rate_max=rate, saturation_fault_after=after), DT)


def test_the_absolute_limit_clamps_each_valve_to_its_own_maximum() -> None:
    lim = limiter(rate=1e9)  # rate limit out of the way
    out, too_long = lim.apply(np.array([80.0, -80.0, 10.0]), 0.0)
    np.testing.assert_array_equal(out, [50.0, -60.0, 10.0])
    assert lim.clamped and not too_long
    out, _ = lim.apply(np.array([50.0, -60.0, -70.0]), DT)  # exactly at the limits: not clamped
    np.testing.assert_array_equal(out, [50.0, -60.0, -70.0])
    assert not lim.clamped and lim.clamped_since is None
    lim.apply(np.array([50.0 + 5e-10, -60.0, -70.0]), 2 * DT)  # clamped by less than 1e-9: not clamping
    assert not lim.clamped
    lim.apply(np.array([50.0 + 1.5e-9, -60.0, -70.0]), 3 * DT)  # by more: clamping
    assert lim.clamped


def test_the_clamping_tolerance_is_exclusive() -> None:
    """Clamped by exactly 1e-9 (2e-9 against a 1e-9 limit: the same float on both sides) is not clamping."""
    lim = limiter(cmd_max=(1e-9, 1.0, 1.0), rate=1e9)
    out, _ = lim.apply(np.array([2e-9, 0.0, 0.0]), 0.0)
    assert abs(out[0] - 2e-9) == 1e-9 and not lim.clamped


def test_a_new_limiter_has_clamped_nothing_and_refuses_a_wrong_length_command() -> None:
    lim = limiter()
    assert not lim.clamped and lim.clamped_since is None
    np.testing.assert_array_equal(lim.prev, [0.0, 0.0, 0.0])  # the rate limit starts from neutral
    with pytest.raises(ValueError):  # one command per valve, never silently truncated
        lim.apply(np.array([1.0, 2.0]), 0.0)
    with pytest.raises(ValueError):
        lim.apply(np.array([1.0, 2.0, 3.0, 4.0]), 0.0)


def test_the_rate_limit_is_rate_times_cycle_both_ways() -> None:
    lim = limiter(cmd_max=(100.0, 100.0, 100.0), rate=10000.0)  # 10 % per 1 ms cycle
    out, _ = lim.apply(np.array([25.0, -25.0, 10.0]), 0.0)
    np.testing.assert_allclose(out, [10.0, -10.0, 10.0], atol=1e-12)
    assert lim.clamped  # two valves clamped
    out, _ = lim.apply(np.array([25.0, -25.0, 10.0]), DT)  # from the last output, not from zero
    np.testing.assert_allclose(out, [20.0, -20.0, 10.0], atol=1e-12)
    out, _ = lim.apply(np.array([25.0, -25.0, 10.0]), 2 * DT)
    np.testing.assert_allclose(out, [25.0, -25.0, 10.0], atol=1e-12)
    assert not lim.clamped


def test_clamping_faults_only_when_it_lasts_longer_than_allowed() -> None:
    lim = limiter(rate=1e9, after=0.25)
    t = 0.0
    while t < 0.25 - 1e-12:  # clamped every cycle for up to 0.25 s: no fault yet
        _, too_long = lim.apply(np.array([90.0, 0.0, 0.0]), t)
        assert not too_long, t
        t += 0.05
    _, too_long = lim.apply(np.array([90.0, 0.0, 0.0]), 0.25)
    assert not too_long  # exactly the allowance: not longer than it
    assert lim.clamped_since == 0.0  # the timer runs from the first clamped cycle
    _, too_long = lim.apply(np.array([90.0, 0.0, 0.0]), 0.2501)
    assert too_long
    _, too_long = lim.apply(np.array([10.0, 0.0, 0.0]), 0.26)  # one unclamped cycle resets the timer
    assert not too_long and lim.clamped_since is None
    _, too_long = lim.apply(np.array([90.0, 0.0, 0.0]), 0.3)
    assert not too_long and lim.clamped_since == 0.3


def test_reset_starts_the_rate_limit_from_the_held_torque_within_the_limits() -> None:
    lim = limiter(cmd_max=(50.0, 60.0, 70.0), rate=10000.0)
    lim.apply(np.array([90.0, 0.0, 0.0]), 0.0)
    assert lim.clamped_since == 0.0
    lim.reset(np.array([30.0, -80.0, 5.0]))
    assert lim.clamped_since is None
    np.testing.assert_array_equal(lim.prev, [30.0, -60.0, 5.0])
    out, _ = lim.apply(np.array([30.0, -60.0, 5.0]), 1.0)  # holding the start: no step, nothing clamped
    np.testing.assert_array_equal(out, [30.0, -60.0, 5.0])
    assert not lim.clamped
    out, _ = lim.apply(np.array([0.0, 0.0, 0.0]), 1.001)
    np.testing.assert_allclose(out, [20.0, -50.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(lim.cmd_max, [50.0, 60.0, 70.0])


# -- operator requests -----------------------------------------------------------------------------------
def op(enable: int = 0, reset: int = 0, law: int = 1, sensing: int = 0, move: int = 0) -> dict[str, float]:
    return {"ENABLE": enable, "FAULT_RESET": reset, "LAW": law, "SENSING": sensing, "MOVE_ID": move}


def test_nothing_is_requested_before_the_first_operator_frame() -> None:
    """Edges are detected since the daemon started: none pending at start, ENABLE and FAULT_RESET low."""
    req = Requests()
    assert not (req.enable or req.reset or req.estop)
    assert not (req.enable_edge or req.reset_edge or req.move_edge or req.enable_low_seen)
    assert req.move_id == 0
    req.operator_frame(op(move=1))  # the first move id is a new move
    assert req.move_edge


def test_enable_edge_needs_a_low_frame_seen_first() -> None:
    req = Requests()
    req.operator_frame(op(enable=1))  # ENABLE was already high when the daemon started
    assert req.enable and not req.enable_edge and not req.enable_low_seen
    req.end_cycle()
    req.operator_frame(op(enable=1))
    assert not req.enable_edge
    req.operator_frame(op(enable=0))
    assert req.enable_low_seen and not req.enable and not req.enable_edge
    req.operator_frame(op(enable=1))
    assert req.enable_edge and req.enable
    req.operator_frame(op(enable=1))  # still high: the edge stays until the cycle ends
    assert req.enable_edge
    req.end_cycle()
    assert not req.enable_edge
    req.operator_frame(op(enable=1))
    assert not req.enable_edge


def test_reset_and_move_edges() -> None:
    req = Requests()
    req.operator_frame(op(reset=1, move=3, law=0, sensing=2))
    assert req.reset and req.reset_edge and req.move_edge
    assert (req.law, req.sensing, req.move_id) == (0, 2, 3)
    req.operator_frame(op(reset=0, move=3))  # the edge of this cycle is kept when the level drops
    assert req.reset_edge and not req.reset and req.move_edge
    req.end_cycle()
    assert not (req.reset_edge or req.move_edge or req.enable_edge)
    req.operator_frame(op(reset=0, move=3))
    assert not req.reset_edge and not req.move_edge  # same move id: no new move
    req.operator_frame(op(reset=1, move=0))
    assert req.reset_edge and not req.move_edge and req.move_id == 0  # id 0 is no move
    req.end_cycle()
    req.operator_frame(op(reset=1, move=3))  # held high: no edge; back to a move id: a new move
    assert not req.reset_edge and req.move_edge


def test_estop_follows_the_contract_latch() -> None:
    req = Requests()
    assert not req.estop
    req.estop_latch.frame(True, 1.0)
    assert req.estop
    req.estop_latch.frame(False, 1.0 + ESTOP_RELEASE_S / 2)
    assert req.estop
    req.estop_latch.frame(False, 1.0 + ESTOP_RELEASE_S)
    assert not req.estop


# -- the state machine -----------------------------------------------------------------------------------
class Drive:
    """A SafetyMachine with its Requests, stepped one cycle at a time."""

    def __init__(self) -> None:
        self.sm = SafetyMachine()
        self.req = Requests()
        self.t = 0.0

    def step(self, faults: Fault = NO_FAULT, blockers: list[str] | None = None, **frame: int) -> State:
        self.t += 0.001
        if frame:
            self.req.operator_frame(op(**frame))
        prev, new = self.sm.step(self.req, faults, blockers or [])
        assert new == self.sm.state and prev is not None
        self.req.end_cycle()
        return new

    def estop(self, active: bool) -> None:
        self.req.estop_latch.frame(active, self.t)

    def enabled(self) -> Drive:
        self.step(enable=0)
        assert self.step(enable=1) == State.ENABLED
        return self


def test_init_becomes_ready_after_the_first_cycle_not_enabled() -> None:
    d = Drive()
    assert d.sm.state == State.INIT
    prev, new = d.sm.step(d.req, NO_FAULT, [])
    assert (prev, new) == (State.INIT, State.READY)


def test_enable_needs_an_edge_no_latched_fault_and_no_blocker() -> None:
    d = Drive()
    assert d.step(enable=1) == State.READY  # high from the start: no edge
    assert d.step(enable=0) == State.READY
    assert d.step(blockers=["JOINT_ENCODERS stale", "no encoder frame yet"], enable=1) == State.READY
    assert d.sm.refused == "enable refused: JOINT_ENCODERS stale; no encoder frame yet"
    assert d.step(enable=0) == State.READY
    assert d.step(enable=1) == State.ENABLED and d.sm.refused == ""
    assert not d.req.enable_low_seen  # the next enable needs a new low frame
    assert d.step(enable=1) == State.ENABLED
    assert d.step(enable=0) == State.READY  # ENABLE low disables
    assert d.step(enable=1) == State.ENABLED


def test_a_fault_while_enabled_latches_until_reset_once_the_cause_is_gone() -> None:
    d = Drive().enabled()
    assert d.step(Fault.ENC_TIMEOUT) == State.FAULT
    assert d.sm.latched == Fault.ENC_TIMEOUT
    assert d.step(Fault.PLANT_FAULT) == State.FAULT
    assert d.sm.latched == Fault.ENC_TIMEOUT  # only faults while ENABLED latch
    assert d.step(Fault.ENC_TIMEOUT, enable=1, reset=1) == State.FAULT  # the cause is still there
    assert d.sm.latched == Fault.ENC_TIMEOUT
    assert d.step(enable=1, reset=1) == State.FAULT  # held high, no edge
    assert d.step(enable=1, reset=0) == State.FAULT
    assert d.step() == State.FAULT  # nothing pending: stays latched without a reset
    assert d.step(enable=1, reset=1) == State.READY and d.sm.latched == NO_FAULT
    assert d.step(enable=1) == State.READY  # ENABLE was high through the fault: a new edge is needed
    assert d.step(enable=0) == State.READY
    assert d.step(enable=1) == State.ENABLED


def test_a_bus_fault_is_a_fault_like_the_others() -> None:
    """BUS_FAULT (bit 15, hil.busguard): FAULT from ENABLED, FAULT_RESET only once the bus is back."""
    d = Drive().enabled()
    assert d.step(Fault.BUS_FAULT, enable=1) == State.FAULT and d.sm.latched == Fault.BUS_FAULT
    assert d.step(Fault.BUS_FAULT, enable=1, reset=1) == State.FAULT  # the bus is still faulty
    assert d.step(enable=1, reset=0) == State.FAULT
    assert d.step(enable=1, reset=1) == State.READY and d.sm.latched == NO_FAULT
    assert d.step(Fault.BUS_FAULT, enable=0) == State.READY  # from READY it blocks enabling (the core)
    assert d.step(Fault.BUS_FAULT, blockers=["bus fault"], enable=1) == State.READY
    assert d.sm.refused == "enable refused: bus fault"


def test_enable_in_fault_is_refused_with_the_latched_faults() -> None:
    d = Drive().enabled()
    d.step(Fault.TRACKING_ERROR, enable=0)
    assert d.step(enable=1) == State.FAULT
    assert (
        d.sm.refused
        == f"enable refused in FAULT (latched faults {Fault.TRACKING_ERROR!r}: FAULT_RESET first)"
    )


def test_estop_from_every_state_and_release_with_enable_low() -> None:
    for setup in ("init", "ready", "enabled", "fault"):
        d = Drive()
        if setup != "init":
            d.step()
        if setup in ("enabled", "fault"):
            d.enabled()
        if setup == "fault":
            d.step(Fault.JOINT_LIMIT)
        d.estop(True)
        assert d.step() == State.ESTOP, setup
    d = Drive().enabled()
    d.estop(True)
    assert d.step(enable=1) == State.ESTOP
    assert d.step(enable=0, blockers=["x"]) == State.ESTOP  # held while the e-stop is in force
    d.step(enable=1)
    assert d.sm.refused == "enable refused in ESTOP (e-stop active)"
    assert d.step(enable=0) == State.ESTOP
    d.t += ESTOP_RELEASE_S
    d.estop(False)
    assert d.step(enable=1) == State.ESTOP  # released, but ENABLE high again: stays
    assert d.sm.refused == "enable refused in ESTOP (e-stop released: ENABLE low first)"
    assert d.step(enable=1) == State.ESTOP
    assert d.step(enable=0) == State.READY
    assert d.step(enable=1) == State.ENABLED


def test_estop_keeps_the_latched_faults_and_ready_refuses_them() -> None:
    """FAULT -> ESTOP -> released -> READY keeps what was latched: enable asks for FAULT_RESET first."""
    d = Drive().enabled()
    d.step(Fault.CMD_SATURATED, enable=0)
    d.estop(True)
    assert d.step() == State.ESTOP
    d.t += ESTOP_RELEASE_S
    d.estop(False)
    assert d.step() == State.READY and d.sm.latched == Fault.CMD_SATURATED
    assert d.step(enable=1) == State.READY
    assert d.sm.refused == f"enable refused: latched faults {Fault.CMD_SATURATED!r}"


def test_auth_failure_faults_from_ready_other_faults_do_not() -> None:
    d = Drive()
    d.step()
    for f in Fault:
        if f != Fault.AUTH_FAIL:
            assert d.step(f) == State.READY, f.name  # they block enabling elsewhere, but latch nothing here
    assert d.sm.latched == NO_FAULT
    assert d.step(Fault.AUTH_FAIL | Fault.ENC_TIMEOUT, enable=0) == State.FAULT
    assert d.sm.latched == Fault.AUTH_FAIL  # only the authentication failure latches from READY
    d = Drive()
    d.step(enable=0)
    assert d.step(Fault.AUTH_FAIL, enable=1) == State.FAULT  # not enabled by the same cycle's edge
    assert d.step(reset=1) == State.READY


def test_a_fault_and_enable_low_in_the_same_cycle_is_a_fault() -> None:
    d = Drive().enabled()
    assert d.step(Fault.OPER_TIMEOUT, enable=0) == State.FAULT
    assert d.sm.latched == Fault.OPER_TIMEOUT


def test_nothing_is_refused_before_a_request_and_a_fault_alone_refuses_nothing() -> None:
    d = Drive()
    assert d.sm.refused == "" and d.sm.latched == NO_FAULT
    d.enabled()
    d.step(Fault.ENC_TIMEOUT, enable=1)
    assert d.step(Fault.ENC_TIMEOUT) == State.FAULT
    assert d.sm.refused == ""  # no enable request in FAULT: no refusal
    d.estop(True)
    assert d.step() == State.ESTOP and d.sm.refused == ""


def test_estop_released_before_any_operator_frame_is_ready() -> None:
    """ENABLE counts as low until an OPERATOR_CMD says otherwise."""
    d = Drive()
    d.estop(True)
    assert d.step() == State.ESTOP
    d.t += ESTOP_RELEASE_S
    d.estop(False)
    assert d.step() == State.READY


def test_an_auth_failure_in_ready_adds_to_what_is_already_latched() -> None:
    d = Drive().enabled()
    d.step(Fault.CMD_SATURATED, enable=0)
    d.estop(True)
    d.step()
    d.t += ESTOP_RELEASE_S
    d.estop(False)
    assert d.step() == State.READY and d.sm.latched == Fault.CMD_SATURATED
    assert d.step(Fault.AUTH_FAIL) == State.FAULT
    assert d.sm.latched == Fault.CMD_SATURATED | Fault.AUTH_FAIL


def test_a_core_before_any_operator_frame_is_ready_in_jt_and_ideal_sensing() -> None:
    """What the operator has not asked for yet: the default law (JT) and sensing (IDEAL), not enabled."""
    from controller.core import ControllerCore
    from hil.config.controller import ControllerConfig

    core = ControllerCore(ControllerConfig())
    out = core.step([], 0.0)
    assert out.valve["ACTIVE"] == 0.0 and core.state == State.READY
    status = core.status()
    assert (status["LAW"], status["SENSING"], status["STATE"]) == (1.0, 0.0, float(State.READY))
