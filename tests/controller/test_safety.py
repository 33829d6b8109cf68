"""Every fault path of the controller's safety layer, driven through `ControllerCore.step` with synthetic
frames (tests/controller/rig.py): the state it leads to, the valve output of that very cycle, and the fault
latched in CTRL_STATUS. The rules are those of docs/controller.md (fault table) and controller/safety.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from rig import Rig, neutral

from controller.safety import Fault, State
from hil.codec import Codec, Frame, Rejection
from hil.config.controller import ControllerConfig
from plant_emulator.process import CONSUMES, PLANT_NODES


def latched(rig: Rig) -> Fault:
    """The fault bits as the status frame carries them."""
    return Fault(int(rig.core.status()["FAULTS"]))


def enabled_rig(sensing: str = "IDEAL", cfg: ControllerConfig | None = None) -> Rig:
    rig = Rig(cfg, sensing=sensing)
    rig.run(0.5 if sensing == "LIMITED" else 0.05)  # LIMITED: the estimator must converge first
    out = rig.enable()
    assert rig.core.safety.state == State.ENABLED, rig.core.safety.refused
    assert out.valve["ACTIVE"] == 1.0
    return rig


# -- start-up and enabling ------------------------------------------------------------------------------
def test_starts_ready_and_ignores_an_enable_that_was_high_before_it_started() -> None:
    rig = Rig()
    rig.operator(ENABLE=1)  # the console already says ENABLE when the daemon starts
    out = rig.step()
    assert out.record.state == State.READY
    out = rig.run(1.0)
    assert rig.core.safety.state == State.READY and neutral(out)
    rig.operator(ENABLE=0)
    rig.run(0.03)
    rig.operator(ENABLE=1)
    first = rig.step()
    assert first.record.state == State.ENABLED
    assert neutral(first)  # the first enabled cycle captures the setpoint and still sends neutral
    assert rig.step().valve["ACTIVE"] == 1.0


def test_enable_starts_from_the_measured_pose_not_a_stale_setpoint() -> None:
    rig = enabled_rig()
    old = rig.last.record.x_des.copy()  # type: ignore[union-attr]
    np.testing.assert_allclose(old, rig.ee, atol=1e-9)
    rig.operator(ENABLE=0)
    assert rig.run(0.05).record.state == State.READY
    rig.set_pose((0.1, 1.1, -1.9))  # the arm was moved (by hand, by another controller) while READY
    assert np.linalg.norm(rig.ee - old) > 0.05
    rig.operator(ENABLE=1)
    first = rig.step()
    assert first.record.state == State.ENABLED and neutral(first)
    out = rig.run(0.05)
    np.testing.assert_allclose(out.record.x_des, rig.ee, atol=1e-9)  # holds where it is, not where it was
    assert np.linalg.norm(out.record.x_des - out.record.x_e) < 1e-9


@pytest.mark.parametrize("state", ["FAULT", "ESTOP"])
def test_enable_in_the_wrong_state_is_refused(state: str) -> None:
    rig = enabled_rig()
    if state == "FAULT":
        rig.silent.add("PLANT_STATUS")
        rig.run(0.05)
        rig.silent.clear()
    else:
        rig.estop = True
        rig.operator()
        rig.step()
    assert rig.core.safety.state == State[state]
    out = rig.enable(0.05)  # a fresh rising edge of ENABLE
    assert rig.core.safety.state == State[state] and neutral(out)
    if state == "FAULT":
        assert "latched" in out.record.refused


def test_enable_before_the_estimator_converged_is_refused_with_the_reason() -> None:
    rig = Rig(sensing="LIMITED")
    rig.run(0.05)  # both sensors fresh, but not yet `enable_after` seconds of them
    out = rig.enable(0.02)
    assert out.record.state == State.READY and neutral(out)
    assert "estimator not converged" in out.record.refused


# -- timeouts -------------------------------------------------------------------------------------------
TIMEOUTS = [
    ("IDEAL", "JOINT_ENCODERS", Fault.ENC_TIMEOUT),
    ("IDEAL", "OPERATOR_CMD", Fault.OPER_TIMEOUT),
    ("IDEAL", "PLANT_STATUS", Fault.PLANT_TIMEOUT),
    ("IDEAL", "BENCH", Fault.BENCH_TIMEOUT),
    ("LIMITED", "INCLINOMETER", Fault.INCL_TIMEOUT),
    ("LIMITED", "ULTRASONIC", Fault.USND_TIMEOUT),
]


@pytest.mark.parametrize(("sensing", "name", "bit"), TIMEOUTS, ids=[t[1] for t in TIMEOUTS])
def test_each_input_timeout_faults_with_neutral_valves(sensing: str, name: str, bit: Fault) -> None:
    cfg = ControllerConfig()
    rig = enabled_rig(sensing, cfg)
    core = rig.core
    limit = cfg.cycle.timeout_factor * max(
        {
            "BENCH": 0.001,
            "JOINT_ENCODERS": 0.001,
            "OPERATOR_CMD": 0.02,
            "PLANT_STATUS": 0.01,
            "INCLINOMETER": 0.01,
            "ULTRASONIC": 0.02,
        }[name],
        cfg.cycle.dt,
    )  # fmt: skip  (DBC cycle times)
    rig.silent.add(name)
    t_stop = rig.now
    while core.safety.state == State.ENABLED:
        out = rig.step()
        assert rig.now - t_stop < limit + 0.025, "no timeout fault"
    assert out.record.state == State.FAULT and neutral(out)
    assert rig.now - t_stop >= limit - 0.025  # not before its timeout (less one period of that input)
    assert bit in latched(rig)
    rig.silent.clear()
    out = rig.run(0.1)  # the input is back: the fault stays latched and the valves neutral
    assert out.record.state == State.FAULT and neutral(out) and bit in latched(rig)
    rig.operator(FAULT_RESET=1)
    out = rig.run(0.03)
    assert out.record.state == State.READY and not latched(rig)


# -- bad frames -----------------------------------------------------------------------------------------
def _encoder_rejection(reason: str, t: float) -> Rejection:
    """A real rejection from the codec: an encoder frame with a flipped bit, or with its counter jumped."""
    tx, rx = Codec(PLANT_NODES, consume=CONSUMES, require_auth=False), Codec("CTRL", require_auth=False)
    values = {"Q1": 0.0, "Q2": 0.9, "Q3": -1.6}
    assert not isinstance(rx.decode(tx.encode("JOINT_ENCODERS", values)), Rejection)
    if reason == "bad_crc":
        msg = tx.encode("JOINT_ENCODERS", values)
        msg.data[3] ^= 0x10
    else:
        for _ in range(7):
            tx.encode("JOINT_ENCODERS", values)  # seven frames the receiver never saw
        msg = tx.encode("JOINT_ENCODERS", values)
    item = rx.decode(msg)
    assert isinstance(item, Rejection) and item.reason == reason, item
    return Rejection(item.reason, item.frame_id, item.name, item.detail, t)


@pytest.mark.parametrize("reason", ["bad_crc", "counter_jump"])
def test_a_rejected_frame_is_dropped_and_counted_but_a_burst_faults(reason: str) -> None:
    cfg = ControllerConfig()
    rig = enabled_rig(cfg=cfg)
    out = rig.step(rejections=[_encoder_rejection(reason, rig.now)])
    assert out.record.state == State.ENABLED and out.valve["ACTIVE"] == 1.0
    assert out.record.rejected == 1
    n = 0
    while rig.core.safety.state == State.ENABLED:
        out = rig.step(rejections=[_encoder_rejection(reason, rig.now)])
        n += 1
        assert n < 100
    assert out.record.state == State.FAULT and neutral(out)
    assert Fault.BAD_FRAMES in latched(rig)
    assert n + 1 > cfg.cycle.max_rejected_per_s  # more than the allowed rate within one second


@pytest.mark.parametrize("reason", ["bad_mac", "no_key", "freshness_reused"])
def test_a_forged_operator_command_among_authentic_ones_is_refused_not_a_fault(reason: str) -> None:
    """A frame without the key while the operator's authentic frames arrive: counted, no fault (a forger
    must not take the arm out of service), in READY and while ENABLED."""
    from hil.codec import Reason

    rig = enabled_rig()
    for _ in range(50):
        out = rig.step(rejections=[Rejection(Reason(reason), 96, "OPERATOR_CMD", "mac", rig.now)])
    assert out.record.state == State.ENABLED and out.valve["ACTIVE"] == 1.0 and out.record.rejected == 50
    assert Fault.AUTH_FAIL not in latched(rig)


def test_authentication_failures_with_the_operator_stale_fault_even_when_ready() -> None:
    """No authentic OPERATOR_CMD within its timeout and frames failing authentication (a wrong key at the
    console, or a forger alone): AUTH_FAIL, FAULT from READY too."""
    from hil.codec import Reason

    rig = Rig()
    rig.run(0.05)
    rig.silent.add("OPERATOR_CMD")
    out = rig.run(0.1)
    assert out.record.state == State.READY  # stale alone: not enabled, nothing to fault
    out = rig.step(rejections=[Rejection(Reason.BAD_MAC, 96, "OPERATOR_CMD", "mac", rig.now)])
    assert out.record.state == State.FAULT and neutral(out)
    assert Fault.AUTH_FAIL in latched(rig)


# -- e-stop ---------------------------------------------------------------------------------------------
def test_estop_gives_neutral_valves_in_the_same_cycle_and_releases_to_ready() -> None:
    rig = enabled_rig()
    assert rig.step().valve["ACTIVE"] == 1.0
    rig.estop = True
    rig.operator()  # the console sends ESTOP at once when it changes
    out = rig.step()
    assert out.record.state == State.ESTOP and neutral(out)
    out = rig.run(0.1)
    assert out.record.state == State.ESTOP and neutral(out)
    rig.estop = False
    rig.operator(ENABLE=0)
    out = rig.step()  # the console's release frame, sent at once: too soon after its last active frame
    assert out.record.state == State.ESTOP and neutral(out)
    out = rig.run(0.06)  # the next release frames, >= 40 ms after the last active one (ESTOP_RELEASE_S)
    assert out.record.state == State.READY and neutral(out)


def test_a_lone_release_frame_among_active_ones_does_not_release_the_estop() -> None:
    """A stale or replayed ESTOP_ACTIVE=0 frame (E2E profile 2 cannot always tell it from a fresh one)
    arriving between the console's active frames leaves the controller in ESTOP with neutral valves."""
    from hil.contract import ESTOP_RELEASE_S

    rig = enabled_rig()
    rig.estop = True
    rig.operator()
    rig.run(0.1)
    t_active = rig.now - (rig.k % 20) * rig.dt  # the console's last active frame (every 20 ms)
    rig.core.step([Frame("ESTOP", {"ESTOP_ACTIVE": 0.0, "COUNTER": 0.0, "CRC": 0.0}, rig.now)], rig.now)
    assert rig.now - t_active < ESTOP_RELEASE_S
    assert rig.core.safety.state == State.ESTOP and rig.core.req.estop
    out = rig.run(0.1)  # the console keeps it pressed
    assert out.record.state == State.ESTOP and neutral(out)


