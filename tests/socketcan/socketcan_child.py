"""Child process of tests/socketcan/test_socketcan_roundtrip.py: the sending side, in a process of its own.

Reads a plan (JSON on stdin: bus spec, key file, [[message, values], ...]), opens the bus listening only for
the parent's 'ready' frame (BENCH_SYNC), says "listening" on stdout, waits for that frame, then encodes
every planned message with a codec of its sending node (COUNTER, CRC and MAC filled) and sends it.
No sleeps: the parent knows the child listens from the stdout line, the child knows the parent listens
from the ready frame.
"""

from __future__ import annotations

import json
import sys

from hil.bus import open_bus
from hil.codec import Codec, Frame
from hil.contract import default_contract
from hil.secoc import load_keys

READY_TIMEOUT = 120.0  # s; only reached if the parent is gone


def main() -> int:
    plan = json.load(sys.stdin)
    contract = default_contract()
    keys = load_keys(plan["keys"])
    codecs: dict[str, Codec] = {}
    with open_bus(plan["bus"], receive=["BENCH_SYNC"]) as bus:
        print("listening", flush=True)
        m = bus.recv(timeout=READY_TIMEOUT)
        if m is None:
            print("no ready frame", file=sys.stderr)
            return 3
        ready = Codec("CTRL").decode(m)  # the ready frame must itself be a valid contract frame
        if not isinstance(ready, Frame) or ready.values["STEP"] != plan["ready_step"]:
            print(f"bad ready frame: {ready}", file=sys.stderr)
            return 4
        for name, values in plan["frames"]:
            node = contract.info[name].senders[0]
            codec = codecs.setdefault(node, Codec(node, keys=keys))
            bus.send(codec.encode(name, values), timeout=5.0)
    print(f"sent {len(plan['frames'])}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
