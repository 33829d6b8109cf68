"""Static checks before anything starts: a start pose past a joint limit, an unreachable start pose, a
target past the reach and a move the valves cannot drive each exit 2 with one line, from `hil config
check` and from `hil bench run`, with no traceback and nothing started; every shipped scenario passes; and
in the closed loop the bound's line falls between the moves that fault and the moves that track.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.bench.cli import scenario_dir
from hil.bench.inprocess import run_scenario_inprocess
from hil.config.base import ConfigError, load_toml
from hil.config.controller import ControllerConfig
from hil.config.scenario import ScenarioConfig
from hil.preflight import check_controller, check_plant, check_scenario

REPO = Path(__file__).resolve().parents[2]
CASES = {
    # 0.054 rad past the shoulder's 1.9 rad (less its 0.02 rad margin): JOINT_LIMIT on the first enabled cycle
    "past-limit": ('name = "x"\n[plant.initial]\nq_m = [0.0, 1.954, -2.4]\n', "j2 (shoulder) at 1.954 rad, past its upper limit"),
    "unreachable-start": ('name = "x"\n[plant.initial]\nee_from_shoulder = [2.5, 0.0, 0.0]\n',
                          "2.500 m from the shoulder, beyond the arm's reach of 1.900 m: an unreachable start pose"),
    "target-past-reach": ('name = "x"\n[move]\nid = 5\n[controller]\nmoves = [{ id = 5, name = "far", target = [2.2, 0.0, 0.0] }]\n',
                          "move 5 (far): its target [2.2, 0, 0] is 2.200 m from the shoulder, beyond the arm's reach"),
    "too-fast": ('name = "x"\n[plant.initial]\nee_from_shoulder = [1.6, 0.0, -0.2]\n[move]\nid = 5\nat = 1.0\n'
                 '[controller]\nmoves = [{ id = 5, name = "quick", target = [0.9, 0.0, 0.3], duration = 0.5 }]\n',
                 "j2 (shoulder) needs 27"),
    "operator-move-unknown": ('name = "x"\n[[plant.operator.events]]\nt = 2.0\nmove_id = 9\n',
                              "[plant.operator] events[0] move_id 9 is not in the controller's moves"),
}  # fmt: skip


def _hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=REPO)  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("command", ["config-check", "bench-run", "bench-run-inprocess"])
def test_an_infeasible_scenario_is_one_line_and_exit_2(case: str, command: str, tmp_path: Path) -> None:
    text, must = CASES[case]
    f = tmp_path / "x.toml"
    f.write_text(text)
    out = tmp_path / "out"
    args = {"config-check": ["config", "check", "scenario", str(f)],
            "bench-run": ["bench", "run", str(f), "--out", str(out), "--quiet"],
            "bench-run-inprocess": ["bench", "run", str(f), "--out", str(out), "--inprocess"]}[command]  # fmt: skip
    p = _hil(*args)
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and must in lines[0], p.stderr
    assert "Traceback" not in p.stderr and not p.stdout
    assert not out.exists()  # nothing was started


def test_every_shipped_scenario_and_configuration_passes() -> None:
    shipped = sorted(scenario_dir().rglob("*.toml"))
    assert len(shipped) >= 21
    for p in shipped:
        check_scenario(load_toml(ScenarioConfig, p), str(p))
    check_controller(ControllerConfig(), "defaults")
    check_controller(ControllerConfig(), "defaults", law="JOINT_PD")
    for name in ("controller.toml", "standalone/controller.toml"):
        check_controller(load_toml(ControllerConfig, REPO / "config" / name), name)
    p = _hil("config", "check", "controller", str(REPO / "config" / "controller.toml"))
    assert p.returncode == 0 and "targets and moves feasible" in p.stdout, p.stderr
    p = _hil("config", "check", "plant", str(REPO / "config" / "standalone" / "plant.toml"))
    assert p.returncode == 0 and "start pose feasible" in p.stdout, p.stderr


def test_a_controller_file_is_checked_for_every_move_from_every_start(tmp_path: Path) -> None:
    """A move from the reference start pose is fine, but not from the other move's target."""
    cfg = ControllerConfig.model_validate({"moves": [
        {"id": 1, "name": "out", "target": [1.6, 0.0, -0.2], "duration": 2.0},
        {"id": 2, "name": "snap-back", "target": [0.9, 0.0, 0.3], "duration": 0.5}]})  # fmt: skip
    with pytest.raises(ConfigError, match=r"move 2 \(snap-back\) from move 1's target"):
        check_controller(cfg, "c.toml")
    from hil.config.plant import PlantConfig

    with pytest.raises(ConfigError, match="an unreachable start pose"):
        check_plant(PlantConfig.model_validate({"initial": {"ee_from_shoulder": [0.0, 0.0, 2.0]}}), "p.toml")
    with pytest.raises(ConfigError, match="past its lower limit"):
        check_plant(PlantConfig.model_validate({"initial": {"q_m": [0.0, -1.19, -1.0]}}), "p.toml")


