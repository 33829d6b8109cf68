"""Isolation of the telemetry tests: each test gets its own vehicle id and its own loopback TCP port, and
every session has multicast scouting off, so parallel runs (and other agents' tests) never meet."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port free on loopback right now (the kernel's choice, so two tests never pick the same)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def vehicle(request: pytest.FixtureRequest) -> str:
    return f"t{zlib.crc32(request.node.nodeid.encode()):08x}"


class Collector:
    """Samples from a callback, with waiting on a condition instead of sleeping."""

    def __init__(self) -> None:
        self.items: list[Any] = []
        self.cv = threading.Condition()

    def add(self, item: Any) -> None:
        with self.cv:
            self.items.append(item)
            self.cv.notify_all()

    def wait_for(self, pred: Callable[[Any], bool], timeout: float) -> Any:
        """The first item satisfying `pred` (waiting up to `timeout` s for it), else AssertionError."""
        with self.cv:
            found: list[Any] = []

            def check() -> bool:
                found[:] = [x for x in self.items if pred(x)][:1]
                return bool(found)

            if not self.cv.wait_for(check, timeout):
                raise AssertionError(f"nothing matching within {timeout} s ({len(self.items)} items)")
            return found[0]


class LogWatch:
    """Drains a child's output on a thread and signals when a line containing `marker` appears."""

    def __init__(self, proc: subprocess.Popen[str], marker: str) -> None:
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._marker = marker
        self._t = threading.Thread(target=self._drain, args=(proc,), daemon=True)
        self._t.start()

    def _drain(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line)
            if self._marker in line:
                self.ready.set()
        self.ready.set()  # EOF: let a waiter look at the lines instead of hanging

    def text(self) -> str:
        return "".join(self.lines)


def write_controller_toml(path: Path, bus: str, vehicle: str, zenoh: dict[str, Any]) -> Path:
    """A lockstep controller with telemetry; with no plant on `bus` it stays READY and never cycles."""
    from hil.bench.tomlio import write_config
    from hil.config.controller import ControllerConfig

    cfg = ControllerConfig.model_validate(
        {"daemon": {"bus": bus}, "cycle": {"clock": "lockstep"},
         "telemetry": {"enabled": True, "vehicle": vehicle, "zenoh": zenoh}}
    )  # fmt: skip
    write_config(cfg, path)
    return path


@pytest.fixture
def spawn() -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """Start children with merged, piped output; any still running at teardown is killed by its pid."""
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, cwd=REPO)  # fmt: skip
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)
