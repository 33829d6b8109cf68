"""`hil operator` end to end: the real hil-plant and hil-controller processes with the shipped standalone
configurations (config/standalone/, the README's recipe) on a udp_multicast bus of this test alone, the
operator console as the bus's OPER node with the run's key (SecOC on OPERATOR_CMD), and its one-shot
commands. The arm must really move: the encoders put the end-effector at the paper move's target.

Every hand-over waits on a line or a reply with a deadline; the console's commands themselves wait on the
controller's CTRL_STATUS. The lockstep clock makes the run the same on a loaded host.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.bench.busaddr import own_udp_bus
from hil.bench.tomlio import write_config
from hil.config.controller import ControllerConfig
from hil.secoc import generate_keys

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]  # three processes in lockstep on a loaded host
REPO = Path(__file__).resolve().parents[2]
STANDALONE = REPO / "config" / "standalone"


class Child:
    """A child process with merged output drained on a thread; `wait_for` a line with a deadline."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.p = subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, cwd=cwd)  # fmt: skip
        self.lines: list[str] = []
        self.cv = threading.Condition()
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            with self.cv:
                self.lines.append(line.rstrip("\n"))
                self.cv.notify_all()
        with self.cv:
            self.lines.append("<EOF>")
            self.cv.notify_all()

    def wait_for(self, text: str, timeout: float, start: int = 0) -> int:
        """Index of the first line from `start` on containing `text`."""
        with self.cv:
            ok = self.cv.wait_for(
                lambda: any(text in x for x in self.lines[start:]) or "<EOF>" in self.lines, timeout
            )
            hits = [i for i, x in enumerate(self.lines) if i >= start and text in x]
            assert ok and hits, f"no line with {text!r} within {timeout} s:\n" + "\n".join(self.lines[-30:])
            return hits[0]

    def text(self) -> str:
        with self.cv:
            return "\n".join(self.lines)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """Plant, controller and console up on a bus of their own, the console having seen the controller READY."""
    bus = own_udp_bus()
    generate_keys(tmp_path / "run" / "keys.toml", ["VALVE_CMD", "OPERATOR_CMD"])
    # the shipped standalone controller, telemetry off (its Zenoh port is the machine's, not this test's)
    data = tomllib.loads((STANDALONE / "controller.toml").read_text())
    data["telemetry"]["enabled"] = False
    ctrl_toml = write_config(ControllerConfig.model_validate(data), tmp_path / "controller.toml")
    sock, truth = tmp_path / "op.sock", tmp_path / "truth.npz"
    plant = Child(["-m", "plant_emulator.process", "run", "--config", str(STANDALONE / "plant.toml"), "--bus", bus,
                   "--truth", str(truth)], tmp_path)  # fmt: skip
    ctrl = Child(["-m", "controller.daemon", "--config", str(ctrl_toml), "--bus", bus], tmp_path)
    console = Child(["-m", "hil.cli", "operator", "console", "--config", str(ctrl_toml), "--bus", bus,
                     "--socket", str(sock)], tmp_path)  # fmt: skip
    children = (console, plant, ctrl)
    try:
        try:
            console.wait_for("console ready", 300)
            console.wait_for("controller: READY", 600)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n-- plant:\n{plant.text()}\n-- controller:\n{ctrl.text()}") from None
        yield {
            "plant": plant,
            "ctrl": ctrl,
            "console": console,
            "sock": sock,
            "cwd": tmp_path,
            "truth": truth,
        }
    finally:
        for c in children:
            if c.p.poll() is None:
                c.p.send_signal(signal.SIGCONT)
                c.p.send_signal(signal.SIGTERM)
        for c in children:
            try:
                c.p.wait(120)
            except subprocess.TimeoutExpired:
                c.p.kill()
                c.p.wait(10)


def op(rig: dict[str, Any], *args: str, timeout: float = 300.0) -> tuple[int, str]:
    """One `hil operator` command: (exit code, the line it printed)."""
    cmd = [
        sys.executable,
        "-m",
        "hil.cli",
        "operator",
        *args,
        "--socket",
        str(rig["sock"]),
        "--timeout",
        "120",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=rig["cwd"])
    return p.returncode, (p.stdout + p.stderr).strip()


