"""The lockstep runner (plant_emulator.process.Runner.run_lockstep) on a bus that hands over what has arrived up to
the VALVE_CMD in one call (the compiled udp edge's recv_records) steps exactly as on one that delivers a frame a
call (python-can's bus): the same frames sent, byte for byte, and the same ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.engine import make_engine as make_controller
from hil.bench.cli import load_scenario
from hil.bench.run import effective_configs
from hil.config.plant import PlantConfig
from plant_emulator.engine import make_engine
from plant_emulator.process import Runner
from tests.replay_bus import ReplayBus

STEPS = 300


def controller_frames(tmp: Path) -> tuple[PlantConfig, bytes]:
    """A plant config and the controller's frames of a closed lockstep run of STEPS steps (its hello first)."""
    scn = load_scenario("7-jt-limited-kalman-model-errors.toml").model_copy(update={"security": False})
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp, "virtual:unused")
    plant_cfg = plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None}),
                                             "clock": plant_cfg.clock.model_copy(update={"duration": STEPS * 1e-3})})  # fmt: skip
    plant, ctrl = make_engine(plant_cfg, secure=False), make_controller(ctrl_cfg)
    out = [ctrl.hello()]
    for k in range(STEPS):
        out.append(ctrl.step(plant.sample(lockstep=True), k * 1e-3))
        plant.receive(out[-1])
        plant.advance()
    return plant_cfg, b"".join(out)


def test_a_lockstep_step_taken_in_batches_runs_as_frame_by_frame(tmp_path: Path) -> None:
    cfg, blob = controller_frames(tmp_path)
    runs = []
    for batched in (False, True):
        bus = ReplayBus(blob, batched, seed=3, max_extra=3)
        runner = Runner(cfg, bus, make_engine(cfg, secure=False))
        assert runner.run_lockstep() == 0
        bus.shutdown()
        assert runner.engine.step_index == STEPS and runner.engine.lockstep_timeouts == 0
        runs.append((bytes(bus.sent), runner.engine.truth.columns()))
    assert runs[0][0] == runs[1][0]
    for k, v in runs[0][1].items():
        np.testing.assert_array_equal(v, runs[1][1][k], err_msg=k)
