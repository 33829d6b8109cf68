"""The daemon's loop (controller.daemon.Daemon.cycle) on both engines: the command goes out before the rest of
the cycle runs, and an enabled loop leaves no cyclic garbage, so the garbage collector can stay off in it
(hil.realtime.LoopGC) without memory growing."""

from __future__ import annotations

import gc
import subprocess
import sys
from pathlib import Path

import can
import pytest

from controller.daemon import Daemon
from controller.engine import make_engine
from controller.safety import State
from hil.bench.cli import load_scenario
from hil.bench.run import effective_configs
from hil.config.controller import ControllerConfig
from hil.contract import default_contract
from plant_emulator.engine import make_engine as make_plant
from tests.replay_bus import ReplayBus

REPO = Path(__file__).resolve().parents[2]


class Bus:
    """Records what the daemon sends, and when (in calls to the engine)."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.sent.append(msg)

    def shutdown(self) -> None:
        pass


def record(engine: str, tmp: Path, steps: int = 1500) -> tuple[ControllerConfig, list[bytes]]:
    """1.5 s of the plant's frames in lockstep with `engine` closing the loop (enabled from 0.5 s; the move
    starts at 1.0 s): replayed into a fresh engine of the same kind, the same run again."""
    scn = load_scenario("7-jt-limited-kalman-model-errors.toml").model_copy(update={"security": False})
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp, "virtual:unused")
    plant = make_plant(
        plant_cfg.model_copy(update={"truth": plant_cfg.truth.model_copy(update={"path": None})}),
        secure=False,
    )
    ctrl_cfg = ctrl_cfg.model_copy(update={"engine": engine})
    eng = make_engine(ctrl_cfg)
    blobs = []
    for k in range(steps):
        blobs.append(plant.sample(lockstep=True))
        plant.receive(eng.step(blobs[-1], k * 1e-3))
        plant.advance()
    assert steps < 600 or eng.state == State.ENABLED
    return ctrl_cfg, blobs


def garbage_in_enabled_loop(engine: str, tmp: str) -> int:
    """Objects of cyclic garbage 800 enabled cycles of the daemon's loop leave (collector off meanwhile)."""
    cfg, blobs = record(engine, Path(tmp))
    cfg = cfg.model_copy(update={"daemon": cfg.daemon.model_copy(update={"record": Path(tmp) / "c.npz"})})
    d = Daemon(cfg, Bus(), make_engine(cfg))  # type: ignore[arg-type]
    for k, blob in enumerate(blobs[:700]):  # up to and through the enable
        d.engine.receive(blob)
        d.cycle(k * 1e-3)
    assert d.engine.state == State.ENABLED
    gc.collect()
    gc.disable()
    try:
        for k in range(700, len(blobs)):  # 0.8 s enabled, the move under way: as the daemon's loop runs it
            d.engine.receive(blobs[k])
            d.cycle(k * 1e-3)
        found = gc.collect()
    finally:
        gc.enable()
    assert d.engine.state == State.ENABLED
    return found


@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_the_enabled_loop_makes_no_cyclic_garbage(engine: str, tmp_path: Path) -> None:
    """In an interpreter of its own: any thread another test left running would add garbage of its own."""
    code = ("import sys; from tests.controller.test_daemon_loop import garbage_in_enabled_loop as g; "
            f"print(g({engine!r}, {str(tmp_path)!r}))")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    found = int(p.stdout.split()[-1])
    assert found == 0, f"{found} objects of cyclic garbage in 800 enabled cycles of the {engine} engine"


@pytest.fixture(scope="module", params=["compiled", "python"])
def stream(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[object, list[bytes]]:
    return record(request.param, tmp_path_factory.mktemp("loop"), steps=60)


def test_the_command_goes_out_before_the_status(stream: tuple[object, list[bytes]]) -> None:
    """In a cycle with a status due, VALVE_CMD is sent first; every cycle sends exactly one VALVE_CMD."""
    cfg, blobs = stream
    bus = Bus()
    d = Daemon(cfg, bus, make_engine(cfg))  # type: ignore[arg-type]
    valve = default_contract().info["VALVE_CMD"].frame_id
    for k, blob in enumerate(blobs[:50]):
        n0 = len(bus.sent)
        d.engine.receive(blob)
        d.cycle(k * 1e-3)
        ids = [m.arbitration_id for m in bus.sent[n0:]]
        assert ids[0] == valve and ids.count(valve) == 1, ids
        assert len(ids) == (2 if k % 10 == 0 else 1), (k, ids)  # CTRL_STATUS every 10 ms


def test_a_lockstep_step_taken_in_batches_runs_as_frame_by_frame(stream: tuple[object, list[bytes]]) -> None:
    """run_lockstep on a bus that hands over what has arrived up to BENCH_SYNC in one call (the compiled edge's
    recv_records) sends, byte for byte, what it sends taking the frames one by one (python-can's bus)."""
    cfg, blobs = stream
    sent = []
    for batched in (False, True):
        bus = ReplayBus(b"".join(blobs), batched, seed=7, max_extra=8, who="the daemon")
        d = Daemon(cfg, bus, make_engine(cfg))  # type: ignore[arg-type]
        bus.on_end = d.stop  # the frames ran out: the run is over
        d.run_lockstep()
        bus.shutdown()
        assert d.cycles == len(blobs)
        sent.append(bytes(bus.sent))
    assert sent[0] == sent[1]


class Sink:
    """A telemetry sink that logs which of its calls the loop makes, in order."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.runtime: dict[str, object] = {}
        self.pending = False

    def attach(self, engine: object) -> None:
        self.calls.append("attach")

    def make_room(self) -> None:
        self.calls.append("make_room")

    def service(self) -> None:
        self.calls.append("service")

    def close(self) -> None:
        pass


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_only_a_lockstep_loop_may_wait_for_the_telemetry_ring(
    stream: tuple[object, list[bytes]], clock: str
) -> None:
    """In virtual time a full telemetry ring may hold the cycle (bounded: hil.telemetry.link.make_room) so that
    a bench recording loses nothing; in real time the loop never waits for telemetry: not one call."""
    cfg, blobs = stream
    assert isinstance(cfg, ControllerConfig)
    cfg = cfg.model_copy(update={"cycle": cfg.cycle.model_copy(update={"clock": clock})})
    sink = Sink()
    d = Daemon(cfg, Bus(), make_engine(cfg), sink)  # type: ignore[arg-type]
    for k, blob in enumerate(blobs[:20]):
        d.engine.receive(blob)
        d.cycle(k * 1e-3)
    assert sink.calls == ["attach"] + (["make_room"] * 20 if clock == "lockstep" else [])