def test_the_daemons_own_check_refuses_a_target_past_the_reach(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[[moves]]\nid = 1\nname = "far"\ntarget = [0.0, 2.5, 0.0]\n')
    p = subprocess.run([sys.executable, "-m", "controller.daemon", "--config", str(f), "--check"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 2 and "beyond the arm's reach" in p.stderr and "Traceback" not in p.stderr


def _quick(duration: float, headroom: float) -> ScenarioConfig:
    """The issue's goal as a scenario: from the paper move's end to [0.9, 0, 0.3], LIMITED sensing."""
    return ScenarioConfig.model_validate({
        "name": f"quick-{duration}", "duration": 3.0, "enable": {"sensing": "LIMITED"},
        "plant": {"initial": {"ee_from_shoulder": [1.6, 0.0, -0.2]}}, "move": {"id": 5, "at": 1.0},
        "controller": {"moves": [{"id": 5, "name": "quick", "target": [0.9, 0.0, 0.3], "duration": duration}],
                       "limits": {"feasibility_headroom": headroom}}})  # fmt: skip


@pytest.mark.slow
def test_the_bounds_line_falls_between_the_moves_that_fault_and_those_that_track(tmp_path: Path) -> None:
    """0.55 s needs 82 % of the shoulder's valve by the bound: refused (20 % headroom), and when let through
    (headroom 0) it saturates and misses the paper's 20 mm (it faulted in TRACKING_ERROR before the estimator
    stopped trusting the arm's model beyond its uncertainty, issue 15: now 22 mm); 0.6 s needs 75 %: accepted,
    and driven to its end without a fault, less far off its line than the let-through one (20.1 mm with issue
    15's mass states, 19 mm before: the 20 % headroom is for the valves, not for the spec's last millimetre on
    a move that pitches the vehicle by 56 mrad); 0.65 s tracks within the paper's 20 mm."""
    with pytest.raises(ConfigError, match=r"j2 \(shoulder\) needs 24\d\d N m"):
        check_scenario(_quick(0.55, 0.2), "quick")
    check_scenario(_quick(0.6, 0.2), "quick")
    let_through = run_scenario_inprocess(_quick(0.55, 0.0), tmp_path / "a")
    o = let_through.outcome
    assert (o.kind == "FAULT" and "TRACKING_ERROR" in o.reason) or (
        o.kind == "FAIL" and let_through.metrics is not None and let_through.metrics.max_error_mm >= 20.0
    ), o
    accepted = run_scenario_inprocess(_quick(0.6, 0.2), tmp_path / "b")
    assert accepted.final_state == "ENABLED" and accepted.metrics is not None
    assert accepted.outcome.kind != "FAULT", accepted.outcome
    assert let_through.metrics is None or accepted.metrics.max_error_mm < let_through.metrics.max_error_mm
    slower = run_scenario_inprocess(_quick(0.65, 0.2), tmp_path / "c")
    assert slower.final_state == "ENABLED" and slower.metrics is not None
    assert slower.metrics.max_error_mm < 20.0


def test_the_shipped_suite_is_checked_before_hil_bench_paper_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.bench.paper as paper

    bad = ScenarioConfig.model_validate(
        {"name": "bad", "plant": {"initial": {"ee_from_shoulder": [2.5, 0.0, 0.0]}}}
    )
    monkeypatch.setattr(paper, "paper_scenarios", lambda: [bad])
    monkeypatch.setattr(paper, "run_many", lambda *a, **k: pytest.fail("started"))
    with pytest.raises(ConfigError, match="unreachable start pose"):
        paper.run_paper(Path("/nonexistent/never-written"))


def test_an_observer_faster_than_the_gains_tolerate_is_said_at_check_and_start(tmp_path: Path) -> None:
    """The rule K_d 3 w^2 dt <= K_p (one encoder count's velocity kick within K_p's own step): for the shipped
    JT gains (1e5 N/m, 3e3 N s/m, 1 ms) w <= sqrt(33.3 / 0.003) = 105.4 rad/s = 16.8 Hz. The shipped
    configurations are inside it; 40 Hz (the old default, which chattered) is a warning from `--check` and
    `hil config check`, one line per law, and the check still passes (exit 0): allowed, but unwise."""
    from controller.joint_observer import bandwidth_limit_hz
    from hil.preflight import controller_warnings

    assert bandwidth_limit_hz((1e5, 1e5, 1e5), (3e3, 3e3, 3e3), 1e-3) == pytest.approx(
        105.409 / (2 * 3.14159265), rel=1e-4
    )
    assert bandwidth_limit_hz((1e5, 2e5, 1e5), (3e3, 0.0, 6e3), 1e-3) == pytest.approx(
        (1e5 / 6e3 / 3e-3) ** 0.5 / (2 * 3.14159265), rel=1e-6)  # fmt: skip  # the lowest axis; no damping: none
    assert controller_warnings(ControllerConfig()) == []
    for name in ("controller.toml", "standalone/controller.toml"):
        assert controller_warnings(load_toml(ControllerConfig, REPO / "config" / name)) == [], name
    toml = tmp_path / "c.toml"
    toml.write_text("[actuators]\nobserver_bandwidth_hz = 40.0\n")
    for cmd in ([sys.executable, "-m", "controller.daemon", "--config", str(toml), "--check"],
                [sys.executable, "-m", "hil.cli", "config", "check", "controller", str(toml)]):  # fmt: skip
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        warned = [
            ln for ln in p.stderr.splitlines() if ln.startswith("warning: [actuators] observer_bandwidth_hz")
        ]
        assert len(warned) == 2 and "16.8 Hz the JT gains" in warned[0] and "joint PD" in warned[1], p.stderr
