"""`hil operator ...`: the console (`console`, long-running) and its one-shot commands over a Unix socket.

    hil operator console --config controller.toml      # the OPER node: bus, key and moves from the file
    hil operator enable [--law JT] [--sensing LIMITED]  # each prints one line; exit 0 done, 1 refused,
    hil operator move paper --wait                      # 2 no console / bad arguments
    hil operator status | disable | reset | estop | release

The console takes the bus, the operator's key (`[security] key_file`, OPERATOR_CMD's key) and the
configured moves from the controller's own configuration file, so it speaks exactly the daemon's language;
`--bus`, `--keys` and `--state-dir` override. Its SecOC trip counter persists in the state directory
(`[security] state_dir`, else the key file's directory) as `operator_freshness.json`: a console restarted
with a trip behind the controller's would never be accepted again.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import socketserver
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from hil.config.base import ConfigError, load_toml

EXIT_OK, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2


def default_socket() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / f"mobman-hil-operator-{os.getuid()}.sock"


# -- the console ------------------------------------------------------------------------------------------
def cmd_console(args: argparse.Namespace) -> int:
    from hil.bus import BusSpecError, open_bus
    from hil.codec_setup import codec_from_security
    from hil.config.common import SecurityConfig
    from hil.config.controller import ControllerConfig
    from hil.operator.console import Console
    from hil.secoc import KeyFileError, load_keys

    cfg = load_toml(ControllerConfig, args.config) if args.config else ControllerConfig()
    bus_name = args.bus or cfg.daemon.bus
    keys = Path(args.keys) if args.keys else (cfg.security.key_file if cfg.security.mode == "secoc" else None)
    state = (
        Path(args.state_dir)
        if args.state_dir
        else (cfg.security.state_dir or (keys.parent if keys else None))
    )
    if keys is not None:
        try:
            if "OPERATOR_CMD" not in load_keys(keys):
                raise ConfigError(f"{keys}: no OPERATOR_CMD key (the operator's key): frames would fail AUTH")
        except KeyFileError as exc:
            raise ConfigError(str(exc)) from None
    sec = SecurityConfig(mode="secoc", key_file=keys, state_dir=state) if keys else SecurityConfig(mode="off")
    from hil.codec_setup import check_sends
    from hil.contract import default_contract

    check_sends(default_contract(), ("OPER",), ("ESTOP", "OPERATOR_CMD"), "hil operator console")
    codec = codec_from_security(
        sec, "OPER", "operator_freshness.json", consume=("CTRL_STATUS", "JOINT_ENCODERS")
    )
    sock_path = Path(args.socket) if args.socket else default_socket()
    if _console_at(sock_path):
        raise ConfigError(f"a console already serves {sock_path} (stop it, or give this one --socket PATH)")
    try:
        # the controller's edge: in lockstep the plant may step 5-10x faster than real time, and the console
        # reads every encoder and BENCH_SYNC frame (its heartbeat keeps to plant time), ~12 000 a second
        bus = open_bus(
            bus_name, receive=("CTRL_STATUS", "JOINT_ENCODERS", "BENCH_SYNC"), edge=cfg.daemon.bus_edge
        )
    except BusSpecError as exc:
        raise ConfigError(str(exc)) from None
    con = Console(cfg, bus, codec, bus_name, out=sys.stdout)
    auth = f"OPERATOR_CMD authenticated with {keys}" if keys else "OPERATOR_CMD NOT authenticated (no key)"
    print(f"console: OPER on {bus_name}, {auth}; socket {sock_path}", flush=True)
    server = _serve(con, sock_path)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: setattr(con, "running", False))
    print("console ready (Ctrl-C ends: ENABLE goes low first)", flush=True)
    try:
        con.run()
    finally:
        server.shutdown()
        server.server_close()
        with contextlib.suppress(OSError):
            sock_path.unlink()
        bus.shutdown()
    print("console stopped", flush=True)
    return EXIT_OK


def _console_at(path: Path) -> bool:
    """A console answers on `path` (a stale socket file of a dead one is removed)."""
    if not path.exists():
        return False
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        try:
            s.connect(str(path))
            return True
        except OSError:
            path.unlink()
            return False


def _serve(con: Any, path: Path) -> socketserver.ThreadingUnixStreamServer:
    class Handler(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            try:
                req = json.loads(self.rfile.readline() or b"{}")
                reply = (
                    con.handle(req)
                    if isinstance(req, dict)
                    else {"accepted": False, "reason": "not a JSON object"}
                )
            except ValueError as exc:
                reply = {"accepted": False, "reason": f"bad request: {exc}"}
            self.wfile.write((json.dumps(reply) + "\n").encode())

    path.parent.mkdir(parents=True, exist_ok=True)
    server = socketserver.ThreadingUnixStreamServer(str(path), Handler)
    server.daemon_threads = True
    os.chmod(path, 0o600)  # only this user commands the arm
    threading.Thread(target=server.serve_forever, name="operator-socket", daemon=True).start()
    return server


# -- the one-shot commands --------------------------------------------------------------------------------
def request(body: dict[str, Any], sock_path: Path, timeout: float) -> dict[str, Any]:
    """One request to the console; a ConfigError (exit 2) when there is none."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        try:
            s.connect(str(sock_path))
        except OSError:
            raise ConfigError(f"no operator console on {sock_path}: start one with "
                              "`hil operator console --config <the controller's TOML>`") from None  # fmt: skip
        s.sendall((json.dumps(body) + "\n").encode())
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    reply: dict[str, Any] = json.loads(data or b"{}")
    return reply


