"""`hil bench paper` runs scenarios two at a time in threads: figures drawn by runs that finish together
must not collide (matplotlib is not thread-safe), and a run that raises must become an ERROR result with
its reason while the others complete (it crashed the whole suite's table with a traceback)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hil.bench.run as bench_run
from hil.bench.cli import load_scenario
from hil.bench.figures import run_figure
from hil.bench.metrics import Reference


def _run_columns(n: int = 400) -> dict[str, np.ndarray]:
    t = np.arange(n) * 1e-3
    ee = np.column_stack((1.0 + 0.1 * t, np.zeros(n), 0.5 + 0.01 * np.sin(20 * t)))
    return {"t": t, "ee": ee, "q": np.zeros((n, 10)), "rpy": np.zeros((n, 3)), "cmd": np.ones((n, 3))}


def test_figures_drawn_from_several_threads_at_once_all_come_out(tmp_path: Path) -> None:
    cols = _run_columns()
    ref = Reference(np.array([1.0, 0.0, 0.5]), np.array([1.04, 0.0, 0.5]), 0.1, 0.2)
    errors: list[BaseException] = []
    start = threading.Barrier(3)

    def draw(k: int) -> None:
        start.wait()  # all three at the same moment, as two runs that finish together
        try:
            for i in range(2):
                run_figure(cols, ref, f"thread {k} figure {i}", tmp_path / f"{k}-{i}.png", {})
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=draw, args=(k,)) for k in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(
        f"{k}-{i}.png" for k in range(3) for i in range(2)
    )


def test_a_run_that_raises_is_an_error_result_and_the_others_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scn = load_scenario("ci-vcan-short.toml")
    items = [(scn.model_copy(update={"name": f"s{i}"}), tmp_path / f"s{i}", None) for i in range(3)]

    def fake(s: Any, out: Path, bus: Any, progress: bool, plots: bool) -> bench_run.RunResult:
        if s.name == "s1":
            raise RuntimeError("figure backend exploded")
        return bench_run.RunResult(s.name, out, bench_run.EXIT_PASS, True)

    monkeypatch.setattr(bench_run, "run_scenario", fake)
    results = bench_run.run_many(items, jobs=2)  # type: ignore[arg-type]
    assert [r.name for r in results] == ["s0", "s1", "s2"]
    assert [r.passed for r in results] == [True, False, True]
    assert results[1].rc == bench_run.EXIT_INFRA
    assert results[1].failures == ["bench error: RuntimeError: figure backend exploded"]
