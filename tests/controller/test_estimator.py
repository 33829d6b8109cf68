"""The vehicle Kalman filter against a synthetic suspension motion generated here, independently of it.

The truth is the linearised suspension (M, C, K from hil.model.suspension.vehicle_linearisation, the plant's
own force law) integrated exactly (matrix exponential, Van Loan for the noise), released from a random
initial pose and velocity: damped sinusoids of heave, pitch and roll, plus the random walks of the loads the
filter models, all drawn from the filter's own prior and process noise. The sensors are simulated here with
the configured noise: the inclinometer reads the tilt of the specific force (theta - a_x/g, phi + a_y/g)
through its first-order filter at 100 Hz, the ultrasonic reads the heave one latency late at 50 Hz.

So the filter's assumptions hold exactly, and it must be consistent: the RMSE of heave, roll and pitch within
twice its own predicted sigma, and its NEES (on heave, roll, pitch) inside the 95 % chi-square band.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
import scipy.stats
from numpy.typing import NDArray
from rig import Q_START

from controller.estimator import MASS, NX, PAYLOAD, VehicleEstimator, Y
from controller.vehicle_model import VehicleModel, mass_shape_models
from hil.config.controller import ControllerConfig
from hil.model.model import MobileManipulator
from hil.model.suspension import Suspension, vehicle_linearisation

Array = NDArray[np.float64]
DT = 0.001
OBSERVED = [2, 3, 4]  # heave, roll, pitch: what the law uses
RUNS = 12
DURATION = 2.0
T_FROM = 0.5  # s: NEES and RMSE after the prior has been forgotten
SAMPLE_EVERY = 50  # cycles between NEES samples


def _truth_model(cfg: ControllerConfig, q_m: Array) -> tuple[Array, Array, Array, Array]:
    """Continuous-time A (21 x 21, the y states left out: they are simulated as the sensor) and the
    vehicle's M^-1, K, C, from the plant's own linearisation and Pinocchio's inertia."""
    mm = MobileManipulator(cfg.model)
    M, K, C, _ = vehicle_linearisation(mm, Suspension(cfg.estimator.suspension), q_m)
    Minv = np.linalg.inv(M)
    # the mass parameters' weights on the vehicle: each mass alone in a copy of the model (Pinocchio's gravity)
    q = mm.q_full(np.zeros(3), np.zeros(3), q_m)
    W = np.column_stack([-np.array(pin.computeGeneralizedGravity(m, m.createData(), q))[0:6]
                         for m in mass_shape_models(mm.model)])  # fmt: skip
    E = np.zeros((6, 3))
    E[2, 0] = E[3, 1] = E[4, 2] = 1.0
    A = np.zeros((NX, NX))
    A[0:6, 6:12] = np.eye(6)
    A[6:12, 0:6] = -Minv @ K
    A[6:12, 6:12] = -Minv @ C
    A[6:12, 12:15] = Minv @ E
    A[6:12, MASS] = Minv @ W
    return A, Minv, K, C


def _discrete(A: Array, Qc: Array) -> tuple[Array, Array]:
    """Exact discretisation of x' = A x + w, E[w w^T] = Qc delta(t) (Van Loan)."""
    n = A.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[0:n, 0:n] = -A
    big[0:n, n:] = Qc
    big[n:, n:] = A.T
    ex = scipy.linalg.expm(big * DT)
    Phi = ex[n:, n:].T
    return Phi, Phi @ ex[0:n, n:]


