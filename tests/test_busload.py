"""Worst-case bus load with bit stuffing (Davis et al. 2007) against hand calculations."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database

from hil.busload import DEPLOYABLE_LIMIT, frame_bits_worst_case, schedule, totals

DBC = Path(__file__).resolve().parents[1] / "dbc" / "mobile_manipulator.dbc"

# 47 + 8n + floor((34 + 8n - 1) / 4), worked out by hand for n = 0..8 data bytes:
# n=0: 47 + 0 + 8 = 55     n=3: 47 + 24 + 14 = 85    n=6: 47 + 48 + 20 = 115
# n=1: 47 + 8 + 10 = 65    n=4: 47 + 32 + 16 = 95    n=7: 47 + 56 + 22 = 125
# n=2: 47 + 16 + 12 = 75   n=5: 47 + 40 + 18 = 105   n=8: 47 + 64 + 24 = 135
HAND_BITS = [55, 65, 75, 85, 95, 105, 115, 125, 135]
PRINTED = 0.5e-4 * 1.001  # the table prints percent to two decimals: half its last digit


def test_eight_byte_frame_is_135_bits() -> None:
    assert frame_bits_worst_case(8) == 135


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_table(n: int) -> None:
    assert frame_bits_worst_case(n) == HAND_BITS[n]


def _hand_loads(loop_hz: float = 1000.0) -> tuple[float, float, dict[str, float]]:
    """(deployable, with bench, per message) summed straight from the DBC through plain cantools."""
    db = cantools.database.load_file(str(DBC))
    assert isinstance(db, Database) and db.dbc is not None
    per: dict[str, float] = {}
    deploy = bench = 0.0
    for m in db.messages:
        attrs = m.dbc.attributes if m.dbc is not None else {}
        is_bench = "BenchOnly" in attrs and attrs["BenchOnly"].value in (1, "Yes")
        assert m.cycle_time is not None
        period = 1.0 / loop_hz if m.cycle_time == 1 else m.cycle_time / 1000.0
        load = HAND_BITS[m.length] / (1e6 * period)
        per[m.name] = load
        if is_bench:
            bench += load
        else:
            deploy += load
    return deploy, deploy + bench, per


def test_deployable_total_equals_hand_sum() -> None:
    deploy, total, per = _hand_loads()
    rows = schedule()
    got_deploy, got_total = totals(rows)
    assert got_deploy == pytest.approx(deploy, rel=1e-12)
    assert got_total == pytest.approx(total, rel=1e-12)
    assert {r.name: r.load for r in rows} == pytest.approx(per, rel=1e-12)
    # and the sum for this DBC, by hand: 2x VALVE_CMD/JOINT_ENCODERS at 1 kHz = 2 x 13.5 %, ESTOP 75/20000,
    # INCLINOMETER 125/10000, ULTRASONIC 95/20000, PLANT_STATUS 95/10000, OPERATOR_CMD 135/20000,
    # CTRL_STATUS 135/10000 -> 27 + 0.375 + 1.25 + 0.475 + 0.95 + 0.675 + 1.35 = 32.075 %
    assert deploy == pytest.approx(0.32075, abs=1e-9)


def test_deployable_load_within_budget() -> None:
    assert DEPLOYABLE_LIMIT == 0.5
    deploy, _ = totals(schedule())
    assert deploy <= 0.5


def test_loop_rate_scales_the_1ms_messages() -> None:
    deploy, _, _ = _hand_loads(loop_hz=500.0)
    assert totals(schedule(loop_hz=500.0))[0] == pytest.approx(deploy, rel=1e-12)
    assert deploy == pytest.approx(0.32075 - 0.135, abs=1e-9)  # the two 1 kHz frames at half the rate


def _percent(line: str) -> float:
    m = re.search(r"(\d+\.\d+)%", line)
    assert m, line
    return float(m.group(1)) / 100


def test_busload_command_prints_the_table() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "hil.cli", "busload"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    deploy, total, per = _hand_loads()
    lines = r.stdout.splitlines()
    assert "1 Mbit/s" in lines[0]
    for name, load in per.items():
        row = [ln for ln in lines if ln.split() and ln.split()[0] == name]
        assert len(row) == 1, f"no row for {name}"
        assert _percent(row[0]) == pytest.approx(load, abs=PRINTED)
        assert ("bench-only" in row[0]) == name.startswith("BENCH_")
    dep_line = next(ln for ln in lines if ln.startswith("deployable total"))
    assert _percent(dep_line) == pytest.approx(deploy, abs=PRINTED)
    assert "ok" in dep_line
    bench_line = next(ln for ln in lines if ln.startswith("with bench-only frames"))
    assert _percent(bench_line) == pytest.approx(total, abs=PRINTED)


def test_busload_command_fails_over_budget(tmp_path: Path) -> None:
    """The command's exit status reflects the budget: a 2 kHz loop would be over 50 %."""
    r = subprocess.run(
        [sys.executable, "-m", "hil.cli", "busload", "--loop-hz", "2000"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    deploy, _, _ = _hand_loads(loop_hz=2000.0)
    assert deploy > 0.5
    assert r.returncode == 1
    assert "OVER BUDGET" in r.stdout