def status_line(reply: dict[str, Any]) -> str:
    s = reply.get("status")
    if s is None:
        return "no CTRL_STATUS seen yet"
    move = f"move {s['move_id']}{' (moving)' if s['move_active'] else ''}"
    faults = ", ".join(s["faults"]) or "none"
    ee = reply.get("ee_from_shoulder")
    pose = f" | ee {[round(x, 4) for x in ee]} m from the shoulder (vehicle frame)" if ee is not None else ""
    return (f"{s['state']} {s['law']}/{s['sensing']} {move}, estimator {s['estimator']}, faults {faults}, "
            f"rejected {s['rejected']}{pose} (status {1e3 * s['age_s']:.0f} ms old)")  # fmt: skip


def cmd_oneshot(args: argparse.Namespace) -> int:
    body: dict[str, Any] = {"cmd": args.operator_command, "timeout": args.timeout}
    if args.operator_command == "enable":
        body |= {"law": args.law, "sensing": args.sensing}
    if args.operator_command == "move":
        body |= {"target": args.target, "duration": args.duration, "wait": args.wait}
    wait = args.timeout + (600.0 if getattr(args, "wait", False) else 10.0)
    reply = request(body, Path(args.socket) if args.socket else default_socket(), wait)
    if args.json:
        print(json.dumps(reply))
    elif args.operator_command == "status":
        print(status_line(reply) if reply.get("accepted") else f"no controller: {reply.get('reason')}")
    else:
        print(f"{'done' if reply.get('accepted') else 'refused'}: {reply.get('reason', '')}")
    return EXIT_OK if reply.get("accepted") else EXIT_REFUSED


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    o = sub.add_parser("operator", help="the operator console on CAN: enable, move, stop the daemon's arm")
    osub = o.add_subparsers(dest="operator_command", required=True)
    c = osub.add_parser("console", help="run the console (the bus's OPER node) until Ctrl-C")
    c.add_argument(
        "--config", help="the controller's TOML: bus, key file, state dir, moves (default: defaults)"
    )
    c.add_argument("--bus", help="bus spec (overrides [daemon] bus)")
    c.add_argument("--keys", help="key file with the OPERATOR_CMD key (overrides [security] key_file)")
    c.add_argument("--state-dir", help="where the console's SecOC trip counter persists")
    c.add_argument("--socket", help=f"the command socket (default {default_socket()})")
    c.set_defaults(fn=cmd_console)
    helps = {
        "status": "the controller's CTRL_STATUS and the arm's pose (from the encoders)",
        "enable": "ENABLE (the dead-man switch) on: waits for ENABLED or says why not",
        "disable": "ENABLE off: READY, valves neutral",
        "reset": "pulse FAULT_RESET: FAULT -> READY once the causes are gone",
        "estop": "press the e-stop (held at the console)",
        "release": "release the e-stop (ENABLE stays low)",
        "move": "start a configured move: TARGET = id, name, or its X Y Z (m from the shoulder)",
    }
    for name, text in helps.items():
        p = osub.add_parser(name, help=text)
        p.add_argument("--socket", help="the console's command socket")
        p.add_argument("--timeout", type=float, default=5.0, help="s to wait for the controller's answer")
        p.add_argument("--json", action="store_true", help="the console's reply as JSON")
        p.set_defaults(fn=cmd_oneshot)
        if name == "enable":
            p.add_argument("--law", choices=("JT", "JOINT_PD"), help="default: the console's current (JT)")
            p.add_argument("--sensing", choices=("IDEAL", "LIMITED", "LIMITED_TRUTH", "FIXED_BASE", "QUASI_STATIC"),
                           help="default: the console's current (LIMITED)")  # fmt: skip
        if name == "move":
            p.add_argument("target", nargs="+", help="move id, name, or X Y Z of a configured move's target")
            p.add_argument("--duration", type=float, help="s; must match the configured move's")
            p.add_argument("--wait", action="store_true", help="wait until the move has ended")
