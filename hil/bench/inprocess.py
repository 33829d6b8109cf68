"""The lockstep closed loop in one process: the plant core and the controller core joined through their
codecs, frame for frame as the two processes exchange them over the bus (sample -> decode -> cycle ->
encode -> plant). Fast enough for tests and tuning; the bench proper runs two processes on a real bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.core import ControllerCore, CycleRecord
from hil.codec import Codec, Frame, Rejection
from hil.config.controller import ControllerConfig
from hil.config.plant import PlantConfig
from plant_emulator.core import PlantCore
from plant_emulator.process import CONSUMES, PLANT_NODES

Array = NDArray[np.float64]


@dataclass
class InprocessResult:
    truth: dict[str, Array]
    records: list[dict[str, Any]] = field(default_factory=list)
    plant: PlantCore | None = None
    controller: ControllerCore | None = None


def _snapshot(r: CycleRecord) -> dict[str, Any]:
    return {
        k: (v.copy() if isinstance(v, np.ndarray) else v)
        for k, v in ((s, getattr(r, s)) for s in r.__slots__)
    }


def run_inprocess(
    plant_cfg: PlantConfig,
    ctrl_cfg: ControllerConfig,
    duration: float,
    record: bool = False,
    tamper: Callable[[int, list[Frame]], list[Frame]] | None = None,
) -> InprocessResult:
    """Run `duration` seconds of plant time; `tamper(step, frames)` may alter what the controller gets."""
    plant = PlantCore(plant_cfg)
    ctrl = ControllerCore(ctrl_cfg)
    pcod = Codec(PLANT_NODES, consume=CONSUMES, require_auth=False)
    ccod = Codec("CTRL", require_auth=False)
    out = InprocessResult(truth={}, plant=plant, controller=ctrl)
    steps = round(duration / plant_cfg.dt)
    for k in range(steps):
        frames: list[Frame] = []
        rejections: list[Rejection] = []
        for o in plant.sample(lockstep=True):
            item = ccod.decode(pcod.encode(o.name, o.values))
            (frames if isinstance(item, Frame) else rejections).append(item)  # type: ignore[arg-type]
        if tamper is not None:
            frames = tamper(k, frames)
        cyc = ctrl.step(frames, k * plant_cfg.dt, rejections)
        plant.receive(pcod.decode(ccod.encode("VALVE_CMD", cyc.valve)))
        if cyc.status is not None:
            plant.receive(pcod.decode(ccod.encode("CTRL_STATUS", cyc.status)))
        if record:
            out.records.append(_snapshot(cyc.record))
        plant.advance()
    out.truth = plant.truth.columns()
    return out
