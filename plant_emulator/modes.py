"""Linearise the plant at a pose with the arm locked and report its modes (frequency, damping, dominant DOF).

The linearisation differentiates the very force law the simulation integrates (suspension wrench and gravity
on the six vehicle coordinates), so the printed modes are the modes the plant has, not a separate model's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.linalg
from numpy.typing import NDArray

from hil.config.plant import SuspensionConfig
from hil.model.model import skew
from hil.model.suspension import vehicle_linearisation
from plant_emulator.dynamics import PlantDynamics

Array = NDArray[np.float64]
DOF_NAMES = ("forward x", "sideward y", "vertical z", "roll", "pitch", "yaw")
TARGET_DOFS = {"forward": 0, "sideward": 1, "vertical": 2}


@dataclass(frozen=True)
class Mode:
    freq_hz: float  # undamped natural frequency
    zeta: float  # damping ratio
    # share of the mode's kinetic energy in translation of the combined centre of mass along x, y, z and in
    # rotation about it (roll, pitch, yaw); sums to 1. Taken at the centre of mass because there the kinetic
    # energy has no translation-rotation cross terms, so the split is unambiguous.
    participation: tuple[float, ...]

    @property
    def dominant(self) -> str:
        return DOF_NAMES[int(np.argmax(self.participation))]


def vehicle_matrices(dyn: PlantDynamics, q_m: Array) -> tuple[Array, Array, Array, Array]:
    """M, K, C of the six vehicle coordinates at the equilibrium, arm locked, and the transform T from the
    twist of the combined centre of mass to that of O (v_O = T v_c)."""
    st = dyn.equilibrium(q_m)
    M, K, C, _ = vehicle_linearisation(dyn.mm, dyn.susp, q_m)
    com = np.array(pin.centerOfMass(dyn.model, dyn.data, st.q))
    T = np.eye(6)
    T[0:3, 3:6] = skew(com)  # v_O = v_c - w x r_c
    return M, K, C, T


def modes(dyn: PlantDynamics, q_m: Array) -> list[Mode]:
    """The six arm-locked vehicle modes, lowest frequency first."""
    M, K, C, T = vehicle_matrices(dyn, q_m)
    Mc = T.T @ M @ T
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [-Minv @ K, -Minv @ C]])
    lam, vec = scipy.linalg.eig(A)
    out: list[Mode] = []
    for i in np.argsort(np.abs(lam)):
        if lam[i].imag < -1e-9:
            continue  # keep one of each conjugate pair (and real, overdamped roots)
        wn = float(abs(lam[i]))
        zeta = float(-lam[i].real / wn) if wn > 0 else 1.0
        phi = np.linalg.solve(T, vec[0:6, i])
        e = np.real(np.conj(phi) * (Mc @ phi))
        e = np.abs(e) / np.sum(np.abs(e))
        out.append(Mode(wn / (2 * np.pi), zeta, tuple(float(x) for x in e)))
    return out


def format_modes(ms: list[Mode]) -> str:
    lines = [f"{'mode':>4} {'f [Hz]':>8} {'zeta':>6}  dominant     participation (x y z roll pitch yaw)"]
    for k, m in enumerate(ms, 1):
        part = " ".join(f"{p:4.2f}" for p in m.participation)
        lines.append(f"{k:>4} {m.freq_hz:8.3f} {m.zeta:6.3f}  {m.dominant:<12} {part}")
    return "\n".join(lines)


def mode_of(ms: list[Mode], direction: str) -> Mode:
    """The mode with the largest participation of `direction` ("vertical", "forward" or "sideward")."""
    dof = TARGET_DOFS[direction]
    return max(ms, key=lambda m: m.participation[dof])


def tune_suspension(dyn: PlantDynamics, q_m: Array, freqs: dict[str, float], zeta: float) -> SuspensionConfig:
    """Per-corner stiffness and damping that put the vertical, forward and sideward modes at `freqs` (Hz)
    with damping ratio `zeta`: a least-squares solve over (k_x, k_y, k_z, c_x, c_y, c_z) of this plant."""
    import scipy.optimize

    base = dyn.cfg

    def build(p: Array) -> PlantDynamics:
        k, c = np.exp(p[0:3]), np.exp(p[3:6])
        susp = base.suspension.model_copy(update={"stiffness": tuple(k), "damping": tuple(c)})
        return PlantDynamics(base.model_copy(update={"suspension": susp}))

    def resid(p: Array) -> list[float]:
        ms = modes(build(p), q_m)
        r: list[float] = []
        for direction, f in freqs.items():
            m = mode_of(ms, direction)
            r += [5.0 * float(np.log(m.freq_hz / f)), 3.0 * (m.zeta - zeta)]
        return r

    p0 = np.log(np.concatenate((base.suspension.stiffness, base.suspension.damping)))
    sol = scipy.optimize.least_squares(resid, p0, xtol=1e-12, ftol=1e-12)
    k, c = np.exp(sol.x[0:3]), np.exp(sol.x[3:6])
    return base.suspension.model_copy(
        update={
            "stiffness": tuple(float(f"{x:.6g}") for x in k),
            "damping": tuple(float(f"{x:.6g}") for x in c),
        }
    )
