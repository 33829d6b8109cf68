"""A stand-in node for test_launch.py: reports what it was started with and exits as it is told."""

from __future__ import annotations

import atexit
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> int:
    marker, how = (list(argv) if argv is not None else sys.argv[1:])[:2]
    print(f"argv {sys.argv[1:]} cwd {os.getcwd()} env {os.environ.get('LAUNCH_PROBE')}", flush=True)
    print("a line on stderr", file=sys.stderr)
    atexit.register(Path(marker).write_text, "exit handlers ran")
    if how == "wait":
        signal.pause()  # until the test's signal
    if how == "message":
        raise SystemExit("probe: a one-line error")
    return int(how)


if __name__ == "__main__":
    sys.exit(main())
