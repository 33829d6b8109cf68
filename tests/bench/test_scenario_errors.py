"""A broken scenario fails before anything starts: one clear line on stderr naming the key, exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

CASES = {
    "wrong-key": ('name = "x"\nduraton = 3.0\n', "duraton"),
    "impossible-value": ('name = "x"\nduration = -1.0\n', "duration"),
    "nested-wrong-key": ('name = "x"\n[controller.jt]\nkpp = 3\n', "kpp"),
    "unknown-move": ('name = "x"\n[move]\nid = 9\n', "move"),
    "bad-law": ('name = "x"\n[enable]\nlaw = "LQR"\n', "law"),
    "not-toml": ('name = "x\n', "x.toml"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scenario_is_one_line_and_exit_2(case: str, tmp_path: Path) -> None:
    text, must_name = CASES[case]
    f = tmp_path / "x.toml"
    f.write_text(text)
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bench", "run", str(f), "--out", str(tmp_path / "out"), "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert must_name in lines[0]
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists()  # nothing was started


def test_missing_scenario_file_is_exit_2(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bench", "run", str(tmp_path / "nope.toml"), "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2
    assert len([ln for ln in p.stderr.splitlines() if ln.strip()]) == 1
