"""Verdicts that explain themselves, on the console and in metrics.json: PASS, FAIL, FAULT <flags>,
REFUSED <reason>, ERROR <reason>, with the peak roll; a refused or faulted run's metrics labelled and not
judged as a move; `--inprocess` writing into `--out`; metrics.json's counts named for what they count.

Each situation of the issue has its case here: a fault's reason (only in controller.log before, nowhere
with --inprocess), a refused move (judged as a "1217 mm error", journalled as an "enable refused"), a
refused enable, the hidden peak roll of a sideways move, and frames_logged counting plant steps.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from plant_emulator.truth import load_truth

REPO = Path(__file__).resolve().parents[2]
LIMITED = '[enable]\nat = 0.5\nsensing = "LIMITED"\n'
SCENARIOS = {
    # encoder values frozen mid-move (frames still valid): TRACKING_ERROR, which this scenario does not expect
    "stuck": ('name = "stuck"\nduration = 2.0\n' + LIMITED + '[move]\nid = 4\nat = 0.6\n[controller]\n'
              'moves = [{ id = 4, name = "short", target = [1.0, 0.0, 0.3], duration = 0.6 }]\n'
              '[[faults]]\nkind = "stuck"\ntarget = "encoders"\nstart = 0.7\nduration = 0.3\n'),
    # the goal as a bus move: more shoulder torque than the valve has (run with --no-check)
    "quick": ('name = "quick"\nduration = 2.0\n[enable]\nat = 0.2\n[plant.initial]\nee_from_shoulder = [1.6, 0.0, -0.2]\n'
              '[move]\nid = 5\nat = 0.4\n[controller]\n'
              'moves = [{ id = 5, name = "quick", target = [0.9, 0.0, 0.3], duration = 0.5 }]\n'),
    # enabled before the Kalman filter has fused 0.3 s of both sensors: the enable is refused
    "early": 'name = "early"\nduration = 2.6\n[enable]\nat = 0.05\nsensing = "LIMITED"\n[move]\nid = 1\nat = 0.2\n',
    # a sideways move rolls the vehicle (its soft sideways suspension)
    "sideways": ('name = "sideways"\nduration = 4.0\n[move]\nid = 6\nat = 1.0\n[controller]\n'
                 'moves = [{ id = 6, name = "side", target = [0.3, 1.2, 0.2], duration = 1.5 }]\n'),
}  # fmt: skip


def _bench(
    tmp_path: Path, name: str, *extra: str
) -> tuple[subprocess.CompletedProcess[str], Path, dict[str, Any]]:
    f = tmp_path / f"{name}.toml"
    f.write_text(SCENARIOS[name])
    out = tmp_path / f"out-{name}"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "bench", "run", str(f), "--out", str(out), "--quiet", *extra],
                       capture_output=True, text=True, timeout=900, cwd=REPO)  # fmt: skip
    assert (out / "metrics.json").exists(), p.stdout + p.stderr
    return p, out, json.loads((out / "metrics.json").read_text())


def _verdict_line(p: subprocess.CompletedProcess[str], name: str) -> str:
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith(f"{name}: ")), None)
    assert line is not None, p.stdout + p.stderr
    return line


# -- in process: fast, and it used to hide every reason -------------------------------------------------------
def test_inprocess_fault_names_its_flags_and_writes_into_out(tmp_path: Path) -> None:
    p, out, doc = _bench(tmp_path, "stuck", "--inprocess", "--no-plots")
    assert p.returncode == 1
    assert re.search(r"^stuck: FAULT TRACKING_ERROR at t=0\.\d{3} s", _verdict_line(p, "stuck"))
    assert "not judged (a faulted run" in p.stdout and "max error" in p.stdout
    assert doc["verdict"] == "FAULT" and doc["reason"].startswith("TRACKING_ERROR at t=")
    assert not doc["metrics_judged"] and doc["metrics"]["max_error_mm"] > 100.0  # kept, labelled
    assert doc["failures"] == [f"FAULT {doc['reason']}"]  # no "max error ... >= 20 mm" made of it
    for f in ("metrics.json", "truth.npz", "controller.npz", "plant.toml", "controller.toml"):
        assert (out / f).stat().st_size > 0, f


def test_inprocess_refused_move_is_refused_with_the_controllers_reason_not_a_1_m_error(
    tmp_path: Path,
) -> None:
    p, _, doc = _bench(tmp_path, "quick", "--inprocess", "--no-plots", "--no-check")
    line = _verdict_line(p, "quick")
    assert line.startswith(
        "quick: REFUSED move 5 (quick) refused: the line [1.6, 0, -0.2] -> [0.9, 0, 0.3]"
    ), line
    assert "j2 (shoulder) needs" in line
    assert "max error" not in p.stdout  # a refused run moved nothing: no error of a move is printed
    assert (
        doc["verdict"] == "REFUSED"
        and not doc["metrics_judged"]
        and doc["failures"] == [f"REFUSED {doc['reason']}"]
    )
    # without --no-check the same file never starts: exit 2 (tests/bench/test_preflight.py)


def test_inprocess_refused_enable_says_why(tmp_path: Path) -> None:
    p, _, doc = _bench(tmp_path, "early", "--inprocess", "--no-plots")
    assert _verdict_line(p, "early").startswith("early: REFUSED enable refused: estimator not converged yet")
    assert p.returncode == 1 and doc["verdict"] == "REFUSED"


def test_the_console_line_carries_the_peak_roll_of_a_sideways_move(tmp_path: Path) -> None:
    p, out, doc = _bench(tmp_path, "sideways", "--inprocess", "--no-plots")
    assert (
        p.returncode == 0
        and _verdict_line(p, "sideways") == f"sideways: PASS  (in process, results in {out})"
    )
    m = re.search(r"pitch ([\d.]+) mrad, roll ([\d.]+) mrad", p.stdout)
    assert m, p.stdout
    cols, _ = load_truth(out / "truth.npz")  # independent of the metrics code: the plant's own attitude
    roll = 1e3 * float(np.max(np.abs(cols["rpy"][:, 0])))
    assert roll > 30.0  # tens of mrad: the 10 Hz sideways suspension under a 1.2 m sideways reach
    assert float(m.group(2)) == pytest.approx(roll, abs=0.006)
    assert doc["metrics"]["peak_roll_mrad"] == pytest.approx(roll)


# -- two processes: the same classes, the reasons from the daemon's own record ----------------------------
@pytest.mark.slow
def test_two_process_fault_and_frame_counts(tmp_path: Path) -> None:
    p, out, doc = _bench(tmp_path, "stuck", "--no-plots")
    line = _verdict_line(p, "stuck")
    assert re.search(
        r"^stuck: FAULT TRACKING_ERROR at t=0\.\d{3} s  \(results in .*, bus udp_multicast:", line
    ), line
    assert p.returncode == 1 and doc["verdict"] == "FAULT"
    info = doc["info"]
    with can.BLFReader(str(out / "can.blf")) as log:
        frames = sum(1 for _ in log)
    assert info["frames_logged"] == frames  # every frame of the log, not the plant's steps
    # a step: encoders, BENCH_SYNC and the command, plus the 100 Hz and 50 Hz frames (no truth frames: Kalman)
    assert info["plant_steps"] == 2000 and frames > 3 * info["plant_steps"]
    for key in ("controller_rejected_frames", "plant_rejected_frames", "lockstep_timeout_steps", "plant_overrun_steps",
                "controller_cycles", "plant_frames_sent", "bus"):  # fmt: skip
        assert key in info, key
    assert info["bus"] in line


@pytest.mark.slow
def test_two_process_refused_move_is_journalled_as_a_move_refusal(tmp_path: Path) -> None:
    p, out, doc = _bench(tmp_path, "quick", "--no-plots", "--no-check")
    line = _verdict_line(p, "quick")
    assert line.startswith("quick: REFUSED move 5 (quick) refused: the line [1.6, 0, -0.2]"), line
    assert doc["verdict"] == "REFUSED" and not doc["metrics_judged"]
    journal = (out / "controller.log").read_text()
    assert "move 5 (quick) refused: the line" in journal and "enable refused" not in journal