def _run(seed: int, cfg: ControllerConfig) -> tuple[list[Array], list[Array], list[Array], list[Array]]:
    est_cfg = cfg.estimator
    q_m = np.array(Q_START)
    A, _, _, _ = _truth_model(cfg, q_m)
    Qc = np.zeros((NX, NX))
    Qc[6:12, 6:12] = np.diag(np.array(est_cfg.sigma_accel) ** 2)
    Qc[12:15, 12:15] = np.eye(3) * est_cfg.sigma_disturbance**2
    Qc[PAYLOAD, PAYLOAD] = (est_cfg.sigma_ee_force / cfg.model.gravity) ** 2
    Phi, Qd = _discrete(A, Qc)
    Lq = np.linalg.cholesky(Qd + 1e-30 * np.eye(NX))
    rng = np.random.default_rng(seed)

    mm = MobileManipulator(cfg.model)
    vm = VehicleModel(mm, est_cfg.suspension, q_m)
    kf = VehicleEstimator(est_cfg, vm, DT, cfg.model.gravity, 0.03, 0.06)
    H, nle = vm.arm_dynamics(q_m, np.zeros(3))
    M_eff, u, W = vm.reaction(H, nle, q_m, None)  # arm held: u = 0 at the reference pose
    K_now = vm.stiffness(q_m)

    x = rng.standard_normal(NX) * np.sqrt(np.diag(kf.kf.P))  # a draw from the filter's own prior
    x[Y] = 0.0
    alpha = 1.0 - np.exp(-2.0 * np.pi * est_cfg.inclinometer_cutoff_hz * DT)
    y = x[[4, 3]].copy()  # the sensor's filtered (pitch, roll) reading, started settled
    lag = round(est_cfg.ultrasonic_latency / DT)
    z_hist = [float(x[2])] * (lag + 1)
    g = cfg.model.gravity
    errs, sigmas, P_obs, truth = [], [], [], []
    for k in range(round(DURATION / DT)):
        t = k * DT
        kf.predict(M_eff, K_now, u, W)
        acc = A[6:12] @ x  # the deterministic acceleration the inclinometer's specific force contains
        y += alpha * (np.array([x[4] - acc[0] / g, x[3] + acc[1] / g]) - y)
        x = Phi @ x + Lq @ rng.standard_normal(NX)
        z_hist = [*z_hist[1:], float(x[2])]
        if k % 10 == 0:
            meas = y + rng.normal(0.0, est_cfg.sigma_inclinometer, 2)
            kf.update_inclinometer(float(meas[0]), float(meas[1]), t)
        if k % 20 == 0:
            rng_m = z_hist[0] + est_cfg.ground_clearance + rng.normal(0.0, est_cfg.sigma_ultrasonic)
            kf.update_ultrasonic(float(rng_m), t)
        if t >= T_FROM and k % SAMPLE_EVERY == 0:
            errs.append(kf.kf.x[OBSERVED] - x[OBSERVED])
            P_obs.append(kf.kf.P[np.ix_(OBSERVED, OBSERVED)].copy())
            sigmas.append(np.sqrt(np.diag(P_obs[-1])))
            truth.append(x[OBSERVED].copy())
    return errs, sigmas, P_obs, truth


@pytest.fixture(scope="module")
def monte_carlo() -> tuple[Array, Array, Array, Array]:
    cfg = ControllerConfig()
    out = [_run(seed, cfg) for seed in range(RUNS)]
    e = np.array([r[0] for r in out])  # runs x samples x 3
    s = np.array([r[1] for r in out])
    P = np.array([r[2] for r in out])
    x = np.array([r[3] for r in out])
    return e, s, P, x


def test_the_synthetic_motion_is_a_suspension_motion_worth_tracking(
    monte_carlo: tuple[Array, Array, Array, Array],
) -> None:
    _, s, _, x = monte_carlo
    amplitude = x.std(axis=(0, 1))
    assert np.all(
        amplitude > 5.0 * s.mean(axis=(0, 1))
    )  # heave and tilts well above what the filter resolves


def test_rmse_within_twice_the_predicted_sigma(monte_carlo: tuple[Array, Array, Array, Array]) -> None:
    e, s, _, _ = monte_carlo
    rmse = np.sqrt(np.mean(e**2, axis=(0, 1)))
    predicted = np.sqrt(np.mean(s**2, axis=(0, 1)))
    assert np.all(rmse <= 2.0 * predicted), (rmse, predicted)
    assert np.all(rmse >= 0.5 * predicted), (rmse, predicted)  # nor wildly pessimistic


def test_nees_inside_the_95_percent_chi_square_band(monte_carlo: tuple[Array, Array, Array, Array]) -> None:
    e, _, P, _ = monte_carlo
    nees = np.einsum("rsi,rsij,rsj->rs", e, np.linalg.inv(P), e)
    per_run = nees.mean(axis=1)  # time-averaged; the runs are independent
    n = len(OBSERVED)
    lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], n * RUNS) / RUNS
    assert lo <= per_run.mean() <= hi, (per_run.mean(), lo, hi)
