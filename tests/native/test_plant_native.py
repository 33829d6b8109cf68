"""The compiled plant engine against the Python reference, open loop: the same frames in, the same frames out.

A scripted controller (commands that open, move and close the valves, a gap that trips the watchdog, the
neutral acknowledgement, an e-stop, forged and corrupted frames, lockstep timeouts) drives both engines with
identical bytes, SecOC on, while the plant's faults act (sensor bias, stuck, dropout, noise burst, bus
corruption). Asserted: identical frames every step, identical acceptance, the ground truth bit for bit
(q, v, tau, joint torque, end-effector, attitude: the same Pinocchio, the same arithmetic; the vehicle's
world velocities within 1e-15, numpy's 3x3 matmul summing in its own order), and each path visibly taken.
The closed loop over the shipped scenarios is tests/native/test_plant_engines.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil import frames
from hil.codec import Codec
from hil.config.plant import FaultConfig, PlantConfig
from hil.contract import default_contract
from hil.secoc import generate_keys, load_keys
from plant_emulator.engine import VALVE_CMD_BIT, PlantEngine, make_engine

EXACT = ("t", "q", "v", "tau", "joint_torque", "cmd", "ee", "ee_vel", "rpy", "valves_active", "watchdog",
         "estop", "auth_fault", "ctrl_state", "lockstep_timeout")  # fmt: skip
FAULTS = (
    FaultConfig(kind="bias_step", target="inclinometer", start=0.8, duration=0.3, magnitude=0.01),
    FaultConfig(kind="dropout", target="ultrasonic", start=1.2, duration=0.1),
    FaultConfig(kind="stuck", target="encoders", start=0.3, duration=0.1),
    FaultConfig(kind="noise_burst", target="inclinometer", start=0.5, duration=0.2, magnitude=10.0),
    FaultConfig(kind="corrupt", target="bus", start=0.6, duration=0.3, magnitude=0.2),
    FaultConfig(kind="dropout", target="plant_status", start=2.0, duration=0.05),
)


def _pair(cfg: PlantConfig, tmp: Path) -> tuple[PlantEngine, PlantEngine, dict[str, bytes]]:
    keys = generate_keys(tmp / "keys.toml", [n for n, i in default_contract().info.items() if i.secured])
    out = []
    for kind in ("python", "compiled"):
        sec = {"mode": "secoc", "key_file": str(keys), "state_dir": str(tmp / kind)}
        out.append(
            make_engine(PlantConfig.model_validate(cfg.model_dump() | {"engine": kind, "security": sec}))
        )
    return out[0], out[1], load_keys(keys)


def _hold(e: PlantEngine) -> np.ndarray:
    core = e.core  # type: ignore[attr-defined]  # the reference's PlantCore
    h, g = core.dyn.hyd, core.state.tau
    return np.asarray(np.sign(g) * (h.db + np.abs(g) / h.rated * (100.0 - h.db)))


def drive(cfg: PlantConfig, tmp: Path, steps: int) -> tuple[PlantEngine, PlantEngine, list[int]]:
    """Both engines through the same script; returns them and the accepted bits per step."""
    ref, comp, keys = _pair(cfg, tmp)
    ctrl, oper = Codec("CTRL", keys=keys), Codec("OPER", keys=keys)
    forger = Codec("CTRL", keys={n: bytes(len(k)) for n, k in keys.items()})
    hold = _hold(ref)
    bits = []
    for k in range(steps):
        tx = ref.sample(lockstep=True)
        assert comp.sample(lockstep=True) == tx, f"frames differ at step {k}"
        s = np.sin(2 * np.pi * 1.5 * k * cfg.dt)
        msgs = []
        if 100 <= k < 1500 or k >= 1600:  # a gap: the watchdog trips at ~1520, latched until ACTIVE=0 at 1600
            cmd = {"ACTIVE": 0.0 if k == 1600 else 1.0, "VALVE_J1": 3.0 * s, "VALVE_J2": hold[1] + 4 * s,
                   "VALVE_J3": hold[2] - 3 * s}  # fmt: skip
            msgs.append(ctrl.encode("VALVE_CMD", cmd))
        if k % 10 == 0:
            msgs.append(ctrl.encode("CTRL_STATUS", {"STATE": 2.0, "LAW": 1.0, "SENSING": 1.0, "MOVE_ID": 0.0,
                        "MOVE_ACTIVE": 0.0, "ESTIMATOR": 0.0, "FAULTS": 0.0, "REJECTED": 0.0, "OVERRUNS": 0.0}))  # fmt: skip
        if 1800 <= k < 1804:  # forged MACs: AUTH_FAULT (a report) after 3 within 1 s, for 1 s
            msgs.append(
                forger.encode("VALVE_CMD", {"ACTIVE": 1.0, "VALVE_J1": 50.0, "VALVE_J2": 0, "VALVE_J3": 0})
            )
        if k == 2000:
            msgs.append(
                ctrl.encode("VALVE_CMD", {"ACTIVE": 0.0, "VALVE_J1": 0, "VALVE_J2": 0, "VALVE_J3": 0})
            )
        if k == 2300:
            msgs.append(oper.encode("ESTOP", {"ESTOP_ACTIVE": 1.0}))
        if k % 97 == 0 and msgs:  # a corrupted copy of a frame: refused by its CRC
            bad = msgs[0].__copy__()
            bad.data = bytearray(bad.data)
            bad.data[2] ^= 0x10
            msgs.append(bad)
        rx = frames.pack(msgs)
        if 2400 <= k < 2405:
            ref.lockstep_timeout()
            comp.lockstep_timeout()
        b = ref.receive(rx)
        assert comp.receive(rx) == b, f"acceptance differs at step {k}"
        bits.append(b)
        ref.advance()
        comp.advance()
    return ref, comp, bits


def assert_equal_truth(ref: PlantEngine, comp: PlantEngine) -> dict[str, np.ndarray]:
    a, b = ref.truth.columns(), comp.truth.columns()
    assert a.keys() == b.keys()
    for k in EXACT:
        assert np.array_equal(a[k], b[k]), f"truth {k}: max |diff| {np.max(np.abs(a[k] - b[k])):.3g}"
    for k in ("veh_vel", "veh_rate"):
        assert np.max(np.abs(a[k] - b[k])) <= 1e-15
    assert comp.codec_stats() == ref.codec_stats() and comp.auth_state() == ref.auth_state()
    for key in ("steps", "lockstep_timeouts", "valve_rejected", "q_m0", "shoulder_V"):
        assert comp.meta()[key] == ref.meta()[key], key
    return a


def test_open_loop_through_every_path(tmp_path: Path) -> None:
    ref, comp, bits = drive(PlantConfig(faults=FAULTS), tmp_path, 2600)
    truth = assert_equal_truth(ref, comp)
    # each path of the script visibly taken (so equality is not that of two idle plants)
    assert truth["valves_active"][200] == 1.0 and truth["watchdog"][1550] == 1.0
    # AUTH_FAULT reported from the third forged frame on (a report: the valves keep following)
    assert truth["auth_fault"][1801] == 0.0 and truth["auth_fault"][1900] == 1.0
    assert truth["valves_active"][1900] == 1.0
    assert truth["estop"][2350] == 1.0 and truth["lockstep_timeout"][2400:2405].all()
    assert np.ptp(truth["q"][100:1500, 8]) > 1e-3, "the shoulder never moved"
    stats = ref.codec_stats()
    assert stats[("VALVE_CMD", "bad_crc")] > 0 and stats[("VALVE_CMD", "bad_mac")] == 4
    assert sum(1 for b in bits if b & VALVE_CMD_BIT) > 2000


def test_vehicle_held_stationary(tmp_path: Path) -> None:
    """The paper's locked vehicle: the arm alone (Pinocchio's reduced model) in both engines."""
    ref, comp, _ = drive(PlantConfig(lock_vehicle=True), tmp_path, 1200)
    truth = assert_equal_truth(ref, comp)
    assert np.all(truth["v"][:, 0:6] == 0.0) and np.ptp(truth["q"][:, 8]) > 1e-3


def test_the_compiled_engine_is_deterministic(tmp_path: Path) -> None:
    cfg = PlantConfig(faults=FAULTS)
    a, b = (make_engine(cfg, secure=False) for _ in range(2))
    for _ in range(1500):
        assert a.sample(lockstep=False) == b.sample(lockstep=False)
        a.advance()
        b.advance()
    ca, cb = a.truth.columns(), b.truth.columns()
    assert all(np.array_equal(ca[k], cb[k]) for k in ca) and a.truth.n == 1500


@pytest.mark.parametrize("kind", ["compiled", "python"])
def test_a_reserved_truth_records_the_same_rows(kind: str) -> None:
    """reserve(steps) makes a run's truth storage up front (the in-process lockstep's steps then allocate
    nothing): the rows recorded past the first chunk (4096 rows) and past the reservation are the same."""
    cfg = PlantConfig.model_validate(PlantConfig().model_dump() | {"engine": kind})
    a, b = (make_engine(cfg, secure=False) for _ in range(2))
    a.reserve(4200)
    a.reserve(10)  # less than it has: nothing more
    steps = 4400
    for _ in range(steps):
        a.advance()
        b.advance()
    ca, cb = a.truth.columns(), b.truth.columns()
    assert ca.keys() == cb.keys() and a.truth.n == b.truth.n == steps
    assert all(np.array_equal(ca[k], cb[k]) for k in ca)


def test_received_bytes_that_are_not_records_are_refused() -> None:
    e = make_engine(PlantConfig(), secure=False)
    with pytest.raises(ValueError, match="whole number of frame records"):
        e.receive(b"\x00" * 25)
    garbage = frames.RECORD.pack(0x123, 8, 0, 0, bytes(8), 0.0) + frames.RECORD.pack(
        0x20, 3, 1, 0, bytes(8), 0.0
    )
    assert e.receive(garbage) == 0 and e.codec_stats() == {
        ("0x123", "unknown_id"): 1,
        ("0x020", "bad_frame_type"): 1,
    }
