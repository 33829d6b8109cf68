"""The compiled controller (native/controller) against the Python reference (controller.core, filterpy inside).

1. The filter's equations: the compiled predict and update equal filterpy's `predict` / `KalmanFilter.update`
   to 1e-12 (relative to the largest magnitude involved) on hypothesis-generated states, covariances,
   transitions, measurements and measurement matrices of the estimator's three kinds.
2. The estimator's measurement updates with their gates: accepted or gated, NIS, the gated-in-a-row count,
   the reset that widens the covariance, on generated states and measurements under several gate settings.
3. The whole cycle on every shipped paper and fault scenario (tests/native/pair.py: both engines on the same
   frame stream): valve commands within 1e-9 %, states, faults, estimator health, refusals and every other
   discrete output exactly, every cycle.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller import _native
from controller.compiled import CompiledEngine
from controller.engine import RING_MAIL, RING_WRITTEN, PythonEngine, make_engine
from controller.safety import Fault, State
from hil.bench.cli import scenario_dir
from hil.codec import Codec
from hil.config.controller import ControllerConfig
from hil.frames import pack
from hil.telemetry.ring import DROPPED, REFUSED_MAX, REQUESTS, Ring, W
from tests.native.pair import continuous_state, run_pair

NX = 21
TOL = 1e-12
ARM_X_TOL = 1e-9  # the arm update's state (test_gated_updates_equal_the_reference)


def _close(a: np.ndarray, b: np.ndarray, *scale_from: np.ndarray, tol: float = TOL) -> bool:
    scale = max(float(np.max(np.abs(s))) for s in (a, b, *scale_from))
    return float(np.max(np.abs(a - b))) <= tol * max(scale, 1e-300)


@st.composite
def filter_states(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """A state and an SPD covariance with the estimator's spread of scales (1e-2 rad ... 5e2 N)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scales = 10.0 ** rng.uniform(-4, 2.7, NX)
    A = rng.normal(size=(NX, NX)) * scales[:, None]
    P = A @ A.T / NX + np.diag(scales**2) * 1e-3
    x = rng.normal(size=NX) * scales
    return x, P


