"""`hil telemetry ...`: echo, record (MCAP), plot, goal, status, config — the operator's tools on Zenoh.

Every command joins the network the same way: by default it connects to the local daemon's loopback
endpoint (hil.telemetry.session.DAEMON_ENDPOINT); `--connect`/`--listen` pick others (a zenohd router for
a fleet), `--zenoh-config` a full zenoh JSON5 file (the operator's credentials for the ACL example).
Tools may start before the daemon: echo, record and plot wait for it (Ctrl-C ends the wait), status,
config and goal for their --timeout; a daemon that refuses the session (credentials) is an error at once.
echo, record and plot follow the keys with zenoh.ext (hil.telemetry.reliable): the recent history first,
then live, and every sample they did not get is counted and reported.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

import zenoh

from hil.config.common import ZenohConfig
from hil.telemetry.keys import Keys
from hil.telemetry.reliable import Follower
from hil.telemetry.session import Interrupted, release, wait_session


def _note(text: str) -> None:
    print(f"# {text}", file=sys.stderr, flush=True)


def _session(args: argparse.Namespace, stop: threading.Event | None = None,
             deadline: float | None = None) -> tuple[zenoh.Session, Keys]:  # fmt: skip
    """The tool's session; waits for the daemon (forever, or `deadline` s), see the module docstring."""
    fields: dict[str, Any] = {"connect": tuple(args.connect or ()), "listen": tuple(args.listen or ())}
    if args.zenoh_config:
        fields["config_file"] = args.zenoh_config
    if args.mode:
        fields["mode"] = args.mode
    session = wait_session(ZenohConfig(**fields), deadline_s=deadline, stop=stop, say=_note)
    return session, Keys(args.prefix, args.vehicle)


def _report(follower: Follower) -> None:
    for key, c in follower.report().items():
        if key in follower.following:
            _note(f"{key}: received {c['received']}, lost {c['lost']} (missed {c['missed']}, "
                  f"before the first one received {c['before_first']})")  # fmt: skip


def _on_miss(key: str, n: int) -> None:
    _note(f"{key}: {n} samples lost on the way and no longer in the publisher's cache")


def _on_join(key: str, sn: int) -> None:
    _note(f"{key}: first sample received is its number {sn}: the {sn} before it are not coming (older "
          f"than the publisher's history)")  # fmt: skip


def _stop_event() -> threading.Event:
    """Set by SIGINT or SIGTERM: the tools end cleanly (the MCAP file gets its summary)."""
    ev = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: ev.set())
    return ev


def _line(key: str, doc: dict[str, Any]) -> str:
    tail = key.rsplit("/", 1)[-1]
    if tail == "state":
        return (f"t={doc['t']:9.3f} {doc['state']:<7} {doc['law']}/{doc['sensing']} move {doc['move_id']}"
                f"{' (moving)' if doc['move_active'] else ''}  ee err {1e3 * doc['ee_error']:7.2f} mm  "
                f"q=[{', '.join(f'{v:+.4f}' for v in doc['q'])}] rad  cmd=[{', '.join(f'{v:+6.1f}' for v in doc['cmd'])}] %")  # fmt: skip
    if tail == "estimate":
        d = doc["delta"]
        return (f"t={doc['t']:9.3f} estimate {doc['health']:<12} heave {1e3 * d[2]:+7.2f} mm  "
                f"pitch {1e3 * d[4]:+7.2f} mrad  roll {1e3 * d[3]:+7.2f} mrad")  # fmt: skip
    if tail == "health":
        faults = ",".join(doc["fault_names"]) or "none"
        return (f"t={doc['t']:9.3f} health   {doc['state']:<7} faults {faults}  rejected {doc['rejected']}  "
                f"dropped {doc['telemetry']['dropped']}{'  FINAL' if doc['final'] else ''}"
                f"{'  refused: ' + doc['refused'] if doc['refused'] else ''}")  # fmt: skip
    return f"{key}: {json.dumps(doc)}"


