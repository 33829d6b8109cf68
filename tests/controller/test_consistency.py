"""The estimator's consistency monitor (controller.consistency) and what the controller does on divergence.

* the window's statistics: a consistent filter's NIS (chi-square, 2 dof a frame) never trips the bound; NIS that
  stays inflated trips it after `consistency_persist` seconds, a burst shorter than that does not; a runaway
  covariance trips it at once;
* in the closed loop (the in-process lockstep harness, same cores and codecs as the bench): a knocked
  inclinometer (30 mrad bias) mid-move: the controller announces ESTIMATOR_DIVERGED, degrades LIMITED sensing
  to FIXED_BASE and holds where it is, ENABLED, the valves following it;
* the reference filter held mid-move by a fault (stuck encoders: TRACKING_ERROR, valves neutral) stays bounded
  with the monitor switched off: its own gate no longer takes a lost inclinometer frame on a widened tilt (the
  cause of the pitch estimate running to 1e17, docs/controller.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.stats

from controller.consistency import ConsistencyMonitor, window_bound
from controller.safety import Fault, State
from controller.sensing import Sensing
from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.inprocess import run_inprocess, run_scenario_inprocess
from hil.bench.run import effective_configs
from hil.config.controller import EstimatorConfig

FAULTS = scenario_dir() / "faults"
DT_INCL = 0.01  # s between inclinometer frames (100 Hz)


def _feed(mon: ConsistencyMonitor, nis: np.ndarray) -> list[bool]:
    out = []
    for k, v in enumerate(nis):
        mon.frame(float(v), k * DT_INCL)
        out.append(mon.diverged(k * DT_INCL, 1e-8, 1e-8))
    return out


def test_the_bound_is_the_chi_square_of_the_window() -> None:
    cfg = EstimatorConfig()
    assert window_bound(cfg) == scipy.stats.chi2.ppf(cfg.consistency_probability, 2 * cfg.consistency_window)


def test_a_consistent_filter_never_trips() -> None:
    cfg = EstimatorConfig()
    rng = np.random.default_rng(0)
    assert not any(_feed(ConsistencyMonitor(cfg), rng.chisquare(2, 20_000)))  # 200 s of frames


def test_inflated_innovations_trip_after_the_persistence_time_and_a_short_burst_does_not() -> None:
    cfg = EstimatorConfig()
    rng = np.random.default_rng(1)
    calm = rng.chisquare(2, 200)
    n_burst = round(0.3 / DT_INCL)  # the fault table's 0.3 s faults: shorter than persist - window
    assert n_burst * DT_INCL < cfg.consistency_persist - cfg.consistency_window * DT_INCL
    burst = _feed(ConsistencyMonitor(cfg), np.concatenate((calm, 30 * rng.chisquare(2, n_burst), calm)))
    assert not any(burst)
    lost = _feed(ConsistencyMonitor(cfg), np.concatenate((calm, 30 * rng.chisquare(2, 200))))
    k = lost.index(True)
    # the window is beyond its bound within a few frames of the start; diverged 0.5 s later, not before
    assert 200 + cfg.consistency_persist / DT_INCL - 1 <= k <= 200 + (cfg.consistency_persist + 0.1) / DT_INCL


def test_a_runaway_covariance_is_diverged_at_once() -> None:
    cfg = EstimatorConfig()
    mon = ConsistencyMonitor(cfg)
    assert not mon.diverged(0.0, 1e-6, 1e-6)
    assert mon.diverged(0.0, 1e-6, (2 * cfg.max_tilt_sigma) ** 2)
    assert mon.diverged(0.0, float("nan"), 1e-6)


def test_a_knocked_inclinometer_degrades_to_quasi_static_and_holds(tmp_path: Path) -> None:
    scn = load_scenario(FAULTS / "inclinometer-knocked.toml")
    r = run_scenario_inprocess(scn, tmp_path, record=True)
    assert r.passed, r.failures
    t = np.array([x["t"] for x in r.records])
    sensing = np.array([x["sensing"] for x in r.records])
    faults = np.array([x["faults"] for x in r.records])
    states = np.array([x["state"] for x in r.records])
    x_des = np.array([x["x_des"] for x in r.records])
    t_fault = scn.faults[0].start
    k = int(np.flatnonzero(sensing == Sensing.FIXED_BASE)[0])
    # not before the window has been beyond its bound for the persistence time, announced from then on
    assert t_fault + scn.controller.estimator.consistency_persist <= t[k] <= t_fault + 1.0
    assert np.all(faults[k:] & Fault.ESTIMATOR_DIVERGED) and not np.any(faults[:k] & Fault.ESTIMATOR_DIVERGED)
    assert np.all(sensing[:k][states[:k] == State.ENABLED] == Sensing.LIMITED)
    assert np.all(states[k:] == State.ENABLED)  # degraded, not faulted
    assert np.ptp(x_des[k:], axis=0).max() == 0.0  # holding where it was
    active = r.truth["valves_active"] > 0.5
    assert active[r.truth["t"] >= t[k]].all()  # the valves keep following the controller


def _held_mid_move(tmp: Path, monitor: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    scn = load_scenario(FAULTS / "encoders-stuck.toml").model_copy(update={"security": False})
    plant, ctrl = effective_configs(scn, tmp, "virtual:unused")
    if not monitor:
        est = ctrl.estimator.model_copy(update={"max_tilt_sigma": 100.0, "consistency_persist": 1000.0})
        ctrl = ctrl.model_copy(update={"estimator": est})
    plant = plant.model_copy(update={"truth": plant.truth.model_copy(update={"path": None})})
    res = run_inprocess(plant, ctrl, scn.duration, record=True)
    assert res.controller is not None and res.controller.state == State.FAULT
    sigma = np.array([x["est_sigma"] for x in res.records])
    delta = np.array([x["est_delta"] for x in res.records])
    faults = np.array([x["faults"] for x in res.records])
    return sigma, delta, res.truth["rpy"][: len(delta)], faults


def test_the_filter_held_mid_move_no_longer_runs_away(tmp_path: Path) -> None:
    """Stuck encoders mid-move: TRACKING_ERROR, valves neutral, the arm held. Before the fix the reference's
    estimate and covariance grew tenfold every 0.2 s once the arm was held, to a pitch of 1e17 rad: each gate
    reset took a lost inclinometer frame on a widened tilt. With the monitor off the filter now stays bounded:
    over the last second, held, within a few mrad of the vehicle's attitude (2.5 mrad while the held joints
    kept their mid-move velocity, 0.4 since they stand still: controller.joint_observer), while the vehicle
    itself still settles from 7.9 to 9.8 mrad of pitch; with the monitor (as shipped) it is reset and finds
    the vehicle again."""
    sigma, delta, rpy, _ = _held_mid_move(tmp_path / "off", monitor=False)
    assert np.isfinite(sigma).all() and sigma[:, 3:5].max() < 0.5  # rad
    err = np.abs(delta[-1000:, 3:5] - rpy[-1000:, 0:2])  # the last second, held: roll and pitch
    assert err.max() < 5e-3
    sigma, delta, rpy, faults = _held_mid_move(tmp_path / "on", monitor=True)
    assert np.any(faults & Fault.ESTIMATOR_DIVERGED)
    assert sigma[-1, 3:5].max() < 2e-3 and abs(delta[-1, 4] - rpy[-1, 1]) < 2e-3
