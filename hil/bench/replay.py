"""Replay a run's CAN log through a controller engine, offline, and compare with the commands it sent.

The log holds every frame in bus order. Frames the controller consumes go, raw, to a fresh engine
(controller.engine) built from the run's controller.toml, keys included, so authentication and freshness
behave as in the run; each accepted BENCH_SYNC runs one cycle. Each VALVE_CMD the engine produces must equal,
signal for signal, the VALVE_CMD the live controller put on the bus for that cycle. The engine is the run's
(`engine` in controller.toml) unless another is asked for: a run recorded with one engine replays through the
other to the same commands (up to the frame's quantisation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can

from controller.engine import RX_SYNC, make_engine
from hil.codec import Codec, Frame
from hil.config.base import load_toml
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from hil.frames import pack, unpack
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


def replay_log(
    log: Path, cfg: ControllerConfig, keys: dict[str, bytes] | None, engine: str | None = None
) -> ReplayReport:
    if engine is not None:
        cfg = cfg.model_copy(update={"engine": engine})
    eng = make_engine(cfg, keys=keys or {}, require_auth=bool(keys))
    wire = Codec(None, require_auth=False)  # reads the logged commands: layout and range only
    mine = Codec(None, require_auth=False)  # and the replayed ones (a counter of their own)
    valve_id = default_contract().info["VALVE_CMD"].frame_id
    consumed = {default_contract().info[n].frame_id for n in eng.consumed}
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
        if eng.receive(pack((msg,))) & RX_SYNC:
            for m in unpack(eng.step(b"", eng.sync_step * cfg.cycle.dt)):
                f = mine.decode(m)
                if isinstance(f, Frame) and f.name == "VALVE_CMD":
                    produced.append({k: f.values[k] for k in SIGNALS})
    rep.cycles = len(produced)
    for i, (got, want) in enumerate(zip(produced, logged, strict=False)):
        rep.compared += 1
        if got != want:
            rep.mismatches.append((i, got, want))
    return rep


def replay_run(run: Path, engine: str | None = None) -> ReplayReport:
    cfg = load_toml(ControllerConfig, run / "controller.toml")
    keys = load_keys(run / "keys.toml") if cfg.security.mode == "secoc" else None
    return replay_log(run / "can.blf", cfg, keys, engine)
