"""`hil bench sweep`: the sweep file checked before any sample runs, samples a function of (seed, index),
the same table from the in-process loop, the process pool and a Dask cluster, resumable, every failure a row."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from hil.bench.sweep import load_sweep
from hil.bench.sweep_report import wilson
from hil.bench.sweep_run import crashed, run_local, run_sample, tasks
from hil.cli import main

# a short sweep: the paper's Kalman case over 4 s (the move at 1.5 s for 2 s, 0.5 s to settle)
SWEEP = """
[sweep]
name = "t"
scenario = "6-jt-limited-kalman.toml"
samples = 4
seed = 3
map = ["mass_scale", "payload_kg"]

[base]
duration = 4.0
controller.model.payload_mass = 0.0

[[param]]
name = "mass_scale"
fields = ["controller.model.link_mass_scale.upper_arm", "controller.model.link_mass_scale.forearm"]
dist = "uniform"
low = 0.85
high = 1.15

[[param]]
name = "payload_kg"
fields = ["plant.model.payload_mass"]
dist = "grid"
values = [0.0, 25.0]

[[param]]
name = "noise_seed"
fields = ["plant.sensors.seed"]
dist = "integers"
low = 1
high = 1000
"""

BAD = {
    "unknown-field": (SWEEP.replace("plant.model.payload_mass", "plant.model.payload_mas"), "payload_mas"),
    "empty-range": (SWEEP.replace("high = 1.15", "high = 0.85"), "empty range"),
    "bad-distribution": (SWEEP.replace('dist = "uniform"', 'dist = "poisson"'), "poisson"),
    "unknown-key": (SWEEP.replace("seed = 3", "sed = 3"), "sed"),
    "value-the-scenario-refuses": (SWEEP.replace("values = [0.0, 25.0]", "values = [0.0, -1.0]"), "payload_mass"),
    "index-past-the-end": (SWEEP.replace('"plant.sensors.seed"', '"controller.moves[5].duration"'), "moves[5]"),
}  # fmt: skip


def _write(tmp: Path, text: str = SWEEP) -> Path:
    f = tmp / "t.toml"
    f.write_text(text)
    return f


def _table(out: Path) -> list[dict[str, Any]]:
    t = pq.read_table(out / "samples.parquet").to_pylist()
    for r in t:
        r.pop("wall_s"), r.pop("cpu_s")
    return t


def _same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert [r["index"] for r in a] == [r["index"] for r in b]
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra:
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and np.isnan(va):
                assert isinstance(vb, float) and np.isnan(vb), (k, ra, rb)
            else:
                assert va == vb, (k, ra, rb)


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_sweep_file_is_one_line_and_exit_2_before_any_sample(case: str, tmp_path: Path) -> None:
    text, must_name = BAD[case]
    f = _write(tmp_path, text)
    p = subprocess.run([sys.executable, "-m", "hil.cli", "bench", "sweep", str(f), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert must_name in lines[0] and str(f) in lines[0]
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists()  # nothing ran


def test_a_sample_is_a_function_of_seed_and_index_alone(tmp_path: Path) -> None:
    f = _write(tmp_path)
    few, many = load_sweep(f, samples=2), load_sweep(f, samples=50)
    assert (few.samples, many.samples) == (2, 50)
    assert [few.sample(i) for i in range(2)] == [many.sample(i) for i in range(2)]
    # the grid is walked sample by sample; the random draws differ from sample to sample
    assert [many.sample(i).values["payload_kg"] for i in range(4)] == [0.0, 25.0, 0.0, 25.0]
    scales = [many.sample(i).values["mass_scale"] for i in range(50)]
    assert len(set(scales)) == 50 and min(scales) >= 0.85 and max(scales) <= 1.15
    scn = many.scenario(many.sample(1))
    assert scn.plant.model.payload_mass == 25.0 and scn.controller.model.payload_mass == 0.0
    assert scn.controller.model.link_mass_scale == {"upper_arm": scales[1], "forearm": scales[1]}
    assert scn.duration == 4.0 and not scn.security and scn.name == "t-0001"


def test_the_shipped_sweeps_load() -> None:
    me = load_sweep("model-errors.toml")
    assert me.samples == 200 and me.axes == ("mass_scale", "payload_kg")
    scn = me.scenario(me.sample(0))
    assert set(scn.controller.model.link_mass_scale) == {
        "vehicle",
        "turret",
        "upper_arm",
        "forearm",
        "payload",
    }
    assert scn.enable.sensing == "LIMITED" and scn.controller.model.payload_mass == 0.0
    sf = load_sweep("sensor-faults.toml")
    s = sf.scenario(sf.sample(0))
    assert (
        s.faults[0].target == "ultrasonic" and s.faults[0].duration == sf.sample(0).values["usnd_dropout_s"]
    )


def test_wilson_interval_matches_the_closed_form() -> None:
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    lo, hi = wilson(77, 200)
    assert lo < 77 / 200 < hi and hi - lo < 0.14


@pytest.mark.slow
def test_local_pool_resume_and_outputs(tmp_path: Path) -> None:
    """3 samples in this process, resumed to 4: the same table as 4 samples on a pool of two processes."""
    f = _write(tmp_path)
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        main(["bench", "sweep", str(f), "--samples", "3", "--workers", "1", "--out", str(a), "--quiet"]) == 0
    )
    with pytest.raises(SystemExit) as exc:  # the rows are there: another run without --resume is refused
        main(["bench", "sweep", str(f), "--out", str(a), "--quiet"])
    assert exc.value.code == 2
    assert main(["bench", "sweep", str(f), "--resume", "--workers", "1", "--out", str(a), "--quiet"]) == 0
    assert "1 samples run here" in (a / "summary.md").read_text()  # only the missing one ran
    assert main(["bench", "sweep", str(f), "--workers", "2", "--out", str(b), "--quiet", "--no-plots"]) == 0
    ta = _table(a)
    _same(ta, _table(b))
    assert pacsv.read_csv(a / "samples.csv").num_rows == 4
    assert {r["verdict"] for r in ta} <= {"PASS", "FAIL", "FAULT", "REFUSED"}
    for r in ta:
        assert r["judged"] == (r["verdict"] in ("PASS", "FAIL"))
        # the estimate of the pitch (Kalman filter) against the truth: tracked to a fraction of the peak pitch
        if r["judged"]:
            assert 0.0 < r["pitch_est_error_mrad"] < 0.2 * r["peak_pitch_mrad"]
    k = sum(r["verdict"] == "PASS" for r in ta)
    summary = (a / "summary.md").read_text()
    lo, hi = wilson(k, 4)
    assert f"{k} / 4 pass" in summary and f"{100 * lo:.1f} – {100 * hi:.1f} %" in summary
    assert f"hil bench sweep {f} --only " in summary
    assert (a / "histograms.png").stat().st_size > 0 and (a / "map.png").stat().st_size > 0
    worst = sorted((a / "scenarios").glob("t-*.toml"))
    assert len(worst) == 4


@pytest.mark.slow
def test_dask_cluster_gives_the_local_table(tmp_path: Path) -> None:
    """The same samples on a distributed.LocalCluster on loopback (tcp) as in this process."""
    from distributed import LocalCluster

    f = _write(tmp_path)
    local, dask = tmp_path / "local", tmp_path / "dask"
    args = ["bench", "sweep", str(f), "--samples", "3", "--quiet", "--no-plots"]
    assert main([*args, "--workers", "1", "--out", str(local)]) == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster:  # fmt: skip
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main([*args, "--engine", "dask", "--scheduler", address, "--out", str(dask)]) == 0
    _same(_table(local), _table(dask))
    assert "dask at tcp://127.0.0.1:" in (dask / "summary.md").read_text()


def test_a_sample_that_cannot_run_is_a_row_with_its_reason(tmp_path: Path) -> None:
    sw = load_sweep(_write(tmp_path), samples=1)
    ((i, data), _), = tasks(sw, [0])  # fmt: skip
    data["plant"]["initial"]["ee_from_shoulder"] = [9.0, 0.0, 0.0]  # beyond reach: the plant cannot start
    r = run_sample(i, data)
    assert r["verdict"] == "ERROR" and r["reason"] and np.isnan(r["max_error_mm"])
    bad = run_sample(7, {"name": "x", "duration": -1.0})
    assert bad["verdict"] == "ERROR" and "duration" in bad["reason"] and bad["index"] == 7


def _dies_on_one(index: int, data: dict[str, Any]) -> dict[str, Any]:
    """A sample function whose process dies for sample 1 (a crash in compiled code)."""
    if index == 1:
        os._exit(3)
    return crashed(index, "fine") | {"verdict": "PASS", "reason": ""}


def test_a_dead_worker_is_a_row_not_a_crashed_sweep() -> None:
    rows: list[dict[str, Any]] = []
    run_local([(i, {}) for i in range(4)], 2, rows.append, fn=_dies_on_one)
    by = {r["index"]: r for r in rows}
    assert sorted(by) == [0, 1, 2, 3] and len(rows) == 4
    assert by[1]["verdict"] == "ERROR" and "process died" in by[1]["reason"]
    assert all(by[i]["verdict"] == "PASS" for i in (0, 2, 3))


def test_only_reruns_one_sample_and_writes_its_scenario(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hil.bench.cli import load_scenario

    f = _write(tmp_path)
    rc = main(["bench", "sweep", str(f), "--only", "2", "--out", str(tmp_path / "o")])
    text = capsys.readouterr().out
    assert text.startswith("t sample 2: ") and rc == (0 if "PASS" in text.splitlines()[0] else 1)
    sw = load_sweep(f)
    assert load_scenario(tmp_path / "o" / "scenarios" / "t-0002.toml") == sw.scenario(sw.sample(2))


def test_the_readme_and_docs_sweep_commands_name_shipped_sweeps() -> None:
    root = Path(__file__).resolve().parents[2]
    text = (root / "README.md").read_text() + (root / "docs" / "sweeps.md").read_text()
    named = {n for n in re.findall(r"hil bench sweep (\S+\.toml)", text) if not n.startswith("my-")}
    assert named == {"model-errors.toml", "sensor-faults.toml"}
    for n in named:
        load_sweep(n)


@pytest.mark.slow
def test_a_sample_on_the_two_process_bench_gives_the_sweeps_row(tmp_path: Path) -> None:
    """The scenario a sweep emits for a sample, run by `hil bench run` (plant and controller as two processes
    in lockstep over udp_multicast): the metrics of the sweep's row, bit for bit."""
    f = _write(tmp_path)
    sw = load_sweep(f)
    ((i, data), _), = tasks(sw, [1])  # fmt: skip
    row = run_sample(i, data)
    from hil.bench.sweep_report import emit_scenarios

    (scn,) = emit_scenarios(sw, [1], tmp_path)
    assert "bus" not in tomllib.loads(scn.read_text())  # the bench takes a bus of its own
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "bench", "run", str(scn), "--out", str(out), "--quiet",
                        "--no-plots"], capture_output=True, text=True, timeout=600)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["verdict"] == row["verdict"], p.stdout + p.stderr
    for k, v in m["metrics"].items():
        if k in (
            "valve_chatter_hz",
            "valve_hf_rms_pct",
        ):  # per valve: the sweep's column is the worst valve's
            worst = row[k.replace("_hz", "_max_hz").replace("_pct", "_max_pct")]
            assert math.isnan(worst) if v is None else worst == max(v), k  # None: no hold after the move
            continue
        assert row[k] == v, k


