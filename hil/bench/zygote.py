"""The bench's fork server: imports the nodes' modules once, then forks one child per request.

`python -m hil.bench.zygote MODULE...` imports the modules, collects and freezes what they made
(gc.freeze: a child's own collections then never traverse, and so never copy, the inherited heap), and
serves its parent (hil.bench.launch) over its stdin and stdout, one JSON line each way:
  request  {"id": n, "module": m, "argv": [...], "log": path, "env": {...}, "cwd": dir}
  replies  {"id": n, "pid": p}   once the child is forked
           {"pid": p, "code": c} when it has exited (c = -N after signal N, as subprocess reports it)
The child is what `python -m m argv > log 2>&1` would be on this interpreter: the caller's environment and
working directory, stdin from /dev/null, `m.main(argv)`'s return or SystemExit as its exit code, and the
exit handlers an interpreter runs at exit (logging's flush, the SecOC trip store's last write).
The server is single-threaded by construction (fork copies only the calling thread) and ends when its
parent closes its stdin: children still running are left to the parent, which stops them.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import json
import os
import select
import signal
import sys
from typing import Any


def _child(req: dict[str, Any], wake_fds: tuple[int, int]) -> None:
    """Runs in the forked child; never returns."""
    code: object = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        for fd in wake_fds:
            os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        log = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(log, 1)  # the server's reply pipe is gone from the child with this
        os.dup2(log, 2)
        os.close(log)
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        sys.argv = [req["module"], *req["argv"]]
        try:
            code = importlib.import_module(req["module"]).main(req["argv"])
        except SystemExit as exc:
            code = exc.code
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
    finally:
        if isinstance(code, str):
            print(code, file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code if isinstance(code, int) else (0 if code is None else 1))


class _ParentGoneError(Exception):
    pass


def _reply(doc: dict[str, Any]) -> None:
    try:
        sys.stdout.write(json.dumps(doc) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:  # the bench has exited (a bad scenario found after the server was started)
        raise _ParentGoneError from None


def serve(modules: list[str]) -> int:
    for m in modules:
        importlib.import_module(m)
    gc.collect()
    gc.freeze()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the select below through the wakeup fd
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a ^C is for the bench, which stops the children
    pending = b""
    _reply({"ready": os.getpid()})
    while True:
        ready, _, _ = select.select([0, wake_r], [], [])
        if wake_r in ready:
            while True:
                try:
                    os.read(wake_r, 4096)
                except BlockingIOError:
                    break
        while True:  # reap every child that has exited
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            _reply({"pid": pid, "code": os.waitstatus_to_exitcode(status)})
        if 0 in ready:
            data = os.read(0, 1 << 16)
            if not data:
                return 0
            pending += data
            while b"\n" in pending:
                line, pending = pending.split(b"\n", 1)
                req = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    _child(req, (wake_r, wake_w))
                _reply({"id": req["id"], "pid": pid})


def main(modules: list[str]) -> int:
    try:
        return serve(modules)
    except (_ParentGoneError, KeyboardInterrupt):
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)  # the exit's flush goes nowhere (Python's advice)
        return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