def cmd_echo(args: argparse.Namespace) -> int:
    from hil.telemetry.schema import unpack_raw

    stop, n, lock = _stop_event(), [0], threading.Lock()
    try:
        session, keys = _session(args, stop)
    except Interrupted:
        return 0

    def on_sample(_: str, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        doc = unpack_raw(data) if key.endswith("/controller/raw") else json.loads(data)
        with lock:
            if args.count and n[0] >= args.count:  # the history comes in a burst: print no more than asked
                return
            print(json.dumps({"key": key, **doc}) if args.json else _line(key, doc), flush=True)
            n[0] += 1
            if args.count and n[0] >= args.count:
                stop.set()

    follower = Follower(session, (*keys.json_topics, *((keys.raw,) if args.raw else ())), on_sample,
                        on_miss=_on_miss, on_join=_on_join)  # fmt: skip
    _note(f"{keys.prefix}/{keys.vehicle}: {', '.join(k.rsplit('/', 1)[-1] for k in keys.json_topics)}"
          f"{' + raw' if args.raw else ''} (Ctrl-C ends)")  # fmt: skip
    stop.wait()
    follower.close()
    _report(follower)
    release(session)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """Exit 0; with --until-final 1 when some announced samples could not be recovered (the summary line
    says how many of which key, and why: missed, before_first or not_seen), or when the daemon went away
    without its final sample (`daemon_gone`: what it published is then unknown)."""
    from hil.telemetry.record import SETTLE_S, McapRecorder

    stop = _stop_event()
    print(f"recording to {args.out}", flush=True)
    try:
        session, keys = _session(args, stop)
    except Interrupted:
        return 0
    rec = McapRecorder(session, keys, args.out, raw=not args.no_raw, say=_note)
    print(f"recording {keys.prefix}/{keys.vehicle}/{{controller/*,plant/truth}} to {args.out}", flush=True)
    if args.until_final:

        def until_final() -> None:
            rec.ended.wait()
            # a withdrawn token first: the final sample of a daemon that exited cleanly may still be on its way
            if rec.final.wait(SETTLE_S):
                rec.settle()
            else:
                _note("the daemon went away without its final health sample (killed or crashed?): what it "
                      "published last is unknown, the recording cannot be proved complete")  # fmt: skip
            stop.set()

        threading.Thread(target=until_final, daemon=True).start()
    stop.wait(args.duration)
    complete = rec.complete()
    counts = rec.close()
    release(session)
    summary = {"out": str(args.out), "messages": counts, "final_seen": rec.final.is_set(),
               "daemon_gone": rec.gone.is_set() and not rec.final.is_set(),
               "complete": complete, "samples": rec.report()}  # fmt: skip
    print(json.dumps(summary), flush=True)
    return 1 if args.until_final and not complete else 0


def cmd_plot(args: argparse.Namespace) -> int:
    from hil.telemetry.plot import run_plot

    try:
        session, keys = _session(args, _stop_event())
    except Interrupted:
        return 0
    run_plot(session, keys, window=args.window)
    release(session)
    return 0


def cmd_goal(args: argparse.Namespace) -> int:
    from hil.telemetry.operator import send_request

    body: dict[str, Any]
    if args.target is not None:
        body = {"target": args.target, "duration": args.duration, "profile": args.profile}
    elif args.move is not None:
        body = {"move": int(args.move) if args.move.isdigit() else args.move}
    else:
        body = {"enable": args.enable}
    session, keys = _session(args, deadline=args.timeout)
    verdict = send_request(session, keys, body, timeout=args.timeout)
    release(session)
    print(json.dumps(verdict))
    return 0 if verdict.get("accepted") else 1


def cmd_query(args: argparse.Namespace) -> int:
    session, keys = _session(args, deadline=args.timeout)
    key = keys.status if args.telemetry_command == "status" else keys.config
    found = False
    for reply in session.get(key, timeout=args.timeout):
        if reply.ok is not None:
            print(json.dumps(json.loads(reply.ok.payload.to_bytes()), indent=2))
            found = True
    release(session)
    if not found:
        print(f"no reply on {key}", file=sys.stderr)
    return 0 if found else 1


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--prefix", default="mobman")
    p.add_argument("--vehicle", default="v0")
    p.add_argument("--connect", action="append", help="zenoh endpoint, e.g. tcp/192.0.2.10:7447 (repeatable)")
    p.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--mode", choices=("peer", "client"))
    p.add_argument("--zenoh-config", help="a full zenoh JSON5 file (credentials, TLS); endpoints go over it")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    t = sub.add_parser("telemetry", help="telemetry and the operator interface over Zenoh")
    ts = t.add_subparsers(dest="telemetry_command", required=True)
    e = ts.add_parser("echo", help="print the controller's telemetry, readable (or --json lines)")
    e.add_argument("--json", action="store_true", help="one JSON object per line")
    e.add_argument("--raw", action="store_true", help="also the binary cycle record at the full loop rate")
    e.add_argument("--count", type=int, default=0, help="stop after this many samples")
    e.set_defaults(fn=cmd_echo)
    r = ts.add_parser("record", help="record every channel to an MCAP file (JSON-schema channels, Foxglove)")
    r.add_argument("out")
    r.add_argument("--no-raw", action="store_true", help="leave out the full-rate cycle record")
    r.add_argument("--until-final", action="store_true",
                   help="stop once the daemon's final health sample and everything it announces are in "
                        "(exit 1 if some could not be recovered)")  # fmt: skip
    r.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    r.set_defaults(fn=cmd_record)
    p = ts.add_parser("plot", help="live plot of the end-effector error (matplotlib)")
    p.add_argument("--window", type=float, default=10.0, help="seconds shown")
    p.set_defaults(fn=cmd_plot)
    g = ts.add_parser("goal", help="send a goal, a named move, enable or disable (exit 0 if accepted)")
    what = g.add_mutually_exclusive_group(required=True)
    what.add_argument("--target", type=float, nargs=3, metavar=("X", "Y", "Z"), help="m from the shoulder")
    what.add_argument("--move", help="name or id of a configured move")
    what.add_argument("--enable", action="store_true", default=None)
    what.add_argument("--disable", dest="enable", action="store_false")
    g.add_argument("--duration", type=float, default=2.0, help="s, for --target")
    g.add_argument("--profile", choices=("one_minus_cos", "half_sine"), default="one_minus_cos")
    g.add_argument("--timeout", type=float, default=5.0)
    g.set_defaults(fn=cmd_goal)
    for name, text in (("status", "the daemon's status"), ("config", "the daemon's active configuration")):
        q = ts.add_parser(name, help=text)
        q.add_argument("--timeout", type=float, default=3.0)
        q.set_defaults(fn=cmd_query)
    for p_ in (e, r, p, g, *(ts.choices[n] for n in ("status", "config"))):
        _common(p_)
