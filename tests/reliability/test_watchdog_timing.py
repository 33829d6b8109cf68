"""The valve watchdog after a real controller process dies, in real time (benchmarks/watchdog.py with a
few trials). The requirement is 20 ms; a loaded CI host runs the emulator late, so the test's bound is
looser (the benchmark reports the real percentiles)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LOOSE_MEDIAN_MS = 500.0  # the requirement is 20 ms (benchmarks/watchdog.py measures it); a loaded CI host
LOOSE_MAX_MS = 2000.0  # runs the emulator late and sometimes not at all for a few hundred ms


@pytest.mark.slow
def test_valves_neutral_soon_after_sigkill_of_the_realtime_controller(tmp_path: Path, udp_spec: str) -> None:
    out = tmp_path / "watchdog.json"
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "watchdog.py"), "--trials", "3",
                        "--bus", udp_spec, "--out", str(out)],
                       capture_output=True, text=True, timeout=900, cwd=REPO)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(out.read_text())
    assert d["trials"] + d["skipped"] == 3 and d["measured"] >= 2, (
        d["skipped_detail"],
        d,
    )  # void trials: not driven
    assert d["from_kill_ms"]["p50"] <= LOOSE_MEDIAN_MS
    assert d["from_kill_ms"]["max"] <= LOOSE_MAX_MS
    assert d["from_kill_ms"]["min"] >= 0.0  # never neutral before the kill: the controller drove them
