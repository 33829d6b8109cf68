"""Sensor models against their specification (REFERENCE_SYSTEM.md, the DBC) and independent calculations.

Encoders: 17 bits per turn, < 0.1 mm at the 1.9 m reach. Inclinometer: the tilt of the specific-force vector,
so a constant acceleration a reads as a tilt of atan(a / g); first-order low-pass (-3 dB and -45 deg at its
cutoff); seeded noise. Ultrasonic: 50 Hz, one sample of latency, seeded noise. Every frame on its DBC cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from hil.codec import Codec, Frame
from hil.config.plant import (
    InclinometerConfig,
    OperatorScript,
    PlantConfig,
    UltrasonicConfig,
)
from hil.contract import Contract
from hil.model.model import MobileManipulator
from plant_emulator.core import PlantCore
from plant_emulator.faults import FaultSchedule
from plant_emulator.process import PLANT_NODES
from plant_emulator.sensors import Encoders, Inclinometer, Ultrasonic

Array = NDArray[np.float64]
DT = 0.001
G = 9.81
NO_FAULTS = FaultSchedule(())


def _rng(seed: int = 7) -> np.random.Generator:
    return np.random.default_rng(seed)


# -- encoders --------------------------------------------------------------------------------------------
def test_encoder_resolution_is_below_0_1_mm_at_full_reach(contract: Contract) -> None:
    reach = MobileManipulator().reach()
    assert reach == pytest.approx(1.9, rel=1e-9)
    for s in contract.by_name["JOINT_ENCODERS"].signals:
        if s.name.startswith("Q"):
            assert s.length >= 17
            assert float(s.scale) == pytest.approx(2 * math.pi / 2**17, rel=1e-12)  # one turn in 17 bits
            assert float(s.scale) * reach < 1e-4  # m per count at the end-effector


def test_encoder_frames_quantise_to_half_a_count(cfg: PlantConfig) -> None:
    """Through the sensor model and the codec: the controller sees each angle within half a count."""
    enc = Encoders(cfg.sensors.encoders, DT, _rng(), NO_FAULTS)
    tx, rx = Codec("ENC"), Codec("CTRL")
    half = math.pi / 2**17
    r = _rng(3)
    for _ in range(500):
        q = r.uniform(-3.0, 3.0, 3)
        enc.push(q)
        values = enc.sample(0.0)
        assert values is not None
        frame = rx.decode(tx.encode("JOINT_ENCODERS", values))
        assert isinstance(frame, Frame)
        got = np.array([frame.values["Q1"], frame.values["Q2"], frame.values["Q3"]])
        assert np.all(np.abs(got - q) <= half * (1 + 1e-9))


# -- inclinometer ----------------------------------------------------------------------------------------
def _quiet_inclinometer() -> Inclinometer:
    c = InclinometerConfig(noise=0.0)
    return Inclinometer(c, DT, G, _rng(), NO_FAULTS)


def _settle(
    incl: Inclinometer, R: Array, n: int, v_of_k: Callable[[int], Array] | None = None
) -> dict[str, float]:
    for k in range(n):
        v = np.zeros(3) if v_of_k is None else v_of_k(k)
        incl.update(R, v, np.zeros(3))
    out = incl.sample(n * DT)
    assert out is not None
    return out


@pytest.mark.parametrize("angle", [-0.2, 0.05, 0.3])
def test_inclinometer_reads_a_static_tilt(angle: float) -> None:
    """At rest the specific force is -g: pitch about y (positive nose down, DBC) and roll about x."""
    for axis, key in ((1, "PITCH"), (0, "ROLL")):
        rpy = np.zeros(3)
        rpy[axis] = angle
        R = np.asarray(pin.rpy.rpyToMatrix(*rpy))
        incl = _quiet_inclinometer()
        incl.reset(np.eye(3))
        assert _settle(incl, R, 400)[key] == pytest.approx(angle, abs=1e-9)


@pytest.mark.parametrize("a", [0.5, -1.0, 2.0])
def test_a_constant_acceleration_reads_as_a_tilt_of_atan_a_over_g(a: float) -> None:
    """Accelerating forward at a (level chassis) the pendulum lags back: the reading is the tilt at which
    gravity alone would give the same specific-force direction, pitch = -atan(a / g); sideways, roll."""
    for axis, key, sign in ((0, "PITCH", -1.0), (1, "ROLL", 1.0)):
        incl = _quiet_inclinometer()
        incl.reset(np.eye(3))

        def v(k: int, axis: int = axis) -> Array:
            out = np.zeros(3)
            out[axis] = a * k * DT  # velocity growing at a: a constant acceleration
            return out

        reading = _settle(incl, np.eye(3), 400, v)[key]
        assert reading == pytest.approx(sign * math.atan(a / G), rel=1e-6)


def test_inclinometer_low_pass_is_3_db_down_and_45_degrees_late_at_its_cutoff() -> None:
    """A small roll oscillation at the cutoff frequency: amplitude 1/sqrt(2), phase lag 45 deg.

    The filter runs sampled at the plant rate on the current sample, which leads the continuous filter by
    half a sample: 45 deg - 360 fc dt / 2 = 41.4 deg at 20 Hz and 1 kHz."""
    fc = InclinometerConfig().cutoff_hz
    incl = _quiet_inclinometer()
    incl.reset(np.eye(3))
    amp, w = 0.01, 2 * math.pi * fc
    n = round(20 / fc / DT)  # 20 periods, the filter long settled in the second half
    out = np.empty(n)
    for k in range(n):
        R = np.asarray(pin.rpy.rpyToMatrix(amp * math.sin(w * k * DT), 0.0, 0.0))
        incl.update(R, np.zeros(3), np.zeros(3))
        out[k] = incl.line[-1][1]  # the filtered roll this step (the 100 Hz frames would alias 20 Hz)
    t = np.arange(n) * DT
    half = slice(n // 2, n)
    # least-squares fit of a sin + b cos over whole periods
    A = np.column_stack((np.sin(w * t[half]), np.cos(w * t[half])))
    (s, c), *_ = np.linalg.lstsq(A, out[half], rcond=None)
    assert math.hypot(s, c) / amp == pytest.approx(1 / math.sqrt(2), rel=0.01)
    assert math.degrees(math.atan2(-c, s)) == pytest.approx(45.0 - 180.0 * fc * DT, abs=0.5)


def test_inclinometer_noise_is_seeded_with_the_configured_sigma(cfg: PlantConfig) -> None:
    sigma = cfg.sensors.inclinometer.noise
    assert math.degrees(sigma) == pytest.approx(0.01, rel=0.01)  # REFERENCE_SYSTEM: 0.01 deg

    def run(seed: int) -> Array:
        incl = Inclinometer(cfg.sensors.inclinometer, DT, G, _rng(seed), NO_FAULTS)
        incl.reset(np.eye(3))
        incl.update(np.eye(3), np.zeros(3), np.zeros(3))
        out = [incl.sample(0.0) for _ in range(4000)]
        return np.array([[o["PITCH"], o["ROLL"]] for o in out if o is not None])

    x = run(11)
    assert np.std(x, axis=0) == pytest.approx([sigma, sigma], rel=0.05)  # 4000 samples: 1.1 % std error
    assert np.abs(np.mean(x, axis=0)).max() < 4 * sigma / math.sqrt(len(x))
    assert np.array_equal(x, run(11))
    assert not np.array_equal(x, run(12))


# -- ultrasonic ------------------------------------------------------------------------------------------
def test_ultrasonic_noise_is_seeded_with_the_configured_sigma(cfg: PlantConfig) -> None:
    sigma = cfg.sensors.ultrasonic.noise
    assert sigma == pytest.approx(0.001)  # REFERENCE_SYSTEM: about 1 mm

    def run(seed: int) -> Array:
        us = Ultrasonic(cfg.sensors.ultrasonic, DT, _rng(seed), NO_FAULTS)
        for _ in range(cfg.sensors.ultrasonic.latency_steps + 1):
            us.update(np.zeros(3), np.eye(3))
        return np.array([us.sample(0.0)["RANGE"] for _ in range(4000)])  # type: ignore[index]

    x = run(5)
    assert np.std(x) == pytest.approx(sigma, rel=0.05)
    assert np.mean(x) == pytest.approx(
        cfg.sensors.ultrasonic.ground_clearance, abs=4 * sigma / math.sqrt(len(x))
    )
    assert np.array_equal(x, run(5)) and not np.array_equal(x, run(6))


def test_ultrasonic_reports_the_height_one_sample_late_at_50_hz() -> None:
    """Heave ramping at 0.1 m/s: each reading is the height of one 50 Hz sample (20 ms) earlier."""
    c = UltrasonicConfig(noise=0.0)
    assert c.rate_hz == 50.0 and c.latency_steps * DT == pytest.approx(1 / c.rate_hz)
    us = Ultrasonic(c, DT, _rng(), NO_FAULTS)

    def height(k: int) -> float:
        return c.ground_clearance + 0.1 * k * DT

    due, readings = [], []
    for k in range(200):
        us.update(np.array([0.0, 0.0, 0.1 * k * DT]), np.eye(3))
        if us.due(k):
            due.append(k)
            readings.append((k, us.sample(k * DT)["RANGE"]))  # type: ignore[index]
    assert due == list(range(0, 200, 20))
    for k, r in readings[1:]:
        assert r == pytest.approx(height(k - 20), abs=1e-12)


# -- the frame schedule ----------------------------------------------------------------------------------
def test_every_frame_goes_out_on_its_dbc_cycle(cfg: PlantConfig, contract: Contract) -> None:
    """Everything the plant's nodes send, at exactly GenMsgCycleTime, phase-locked to step 0."""
    core = PlantCore(cfg.model_copy(update={"operator": OperatorScript()}))
    n = 200
    seen: dict[str, list[int]] = {}
    for k in range(n):
        for o in core.sample(lockstep=True):
            seen.setdefault(o.name, []).append(k)
        core.advance()
    expected = {name for node in PLANT_NODES for name in contract.sends(node)}
    assert set(seen) == expected
    for name, steps in seen.items():
        period = round(contract.info[name].cycle_time_s / DT)
        assert period >= 1
        assert steps == list(range(0, n, period)), name
