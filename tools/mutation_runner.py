"""A fork server for mutmut's test command: the third-party imports paid once, not once per mutant.

    python tools/mutation_runner.py serve SOCKET          # imports pytest, numpy, cantools, Pinocchio...
    python tools/mutation_runner.py run SOCKET -- ARGS    # what mutmut runs per mutant: pytest ARGS, forked

A mutant's test run costs pytest's start and the imports (about 1.5 s of CPU here) on top of its tests
(often a few ms: the first targeted test fails). The server imports the heavy third-party packages once and
forks a child per run, which imports this project's modules afresh from disk (the server never imports
them: it checks), so each child sees the mutant mutmut just wrote. The client's exit status is pytest's
(mutmut reads 1 as killed). When mutmut gives up on a run (its timeout kills the client), the server kills
the child's process group. Runs are one at a time, as mutmut's.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import sys

PROJECT = ("hil", "controller", "plant_emulator")
# numpy's BLAS must not have started threads before a fork
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def _project_loaded() -> list[str]:
    return [m for m in sys.modules if m.split(".")[0] in PROJECT]


def serve(path: str) -> None:
    sys.dont_write_bytecode = True  # a mutant's bytecode must never be cached
    import can  # noqa: F401
    import cantools  # noqa: F401
    import filterpy.kalman  # noqa: F401
    import hypothesis  # noqa: F401
    import numpy  # noqa: F401
    import pinocchio  # noqa: F401
    import pydantic  # noqa: F401
    import pytest
    import scipy.linalg  # noqa: F401

    assert not _project_loaded(), f"the fork server imported project modules: {_project_loaded()}"
    if os.path.exists(path):
        os.unlink(path)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(1)
    print(f"mutation_runner: serving on {path}", flush=True)
    while True:
        conn, _ = srv.accept()
        with conn:
            request = json.loads(conn.makefile("r").readline())
            if request.get("stop"):
                break
            pid = os.fork()
            if pid == 0:  # the child: one pytest run in its own process group
                srv.close()
                conn.close()
                os.setsid()
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.dup2(devnull, 2)
                os.chdir(request["cwd"])
                sys.argv = ["pytest", *request["args"]]
                os._exit(int(pytest.main(request["args"])))
            conn.sendall(f"{_wait(pid, conn)}\n".encode())
    srv.close()
    os.unlink(path)


def _wait(pid: int, conn: socket.socket) -> int:
    """The child's exit status; kills its group if the client hangs up first (mutmut's timeout)."""
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status) if os.WIFEXITED(status) else 3
        readable, _, _ = select.select([conn], [], [], 0.02)
        if readable and not conn.recv(1, socket.MSG_PEEK):
            os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return 3


def run(path: str, args: list[str]) -> int:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    s.sendall((json.dumps({"cwd": os.getcwd(), "args": args}) + "\n").encode())
    reply = s.makefile("r").readline()
    return int(reply) if reply.strip() else 3


def stop(path: str) -> None:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    s.sendall(b'{"stop": true}\n')


def main() -> int:
    cmd, path, *rest = sys.argv[1:]
    if cmd == "serve":
        serve(path)
        return 0
    if cmd == "stop":
        stop(path)
        return 0
    assert cmd == "run" and rest[:1] == ["--"], "usage: mutation_runner.py run SOCKET -- PYTEST_ARGS"
    return run(path, rest[1:])


if __name__ == "__main__":
    sys.exit(main())
