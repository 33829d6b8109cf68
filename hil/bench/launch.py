"""How the bench starts the controller and the plant: forked from a preloaded image, or as `python -m`.

Each bench run starts two processes, and each spent about 0.8 s of CPU importing NumPy, Pinocchio,
python-can, cantools and pydantic before its first frame: on the two-core bench machine a third of the
paper suite (`make demo`) and of the test suite. `fork` (the default) starts them from a fork server
(multiprocessing's, a single-threaded process that imported `PRELOAD` once), so a run pays for its own
start-up only: each child is still its own process with its own address space, its own bus socket and its
own exit code, and runs the module's `main` as `python -m` would (argv, environment, working directory,
stdout and stderr into its log, exit handlers at the end). `exec` runs the literal command a deployment
runs, `python -m controller.daemon --config ...`: the reference, for a run that must rule the fork server
out. `HIL_BENCH_LAUNCH=exec` (or the bench CLI's `--launch exec`) selects it.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, Protocol, cast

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


def start(module: str, argv: Sequence[str], log: Path, mode: Launch | None = None) -> Child:
    """Run `python -m module *argv` with stdout and stderr appended to `log`."""
    mode = mode or launch_mode()
    if mode == "exec":
        with log.open("a") as fh:  # the child holds its own descriptor
            return subprocess.Popen(
                [sys.executable, "-m", module, *argv], stdout=fh, stderr=subprocess.STDOUT
            )
    return _Forked(module, list(argv), log)


_CONTEXT_LOCK = threading.Lock()


def _context() -> multiprocessing.context.ForkServerContext:
    with _CONTEXT_LOCK:  # two runs of `hil bench paper` start their first children at once
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx


class _Forked:
    """A child forked from the fork server, behind Popen's interface."""

    def __init__(self, module: str, argv: list[str], log: Path) -> None:
        self.args = [module, *argv]
        env, cwd = dict(os.environ), os.getcwd()  # the caller's now, not the fork server's at its start
        self._proc = _context().Process(target=_run, args=(module, argv, str(log), env, cwd), name=module)
        self._proc.start()
        self._pid = cast(int, self._proc.pid)

    @property
    def pid(self) -> int:
        return self._pid

    @property
    def returncode(self) -> int | None:
        return self._proc.exitcode

    def poll(self) -> int | None:
        return self._proc.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._proc.join(timeout)
        code = self._proc.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        if self._proc.exitcode is None:  # as Popen: a child already reaped is not signalled
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _run(module: str, argv: list[str], log: str, env: dict[str, str], cwd: str) -> None:
    """The child: what `python -m module argv > log 2>&1` would do, on the preloaded interpreter."""
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    sys.argv = [module, *argv]
    code: object = 0
    try:
        code = importlib.import_module(module).main(argv)
    except SystemExit as exc:
        code = exc.code
    finally:
        # multiprocessing ends its children with os._exit: the exit handlers an interpreter would run
        # (logging's flush, the SecOC trip store's last write) are run here
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    if code not in (None, 0):
        sys.exit(code)
