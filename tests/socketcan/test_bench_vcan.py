"""One closed-loop bench scenario on a real kernel CAN interface (vcan0): plant and controller as two
processes, lockstep, JT with ideal sensing, judged against the paper's spec from the plant's ground truth.

In CI this runs in the emulated QEMU guest (15-25x slower than the host): lockstep makes the outcome
independent of that speed, so the assertions are the physical ones, with generous process timeouts only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.socketcan


@pytest.mark.timeout(1800)  # the emulated guest: ~2 min of imports and a 1.6 s run at 15-25x slower
def test_jt_closed_loop_on_vcan0_meets_the_spec(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = os.environ | {"MPLCONFIGDIR": str(tmp_path / "mpl")}
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bench", "run", "ci-vcan-short.toml", "--bus", "socketcan:vcan0",
         "--out", str(out), "--quiet", "--no-plots"],
        capture_output=True, text=True, timeout=1500, env=env,
    )  # fmt: skip
    doc = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else None
    assert doc is not None, f"no metrics; stdout:\n{p.stdout}\nstderr:\n{p.stderr[-3000:]}"
    assert p.returncode == 0, (doc["failures"], p.stdout)
    m = doc["metrics"]
    assert m["max_error_mm"] < 20.0
    assert m["steady_state_mm"] < 10.0
    assert m["settling_s"] < 0.4
    assert doc["info"]["lockstep_timeout_steps"] == 0
    assert doc["info"]["controller_rejected_frames"] == 0
    assert (out / "can.blf").stat().st_size > 0
