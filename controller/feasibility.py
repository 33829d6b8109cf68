"""Static feasibility of poses, targets and moves: what `hil config check`, `hil bench run` and the
controller's goal checks refuse before anything moves, each with one line that says why.

Why a bound before the move instead of the fault after it: a start pose past a joint limit faults on the
first enabled cycle (JOINT_LIMIT), and a move the valves cannot drive ends in TRACKING_ERROR or
CMD_SATURATED halfway, with the arm stopped wherever it was.

The bound (docs/controller.md, "Feasibility of moves"): along the straight line of `hil.trajectory`,
sampled at SAMPLES instants (the midpoints of equal time steps: the profiles are sinusoids, so a peak falls
at most 1/64 of the duration from a sample and is missed by less than 1 %),
* the joints, by inverse kinematics from the start pose on (the branch the arm is on), stay `joint_margin`
  inside the model's limits;
* the joint rates qd = J_fb^-1 x_dot stay within (1 - headroom) of the model's velocity limits;
* the fixed-base inverse dynamics with viscous friction, tau = H(q) qdd + C(q, qd) qd + G(q) + V qd with
  qdd = J_fb^-1 (x_ddot - J_fb_dot qd) (Pinocchio's RNEA), stays within (1 - headroom) of the valves' torque,
  rated_torque x cmd_max / 100;
* the tracking error the configured gains need to produce that torque stays within (1 - headroom) of
  `max_tracking_error`: JT (eq. 8-9) e = K_p^-1 J_fb^-T (tau - G_comp), joint PD e = |J_fb K_p^-1 (tau -
  G_comp)|, G_comp the law's gravity compensation (the K_d term is left out: K_d e_dot is small on these
  smooth profiles).
What the terms leave out, the vehicle's own motion on its suspension, the valve lag and the model's errors,
is what the headroom (`[limits] feasibility_headroom`, 20 %) is kept for. On the reference system the
in-process closed loop needs up to 10 % more shoulder torque than the bound: [0.9, 0, 0.3] from the paper
move's end in 0.55 s (bound 82 %) saturates and faults, in 0.6 s (bound 75 %) it peaks at 82 % and tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller.laws import pd_gains
from hil.config.controller import ControllerConfig
from hil.model.model import MobileManipulator
from hil.trajectory import Line, Profile

Array = NDArray[np.float64]
SAMPLES = 32
JOINTS = ("j1 (yaw)", "j2 (shoulder)", "j3 (elbow)")
# numpy.linalg.solve's own gufunc and the floating-point policy solve wraps around every call (a singular matrix
# raises LinAlgError): the move check's ~160 small solves run inside one such policy, the same bits without
# solve's per-call checks and context (half of its cost; the check runs inside a controller cycle)
_solve1 = np.linalg._umath_linalg.solve1


def _singular(err: str, flag: int) -> None:
    raise np.linalg.LinAlgError("Singular matrix")


def _solve_policy() -> np.errstate:
    return np.errstate(call=_singular, invalid="call", over="ignore", divide="ignore", under="ignore")


def _lin_solve(a: Array, b: Array) -> Array:
    """np.linalg.solve(a, b) for one square system and one vector, inside _solve_policy()."""
    x: Array = _solve1(a, b, signature="dd->d")
    return x


def fmt_vec(a: Array | tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.asarray(a, dtype=float).tolist()) + "]"


class InfeasibleError(ValueError):
    """A pose, target or move the controller would refuse or fault on; the message is one line."""


@dataclass(frozen=True)
class Demand:
    """The peaks a feasible move needs, per joint, and the largest tracking error (reports and tests)."""

    qd: Array  # rad/s
    tau: Array  # N m
    error: float  # m


class Feasibility:
    """The checks of one controller configuration, on a model of its own (not thread-safe, like the model)."""

    def __init__(self, cfg: ControllerConfig, mm: MobileManipulator | None = None) -> None:
        self.cfg = cfg
        self.mm = mm if mm is not None else MobileManipulator(cfg.model)
        lim = cfg.limits
        self.margin = lim.joint_margin
        self.headroom = lim.feasibility_headroom
        self.lower = self.mm.lower + self.margin
        self.upper = self.mm.upper - self.margin
        self.tau_max = np.asarray(cfg.actuators.rated_torque) * np.asarray(lim.cmd_max, dtype=float) / 100.0
        self.qd_max = np.array(self.mm.model.velocityLimit[self.mm.idx.v_m])
        self.V = np.asarray(cfg.actuators.viscous_friction, dtype=float)
        self.shoulder_V = self.mm.shoulder_V()
        self.reach = self.mm.reach()

    # -- poses and targets --------------------------------------------------------------------------------
    def pose(self, q: Array, what: str = "the pose", then: str = "the controller faults JOINT_LIMIT") -> None:
        """Raise if the joints `q` are not `joint_margin` inside the limits (the controller's JOINT_LIMIT)."""
        for i, name in enumerate(JOINTS):
            if not self.lower[i] <= q[i] <= self.upper[i]:
                side, lim = (
                    ("lower", self.mm.lower[i]) if q[i] < self.lower[i] else ("upper", self.mm.upper[i])
                )
                raise InfeasibleError(f"{what} puts {name} at {q[i]:.3f} rad, past its {side} limit {lim:.3f} rad "
                                 f"less the {self.margin:g} rad joint_margin: {then}")  # fmt: skip

    def ee_rel(self, q: Array) -> Array:
        """The end-effector at joints q, m from the shoulder (vehicle frame)."""
        return self.mm.r_e_V(np.asarray(q, dtype=float)) - self.shoulder_V

    def joints_at(self, rel: Array | tuple[float, ...], q_seed: Array | tuple[float, ...], what: str,
                  then: str = "the controller refuses it") -> Array:  # fmt: skip
        """The joints putting the end-effector at `rel` (m from the shoulder, vehicle frame): within reach,
        solved from `q_seed` (which picks the branch), inside the limits; else InfeasibleError."""
        p = np.asarray(rel, dtype=float)
        if not np.all(np.isfinite(p)):
            raise InfeasibleError(f"{what} {fmt_vec(p)} is not finite")
        dist = float(np.linalg.norm(p))
        if dist > self.reach:
            raise InfeasibleError(f"{what} {fmt_vec(p)} is {dist:.3f} m from the shoulder, beyond the arm's reach "
                             f"of {self.reach:.3f} m: {then}")  # fmt: skip
        try:
            q = self.mm.ik(self.shoulder_V + p, np.asarray(q_seed, dtype=float))
        except ValueError:
            raise InfeasibleError(f"{what} {fmt_vec(p)} has no inverse-kinematics solution from joints "
                             f"{fmt_vec(q_seed)}: {then}") from None  # fmt: skip
        self.pose(q, f"{what} {fmt_vec(p)}", then)
        return q

    # -- moves --------------------------------------------------------------------------------------------
    def move(self, start_rel: Array | tuple[float, ...], target_rel: Array | tuple[float, ...], duration: float,
             profile: Profile, q_start: Array, law: str = "JT", what: str = "move") -> Demand:  # fmt: skip
        """Check the straight line from `start_rel` to `target_rel` (m from the shoulder, vehicle frame) in
        `duration` s, the arm at `q_start`, under `law` ("JT" or "JOINT_PD"); the peak demand, or InfeasibleError
        naming the first limit the line exceeds."""
        p0, p1 = np.asarray(start_rel, dtype=float), np.asarray(target_rel, dtype=float)
        head = f"{what} {fmt_vec(p0)} -> {fmt_vec(p1)} m in {duration:g} s"
        self.joints_at(p1, q_start, f"{head}: the target", "the controller refuses it")
        line = Line(self.shoulder_V + p0, self.shoulder_V + p1, 0.0, duration, profile)
        gravity_comp, kp = self._law_terms(law, q_start)
        q = np.asarray(q_start, dtype=float)
        with _solve_policy():
            peak_qd, peak_tau, peak_err, worst = self._samples(line, head, q, duration / SAMPLES, law,
                                                               gravity_comp, kp)  # fmt: skip
        if worst[1]:
            raise InfeasibleError(f"{worst[1]} (its limit less the {self.headroom:.0%} feasibility_headroom): "
                             "a longer duration or a shorter move")  # fmt: skip
        return Demand(peak_qd, peak_tau, peak_err)

    def _samples(self, line: Line, head: str, q: Array, dt: float, law: str, gravity_comp: bool,
                 kp: Array) -> tuple[Array, Array, float, tuple[float, str]]:  # fmt: skip
        """The line's SAMPLES checks (inside _solve_policy()): the peaks and the worst excess."""
        qd, qdd = np.zeros(3), np.zeros(3)
        peak_qd, peak_tau, peak_err = np.zeros(3), np.zeros(3), 0.0
        worst: tuple[float, str] = (1.0, "")  # (demand / allowed, what) of the worst excess
        for k in range(SAMPLES):
            t = dt * (k + 0.5)
            x, xd, xdd = line.at(t)
            where = f"{head}: at t={t:.3f} s, {fmt_vec(x - self.shoulder_V)}"
            solved = self._solve(x, q + (0.5 if k == 0 else 1.0) * dt * qd + 0.5 * dt * dt * qdd, q)
            if solved is None:
                raise InfeasibleError(f"{where}, the line leaves the arm's workspace")
            q, J = solved
            self.pose(q, where, "the controller faults JOINT_LIMIT on the way")
            try:
                qd, qdd, tau, g = self._dynamics(q, J, xd, xdd)
                force = tau - g if gravity_comp else tau
                if law == "JT":
                    err = float(np.linalg.norm(_lin_solve(J.T, force) / kp))
                else:
                    err = float(np.linalg.norm(J @ (force / kp)))
            except np.linalg.LinAlgError:
                raise InfeasibleError(
                    f"{where}, the line passes a singular pose (stretched out or folded)"
                ) from None
            worst = max(worst, self._excess(where, qd, tau, err))
            peak_qd, peak_tau = np.maximum(peak_qd, np.abs(qd)), np.maximum(peak_tau, np.abs(tau))
            peak_err = max(peak_err, err)
        return peak_qd, peak_tau, peak_err, worst

    def _law_terms(self, law: str, q: Array) -> tuple[bool, Array]:
        """Whether the law compensates gravity, and its stiffness: JT's K_p (N/m, eq. 9), or the joint PD's
        K_p (N m/rad) as the law designs it at the start pose (controller.laws.pd_gains)."""
        if law == "JT":
            return self.cfg.jt.gravity_compensation, np.asarray(self.cfg.jt.kp, dtype=float)
        gains = pd_gains(self.mm, self.cfg.pd, self.cfg.actuators, np.asarray(q, dtype=float))
        return self.cfg.pd.gravity_compensation, np.asarray(gains.kp, dtype=float)

    def _solve(self, x: Array, q_pred: Array, q_prev: Array) -> tuple[Array, Array] | None:
        """(q, J_fb linear rows) at x (vehicle frame): Newton steps from the predicted q (one or two: the
        samples are close), else the model's damped IK from the previous sample; None if unreachable."""
        model, data, ee, vm = self.mm.model, self.mm.data, self.mm.ee_id, self.mm.idx.v_m
        q = q_pred
        for _ in range(6):
            J = pin.computeFrameJacobian(model, data, self.mm.fixed_base_q(q), ee, pin.LOCAL_WORLD_ALIGNED)
            J3 = np.array(J[0:3, vm])
            err = x - data.oMf[ee].translation
            if float(err @ err) < 1e-20:
                return q, J3
            try:
                q = q + _lin_solve(J3, err)
            except np.linalg.LinAlgError:
                break
        try:
            q = self.mm.ik(x, q_prev)
        except ValueError:
            return None
        return q, self.mm.J_fb(q)[0:3]

    def _dynamics(self, q: Array, J: Array, xd: Array, xdd: Array) -> tuple[Array, Array, Array, Array]:
        """(qd, qdd, tau, G): joint rates and accelerations along the line, the fixed-base inverse dynamics
        with viscous friction, and the gravity torques."""
        model, data, vm = self.mm.model, self.mm.data, self.mm.idx.v_m
        qf, v, a = self.mm.fixed_base_q(q), np.zeros(model.nv), np.zeros(model.nv)
        qd: Array = _lin_solve(J, xd)
        v[vm] = qd
        pin.forwardKinematics(model, data, qf, v, a)
        acc = pin.getFrameClassicalAcceleration(model, data, self.mm.ee_id, pin.LOCAL_WORLD_ALIGNED)
        qdd: Array = _lin_solve(J, xdd - np.array(acc.linear))  # x_ddot = J qdd + J_dot qd
        a[vm] = qdd
        tau: Array = np.array(pin.rnea(model, data, qf, v, a)[vm]) + self.V * qd
        g: Array = np.array(pin.computeGeneralizedGravity(model, data, qf)[vm])
        return qd, qdd, tau, g

    def _excess(self, where: str, qd: Array, tau: Array, err: float) -> tuple[float, str]:
        """(demand / allowed, what) of this sample's largest excess over a limit, or (0, "")."""
        keep = 1.0 - self.headroom
        out: tuple[float, str] = (0.0, "")
        for i, name in enumerate(JOINTS):
            r = abs(qd[i]) / (keep * self.qd_max[i])
            if r > 1.0 and r > out[0]:
                out = (
                    r,
                    f"{where}, {name} needs {abs(qd[i]):.2f} rad/s, above {keep * self.qd_max[i]:.2f} rad/s",
                )
            r = abs(tau[i]) / (keep * self.tau_max[i])
            if r > 1.0 and r > out[0]:
                out = (
                    r,
                    f"{where}, {name} needs {abs(tau[i]):.0f} N m, above the valve's {keep * self.tau_max[i]:.0f} N m",
                )
        limit = keep * self.cfg.limits.max_tracking_error
        if err > limit and err / limit > out[0]:
            out = (err / limit, f"{where}, the gains need a {1e3 * err:.0f} mm tracking error to drive it, "
                                f"above {1e3 * limit:.0f} mm of max_tracking_error")  # fmt: skip
        return out
