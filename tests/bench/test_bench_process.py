"""The bench proper: plant and controller as two processes on a real bus (udp_multicast on the host).

One short closed-loop scenario (JT, ideal sensing, a 0.2 m move) runs twice through `hil bench run`, once
with the processes forked from the preloaded fork server on the compiled udp_multicast edge (the defaults)
and once as `python -m` commands on python-can's own bus (`--launch exec --bus-edge python`: what a
deployment runs, and the reference edge): the results folder holds what the issue promises, the two runs'
metrics are identical (lockstep is deterministic, and neither the launcher nor the edge changes anything),
they equal the in-process harness's (so the fast tests in test_paper_outcome.py stand for the bench), and
replaying the recorded CAN log through a fresh controller core reproduces every valve command the live
controller sent.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hil.bench.cli import load_scenario
from hil.bench.inprocess import run_scenario_inprocess
from hil.bench.replay import replay_run

pytestmark = pytest.mark.slow

SCENARIO = "ci-vcan-short.toml"


def _bench_run(out: Path, bus: str, launch: str, edge: str) -> tuple[int, dict[str, Any]]:
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bench", "run", SCENARIO, "--bus", bus, "--out", str(out), "--quiet",
         "--launch", launch, "--bus-edge", edge],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    assert metrics, f"no metrics.json; stdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p.returncode, metrics


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, int, dict[str, Any]]]:
    import zlib

    port = (
        43100 + zlib.crc32(str(tmp_path_factory.getbasetemp()).encode()) % 100
    )  # apart from conftest's range
    out = []
    for i, (launch, edge) in enumerate((("fork", "compiled"), ("exec", "python"))):
        d = tmp_path_factory.mktemp(f"run{i}")
        rc, m = _bench_run(d, f"udp_multicast:239.74.164.{1 + i}:{port + i}", launch, edge)
        out.append((d, rc, m))
    return out


def test_the_run_passes_the_spec_and_exits_zero(two_runs: list[tuple[Path, int, dict[str, Any]]]) -> None:
    _, rc, m = two_runs[0]
    assert m["passed"], m["failures"]
    assert rc == 0
    assert m["metrics"]["max_error_mm"] < 20.0
    assert m["metrics"]["settling_s"] < 0.4
    assert m["info"]["final_state"] == "ENABLED"
    assert m["info"]["lockstep_timeout_steps"] == 0
    assert m["info"]["controller_rejected_frames"] == 0


def test_the_results_folder_holds_log_truth_configs_and_plot(
    two_runs: list[tuple[Path, int, dict[str, Any]]],
) -> None:
    d = two_runs[0][0]
    for f in (
        "metrics.json",
        "can.blf",
        "truth.npz",
        "controller.npz",
        "plant.toml",
        "controller.toml",
        "run.png",
    ):
        assert (d / f).stat().st_size > 0, f
    assert (d / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_each_run_used_the_edge_it_was_given(two_runs: list[tuple[Path, int, dict[str, Any]]]) -> None:
    for (d, _, _), edge in zip(two_runs, ("compiled edge", "python-can"), strict=True):
        for node in ("controller", "plant"):
            assert f" via {edge}" in (d / f"{node}.log").read_text(), (node, edge)


def test_two_lockstep_runs_give_identical_metrics(two_runs: list[tuple[Path, int, dict[str, Any]]]) -> None:
    (_, _, a), (_, _, b) = two_runs
    assert a["metrics"] == b["metrics"]


def test_the_in_process_harness_agrees_with_the_two_processes(
    two_runs: list[tuple[Path, int, dict[str, Any]]], tmp_path: Path
) -> None:
    inproc = run_scenario_inprocess(load_scenario(SCENARIO), tmp_path)
    assert inproc.metrics is not None
    want = json.loads(json.dumps(inproc.metrics.as_dict()))  # as metrics.json holds them: tuples as lists
    for k, v in want.items():
        assert two_runs[0][2]["metrics"][k] == (v if v is None else pytest.approx(v, rel=1e-9, abs=1e-9)), k


def test_replaying_the_can_log_reproduces_every_valve_command(
    two_runs: list[tuple[Path, int, dict[str, Any]]],
) -> None:
    rep = replay_run(two_runs[0][0])
    assert rep.compared >= 1600 - 10  # one command per 1 ms cycle of the 1.6 s run
    assert rep.exact, rep.summary()