def test_grids_form_their_product_and_choices_mix_types(tmp_path: Path) -> None:
    import itertools

    from hil.bench.sweep_report import _column

    text = SWEEP.replace(
        'dist = "uniform"\nlow = 0.85\nhigh = 1.15', 'dist = "grid"\nlow = 0.9\nhigh = 1.1\nn = 3'
    )
    text += '\n[[param]]\nname = "profile"\nfields = ["controller.moves[0].profile"]\ndist = "choice"\n'
    text += 'values = ["one_minus_cos", "half_sine"]\n'
    sw = load_sweep(_write(tmp_path, text))
    grid = [(s.values["mass_scale"], s.values["payload_kg"]) for s in map(sw.sample, range(12))]
    assert grid == list(itertools.product([0.9, 1.0, 1.1], [0.0, 25.0])) * 2
    assert {sw.scenario(sw.sample(i)).controller.moves[0].profile for i in range(12)} == {
        "one_minus_cos",
        "half_sine",
    }
    only_grids = text.split('[[param]]\nname = "noise_seed"')[0].replace("samples = 4\n", "")
    assert load_sweep(_write(tmp_path, only_grids)).samples == 6  # no count: one sample per grid point
    assert _column(["a", 1.0]).to_pylist() == ["a", "1.0"]


