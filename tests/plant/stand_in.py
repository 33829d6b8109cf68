"""A scripted stand-in for the controller, driving `hil-plant run` in lockstep over a real bus.

Shared by the host test (udp_multicast, tests/plant/test_plant_process.py) and the SocketCAN one (vcan0 in
the emulated guest, tests/socketcan/test_plant_vcan.py). Lockstep makes the exchange independent of either
machine's speed: the plant sends the frames of step k and BENCH_SYNC(k), waits for the VALVE_CMD of step k,
and only then integrates. Nothing waits by sleeping: the plant says on stderr when its bus is open, and every
later hand-over is a frame. Timeouts only bound a hang.

The script: VALVE_CMD(ACTIVE=1) for steps 0..n_valid-1, then silence until the plant stops at n_steps. The
plant waits `lockstep_timeout` for the first missing command, then `lockstep_absent_timeout` per step, so the
watchdog sees the commands stop exactly at step n_valid in plant time. `lockstep_timeout` must be long
enough that the stand-in always answers within it (so the only steps without a command are the scripted
ones); the silence phase costs it once in wall time.
"""

from __future__ import annotations

import os
import select
import stat
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from hil.bus import open_bus
from hil.codec import Codec, Frame
from hil.contract import Contract, default_contract
from hil.secoc import generate_keys, load_keys
from plant_emulator.process import PLANT_NODES
from plant_emulator.truth import load_truth

DT = 0.001
WATCHDOG_STEPS = 20  # the default 20 ms watchdog at 1 kHz


@dataclass
class Session:
    """What the stand-in saw: each plant frame by step, and the plant's exit."""

    frames: dict[str, list[tuple[int, dict[str, float]]]] = field(default_factory=dict)
    syncs: list[int] = field(default_factory=list)
    rejected: int = 0
    returncode: int | None = None
    stderr: str = ""
    truth: Path | None = None

    def steps(self, name: str) -> list[int]:
        return [k for k, _ in self.frames.get(name, [])]


class _Lines:
    """Lines of a pipe read with select straight from the fd (no Python buffering that select can't see)."""

    def __init__(self, fd: int) -> None:
        self.fd, self.buf = fd, b""

    def until(self, needle: str, timeout: float) -> bool:
        while needle.encode() not in self.buf:
            if not select.select([self.fd], [], [], timeout)[0]:
                return False
            chunk = os.read(self.fd, 65536)
            if not chunk:
                return False
            self.buf += chunk
        return True


def plant_sends() -> list[str]:
    c = default_contract()
    return sorted({n for node in PLANT_NODES for n in c.sends(node)})


def ctrl_status(state: int) -> dict[str, float]:
    values = {s.name: 0.0 for s in default_contract().by_name["CTRL_STATUS"].signals}
    return values | {"STATE": float(state)}


def hil_plant() -> list[str]:
    """The installed console script next to this interpreter (the package's `hil-plant` entry point)."""
    script = Path(sys.executable).with_name("hil-plant")
    return [str(script)] if script.exists() else [sys.executable, "-m", "plant_emulator.process"]


def run_session(
    spec: str,
    tmp: Path,
    n_valid: int = 100,
    n_steps: int = 140,
    startup_timeout: float = 60.0,
    recv_timeout: float = 20.0,
    lockstep_timeout: float = 5.0,
) -> Session:
    contract = default_contract()
    key_file = generate_keys(tmp / "keys.toml", [n for n, i in contract.info.items() if i.secured])
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    truth = tmp / "truth.npz"
    cfg = {
        "bus": spec,
        "security": {"mode": "secoc", "key_file": str(key_file)},
        "operator": {"heartbeat": True},  # the console's ESTOP and OPERATOR_CMD, restbus-emulated
        "clock": {
            "mode": "lockstep",
            "duration": n_steps * DT,
            "start_timeout": startup_timeout,
            "lockstep_timeout": lockstep_timeout,
        },
        "truth": {"path": str(truth)},
    }
    cfg_file = tmp / "plant.toml"
    cfg_file.write_text(tomli_w.dumps(cfg))
    codec = Codec("CTRL", keys=load_keys(key_file))
    out = Session(truth=truth)
    cmd = {"ACTIVE": 1.0, "VALVE_J1": 2.0, "VALVE_J2": 0.0, "VALVE_J3": 0.0}
    with open_bus(spec, receive=plant_sends()) as bus:  # listening before the plant can send anything
        proc = subprocess.Popen(
            [*hil_plant(), "run", "--config", str(cfg_file)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        assert proc.stderr is not None
        err = _Lines(proc.stderr.fileno())
        try:
            assert err.until("plant on", startup_timeout), f"plant did not start: {err.buf.decode()}"
            bus.send(codec.encode("CTRL_STATUS", ctrl_status(1)))  # the lockstep handshake: READY
            step = 0  # frames before BENCH_SYNC(k) belong to step k
            while step < n_steps:
                m = bus.recv(timeout=recv_timeout)
                assert m is not None, f"no frame from the plant at step {step}"
                f = codec.decode(m)
                if not isinstance(f, Frame):
                    out.rejected += 1
                    continue
                if f.name != "BENCH_SYNC":
                    out.frames.setdefault(f.name, []).append((step, f.values))
                    continue
                k = int(f.values["STEP"])
                out.syncs.append(k)
                out.frames.setdefault("BENCH_SYNC", []).append((k, f.values))
                if k < n_valid:
                    if k % 10 == 0:
                        bus.send(codec.encode("CTRL_STATUS", ctrl_status(2)))  # ENABLED, at its 10 ms
                    bus.send(codec.encode("VALVE_CMD", cmd))
                step = k + 1
            out.returncode = proc.wait(timeout=recv_timeout + lockstep_timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            out.stderr = (err.buf + proc.stderr.read()).decode(errors="replace")  # the rest, up to EOF
    return out


def check_session(s: Session, contract: Contract, n_valid: int, n_steps: int) -> None:
    """The assertions both transports share."""
    assert s.returncode == 0, s.stderr
    assert "Traceback" not in s.stderr, s.stderr
    assert s.rejected == 0
    assert s.syncs == list(range(n_steps))
    # every frame at its DBC rate, phase-locked to step 0, none missing, none extra
    assert set(s.frames) == set(plant_sends())
    for name in plant_sends():
        period = round(contract.info[name].cycle_time_s / DT)
        assert s.steps(name) == list(range(0, n_steps, period)), name
    # the watchdog: last command in step n_valid - 1, valves neutral from the step 20 ms later, the flag in
    # the first PLANT_STATUS after that
    trip = n_valid - 1 + WATCHDOG_STEPS
    for k, v in s.frames["PLANT_STATUS"]:
        assert v["WATCHDOG_TRIPPED"] == float(k > trip), k
        assert v["VALVES_ACTIVE"] == float(0 < k <= trip), k
        assert v["LOCKSTEP_TIMEOUT"] == float(k > n_valid), k  # the steps without the controller
        assert v["REJECTED"] == 0.0
    assert s.truth is not None
    cols, meta = load_truth(s.truth)
    assert len(cols["t"]) == n_steps
    assert list(cols["valves_active"]) == [1.0] * trip + [0.0] * (n_steps - trip)
    assert meta["lockstep_timeouts"] == n_steps - n_valid
    assert meta["valve_rejected"] == 0 and meta["steps"] == n_steps
    assert sum(n for r, n in meta["codec_rejected"].items() if r != "not_consumed") == 0
