"""How the bench starts the controller and the plant: forked from a preloaded image, or as `python -m`.

Each bench run starts two processes, and each spent about 0.8 s of CPU importing NumPy, Pinocchio,
python-can, cantools and pydantic before its first frame: on the two-core bench machine a third of the
paper suite (`make demo`) and of the test suite. `fork` (the default) starts them from a fork server
(hil.bench.zygote, a single-threaded process that imported `PRELOAD` once), so a run pays for its own
start-up only: each child is still its own process with its own address space, its own bus socket and its
own exit code, and runs the module's `main` as `python -m` would (argv, environment, working directory,
stdout and stderr into its log, exit handlers at the end). `exec` runs the literal command a deployment
runs, `python -m controller.daemon --config ...`: the reference, for a run that must rule the fork server
out. `HIL_BENCH_LAUNCH=exec` (or the bench CLI's `--launch exec`) selects it.
multiprocessing's own fork server was the first choice; its children re-run the parent's main module (a
script without a `__main__` guard recursed, `hil` and pytest were imported again in every child).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, Protocol

Launch = Literal["fork", "exec"]
LAUNCHES: tuple[Launch, ...] = ("fork", "exec")
ENV = "HIL_BENCH_LAUNCH"
# what the two nodes import before their first frame (their entry modules pull in the rest)
PRELOAD = ["controller.daemon", "plant_emulator.process"]


class Child(Protocol):
    """The part of `subprocess.Popen` the bench uses (returncode: -N when killed by signal N)."""

    @property
    def pid(self) -> int: ...
    @property
    def returncode(self) -> int | None: ...
    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...
    def send_signal(self, sig: int) -> None: ...
    def kill(self) -> None: ...


def launch_mode() -> Launch:
    """The launcher `HIL_BENCH_LAUNCH` names (default fork); an unknown name is an error, not a fallback."""
    mode = os.environ.get(ENV, "fork")
    if mode not in LAUNCHES:
        raise ValueError(f"{ENV}={mode!r}: expected one of {', '.join(LAUNCHES)}")
    return mode


def warm() -> None:
    """Start the fork server now, on a thread: its imports overlap the caller's own (`hil bench paper`
    imports the bench while the server imports the nodes), instead of delaying the first run."""
    if launch_mode() == "fork":
        threading.Thread(target=_Zygote.get, name="zygote-start", daemon=True).start()


def start(module: str, argv: Sequence[str], log: Path, mode: Launch | None = None) -> Child:
    """Run `python -m module *argv` with stdout and stderr appended to `log`."""
    mode = mode or launch_mode()
    if mode == "exec":
        with log.open("a") as fh:  # the child holds its own descriptor
            return subprocess.Popen(
                [sys.executable, "-m", module, *argv], stdout=fh, stderr=subprocess.STDOUT
            )
    return _Forked(module, list(argv), log)


class _Zygote:
    """The parent's end of the fork server (hil.bench.zygote): one per process, started at first use."""

    _lock = threading.Lock()
    _running: _Zygote | None = None

    def __init__(self) -> None:
        self._proc = subprocess.Popen([sys.executable, "-m", "hil.bench.zygote", *PRELOAD],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._out = self._proc.stdout
        self._cond = threading.Condition()
        self._pids: dict[int, int] = {}  # request id -> pid
        self._codes: dict[int, int] = {}  # pid -> exit code
        self._next = 0
        self.error = ""
        first = self._out.readline()
        if not first.startswith(b'{"ready"'):
            raise RuntimeError(f"the bench's fork server did not start (exit {self._proc.wait()}): {first!r}")
        threading.Thread(target=self._read, name="zygote-replies", daemon=True).start()

    @classmethod
    def get(cls) -> _Zygote:
        with cls._lock:  # two runs of `hil bench paper` start their first children at once
            if cls._running is None or cls._running._proc.poll() is not None:
                cls._running = cls()
            return cls._running

    def _read(self) -> None:
        for line in self._out:
            doc = json.loads(line)
            with self._cond:
                if "id" in doc:
                    self._pids[doc["id"]] = doc["pid"]
                else:
                    self._codes[doc["pid"]] = doc["code"]
                self._cond.notify_all()
        with self._cond:  # the server is gone: nobody will report the children still running
            self.error = f"the bench's fork server exited ({self._proc.wait()})"
            self._cond.notify_all()

    def fork(self, module: str, argv: list[str], log: Path) -> int:
        req = {"module": module, "argv": argv, "log": str(log), "env": dict(os.environ), "cwd": os.getcwd()}
        with self._cond:
            rid = self._next
            self._next += 1
            assert self._proc.stdin is not None
            self._proc.stdin.write((json.dumps(req | {"id": rid}) + "\n").encode())
            self._proc.stdin.flush()
            if not self._cond.wait_for(lambda: rid in self._pids or bool(self.error), timeout=60.0):
                raise RuntimeError(f"the bench's fork server did not start {module}")
            if self.error:
                raise RuntimeError(self.error)
            return self._pids.pop(rid)

    def wait(self, pid: int, timeout: float | None) -> int | None:
        with self._cond:
            self._cond.wait_for(lambda: pid in self._codes or bool(self.error), timeout=timeout)
            if pid not in self._codes and self.error:
                raise RuntimeError(self.error)
            return self._codes.get(pid)


class _Forked:
    """A child of the fork server, behind Popen's interface."""

    def __init__(self, module: str, argv: list[str], log: Path) -> None:
        self.args = [module, *argv]
        self._zygote = _Zygote.get()
        self._pid = self._zygote.fork(module, argv, log)
        self._code: int | None = None

    @property
    def pid(self) -> int:
        return self._pid

    @property
    def returncode(self) -> int | None:
        return self._code

    def poll(self) -> int | None:
        if self._code is None:
            self._code = self._zygote.wait(self._pid, 0.0)
        return self._code

    def wait(self, timeout: float | None = None) -> int:
        if self._code is None:
            self._code = self._zygote.wait(self._pid, timeout)
        if self._code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return self._code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # as Popen: a child already reaped is not signalled
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
