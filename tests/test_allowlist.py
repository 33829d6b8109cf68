"""The TX allowlist at start-up: each daemon checks what it will send against the DBC's senders, and a node
that would send another node's message stops before opening the bus, with one line and exit status 2."""

from __future__ import annotations

import pytest

from hil.codec_setup import check_sends
from hil.config.base import ConfigError
from hil.contract import default_contract


def test_the_shipped_programs_send_only_their_own_messages() -> None:
    from controller.engine import NODE, SENDS
    from plant_emulator.engine import PLANT_NODES
    from plant_emulator.engine import SENDS as PLANT_SENDS

    c = default_contract()
    check_sends(c, (NODE,), SENDS, "hil-controller")
    check_sends(c, PLANT_NODES, PLANT_SENDS, "hil-plant")
    check_sends(c, ("OPER",), ("ESTOP", "OPERATOR_CMD"), "hil operator console")


@pytest.mark.parametrize(("nodes", "names", "line"), [
    (("CTRL",), ("VALVE_CMD", "JOINT_ENCODERS"), "x: CTRL may not send JOINT_ENCODERS (DBC sender: ENC)"),
    (("NOPE",), ("VALVE_CMD",), "x: node 'NOPE' is not in the DBC"),
    (("CTRL",), ("NO_SUCH",), "x: message 'NO_SUCH' is not in the DBC"),
])  # fmt: skip
def test_a_misconfigured_node_is_one_config_error(nodes: tuple[str, ...], names: tuple[str, ...],
                                                  line: str) -> None:  # fmt: skip
    with pytest.raises(ConfigError) as exc:
        check_sends(default_contract(), nodes, names, "x")
    assert str(exc.value).startswith(line) and "\n" not in str(exc.value)


def test_the_controller_daemon_exits_2_with_one_line(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    import controller.engine
    from controller.daemon import main

    monkeypatch.setattr(controller.engine, "SENDS", ("VALVE_CMD", "CTRL_STATUS", "JOINT_ENCODERS"))
    with pytest.raises(SystemExit) as exc:
        main(["--check"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "config error: hil-controller: CTRL may not send JOINT_ENCODERS (DBC sender: ENC)"
