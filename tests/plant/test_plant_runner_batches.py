"""The lockstep runner (plant_emulator.process.Runner.run_lockstep) on a bus that hands over what has arrived up to
the VALVE_CMD in one call (the compiled udp edge's recv_records) steps exactly as on one that delivers a frame a
call (python-can's bus): the same frames sent, byte for byte, and the same ground truth."""

from __future__ import annotations

import random
from pathlib import Path

import can
import numpy as np

from controller.engine import make_engine as make_controller
from hil import frames
from hil.bench.cli import load_scenario
from hil.bench.run import effective_configs
from hil.config.plant import PlantConfig
from plant_emulator.engine import make_engine
from plant_emulator.process import Runner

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


class ReplayBus(can.BusABC):
    """The controller's recorded frames, a record a call or (`batched`) a random part of what has arrived up to
    and including the first of `stop_id`; keeps what the plant sends."""

    def __init__(self, blob: bytes, batched: bool) -> None:
        super().__init__(channel="replay")
        self.records = [blob[k : k + frames.SIZE] for k in range(0, len(blob), frames.SIZE)]
        self.i, self.sent, self.batched, self.rng = 0, bytearray(), batched, random.Random(3)

    def __getattr__(self, name: str) -> object:  # no recv_records unless batched: the guard falls back
        if name == "recv_records" and self.batched:
            return self._recv_records
        raise AttributeError(name)

    def recv_record(self, timeout: float | None) -> bytes | None:
        if self.i == len(self.records):
            return None
        self.i += 1
        return self.records[self.i - 1]

    def _recv_records(self, timeout: float | None, stop_id: int) -> bytes | None:
        out = self.recv_record(timeout)
        arrived = self.rng.randint(0, 3)
        while out is not None and frames.RECORD.unpack(out[-frames.SIZE :])[0] != stop_id and arrived:
            out += self.recv_record(timeout) or b""
            arrived -= 1
        return out

    def send_records(self, records: bytes) -> tuple[int, int, int]:
        self.sent += records
        return len(records) // frames.SIZE, 0, 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise AssertionError("the runner sends records")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise AssertionError("the runner receives records")


def test_a_lockstep_step_taken_in_batches_runs_as_frame_by_frame(tmp_path: Path) -> None:
    cfg, blob = controller_frames(tmp_path)
    runs = []
    for batched in (False, True):
        bus = ReplayBus(blob, batched)
        runner = Runner(cfg, bus, make_engine(cfg, secure=False))
        assert runner.run_lockstep() == 0
        bus.shutdown()
        assert runner.engine.step_index == STEPS and runner.engine.lockstep_timeouts == 0
        runs.append((bytes(bus.sent), runner.engine.truth.columns()))
    assert runs[0][0] == runs[1][0]
    for k, v in runs[0][1].items():
        np.testing.assert_array_equal(v, runs[1][1][k], err_msg=k)
