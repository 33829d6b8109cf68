"""Replay a run's CAN log through the controller core, offline, and compare with the commands it sent.

The log holds every frame in bus order. Frames the controller consumes are decoded with its own codec
(keys included, so authentication and freshness behave as in the run); each BENCH_SYNC runs one cycle of a
fresh `ControllerCore` built from the run's controller.toml. Each produced VALVE_CMD, put through the same
encoding, must equal the VALVE_CMD the live controller put on the bus for that cycle, signal for signal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can

from controller.core import ControllerCore
from hil.codec import Codec, Frame, Rejection
from hil.config.base import load_toml
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.secoc import load_keys

SIGNALS = ("ACTIVE", "VALVE_J1", "VALVE_J2", "VALVE_J3")


@dataclass
class ReplayReport:
    cycles: int = 0
    compared: int = 0
    mismatches: list[tuple[int, dict[str, float], dict[str, float]]] = field(default_factory=list)
    logged_frames: int = 0

    @property
    def exact(self) -> bool:
        return self.compared > 0 and not self.mismatches

    def summary(self) -> str:
        head = f"replayed {self.logged_frames} logged frames: {self.cycles} cycles, {self.compared} valve commands compared"
        if self.exact:
            return head + ": all identical"
        lines = [head + f": {len(self.mismatches)} differ"]
        for i, got, want in self.mismatches[:5]:
            lines.append(f"  cycle {i}: replay {got} vs log {want}")
        return "\n".join(lines)


def _reader(path: Path) -> can.io.generic.MessageReader:
    return can.LogReader(str(path))


def replay_log(log: Path, cfg: ControllerConfig, keys: dict[str, bytes] | None) -> ReplayReport:
    core = ControllerCore(cfg)
    ctrl = Codec("CTRL", keys=keys or {}, require_auth=bool(keys))
    wire = Codec(None, require_auth=False)  # reads the logged commands: layout and range only
    shape = Codec("CTRL", require_auth=False)  # puts replayed commands through the frame's quantisation
    valve_id = default_contract().info["VALVE_CMD"].frame_id
    consumed = {default_contract().info[n].frame_id for n in ctrl.consumed}
    frames: list[Frame] = []
    rejections: list[Rejection] = []
    produced: list[dict[str, float]] = []
    logged: list[dict[str, float]] = []
    rep = ReplayReport()
    for msg in _reader(log):
        rep.logged_frames += 1
        if msg.arbitration_id == valve_id:
            item = wire.decode(msg)
            if isinstance(item, Frame):
                logged.append({k: item.values[k] for k in SIGNALS})
            continue
        if msg.arbitration_id not in consumed:
            continue
        item = ctrl.decode(msg)
        if isinstance(item, Rejection):
            rejections.append(item)
            continue
        frames.append(item)
        if item.name == "BENCH_SYNC":
            out = core.step(frames, item.values["STEP"] * cfg.cycle.dt, rejections)
            frames, rejections = [], []
            f = shape.decode_values("VALVE_CMD", out.valve)
            produced.append({k: f[k] for k in SIGNALS})
    rep.cycles = len(produced)
    for i, (got, want) in enumerate(zip(produced, logged, strict=False)):
        rep.compared += 1
        if got != want:
            rep.mismatches.append((i, got, want))
    return rep


def replay_run(run: Path) -> ReplayReport:
    cfg = load_toml(ControllerConfig, run / "controller.toml")
    keys = load_keys(run / "keys.toml") if cfg.security.mode == "secoc" else None
    return replay_log(run / "can.blf", cfg, keys)
