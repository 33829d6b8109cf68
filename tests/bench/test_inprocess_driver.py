"""The compiled in-process driver (hil._native.lockstep, native/hil/bench/inprocess.cpp) runs the same loop as
the Python one (hil.bench.inprocess._python_loop, the reference) over the same compiled engines: every step's
ground truth, every cycle's record, the refusals, both codecs' counts and the bench's verdict must be the same,
on the paper suite's cases and on fault scenarios (a wire corrupted on the plant's random stream, an E-stop)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.inprocess import InprocessRun, run_inprocess, run_scenario_inprocess
from hil.bench.run import effective_configs

CASES = sorted(p.relative_to(scenario_dir()).as_posix() for p in (scenario_dir() / "paper").glob("*.toml"))
CASES += ["faults/bus-corrupt-burst.toml", "faults/estop.toml", "faults/inclinometer-dropout.toml"]


def _assert_same_run(a: InprocessRun, b: InprocessRun) -> None:
    assert a.truth.keys() == b.truth.keys()
    for k in a.truth:  # the same engines in the same order: the same numbers (1e-9 is the engines' own bar)
        np.testing.assert_allclose(a.truth[k], b.truth[k], rtol=0.0, atol=1e-9, err_msg=k)
    assert a.cycles.keys() == b.cycles.keys()
    for k in a.cycles:
        if k != "compute_us":  # (the cycle's own wall time)
            np.testing.assert_array_equal(a.cycles[k], b.cycles[k], err_msg=k)
    assert a.result is not None and b.result is not None
    assert a.final_state == b.final_state
    assert a.failures == b.failures
    assert a.outcome == b.outcome
    assert a.metrics == b.metrics


@pytest.mark.parametrize("case", CASES)
def test_compiled_driver_equals_the_python_loop(case: str, tmp_path: Path) -> None:
    scn = load_scenario(scenario_dir() / case)
    ref = run_scenario_inprocess(scn, tmp_path / "python", driver="python")
    fast = run_scenario_inprocess(scn, tmp_path / "compiled", driver="compiled")
    assert len(fast.truth["t"]) == round(scn.duration / 1e-3)
    _assert_same_run(fast, ref)


def test_engines_after_the_run_are_the_same(tmp_path: Path) -> None:
    """What the bench reads from the engines after a run (codec counts, plant meta, controller state)."""
    scn = load_scenario(scenario_dir() / "faults/bus-corrupt-burst.toml")
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp_path, "virtual:unused")
    runs = [run_inprocess(plant_cfg, ctrl_cfg, scn.duration, driver=d) for d in ("python", "compiled")]
    assert [r.driver for r in runs] == ["python", "compiled"]
    (p1, c1), (p2, c2) = ((r.plant, r.controller) for r in runs)
    assert p1 is not None and p2 is not None and c1 is not None and c2 is not None
    assert p1.meta() == p2.meta()
    assert p1.codec_stats() == p2.codec_stats()
    assert c1.codec_stats() == c2.codec_stats() and c1.codec_stats()  # the burst was refused
    assert (c1.state, c1.rejected_total) == (c2.state, c2.rejected_total)


def test_auto_takes_the_compiled_driver_only_when_it_can(tmp_path: Path) -> None:
    scn = load_scenario(scenario_dir() / "paper/3-jt-ideal.toml")
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp_path, "virtual:unused")
    assert run_inprocess(plant_cfg, ctrl_cfg, 0.01).driver == "compiled"
    assert run_inprocess(plant_cfg, ctrl_cfg, 0.01, tamper=lambda k, b: b).driver == "python"
    assert run_inprocess(plant_cfg, ctrl_cfg, 0.01, record=True).driver == "python"
    python_plant = plant_cfg.model_copy(update={"engine": "python"})
    assert run_inprocess(python_plant, ctrl_cfg, 0.01).driver == "python"
    with pytest.raises(ValueError, match="two compiled engines"):
        run_inprocess(python_plant, ctrl_cfg, 0.01, driver="compiled")


def test_a_failing_port_raises_its_python_error(tmp_path: Path) -> None:
    """An engine's call-back into Python that fails mid-run (here the controller's move check) stops the
    compiled driver with that exception, as it stops the Python loop."""
    scn = load_scenario(scenario_dir() / "paper/3-jt-ideal.toml")
    plant_cfg, ctrl_cfg = effective_configs(scn, tmp_path, "virtual:unused")

    def broken(*_: object) -> str:
        raise KeyError("move check broken")

    for driver in ("python", "compiled"):
        res = run_inprocess(plant_cfg, ctrl_cfg, 0.0)  # the engines only
        assert res.controller is not None
        res.controller.core.set_feasibility(broken)  # type: ignore[attr-defined]
        with pytest.raises(KeyError, match="move check broken"):
            _run_on(res, scn.duration, driver)


def _run_on(res: object, duration: float, driver: str) -> None:
    from hil._native import lockstep
    from hil.bench.inprocess import _python_loop

    plant, ctrl = res.plant, res.controller  # type: ignore[attr-defined]
    steps = round(duration / plant.dt)
    if driver == "python":
        _python_loop(plant, ctrl, steps, plant.dt, None, None)
    else:
        lockstep(plant.lockstep_port(), ctrl.lockstep_port(), steps, plant.dt)
