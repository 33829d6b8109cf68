"""What the console holds and what it reads: the panel's switches as OPERATOR_CMD signals, a decoded
CTRL_STATUS, and the configured move a `move TARGET` names (OPERATOR_CMD carries only MOVE_ID)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.config.controller import ControllerConfig, MoveConfig

STATES = ("INIT", "READY", "ENABLED", "FAULT", "ESTOP")
LAWS = ("JOINT_PD", "JT")
SENSINGS = ("IDEAL", "LIMITED", "LIMITED_TRUTH", "FIXED_BASE", "QUASI_STATIC")
HEALTH = ("OK", "PREDICT_ONLY", "DEGRADED", "FAULT")
FRESH_S = 0.5  # s: a controller is there when its last CTRL_STATUS (every 10 ms) is younger than this


@dataclass
class Panel:
    enable: bool = False
    fault_reset: bool = False
    law: str = "JT"
    sensing: str = "LIMITED"
    move_id: int = 0
    estop: bool = False

    def frame(self) -> dict[str, float]:
        return {"ENABLE": float(self.enable), "FAULT_RESET": float(self.fault_reset), "LAW": float(LAWS.index(self.law)),
                "SENSING": float(SENSINGS.index(self.sensing)), "MOVE_ID": float(self.move_id)}  # fmt: skip


@dataclass(frozen=True)
class Status:
    """One CTRL_STATUS, decoded, with the wall time it arrived."""

    wall: float
    seq: int  # statuses received before this one
    state: str
    law: str
    sensing: str
    move_id: int
    move_active: bool
    estimator: str
    faults: tuple[str, ...]
    rejected: int
    overruns: int

    @classmethod
    def of(cls, v: dict[str, float], wall: float, seq: int) -> Status:
        from controller.safety import Fault

        bits = int(v["FAULTS"])
        return cls(wall, seq, STATES[int(v["STATE"]) % 5], LAWS[int(v["LAW"]) % 2], SENSINGS[int(v["SENSING"]) % 5],
                   int(v["MOVE_ID"]), bool(v["MOVE_ACTIVE"]), HEALTH[int(v["ESTIMATOR"]) % 4],
                   tuple(f.name for f in Fault if bits & f and f.name), int(v["REJECTED"]), int(v["OVERRUNS"]))  # fmt: skip


def resolve_move(cfg: ControllerConfig, target: list[str], duration: float | None) -> MoveConfig | str:
    """The configured move `target` names: an id, a name, or its target's three coordinates (m from the
    shoulder); OPERATOR_CMD carries only MOVE_ID, so anything else is refused with what is configured."""
    listing = "; ".join(f"{m.id}:{m.name} -> {list(m.target)} m in {m.duration:g} s" for m in cfg.moves)
    words = [w for t in target for w in t.replace(",", " ").split()]
    move: MoveConfig | None = None
    if len(words) == 1:
        move = next((m for m in cfg.moves if words[0] in (str(m.id), m.name)), None)
        if move is None:
            return f"no configured move {words[0]!r} (configured: {listing})"
    elif len(words) == 3:
        try:
            xyz = np.array([float(w) for w in words])
        except ValueError:
            return f"target {' '.join(words)!r}: expected a move id, a name or three numbers X Y Z"
        near = [m for m in cfg.moves if np.linalg.norm(np.array(m.target) - xyz) < 1e-3]
        near = [m for m in near if duration is None or abs(m.duration - duration) < 1e-9] or near
        if not near:
            return (f"no configured move goes to {xyz.tolist()} m (OPERATOR_CMD carries a move id only; configured: "
                    f"{listing}); for a free target use `hil telemetry goal --target {' '.join(words)}"
                    f"{f' --duration {duration:g}' if duration else ''}` or add it to [[moves]]")  # fmt: skip
        move = near[0]
    else:
        return f"target {' '.join(words)!r}: expected a move id, a name or three numbers X Y Z"
    if duration is not None and abs(move.duration - float(duration)) > 1e-9:
        return (f"move {move.id} ({move.name}) takes {move.duration:g} s in the controller's configuration, not "
                f"{float(duration):g} s (OPERATOR_CMD carries the move id only; configured: {listing})")  # fmt: skip
    return move