@pytest.mark.parametrize(
    ("extra", "must_name"),
    [(["--engine", "dask"], "--scheduler"), (["--scheduler", "tcp://127.0.0.1:9"], "--engine dask"),
     (["--resume"], "--out"), (["--samples", "0"], "--samples")],
)  # fmt: skip
def test_bad_arguments_are_one_line_and_exit_2(
    extra: list[str], must_name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "sweep", str(_write(tmp_path)), *extra])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert exc.value.code == 2 and len(err) == 1 and must_name in err[0]


def test_a_samples_row_ranks_its_worst_valves_chatter() -> None:
    """A model-error sample holds after its move: the row carries the worst valve's RMS above 20 Hz and its
    reversals, the maxima of the run's per-valve figures, and within what the paper cases hold to
    (tests/bench/test_paper_outcome.py: yaw below 1.5 % and 30 reversals/s at the 10 Hz observer)."""
    from hil.bench.sweep import sweep_dir

    sw = load_sweep(sweep_dir() / "model-errors.toml", samples=1)
    ((i, data), _), = tasks(sw, [0])  # fmt: skip
    row = run_sample(i, data)
    assert row["verdict"] == "PASS", row
    assert 0.0 < row["valve_hf_rms_max_pct"] < 1.5 and 0.0 <= row["valve_chatter_max_hz"] < 30.0, row
