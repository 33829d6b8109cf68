"""The in-process bench's controller record is taken from the engine in one piece (engine.start_log /
take_log): it must hold exactly what the per-cycle form (record_raw and the refusal text after every cycle,
as the daemon appends them) holds, on both engines, refusals included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.engine import make_engine as make_controller_engine
from controller.record import CycleLog
from hil.bench.inprocess import run_inprocess
from hil.bench.run import effective_configs
from hil.config.scenario import ScenarioConfig
from plant_emulator.engine import make_engine as make_plant_engine

DURATION = 1.3  # s: enable at 0.2 s, the refused move at 1.0 s


def _refused_move() -> ScenarioConfig:
    """A move the controller's own feasibility check refuses (0.55 s to [0.9, 0, 0.3] needs 82 % of the
    shoulder's valve, over the 20 % headroom): the refusal text must reach the record."""
    return ScenarioConfig.model_validate({
        "name": "refused", "duration": DURATION, "enable": {"sensing": "LIMITED"},
        "plant": {"initial": {"ee_from_shoulder": [1.6, 0.0, -0.2]}}, "move": {"id": 5, "at": 1.0},
        "controller": {"moves": [{"id": 5, "name": "quick", "target": [0.9, 0.0, 0.3], "duration": 0.55}],
                       "limits": {"feasibility_headroom": 0.2}}})  # fmt: skip


def _per_cycle(plant_cfg: object, ctrl_cfg: object, steps: int) -> CycleLog:
    plant, ctrl = make_plant_engine(plant_cfg, secure=False), make_controller_engine(ctrl_cfg)  # type: ignore[arg-type]
    log = CycleLog()
    tx = plant.sample(True)
    for k in range(steps):
        rx = ctrl.step(tx, k * plant.dt)
        log.append_raw(ctrl.record_raw(k), 0.0, ctrl.refused)
        tx = plant.cycle(rx, True)
    return log


@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_the_engine_kept_log_equals_the_per_cycle_log(engine: str, tmp_path: Path) -> None:
    plant_cfg, ctrl_cfg = effective_configs(_refused_move(), tmp_path, "virtual:unused")
    plant_cfg = plant_cfg.model_copy(update={"engine": engine})
    ctrl_cfg = ctrl_cfg.model_copy(update={"engine": engine})
    taken = CycleLog()
    run_inprocess(plant_cfg, ctrl_cfg, DURATION, log=taken)
    steps = round(DURATION / plant_cfg.dt)
    reference = _per_cycle(plant_cfg, ctrl_cfg, steps)
    assert taken.n == reference.n == steps
    a, b = taken.columns(), reference.columns()
    for k in a:
        if k != "compute_us":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert taken.refusals == reference.refusals
    assert any("shoulder" in text for _, text in taken.refusals), taken.refusals  # the move was refused
