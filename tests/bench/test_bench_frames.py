"""The bench-only truth frames: the plant sends the selection its configuration names (both engines alike),
and a bench run selects the frames its controller's sensing modes read, so a run whose controller reads no
truth puts none on the bus (they were six of a step's ~9 frames)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from controller.sensing import REQUIRED_INPUTS, Sensing
from hil import frames
from hil.bench.cli import load_scenario
from hil.bench.run import bench_frames_read, effective_configs, operator_events
from hil.config.plant import BENCH_FRAMES, PlantConfig
from hil.contract import default_contract
from plant_emulator.engine import make_engine

NAMES = {i.frame_id: n for n, i in default_contract().info.items()}


def _sent(cfg: PlantConfig, steps: int = 40) -> Counter[str]:
    """The frames an engine sends in `steps` lockstep steps with no controller (each step times out)."""
    eng = make_engine(cfg, secure=False)
    out: Counter[str] = Counter()
    for _ in range(steps):
        out.update(NAMES[m.arbitration_id] for m in frames.unpack(eng.sample(True)))
        eng.lockstep_timeout()
        eng.advance()
    return out


@pytest.mark.parametrize("engine", ["compiled", "python"])
@pytest.mark.parametrize(
    "selection", [True, False, ("BENCH_VEH_ATT",), ("BENCH_EE_VEL", "BENCH_EE_POS", "BENCH_VEH_RATE")]
)
def test_the_plant_sends_the_selected_truth_frames(engine: str, selection: bool | tuple[str, ...]) -> None:
    cfg = PlantConfig.model_validate({"engine": engine, "sensors": {"bench_frames": selection}})
    sent = _sent(cfg)
    want = set(BENCH_FRAMES) if selection is True else set(selection or ())
    assert {n for n in sent if n in BENCH_FRAMES} == want
    assert all(sent[n] == 40 for n in want)  # one of each every step
    assert sent["JOINT_ENCODERS"] == sent["BENCH_SYNC"] == 40  # the loop's own frames are never deselected


def test_an_unknown_truth_frame_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="bench_frames"):
        PlantConfig.model_validate({"sensors": {"bench_frames": ["JOINT_ENCODERS"]}})


@pytest.mark.parametrize(
    ("scenario", "read"),
    [
        ("1-pd-locked.toml", set()),  # the joint PD reads no vehicle sensing
        ("3-jt-ideal.toml", set(REQUIRED_INPUTS[Sensing.IDEAL])),
        ("5-jt-limited-exact.toml", set(REQUIRED_INPUTS[Sensing.LIMITED_TRUTH])),
        ("6-jt-limited-kalman.toml", set()),  # the Kalman filter reads the real sensors' frames only
    ],
)
def test_a_bench_run_sends_what_its_sensing_reads(scenario: str, read: set[str], tmp_path: Path) -> None:
    scn = load_scenario(scenario)
    plant, _ = effective_configs(scn, tmp_path, "virtual:bench-frames")
    assert set(plant.sensors.bench_selection()) == read
    assert {n for n in _sent(plant, 5) if n in BENCH_FRAMES} == read


def test_every_mode_the_operator_selects_counts() -> None:
    """A scenario that switches from Kalman to ideal sensing mid-run gets the ideal mode's frames."""
    scn = load_scenario("6-jt-limited-kalman.toml")
    d = scn.model_dump()
    d["plant"]["operator"] = {"events": [{"t": 3.0, "sensing": "IDEAL"}]}
    scn2 = type(scn).model_validate(d)
    assert set(bench_frames_read(operator_events(scn2))) == set(REQUIRED_INPUTS[Sensing.IDEAL])


def test_a_scenario_keeps_the_frames_it_names(tmp_path: Path) -> None:
    scn = load_scenario("6-jt-limited-kalman.toml")
    d = scn.model_dump(exclude_unset=True)
    d.setdefault("plant", {}).setdefault("sensors", {})["bench_frames"] = True
    plant, _ = effective_configs(type(scn).model_validate(d), tmp_path, "virtual:bench-frames")
    assert plant.sensors.bench_selection() == BENCH_FRAMES