def status(rig: dict[str, Any]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "hil.cli", "operator", "status", "--json", "--socket", str(rig["sock"])]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=rig["cwd"])
    assert p.returncode == 0, p.stdout + p.stderr
    reply: dict[str, Any] = json.loads(p.stdout)
    return reply


def test_enable_move_fault_reset_and_stop_the_arm_through_the_console(rig: dict[str, Any]) -> None:
    ctrl, console, plant = rig["ctrl"], rig["console"], rig["plant"]
    s = status(rig)
    assert s["status"]["state"] == "READY"
    assert np.linalg.norm(np.array(s["ee_from_shoulder"]) - [0.8, 0.0, 0.4]) < 2e-3  # hil-plant's start pose

    # refusals, each with its reason
    rc, line = op(rig, "move", "paper")
    assert rc == 1 and "moves need ENABLED" in line, line
    rc, line = op(rig, "enable", "--sensing", "IDEAL")  # needs the bench-only frames, which are off
    assert rc == 1 and "stayed READY" in line, line
    rc, line = op(rig, "disable")
    assert rc == 1 and "nothing to disable" in line, line
    rc, line = op(rig, "reset")
    assert rc == 1 and "no latched faults" in line, line

    rc, line = op(rig, "enable", "--sensing", "LIMITED")  # the switch stays where it was put: IDEAL
    assert rc == 0 and "ENABLED (JT/LIMITED)" in line, line + "\n" + ctrl.text()
    rc, line = op(rig, "enable")
    assert rc == 1 and "already ENABLED" in line, line
    # OPERATOR_CMD carries a configured move's id, nothing else
    rc, line = op(rig, "move", "0.9", "0", "0.3", "--duration", "0.5")
    assert (
        rc == 1 and "no configured move goes to [0.9, 0.0, 0.3]" in line and "hil telemetry goal" in line
    ), line
    rc, line = op(rig, "move", "paper", "--duration", "0.5")
    assert rc == 1 and "takes 2 s" in line, line

    rc, line = op(rig, "move", "paper", "--wait", timeout=1200)
    assert rc == 0 and "finished move 1 (paper)" in line, line + "\n" + ctrl.text()
    s = status(rig)
    assert s["status"]["state"] == "ENABLED" and not s["status"]["move_active"]
    # the vehicle frame (encoders alone) differs from the inertial target by the vehicle's tilt: ~50 mm
    assert np.linalg.norm(np.array(s["ee_from_shoulder"]) - [1.6, 0.0, -0.2]) < 0.1

    rc, line = op(rig, "estop")
    assert rc == 0 and "ESTOP" in line, line
    rc, line = op(rig, "enable")
    assert rc == 1 and "e-stop active" in line, line
    rc, line = op(rig, "release")
    assert rc == 0 and "READY" in line, line

    # a fault: the console stops (SIGSTOP) while ENABLED, its heartbeat goes stale -> OPER_TIMEOUT
    rc, line = op(rig, "enable")
    assert rc == 0, line
    mark = len(ctrl.lines)
    console.p.send_signal(signal.SIGSTOP)
    try:
        ctrl.wait_for("OPER_TIMEOUT", 600, mark)
    finally:
        console.p.send_signal(signal.SIGCONT)
    console.wait_for("controller: FAULT", 300)
    rc, line = op(rig, "enable")
    assert rc == 1 and "reset` first" in line, line
    rc, line = op(rig, "reset")
    assert rc == 0 and "READY" in line, line
    rc, line = op(rig, "enable")
    assert rc == 0 and "ENABLED" in line, line
    rc, line = op(rig, "disable")
    assert rc == 0 and "READY" in line, line

    # stop as the README says: the console first (ENABLE low), the emulator, the daemon, each cleanly
    for c, last in ((console, "console stopped"), (plant, "plant stopped"), (ctrl, "controller stopped")):
        c.p.send_signal(signal.SIGTERM)
        c.wait_for(last, 300)
        assert c.p.wait(120) == 0, c.text()
    # the ground truth: the end-effector really went to the paper move's target (inertial frame)
    from plant_emulator.truth import load_truth

    cols, meta = load_truth(rig["truth"])
    target = np.array(meta["shoulder_V"]) + np.array([1.6, 0.0, -0.2])
    assert float(np.min(np.linalg.norm(cols["ee"] - target, axis=1))) < 5e-3
