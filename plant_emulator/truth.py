"""Lossless ground truth of a plant run, column-wise in memory and as a compressed .npz file.

The bench computes every metric from this record (never from the controller's estimate). Columns grow in
chunks, so a real-time run of unknown length costs no reallocation per step.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

COLUMNS: dict[str, int] = {
    "t": 1,
    "q": 10,  # Pinocchio configuration: vehicle position, quaternion (x y z w), joints
    "v": 9,  # vehicle body twist, joint rates
    "tau": 3,  # realised actuator torque, N m
    "joint_torque": 3,  # torque at the joints incl. the trapped-oil lock, N m (before friction)
    "cmd": 3,  # last valid valve command, percent
    "valves_active": 1,
    "watchdog": 1,
    "estop": 1,
    "auth_fault": 1,
    "ee": 3,  # end-effector position, inertial frame, m
    "ee_vel": 3,  # m/s
    "rpy": 3,  # vehicle roll, pitch, yaw, rad
    "veh_vel": 3,  # velocity of O, inertial frame, m/s
    "veh_rate": 3,  # angular velocity, inertial frame, rad/s
    "ctrl_state": 1,  # last CTRL_STATUS.STATE seen (-1 before any)
    "lockstep_timeout": 1,
}
CHUNK = 4096


class TruthRecorder:
    def __init__(self) -> None:
        self._cols = {k: np.zeros((CHUNK, n)) for k, n in COLUMNS.items()}
        self.n = 0

    def append(self, row: dict[str, Any]) -> None:
        if self.n == len(self._cols["t"]):
            for k, a in self._cols.items():
                self._cols[k] = np.concatenate((a, np.zeros((CHUNK, a.shape[1]))))
        i = self.n
        for k, a in self._cols.items():
            a[i] = row[k]
        self.n += 1

    def reserve(self, rows: int) -> None:
        """Room for `rows` more rows now, so that a run of known length never grows its columns while it steps."""
        more = self.n + rows - len(self._cols["t"])
        if more > 0:
            for k, a in self._cols.items():
                self._cols[k] = np.concatenate((a, np.zeros((more, a.shape[1]))))

    def columns(self) -> dict[str, NDArray[np.float64]]:
        return {k: (a[: self.n, 0] if a.shape[1] == 1 else a[: self.n]) for k, a in self._cols.items()}

    def save(self, path: str | Path, meta: dict[str, Any]) -> Path:
        return save_columns(path, self.columns(), meta)


def save_columns(path: str | Path, columns: dict[str, NDArray[np.float64]], meta: dict[str, Any]) -> Path:
    """The record as one compressed .npz (both engines' truth: plant_emulator.compiled.TruthView too)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta)), **columns}
    np.savez_compressed(p, **arrays)
    return p


def load_truth(path: str | Path) -> tuple[dict[str, NDArray[np.float64]], dict[str, Any]]:
    with np.load(path) as z:
        cols = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return cols, meta
