"""The console's parts without a bus: what `move TARGET` resolves to (OPERATOR_CMD carries only MOVE_ID,
so everything else is refused with what is configured), the panel as OPERATOR_CMD signals, a decoded
CTRL_STATUS, and the one-shot commands without a console (exit 2, one line)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.codec import Codec, Frame
from hil.config.controller import ControllerConfig, MoveConfig
from hil.operator.panel import Panel, Status, resolve_move

CFG = ControllerConfig()


@pytest.mark.parametrize("target", [["1"], ["paper"], ["1.6", "0", "-0.2"], ["1.6,0,-0.2"]])
def test_a_move_is_named_by_id_name_or_its_target(target: list[str]) -> None:
    m = resolve_move(CFG, target, None)
    assert isinstance(m, MoveConfig) and m.id == 1


def test_a_duration_must_be_the_configured_one_and_a_free_target_goes_through_zenoh() -> None:
    assert isinstance(resolve_move(CFG, ["paper"], 2.0), MoveConfig)
    why = resolve_move(CFG, ["paper"], 0.5)
    assert isinstance(why, str) and "takes 2 s" in why and "not 0.5 s" in why
    why = resolve_move(CFG, ["0.9", "0", "0.3"], 0.5)
    assert isinstance(why, str) and "no configured move goes to [0.9, 0.0, 0.3]" in why
    assert "hil telemetry goal --target 0.9 0 0.3 --duration 0.5" in why and "1:paper" in why
    why = resolve_move(CFG, ["nine"], None)
    assert isinstance(why, str) and "no configured move 'nine'" in why
    why = resolve_move(CFG, ["1", "2"], None)
    assert isinstance(why, str) and "expected a move id, a name or three numbers" in why


def test_the_panel_is_a_valid_operator_frame_and_a_status_decodes_by_name() -> None:
    p = Panel(enable=True, law="JOINT_PD", sensing="FIXED_BASE", move_id=3)
    tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)
    f = rx.decode(tx.encode("OPERATOR_CMD", p.frame()))
    assert isinstance(f, Frame)
    assert (f.values["ENABLE"], f.values["LAW"], f.values["SENSING"], f.values["MOVE_ID"]) == (1, 0, 3, 3)
    s = Status.of({"STATE": 3, "LAW": 1, "SENSING": 1, "MOVE_ID": 2, "MOVE_ACTIVE": 0, "ESTIMATOR": 2,
                   "FAULTS": (1 << 9) | (1 << 3), "REJECTED": 7, "OVERRUNS": 0}, 1.0, 5)  # fmt: skip
    assert (s.state, s.law, s.sensing, s.estimator) == ("FAULT", "JT", "LIMITED", "DEGRADED")
    assert s.faults == ("OPER_TIMEOUT", "TRACKING_ERROR")


def test_a_command_without_a_console_is_one_line_and_exit_2(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "hil.cli", "operator", "enable", "--socket", str(tmp_path / "none.sock")],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no operator console on" in lines[0] and "hil operator console" in lines[0]