# -- command limits -------------------------------------------------------------------------------------
def test_absolute_command_limit_clamps_then_faults() -> None:
    cfg = ControllerConfig.model_validate({"limits": {"cmd_max": (5.0, 5.0, 5.0)}})
    rig = Rig(cfg)
    rig.run(0.05)
    rig.enable(0.002)
    out = rig.step()  # holding the arm needs far more than 5 % on the shoulder and the elbow
    assert out.valve["ACTIVE"] == 1.0
    assert max(abs(out.valve[f"VALVE_J{i}"]) for i in (1, 2, 3)) == pytest.approx(5.0)
    assert abs(out.record.torque[1]) / cfg.actuators.rated_torque[1] * 100.0 > 5.0
    t0 = rig.now
    while rig.core.safety.state == State.ENABLED:
        out = rig.step()
        assert np.all(np.abs(out.record.cmd) <= 5.0 + 1e-12)
    assert out.record.state == State.FAULT and neutral(out)
    assert Fault.CMD_SATURATED in latched(rig)
    assert rig.now - t0 >= cfg.limits.saturation_fault_after - 0.002


def test_rate_limit_bounds_each_step_then_faults_when_it_lasts() -> None:
    cfg = ControllerConfig.model_validate({"limits": {"cmd_rate_max": 100.0}})  # 0.1 % per cycle
    rig = enabled_rig(cfg=cfg)
    prev = rig.step().record.cmd.copy()
    rig.ee_offset = np.array([0.0, 0.0, -0.02])  # the end-effector reads 20 mm low: K_p asks 2 kN at once
    step_max = cfg.limits.cmd_rate_max * cfg.cycle.dt
    t0 = rig.now
    while rig.core.safety.state == State.ENABLED:
        out = rig.step()
        if out.record.active:
            assert np.all(np.abs(out.record.cmd - prev) <= step_max + 1e-9)
            prev = out.record.cmd.copy()
    assert out.record.state == State.FAULT and neutral(out)
    assert Fault.CMD_SATURATED in latched(rig)
    assert rig.now - t0 >= cfg.limits.saturation_fault_after - 0.002