@st.composite
def transitions(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F with a random set of identity rows (the estimator's random walks), Q, u, B."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    F = np.eye(NX)
    dense = rng.random(NX) < draw(st.floats(0.0, 1.0))
    F[dense] += rng.normal(size=(int(dense.sum()), NX)) * 10.0 ** rng.uniform(-6, 0)
    q = rng.normal(size=(NX, NX)) * 1e-3
    return F, q @ q.T, rng.normal(size=6), rng.normal(size=(NX, 6)) * 1e-3


@st.composite
def measurements(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z, R, H) of the inclinometer (selects the filter states), the ultrasonic (z + tilt levers), the
    observer's torque discrepancy (S_m on the mass states) or a dense H."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["incl", "usnd", "arm", "dense"]))
    n = {"incl": 2, "usnd": 1, "arm": 3}.get(kind, draw(st.integers(1, 3)))
    H = np.zeros((n, NX))
    if kind == "incl":
        H[0, 15] = H[1, 16] = 1.0
    elif kind == "usnd":
        H[0, 2], H[0, 3], H[0, 4] = 1.0, rng.uniform(-1, 1), rng.uniform(-1, 1)
    elif kind == "arm":
        H[:, 17:21] = rng.normal(size=(3, 4))
    else:
        H[:] = rng.normal(size=(n, NX))
    r = rng.normal(size=(n, n))
    return rng.normal(size=n) * 10.0 ** rng.uniform(-3, 2), r @ r.T, H


def _noise(R0: np.ndarray, H: np.ndarray, P: np.ndarray, c: float) -> np.ndarray:
    """A measurement noise of the filter's conditioning: S = H P H^T + R with cond(S) below about 1e2 (c >= 1e-2;
    at c = 1e-3 one example in some thousands differs by 1.7e-12, cond(S) roundings), as each of
    the estimator's sensors has it (the inclinometer's noise is of the order of its filter states' spread, the
    torque discrepancy's of J^T P_FF J); with an S near singular, any two implementations of the inverse
    differ by cond(S) roundings, a property of the matrix, not of the code."""
    scale = float(np.linalg.norm(H @ P @ H.T, 2))
    return c * scale * (np.eye(len(R0)) + R0 / max(float(np.linalg.norm(R0, 2)), 1e-300))


@settings(max_examples=300, deadline=None)
@given(filter_states(), transitions())
def test_predict_equals_filterpy(state: tuple[np.ndarray, np.ndarray], model: tuple[np.ndarray, ...]) -> None:
    x, P = state
    F, Q, u, B = model
    x_f, P_f = kf_predict(x, P, F, Q, u, B)
    x_c, P_c = _native.kf_predict(x, P, F, Q, u, B)
    assert _close(x_c, x_f, x) and _close(P_c, P_f, P)


def _sum_in_order(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b with every element summed over k in order from k = 0, each product and sum rounded (Python floats)."""
    out = np.empty((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc = acc + float(a[i, k]) * float(b[k, j])
            out[i, j] = acc
    return out


@settings(max_examples=40, deadline=None)
@given(filter_states(), transitions())
def test_predict_covariance_is_the_ordered_sums_bit_for_bit(state: tuple[np.ndarray, np.ndarray],
                                                            model: tuple[np.ndarray, ...]) -> None:  # fmt: skip
    """The compiled predict's F P F^T + Q is, bit for bit, the rows of F that are not identity rows multiplied out
    as sums over k in order (what Eigen's blocked product summed on this build, and what the paper table's runs
    were made with: a change of this arithmetic shows in the table's Kalman cases), identity rows copied."""
    x, P = state
    F, Q, u, B = model
    rows = [i for i in range(NX) if not np.array_equal(F[i], np.eye(NX)[i])]
    if len(rows) < 2:  # (one row: Eigen's matrix-vector product, summed otherwise)
        return
    FP = P.copy()
    FP[rows] = _sum_in_order(F[rows], P)
    FPF = FP.copy()
    FPF[:, rows] = _sum_in_order(FP, F[rows].T)
    _, P_c = _native.kf_predict(x, P, F, Q, u, B)
    assert P_c.tobytes() == (FPF + Q).tobytes()


@settings(max_examples=300, deadline=None)
@given(filter_states(), measurements(), st.floats(1e-2, 10.0))
def test_update_equals_filterpy(state: tuple[np.ndarray, np.ndarray], meas: tuple[np.ndarray, ...],
                                c: float) -> None:  # fmt: skip
    x, P = state
    z, R0, H = meas
    R = _noise(R0, H, P, c)
    kf = KalmanFilter(dim_x=NX, dim_z=len(z))
    kf.x, kf.P = x.copy(), P.copy()
    kf.update(z, R=R, H=H)
    x_c, P_c = _native.kf_update(x, P, z, R, H)
    assert _close(x_c, kf.x, x, kf.x - x) and _close(
        P_c, kf.P, P
    )  # (the scale: prior, posterior, correction)


# -- the estimator's updates with their gates, in both engines ------------------------------------------------
GATES = ((0.9999, 5), (0.99, 1), (0.9, 3))


@cache
def _engines(gate: tuple[float, int]) -> tuple[PythonEngine, CompiledEngine]:
    """Both engines after one encoder frame (the estimator exists), the gate configured."""
    base = ControllerConfig()
    est = base.estimator.model_copy(update={"gate_probability": gate[0], "gate_reset_after": gate[1]})
    cfg = base.model_copy(update={"estimator": est})
    enc = Codec("ENC", require_auth=False)
    a = make_engine(cfg.model_copy(update={"engine": "python"}))
    b = make_engine(cfg.model_copy(update={"engine": "compiled"}))
    assert isinstance(a, PythonEngine) and isinstance(b, CompiledEngine)
    frame = pack([enc.encode("JOINT_ENCODERS", {"Q1": 0.0, "Q2": 0.9, "Q3": -1.6})])
    a.step(frame, 0.0)
    b.step(frame, 0.0)
    return a, b


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(GATES), filter_states(), st.sampled_from(["incl", "usnd", "arm"]),
       st.lists(st.floats(0.0, 12.0), min_size=1, max_size=8), st.integers(0, 2**32 - 1))  # fmt: skip
def test_gated_updates_equal_the_reference(gate: tuple[float, int], state: tuple[np.ndarray, np.ndarray],
                                           sensor: str, sigmas: list[float], seed: int) -> None:  # fmt: skip
    """A run of frames `sigmas` innovation-sigmas off the estimate: each accepted or gated alike, the same NIS,
    gated-in-a-row count and resets (the widened covariance), the same posterior."""
    a, b = _engines(gate)
    est = a.core.est
    assert est is not None
    x, P = state
    est.kf.x, est.kf.P = x.copy(), P.copy()
    for tr in (est.incl, est.usnd, est.arm):
        tr.gated_in_row = 0
    b.core.set_continuous(continuous_state(a.core))
    b.core.reset_tracks()
    rng = np.random.default_rng(seed)
    tol = TOL
    S_m = rng.normal(size=(3, 4))
    extra = np.abs(rng.normal(size=3)) * 10.0
    for i, k in enumerate(sigmas):
        now = 1.0 + 0.01 * i
        if sensor == "incl":
            y = rng.normal(size=2)
            S = P[15:17, 15:17] + est.R_incl
            z = est.kf.x[15:17] + k * np.linalg.cholesky(S) @ (y / np.linalg.norm(y))
            ok = (est.update_inclinometer(z[0], z[1], now), b.core.est_update_inclinometer(z[0], z[1], now))
        elif sensor == "usnd":
            rng_m = (
                est.cfg.ground_clearance + float(est.H_usnd[0] @ est.kf.x) + k * 0.01 * rng.choice([-1, 1])
            )
            ok = (est.update_ultrasonic(rng_m, now), b.core.est_update_ultrasonic(rng_m, now))
        else:
            d_tau = S_m @ est.kf.x[17:21] + k * 100.0 * rng.normal(size=3)
            sx = extra if i % 2 else None  # at rest (sigma_joint_torque alone) and accelerating
            # numpy's and Eigen's products and inverse of S = H P H^T + R round apart by ~eps cond(S): a random
            # 3 x 4 S_m over the four mass states with the test's spread of scales (1e-4 ... 5e2) lands at 1-4e-12
            # of the state (measured), beyond TOL; 10 TOL, and more for an ill-conditioned S
            S_arm = S_m @ est.kf.P[17:21, 17:21] @ S_m.T + est.R_force
            tol = max(10.0 * TOL, 1e-14 * float(np.linalg.cond(S_arm)))
            ok = (est.update_arm_force(d_tau, S_m, now, sx), b.core.est_update_arm_force(d_tau, S_m, now, sx))
        assert ok[0] == ok[1]
        tr = getattr(est, {"incl": "incl", "usnd": "usnd", "arm": "arm"}[sensor])
        acc, gated, in_row, resets, nis, _ = b.core.est_track(sensor)
        assert (tr.accepted, tr.gated, tr.gated_in_row, tr.resets) == (acc, gated, in_row, resets)
        # NIS = y^T S^-1 y carries S's conditioning too (arm: a difference of 6e-8 at cond(S) ~ 1e8, seed 1008)
        nis_tol = max(1e-9, 1e-14 * float(np.linalg.cond(S_arm))) if sensor == "arm" else 1e-9
        assert abs(tr.last_nis - nis) <= nis_tol * max(1.0, tr.last_nis)
        tol_i = tol if sensor == "arm" else TOL
        # the arm's state correction K (d_tau - S_m x_m) carries the innovation's cancellation as well: over 8000
        # updates of random states (seeds 0-2299, four frames each) the posteriors' x stood apart by up to
        # 1.3e-10 of the state's scale (2e-11 typically), their P by 3e-16
        tol_x = ARM_X_TOL if sensor == "arm" else TOL
        assert _close(b.core.est_x, est.kf.x, x, tol=tol_x) and _close(b.core.est_P, est.kf.P, P, tol=tol_i)


# -- the whole cycle, every shipped scenario -------------------------------------------------------------------
SCENARIO_NAMES = sorted(p.relative_to(scenario_dir()).as_posix() for d in ("paper", "faults")
                        for p in (scenario_dir() / d).glob("*.toml"))  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_engines_agree_cycle_for_cycle(name: str, tmp_path: Path) -> None:
    cmp = run_pair(name, tmp_path)
    assert cmp.cycles > 1000
    assert not cmp.mismatches, "\n".join(cmp.mismatches)
    assert cmp.max_cmd_diff <= 1e-9, cmp
    assert cmp.max_torque_diff <= 1e-6 and cmp.max_x_e_diff <= 1e-12, cmp
    assert cmp.max_sigma_rel <= 1e-9, cmp
    assert 2 in cmp.states, cmp  # (each enables at some point: the comparison covers the laws)
    assert not cmp.diverged, cmp  # (the held-mid-move runaway of the reference's filter is fixed: issue 15)


# -- refusals and verdicts: the same text from both engines ------------------------------------------------------
def test_bus_moves_and_goals_are_refused_alike() -> None:
    """The synthetic rig's frames (tests/controller/rig.py) encoded onto the wire for both engines: enable
    refusals, bus moves (unconfigured, beyond the reach, too fast for the valves: controller.feasibility,
    feasible) and Zenoh goals give the same states, refusals and verdicts, word for word."""
    from controller.goals import Goal
    from hil.config.controller import MoveConfig
    from plant_emulator.engine import PLANT_NODES
    from tests.controller.rig import Rig

    moves = (MoveConfig(id=1, name="far", target=(0.0, 5.0, 0.0)),
             MoveConfig(id=2, name="rush", target=(1.6, 0.0, -0.2), duration=0.1),
             MoveConfig(id=3, name="near", target=(0.0, 1.2, 0.4)))  # fmt: skip
    cfg = ControllerConfig().model_copy(update={"moves": moves})
    rig = Rig(cfg)  # its frames only: the rig's own core is not stepped
    enc = Codec(PLANT_NODES, require_auth=False)
    a = make_engine(cfg.model_copy(update={"engine": "python"}))
    b = make_engine(cfg.model_copy(update={"engine": "compiled"}))
    seen: list[str] = []
    rings = [Ring.create(8) for _ in (a, b)]  # the telemetry hand-off: each engine writes its own ring
    for eng, (ring, fd) in zip((a, b), rings, strict=True):
        eng.attach_ring(ring)
        os.close(fd)
    readers = [ring for ring, _ in rings]  # the sidecar's side (take), on the same mapping here
    offered = [0]

    def step(n: int = 1) -> None:
        for _ in range(n):
            blob = pack([enc.encode(f.name, f.values) for f in rig.frames()])
            a.step(blob, rig.now)
            b.step(blob, rig.now)
            assert (a.state, a.latched, a.refused) == (b.state, b.latched, b.refused), rig.k
            # each engine's slot is its own record with this sample's number, and its refusal text
            assert a.offer_ring() == b.offer_ring() == RING_WRITTEN, rig.k
            for eng, reader in zip((a, b), readers, strict=True):
                cut = eng.refused.encode()[:REFUSED_MAX].decode(errors="ignore")
                assert reader.take(2) == [(eng.record_raw(offered[0]), cut)], rig.k
            offered[0] += 1
            if a.refused and (not seen or seen[-1] != a.refused):
                seen.append(a.refused)
            rig.k += 1

    rig.operator(ENABLE=1)  # high at start: no edge, never enabled
    step(30)
    rig.operator(ENABLE=0)
    step(30)
    rig.silent = {"PLANT_STATUS"}
    step(60)
    rig.operator(ENABLE=1)  # an edge with a stale input: refused, with the reason
    step(30)
    rig.silent = set()
    rig.operator(ENABLE=0)
    step(30)
    rig.operator(ENABLE=1)
    step(50)
    assert a.state == State.ENABLED, (a.latched, seen)
    for move in (9, 1, 2, 3):
        rig.operator(MOVE_ID=move)
        step(5)
    goals = [Goal("target", target=(0.0, 5.0, 0.0)), Goal("move", move="nope"), Goal("move", move="rush"),
             Goal("target", target=(0.9, 0.0, 0.3), duration=0.2), Goal("enable")]  # fmt: skip
    for g in goals:
        assert a.request_goal(g, rig.now) == b.request_goal(g, rig.now), g
        step(1)
    step(2100)  # move 3 ends: a feasible goal starts alike
    g = Goal("target", target=(0.9, 0.0, 0.3))
    assert a.request_goal(g, rig.now) == b.request_goal(g, rig.now)
    step(10)
    assert any("enable refused" in r and "PLANT_STATUS stale" in r for r in seen), seen
    assert any("move 9 refused: not configured" in r for r in seen), seen
    assert any("move 1 (far) refused" in r and "reach" in r for r in seen), seen
    assert any("move 2 (rush) refused" in r for r in seen), seen
    # a full ring drops and counts, mail is reported once, and both engines say so alike
    for _ in range(8):
        assert a.offer_ring() == b.offer_ring() == RING_WRITTEN
    assert a.offer_ring() == b.offer_ring() == 0
    for reader in readers:
        assert reader.q[DROPPED] == 1 and reader.q[W] == offered[0] + 8
        reader.q[REQUESTS] += 1
        reader.take(1)
    assert a.offer_ring() == b.offer_ring() == RING_WRITTEN | RING_MAIL
    assert a.offer_ring() == b.offer_ring() == 0  # full again, and no new mail
    for eng, (ring, _) in zip((a, b), rings, strict=True):
        eng.attach_ring(None)
        ring.close()


def test_clamped_command_holds_the_learnt_masses_alike() -> None:
    """The rig's still arm with the valves limited to 5 %: the torque discrepancy of an arm that does not fall
    is not learnt as lighter masses while the limiter clamps (controller.mass_model), so the command stays
    clamped and both engines latch CMD_SATURATED on the same cycle, with the same commands and records."""
    from plant_emulator.engine import PLANT_NODES
    from tests.controller.rig import Rig

    cfg = ControllerConfig.model_validate({"limits": {"cmd_max": (5.0, 5.0, 5.0)}})
    rig = Rig(cfg)  # its frames only: the rig's own core is not stepped
    enc = Codec(PLANT_NODES, require_auth=False)
    a = make_engine(cfg.model_copy(update={"engine": "python"}))
    b = make_engine(cfg.model_copy(update={"engine": "compiled"}))
    enabled_at = None
    for _ in range(2000):  # bounded: CMD_SATURATED after 0.25 s of clamping, never a hang
        blob = pack([enc.encode(f.name, f.values) for f in rig.frames()])
        a.step(blob, rig.now)
        b.step(blob, rig.now)
        assert (a.state, a.latched) == (b.state, b.latched), rig.k
        ra, rb = a.record, b.record
        assert np.max(np.abs(ra.cmd - rb.cmd)) <= 1e-9 and np.all(np.abs(ra.cmd) <= 5.0 + 1e-12), rig.k
        rig.k += 1
        if rig.k == 50:
            rig.operator(ENABLE=1)
        if a.state == State.ENABLED and enabled_at is None:
            enabled_at = rig.now
        if a.state == State.FAULT:
            break
    assert enabled_at is not None and a.state == State.FAULT and Fault.CMD_SATURATED in a.latched
    assert rig.now - enabled_at >= cfg.limits.saturation_fault_after


def test_bus_fault_and_authentication_rules_alike() -> None:
    """Both engines keyed, on the rig's frames: forged OPERATOR_CMD frames among the operator's authentic
    ones refused without a fault; with the operator silent, AUTH_FAIL; a bus fault from the bus edge faults
    an enabled controller and blocks an enable, FAULT_RESET once it is gone: the same states, latched
    faults, refusals and rejection counts every cycle."""
    from controller.engine import make_engine as make
    from hil.secoc import TripStore
    from plant_emulator.engine import PLANT_NODES
    from tests.controller.rig import Rig

    keys = {"VALVE_CMD": bytes(range(32)), "OPERATOR_CMD": bytes(range(1, 33))}
    cfg = ControllerConfig()
    rig = Rig(cfg)  # its frames only: the rig's own core is not stepped
    enc = Codec(PLANT_NODES, keys=keys, trip_store=TripStore(None))
    forger = Codec("OPER", keys={n: bytes(32) for n in keys})
    a = make(cfg.model_copy(update={"engine": "python"}), keys, TripStore(None), True)
    b = make(cfg.model_copy(update={"engine": "compiled"}), keys, TripStore(None), True)
    seen: list[tuple[State, int, str]] = []

    def step(n: int = 1, forged: bool = False, bus_fault: bool = False) -> None:
        for _ in range(n):
            msgs = [enc.encode(f.name, f.values) for f in rig.frames()]
            if forged:
                msgs.append(forger.encode("OPERATOR_CMD", dict(rig.op)))
            blob = pack(msgs)
            a.bus_fault = b.bus_fault = bus_fault
            a.step(blob, rig.now)
            b.step(blob, rig.now)
            assert (a.state, a.latched, a.refused, a.rejected_total) == (
                b.state, b.latched, b.refused, b.rejected_total), rig.k  # fmt: skip
            seen.append((a.state, int(a.latched), a.refused))
            rig.k += 1

    step(60)
    rig.operator(ENABLE=1)
    step(30)
    step(30, forged=True)  # a forger among the operator's authentic frames: refused, no fault (30 < budget)
    assert a.state == State.ENABLED and a.rejected_total == 30
    step(5, bus_fault=True)  # the bus edge reports a fault: FAULT, BUS_FAULT latched
    assert a.state == State.FAULT and a.latched & (1 << 15)
    rig.operator(ENABLE=0, FAULT_RESET=1)
    step(20, bus_fault=True)  # the reset refused while the bus is down
    assert a.state == State.FAULT
    rig.operator(FAULT_RESET=0)
    step(20)
    rig.operator(FAULT_RESET=1)
    step(20)  # the bus back: READY
    assert a.state == State.READY
    rig.operator(FAULT_RESET=0)
    step(20, bus_fault=True)
    rig.operator(ENABLE=1)
    step(20, bus_fault=True)  # an enable with the bus faulted: refused, with the reason
    assert a.state == State.READY and "bus fault" in a.refused
    rig.silent = {"OPERATOR_CMD", "ESTOP"}
    step(80, forged=True)  # the operator silent, a forger alone: AUTH_FAIL, FAULT from READY
    assert a.state == State.FAULT and a.latched & (1 << 7)
