"""Kalman filter of the vehicle's motion on its suspension (filterpy), multirate, gated.

State (21): delta (6, vehicle pose about the reference), delta_dot (6), d (3: unmodelled static loads on
z, roll, pitch as random walks), y (2: the inclinometer's internally low-pass filtered pitch and roll), theta
(4, MASS: the mass parameters of VehicleModel.mass_shapes: the upper arm's and the forearm's relative mass
errors, the payload at the end-effector in kg, the turret's relative mass error; random constants of prior
sigma `mass_uncertainty` and, the payload, `payload_uncertainty`, which walks by `sigma_ee_force` / g).

Process model: the linearised suspension of `VehicleModel`, driven by the arm's reaction u (computed from
the encoders every cycle). Why this model: the arm's weight shift is what moves a vehicle on a soft
suspension, and it is known from the joints; the filter then only has to correct model errors, and each
kind of error has the state of its own shape:
  d      the vehicle's own loads (constant as the arm moves);
  theta  the arm's: the gravity regressor S(q_m) (each parameter's weight as a generalized force on the
         vehicle and on the joints, from Pinocchio) is exact at every pose with the same theta, so nothing
         is relearnt after a move. (Issue 15: an end-effector force F and one scale eps on the whole arm's
         weight, the states before, fit a per-link mass error only at one pose; after each move F and the
         vehicle's loads had to be relearnt, over 1-1.6 s, and 32 % of the model-error sweep missed the
         0.4 s settling. With the true theta put in, those runs settled at once: the shape was the limit.)

theta acts on the vehicle through the arm (W = S_v - H_vm H_mm^-1 S_m while the arm moves under its
torques, S_v while its valves hold it) and on the joints as S_m theta, which the joint observer measures as
its torque discrepancy H_mm a_d (within sigma_joint_torque at rest, plus the arm's inertial torque's
uncertainty while it accelerates: VehicleModel.inertial_torque_sigma). Three joint torques see two
combinations of the upper arm, forearm and payload; the third direction (and the turret) moves only the
vehicle's z load and a constant moment, as d does: held or moving, only their sum is observable there.

Measurements, as they arrive:
  inclinometer: tilt of the specific force, pitch = theta - a_x/g, roll = phi + a_y/g at the sensor, with the
                accelerations taken from the process model (so the leak of vehicle accelerations is modelled),
                seen through the sensor's own first-order filter (the y states; its cutoff is a datasheet value);
  ultrasonic:   range - clearance = z + phi p_y - theta p_x, compared with the prediction of one latency ago.
Each update is gated by its Mahalanobis distance (chi-square at `gate_probability`); after
`gate_reset_after` gated range frames in a row the filter admits it is lost rather than the sensor: it widens
the covariance of what the ultrasonic observes and takes the frame. The inclinometer is only gated (its
reading is the filter's own state of the specific force: widened and taken, it left the rates and loads
inconsistent and the resets ran away); a filter that stays lost is reset by controller.consistency.
The arm's reaction is uncertain as the model's masses are: its inertial part and an unknown payload's inertia
add process noise (`_reaction_noise`), so the filter does not trust the model beyond what it knows. A sensor that is late gives predict-only,
then degraded, then fault (`health`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.stats
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from numpy.typing import NDArray

from controller.sensing import Health
from controller.vehicle_model import NMASS, VehicleModel, inv_spd, solve_small
from hil.config.controller import EstimatorConfig

Array = NDArray[np.float64]
NX = 21
Y = slice(15, 17)  # inclinometer filter states
MASS = slice(17, 21)  # the mass parameters theta (controller.vehicle_model.mass_shapes): upper arm, forearm
PAYLOAD = 19  # ... the payload at the end-effector (kg) among them


@dataclass
class SensorTrack:
    """Arrival and innovation statistics of one sensor."""

    timeout: float
    t_last: float | None = None
    accepted: int = 0
    gated: int = 0
    last_nis: float = 0.0
    nis_sum: float = 0.0
    gated_in_row: int = 0
    resets: int = 0

    def age(self, now: float) -> float:
        return float("inf") if self.t_last is None else now - self.t_last


@dataclass
class Estimate:
    delta: Array = field(default_factory=lambda: np.zeros(6))
    delta_dot: Array = field(default_factory=lambda: np.zeros(6))
    disturbance: Array = field(default_factory=lambda: np.zeros(3))
    mass: Array = field(default_factory=lambda: np.zeros(NMASS))
    sigma: Array = field(default_factory=lambda: np.zeros(NX))


class VehicleEstimator:
    def __init__(
        self,
        cfg: EstimatorConfig,
        model: VehicleModel,
        dt: float,
        g: float,
        incl_timeout: float,
        usnd_timeout: float,
    ) -> None:
        self.cfg = cfg
        self.vm = model
        self.dt = dt
        self.g = g
        kf = KalmanFilter(dim_x=NX, dim_z=2, dim_u=6)
        p0 = np.concatenate(
            (
                np.full(6, 0.01),
                np.full(6, 0.01),
                np.full(3, 500.0),
                np.full(2, 0.01),
                [max(cfg.mass_uncertainty, 1e-6)] * 2,
                [max(cfg.payload_uncertainty, 1e-6)],
                [max(cfg.mass_uncertainty, 1e-6)],
            )
        )
        self.P0 = np.diag(p0**2)
        self._P0_mass = p0[MASS] ** 2
        kf.P = self.P0.copy()
        kf.x = np.zeros(NX)  # 1-D state: filterpy keeps the shape it is given
        kf.inv = inv_spd  # filterpy's hook for its inverse: numpy's own gufunc, without inv's per-call checks
        self.kf = kf
        sa2 = np.array(cfg.sigma_accel) ** 2
        sd2 = cfg.sigma_disturbance**2
        Q = np.zeros((NX, NX))
        Q[0:6, 0:6] = np.diag(sa2) * dt**3 / 3
        Q[0:6, 6:12] = Q[6:12, 0:6] = np.diag(sa2) * dt**2 / 2
        Q[6:12, 6:12] = np.diag(sa2) * dt
        Q[12:15, 12:15] = np.eye(3) * sd2 * dt
        Q[PAYLOAD, PAYLOAD] = (cfg.sigma_ee_force / g) ** 2 * dt  # a payload may change; the links do not
        self.R_force = np.eye(3) * cfg.sigma_joint_torque**2
        self._corr_cycles = cfg.reaction_correlation / dt
        self.Q = Q
        self.R_incl = np.eye(2) * cfg.sigma_inclinometer**2
        self.R_usnd = np.eye(1) * cfg.sigma_ultrasonic**2
        self.gate = {n: float(scipy.stats.chi2.ppf(cfg.gate_probability, n)) for n in (1, 2, 3)}
        ps = np.array(cfg.ultrasonic_position)
        self.H_usnd = np.zeros((1, NX))
        self.H_usnd[0, 2], self.H_usnd[0, 3], self.H_usnd[0, 4] = 1.0, ps[1], -ps[0]
        pi = np.array(cfg.inclinometer_position)
        # a_sensor = delta_ddot[0:3] + alpha x p = delta_ddot[0:3] - [p]x alpha
        self._acc_sel = np.zeros((2, 6))
        lin_x = np.array([1.0, 0.0, 0.0, 0.0, pi[2], -pi[1]])  # a_x: x + (alpha_y p_z - alpha_z p_y)
        lin_y = np.array([0.0, 1.0, 0.0, -pi[2], 0.0, pi[0]])  # a_y: y + (alpha_z p_x - alpha_x p_z)
        self._acc_sel[0] = -lin_x / g  # pitch reading: theta - a_x / g
        self._acc_sel[1] = lin_y / g  # roll reading: phi + a_y / g
        self._T_tilt = np.zeros((2, NX))  # the instantaneous tilt reading, before the sensor's filter
        self._T_tilt[0, 4] = 1.0
        self._T_tilt[1, 3] = 1.0
        self.H_incl = np.zeros((2, NX))
        self.H_incl[0, 15] = self.H_incl[1, 16] = 1.0
        self.incl_alpha = 1.0 - float(np.exp(-2.0 * np.pi * cfg.inclinometer_cutoff_hz * dt))
        lag = max(0, round(cfg.ultrasonic_latency / dt))
        self._usnd_hist: deque[float] = deque(maxlen=lag + 1)
        self.arm = SensorTrack(float("inf"))
        self.incl = SensorTrack(incl_timeout)
        self.usnd = SensorTrack(usnd_timeout)
        self.F = np.eye(NX)
        self.B = np.zeros((NX, 6))
        self._A = np.zeros((NX, NX))
        self._A[0:6, 6:12] = np.eye(6)
        self._Bc = np.zeros((NX, 6))
        self.W = np.zeros((6, 3))
        self.u = np.zeros(6)
        self._eye6 = np.eye(6)
        self._rhs = np.zeros((6, NX))
        self._rhs[:, 6:12] = -np.asarray(model.C)
        self._rhs[:, 12:15] = np.asarray(model.E)
        self._AR = np.zeros((6, NX))
        self._disc_key: tuple[bytes, ...] | None = None
        self._pos_eye = np.hstack((np.eye(6), np.eye(6) * dt, np.zeros((6, NX - 12))))  # rows of I + A dt
        self._t6 = np.zeros((6, 6))
        self._T_tilt_y = self.incl_alpha * self._T_tilt  # and the filter's memory on its own states:
        self._T_tilt_y[:, Y] += (1.0 - self.incl_alpha) * np.eye(2)
        self._acc_sel_a = self.incl_alpha * self._acc_sel
        self._est = Estimate()
        self._published = False
        self._ok_since: float | None = None
        self._health_key: tuple[float, float | None, float | None] | None = None
        self._health = Health.FAULT

    def reset(self) -> None:
        """Back to the prior (a diverged filter, controller.consistency): the state zero, the covariance and
        the ultrasonic's history anew, every sensor's run of gated frames ended, not converged."""
        self.kf.x = np.zeros(NX)
        self.kf.P = self.P0.copy()
        self._usnd_hist.clear()
        for tr in (self.arm, self.incl, self.usnd):
            tr.gated_in_row = 0
        self._ok_since = None
        self._published = False

    # -- model ---------------------------------------------------------------------------------------
    def _discretise(self, M: Array, K: Array, W: Array) -> None:
        """F = I + A dt + A^2 dt^2 / 2 and B likewise, for the arm's current pose.

        A is sparse: its position rows are [0 I 0], its velocity rows R = M^-1 [-K -C E 0 W], every
        other row zero (random walks, a constant; the sensor filter's rows are exact, below). So A^2 has
        velocity rows A_v R + [0 A_p 0] and position rows R, and F, B follow from a few 6 x 21 products,
        written in place into the preallocated F, B (the dense 19 x 19 version cost 3x as much). When the
        inputs repeat bit for bit (a still arm), F and B do too and are kept.
        """
        key = (M.tobytes(), K.tobytes(), W.tobytes())
        if key == self._disc_key:  # a still arm: 17-bit encoders repeat, and so do F and B, exactly
            return
        self._disc_key = key
        Minv = inv_spd(M)
        dt, h = self.dt, self.dt * self.dt / 2
        rhs = self._rhs  # [-K -C E 0 W] over all 21 columns (the y columns stay zero)
        np.negative(K, out=rhs[:, 0:6])
        rhs[:, MASS] = W  # the weights of the mass parameters on the vehicle
        R = np.matmul(Minv, rhs, out=self._A[6:12, :])  # the acceleration rows of A
        self._Bc[6:12, :] = Minv
        A_v = R[:, 6:12]
        F, B = self.F, self.B
        # (whole contiguous rows and preallocated temporaries where the sums allow: a ufunc on a strided
        # block costs twice one on whole rows; adding the zeros of the full-width identity rows is exact)
        pos = F[0:6, :]  # position rows: I + A dt + A^2 dt^2/2 = [I, I dt, 0] + R h
        np.multiply(R, h, out=pos)
        pos += self._pos_eye
        vel = F[6:12, :]  # velocity rows: I + R dt + (A_v R + [0, A_p, 0]) h
        np.multiply(R, dt, out=vel)
        AR = np.matmul(A_v, R, out=self._AR)
        AR *= h
        vel += AR
        t6 = np.multiply(R[:, 0:6], h, out=self._t6)
        t6 += self._eye6
        vel[:, 6:12] += t6
        np.multiply(Minv, h, out=B[0:6, :])
        B_vel = np.multiply(Minv, dt, out=B[6:12, :])
        AM = np.matmul(A_v, Minv, out=self._t6)
        AM *= h
        B_vel += AM
        # y <- y + alpha (T x + D u - y): the sensor's filter of the reading (tilt + acceleration leak)
        np.matmul(self._acc_sel_a, R, out=F[Y, :])
        F[Y, :] += self._T_tilt_y
        np.matmul(self._acc_sel_a, Minv, out=B[Y, :])

    def predict(self, M_eff: Array, K: Array, u: Array, W: Array, u_sigma: Array | None = None) -> None:
        """One cycle of the process model with this cycle's inertia, stiffness, arm reaction, the map
        W of the mass parameters onto the vehicle coordinates (their weights' load moves with the arm's pose,
        as modelled: VehicleModel.reaction) and how uncertain the reaction is, u_sigma (1 sigma per
        coordinate: the process noise it adds).

        filterpy's `predict` function, not the method: same equations, without the prior copies."""
        self.W = W
        self._discretise(M_eff, K, W)
        self.u = u
        kf = self.kf
        Q = self.Q if u_sigma is None else self._reaction_noise(u_sigma)
        kf.x, kf.P = kf_predict(kf.x, kf.P, self.F, Q, u, self.B)
        self._usnd_hist.append(float(self.H_usnd[0] @ kf.x))
        self._published = False

    def _reaction_noise(self, u_sigma: Array) -> Array:
        """Q and what an uncertain input adds: the arm's reaction is known to within u_sigma (its inertial part
        scales with the unknown masses and an unknown payload's inertia is not in it), an error that lasts
        about `reaction_correlation` s, so each cycle adds B diag(u_sigma^2) B^T times that many cycles. (The
        filter's trust in the arm's dynamic model is what made it run away under large model errors.)"""
        Bs = self.B * u_sigma
        Q = Bs @ Bs.T
        Q *= self._corr_cycles
        Q += self.Q
        return Q

    def vehicle_acceleration(self) -> Array:
        """delta_ddot the process model gives for the current estimate and input."""
        return np.asarray(self._A[6:12, :] @ self.kf.x + self._Bc[6:12, :] @ self.u)

    # -- measurements --------------------------------------------------------------------------------
    def _update(
        self,
        track: SensorTrack,
        y: Array,
        H: Array,
        R: Array,
        z: Array,
        now: float,
        observed: tuple[int, ...],
        widen: Array | None = None,
    ) -> bool:
        S = H @ self.kf.P @ H.T + R
        nis = float(y @ solve_small(S, y))
        track.t_last = now
        track.last_nis = nis
        if nis > self.gate[len(y)]:
            track.gated += 1
            track.gated_in_row += 1
            if track.gated_in_row < self.cfg.gate_reset_after or not observed:
                return False
            # lost, not a bad sensor: widen what this sensor observes, then take the frame
            track.resets += 1
            for k, i in enumerate(observed):
                self.kf.P[i, i] += float(y @ y) if widen is None else float(widen[k])
        track.gated_in_row = 0
        self.kf.dim_z = len(z)  # the inclinometer gives 2 values, the ultrasonic 1: one filter for both
        self.kf.update(z, R=R, H=H)
        track.accepted += 1
        track.nis_sum += nis
        self._published = False
        return True

    def update_inclinometer(self, pitch: float, roll: float, now: float) -> bool:
        """Fuse one inclinometer frame; False when the Mahalanobis gate rejected it."""
        z = np.array([pitch, roll])
        # no widen-and-take for the inclinometer (observed: none): it reads its own filter of the specific
        # force, which the process model drives, so a frame taken on a widened tilt left the rates and the
        # loads inconsistent with it; the next frames were lost again, and each reset grew the error: the
        # pitch estimate ran to 1e17 once a fault held the arm mid-move. A filter that stays lost is the
        # consistency monitor's to reset (controller.consistency: back to its prior, a consistent state).
        return self._update(self.incl, z - self.H_incl @ self.kf.x, self.H_incl, self.R_incl, z, now, ())

    def update_arm_force(
        self, d_tau: Array, S_m: Array, now: float, sigma_extra: Array | None = None
    ) -> bool:
        """Fuse the joint observer's torque discrepancy d_tau = S_m theta, the joint rows of the mass
        parameters' weights (only while the arm is driven), within sigma_joint_torque and, per joint, the
        uncertainty of the arm's inertial torque `sigma_extra` (VehicleModel.inertial_torque_sigma)."""
        H = np.zeros((3, NX))
        H[:, MASS] = S_m
        R = self.R_force if sigma_extra is None else self.R_force + np.diag(sigma_extra**2)
        # lost: the mass parameters back to their prior uncertainty (relearnt), not widened by a torque
        return self._update(self.arm, d_tau - H @ self.kf.x, H, R, d_tau, now, (17, 18, 19, 20),
                            self._P0_mass)  # fmt: skip

    def update_ultrasonic(self, rng: float, now: float) -> bool:
        """Fuse one range frame against the estimate of one sensor latency ago."""
        meas = rng - self.cfg.ground_clearance
        predicted_then = self._usnd_hist[0] if self._usnd_hist else float((self.H_usnd @ self.kf.x)[0])
        y = np.array([meas - predicted_then])
        z = np.array([float((self.H_usnd @ self.kf.x)[0]) + y[0]])  # same innovation, applied now
        return self._update(self.usnd, y, self.H_usnd, self.R_usnd, z, now, (2, 3, 4))

    # -- outputs -------------------------------------------------------------------------------------
    @property
    def est(self) -> Estimate:
        """The current estimate and its sigmas (copied out of the filter when first asked for after a
        predict or an update: not every cycle needs them)."""
        if not self._published:
            x, e = self.kf.x.copy(), self._est  # one copy; the fields are views of it
            e.delta, e.delta_dot, e.disturbance, e.mass = x[0:6], x[6:12], x[12:15], x[MASS]
            sigma = np.maximum(self.kf.P.diagonal(), 0.0)
            e.sigma = np.sqrt(sigma, out=sigma)
            self._published = True
        return self._est

    def converged(self, now: float) -> bool:
        """Whether the filter has fused both sensors without a gap for `enable_after` seconds.

        (Its posterior sigma of roll and pitch stays near 0.5 mrad, set by the random walk it assumes for
        unmodelled loads, while the actual error is far smaller; so the gate is time with both sensors.)
        """
        if self.health(now) != Health.OK:
            self._ok_since = None
            return False
        if self._ok_since is None:
            self._ok_since = now
        return now - self._ok_since >= self.cfg.enable_after

    def health(self, now: float) -> Health:
        """OK, predict-only, degraded or fault from the sensors' ages (asked several times a cycle: the
        answer is kept until the time or a sensor's last arrival changes)."""
        key = (now, self.incl.t_last, self.usnd.t_last)
        if key != self._health_key:
            self._health = self._health_at(now)
            self._health_key = key
        return self._health

    def _health_at(self, now: float) -> Health:
        worst = max(self.incl.age(now) - self.incl.timeout, self.usnd.age(now) - self.usnd.timeout)
        if worst <= 0.0:
            return Health.OK
        late = max(self.incl.age(now), self.usnd.age(now))
        if late >= self.cfg.fault_after:
            return Health.FAULT
        if late >= self.cfg.degraded_after:
            return Health.DEGRADED
        return Health.PREDICT_ONLY