# -- moves requested on the bus ----------------------------------------------------------------------------
def test_a_bus_move_obeys_the_workspace_rules_of_a_zenoh_goal() -> None:
    """OPERATOR_CMD's MOVE_ID starts a configured move only if its target passes the same check as an
    operator goal over Zenoh (controller.goals.check_target): beyond the reach it is refused with the
    reason, and the arm keeps holding; a reachable one starts."""
    from hil.config.controller import MoveConfig

    base = ControllerConfig()
    moves = (
        MoveConfig(id=1, name="far", target=(0.0, 5.0, 0.0)),
        MoveConfig(id=2, name="near", target=(0.0, 1.2, 0.4)),
    )
    rig = enabled_rig(cfg=base.model_copy(update={"moves": moves}))
    hold = rig.last.record.x_des.copy()  # type: ignore[union-attr]
    rig.operator(MOVE_ID=1)
    out = rig.step()
    assert "move 1 (far)" in out.record.refused and "beyond the arm's reach" in out.record.refused
    out = rig.run(0.05)
    assert out.record.move_id == 0 and not out.record.move_active
    np.testing.assert_allclose(out.record.x_des, hold, atol=1e-12)
    rig.operator(MOVE_ID=2)
    out = rig.run(0.05)
    assert out.record.move_id == 2 and out.record.move_active


# -- bus faults (hil.busguard) ----------------------------------------------------------------------------------------
def test_bus_fault_faults_an_enabled_controller_and_resets_once_the_bus_is_back() -> None:
    rig = Rig()
    rig.enable()
    assert rig.step().valve["ACTIVE"] == 1.0
    rig.core.bus_fault = True
    out = rig.step()
    assert out.record.state == State.FAULT and neutral(out) and Fault.BUS_FAULT in rig.core.safety.latched
    rig.operator(FAULT_RESET=1)  # the bus still down: the reset is refused
    out = rig.run(0.05)
    assert out.record.state == State.FAULT
    rig.operator(FAULT_RESET=0)
    rig.run(0.03)
    rig.core.bus_fault = False  # the bus is back
    rig.operator(FAULT_RESET=1)
    out = rig.run(0.05)
    assert out.record.state == State.READY and rig.core.safety.latched == Fault(0)


def test_bus_fault_blocks_an_enable() -> None:
    rig = Rig()
    rig.run(0.05)
    rig.core.bus_fault = True
    out = rig.enable()
    assert out.record.state == State.READY and "bus fault" in out.record.refused
